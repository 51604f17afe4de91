"""Every HAL implementation there is passes the same conformance checks (robot.conformance)."""
import importlib.util

import can
import cv2
import numpy as np
import pytest

from robot.config import load_config
from robot.conformance import ConformanceError, check_camera, check_wheels

CFG = load_config()
INTR, MOUNT = CFG.intrinsics(), CFG.mount()


def _have(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


WHEEL_BACKENDS = [name for name, mod in (("odrive_over_simulated_nodes", "drivers.odrive.driver"),) if _have(mod)]


@pytest.mark.timeout(30)
@pytest.mark.parametrize("backend", WHEEL_BACKENDS)
def test_wheels_conform(backend, can_channel):
    from drivers.odrive.driver import ODriveWheelMotors
    from sim_backend.odrive_node import SimulatedODriveBus, SimulatedODriveNode

    node_side = can.Bus(interface="virtual", channel=can_channel)
    host_side = can.Bus(interface="virtual", channel=can_channel)
    nodes = SimulatedODriveBus(node_side, [SimulatedODriveNode(n) for n in CFG.motors.node_ids])
    motors = None
    try:
        nodes.start()
        motors = ODriveWheelMotors.from_config(CFG, host_side)
        passed = check_wheels(motors)
        assert "zero on activation" in passed and "re-arm starts from zero" in passed
    finally:
        if motors is not None:
            motors.close()
        nodes.stop()
        node_side.shutdown()
        host_side.shutdown()


def _rendered(tmp_path):
    from sim_backend.sim_camera import RenderedCamera
    from sim_backend.world import World

    world = World()
    return RenderedCamera(world, "observer", INTR, MOUNT), world.close


def _rendered_threaded(tmp_path):
    from sim_backend.sim_camera import RenderedCamera
    from sim_backend.sim_robot import SimRunner
    from sim_backend.world import World

    world = World()
    runner = SimRunner(world, realtime_factor=1.0).start()  # the camera's clock is the world's

    def done():
        runner.stop()
        world.close()

    return RenderedCamera(world, "observer", INTR, MOUNT, fps=10.0).start(), done


def _geometric(tmp_path):
    from sim_backend.sim_camera import GeometricCamera
    from sim_backend.world import World

    world = World()
    return GeometricCamera(world, "observer", INTR, MOUNT), world.close


def _opencv_video(tmp_path):
    from drivers.camera_opencv import OpenCVCamera

    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (160, 120))
    assert writer.isOpened()
    for i in range(40):
        writer.write(np.full((120, 160, 3), 5 * i, np.uint8))
    writer.release()
    return OpenCVCamera(str(path), fps=30.0, loop=True), (lambda: None)


CAMERA_BACKENDS = {"rendered": _rendered, "rendered_threaded": _rendered_threaded, "geometric": _geometric}
if _have("drivers.camera_opencv"):
    CAMERA_BACKENDS["opencv_video_file"] = _opencv_video


@pytest.mark.timeout(30)
@pytest.mark.parametrize("backend", sorted(CAMERA_BACKENDS))
def test_cameras_conform(backend, tmp_path):
    cam, done = CAMERA_BACKENDS[backend](tmp_path)
    try:
        passed = check_camera(cam)
        assert "max_age honoured" in passed and "close idempotent and final" in passed
    finally:
        cam.close()
        done()


def test_the_checker_catches_a_broken_camera():
    """The checker is not a rubber stamp: a camera that ignores max_age fails it."""
    from robot.hal import Frame

    class IgnoresMaxAge:
        width, height = 8, 6

        def read_latest(self, max_age=None):
            return Frame(np.zeros((6, 8, 3), np.uint8), 1.0, 0)

        def close(self):
            pass

    with pytest.raises(ConformanceError, match="max_age"):
        check_camera(IgnoresMaxAge(), close=False)

    class WrongShape(IgnoresMaxAge):
        def read_latest(self, max_age=None):
            return Frame(np.zeros((6, 8), np.uint8), 1.0, 0)

    with pytest.raises(ConformanceError, match="BGR uint8"):
        check_camera(WrongShape(), close=False)
