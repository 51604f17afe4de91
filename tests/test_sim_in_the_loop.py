"""Sim-in-the-loop: the real ODrive driver moves the simulated robot only through CAN frames.

(a) a 1 m square over python-can virtual, odometry vs PyBullet's ground truth; (b) the host stops
sending: the nodes' watchdog disarms them and the robot stops; (c) across two processes over
udp_multicast inside a private network namespace; (d) the same over socketcan vcan0 where the
kernel has CAN."""
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import netns  # noqa: E402

from drivers.odrive.driver import ODriveWheelMotors
from drivers.odrive.protocol import AxisState
from drivers.odrive.settings import configure_nodes
from intentbot.commands.demo import run_square
from robot.config import load_config
from robot.field import Pose2D, WorldLayout
from robot.kinematics import OmniGeometry, Twist, wheel_speeds_from_twist
from sim_backend.odrive_node import WATCHDOG_TIMER_EXPIRED
from sim_backend.sim_robot import SimRunner, make_sim_base
from sim_backend.world import World

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
CFG = load_config()


@pytest.mark.timeout(120)
def test_square_through_can_odometry_matches_ground_truth(can_channel):
    # The legs are timed in simulated seconds (3x real time) while the driver zeroes every wheel
    # once its setpoints are 0.1 s old (wall clock): a host loop held up that long on a loaded
    # machine stops the robot for part of a leg, which then is short (the driver doing its job).
    # The square's shape is asserted on a run whose setpoints never expired (up to three runs);
    # odometry against ground truth on every run.
    for attempt in range(3):
        run = run_square(CFG, channel=f"{can_channel}-{attempt}", side=1.0, speed=0.4, realtime_factor=3.0)
        _assert_odometry_matches_truth(run)
        if run.counters["driver"]["setpoints_expired"] == 0:
            break
    else:
        pytest.fail("the host loop let the setpoints expire in three runs of three")
    sides = [leg for leg in run.legs if leg.name.startswith("side")]
    # It really drove a square: each side about 1 m long, ending near the start.
    corners = [run.start[:2]] + [leg.truth[:2] for leg in sides]
    for a, b in zip(corners, corners[1:]):
        assert math.dist(a, b) == pytest.approx(1.0, abs=0.1)
    turns = [leg for leg in run.legs if leg.name.startswith("turn")]
    assert all(abs(math.remainder(t.truth[2] - run.start[2] - (k + 1) * math.pi / 2, 2 * math.pi)) < 0.1
               for k, t in enumerate(turns))


def _assert_odometry_matches_truth(run) -> None:
    """Odometry from the driver's encoder estimates against PyBullet, at the end and after every leg."""
    (ox, oy, oth), (tx, ty, tth) = run.odometry_path[-1], run.truth_path[-1]
    assert math.hypot(ox - tx, oy - ty) < 0.05
    assert abs(math.remainder(oth - tth, 2 * math.pi)) < math.radians(5)
    for leg in run.legs:
        assert leg.position_error < 0.05 and leg.heading_error < math.radians(5), leg
    assert run.counters["driver"]["sent"] > 1000  # it was CAN frames that moved it


@pytest.mark.timeout(60)
def test_stopped_setpoints_watchdog_disarms_and_robot_stops(can_channel):
    world = World(layout=WorldLayout(observer=Pose2D(-1.0, 0.0, 0.0), performer=Pose2D(2.0, 1.5, 0.0), ball=(1.5, -1.5)))
    node_side = can.Bus(interface="virtual", channel=can_channel)
    host_side = can.Bus(interface="virtual", channel=can_channel)
    node_bus, sim_robot = make_sim_base(world, "observer", CFG, node_side)  # factory nodes: watchdog off
    runner = SimRunner(world, [sim_robot], [node_bus], realtime_factor=1.0)
    motors = None
    try:
        node_bus.start()
        runner.start()
        # what a bench technician does first: `intentbot base configure` (watchdog on at 0.2 s)
        assert configure_nodes(host_side, CFG).ok
        motors = ODriveWheelMotors.from_config(CFG, host_side)
        motors.arm()
        geom = OmniGeometry.from_config(CFG.base)
        speeds = list(wheel_speeds_from_twist(geom, Twist(0.3, 0.0, 0.0)))
        motors.set_wheel_velocities(speeds)
        t_end = world.time + 1.0
        while world.time < t_end:
            time.sleep(0.01)
            motors.set_wheel_velocities(speeds)  # a control loop refreshes every tick
        moving = world.robot_pose("observer")
        assert moving.x > -1.0 + 0.2  # it drove
        # The host goes silent without a word (a crashed process, a pulled cable).
        motors._stop.set()
        motors._ctl_thread.join(1.0)
        t_silent = world.time
        deadline = time.monotonic() + 5.0
        while any(n.axis_state != AxisState.IDLE for n in node_bus.nodes.values()) and time.monotonic() < deadline:
            time.sleep(0.002)
        t_disarmed = world.time
        assert all(n.axis_state == AxisState.IDLE for n in node_bus.nodes.values())
        assert all(n.disarm_reason & WATCHDOG_TIMER_EXPIRED for n in node_bus.nodes.values())
        # Within the watchdog timeout (+ the last frame's age, one control period, and polling).
        assert t_disarmed - t_silent <= 0.2 + 0.05
        t_rest = world.time + 0.3
        while world.time < t_rest:
            time.sleep(0.01)
        p1 = world.robot_pose("observer")
        t_more = world.time + 0.5
        while world.time < t_more:
            time.sleep(0.01)
        p2 = world.robot_pose("observer")
        assert math.hypot(p2.x - p1.x, p2.y - p1.y) < 1e-3  # stopped
        assert all(n.velocity == 0.0 for n in node_bus.nodes.values())
    finally:
        if motors is not None:
            motors.close()
        runner.stop()
        node_bus.stop()
        node_side.shutdown()
        host_side.shutdown()
        world.close()


def _cli(*args):
    return [PY, "-m", "intentbot.cli", *args]


def _check_cross_process(sim_res, drive_res):
    assert sim_res.returncode == 0, sim_res.stderr[-2000:]
    assert drive_res.returncode == 0, drive_res.stderr[-2000:]
    sim = json.loads(sim_res.stdout.strip().splitlines()[-1])
    # base drive --vx 0.3 for 1.5 s: the robot moved about 0.45 m along its heading.
    assert 0.3 < sim["moved_m"] < 0.6, sim
    s, f = sim["start_pose"], sim["final_pose"]
    heading = s["heading"]
    along = (f["x"] - s["x"]) * math.cos(heading) + (f["y"] - s["y"]) * math.sin(heading)
    assert along > 0.3
    assert sim["node_counters"]["rx"] > 100  # setpoints crossed the process boundary
    drive = json.loads(drive_res.stdout.strip().splitlines()[-1])
    assert drive  # the driver side reported its JSON


@pytest.mark.netns
@pytest.mark.timeout(60)
def test_cross_process_udp_multicast_in_private_netns():
    reason = netns.unavailable_reason()
    if reason:
        pytest.skip(reason)
    group = "239.74.163.9"
    common = ["--can-interface", "udp_multicast", "--can-channel", group]
    sim_res, drive_res = netns.run_in_netns(
        [_cli("sim", *common, "--seconds", "6", "--json"),
         _cli("base", "drive", *common, "--nodes", "0,1,2", "--vx", "0.3", "--seconds", "1.5", "--json")],
        delays=[0.0, 2.5], timeout=50, cwd=str(ROOT))
    _check_cross_process(sim_res, drive_res)


@pytest.mark.timeout(60)
def test_cross_process_socketcan_vcan0():
    reason = netns.vcan_unavailable_reason()
    if reason:
        pytest.skip(reason)
    common = ["--can-interface", "socketcan", "--can-channel", "vcan0"]
    sim = subprocess.Popen(_cli("sim", *common, "--seconds", "6", "--json"), cwd=ROOT, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(2.5)
        drive = subprocess.run(_cli("base", "drive", *common, "--nodes", "0,1,2", "--vx", "0.3", "--seconds", "1.5", "--json"),
                               cwd=ROOT, capture_output=True, text=True, timeout=30)
        out, err = sim.communicate(timeout=30)
    finally:
        if sim.poll() is None:
            sim.kill()
    _check_cross_process(netns.Result(sim.args, sim.returncode, out, err), drive)
