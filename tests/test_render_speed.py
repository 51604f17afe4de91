"""The rendered camera's fast floor: hiding the floor while drawing and painting its pixels
afterwards gives the same picture and the same colour detections as drawing it, and the world is
left as it was built."""
import math

import numpy as np
import pybullet as p
import pytest

from perception.detection import ColorDetector
from robot.config import load_config
from robot.field import Pose2D, WorldLayout
from sim_backend.sim_camera import RenderedCamera
from sim_backend.world import World

CFG = load_config()
INTR, MOUNT = CFG.intrinsics(), CFG.mount()

pytestmark = [pytest.mark.rendered, pytest.mark.timeout(60)]


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


def test_fast_floor_frame_matches_the_drawn_floor(world):
    rng = np.random.default_rng(11)
    detector = ColorDetector(CFG.perception.colors)
    drawn = RenderedCamera(world, "observer", INTR, MOUNT, fast_floor=False)
    fast = RenderedCamera(world, "observer", INTR, MOUNT)
    seen = 0
    for _ in range(8):
        world.reset(WorldLayout(observer=Pose2D(rng.uniform(-2.8, 2.8), rng.uniform(-1.8, 1.8), rng.uniform(-math.pi, math.pi)),
                                performer=Pose2D(rng.uniform(-2.5, 2.5), rng.uniform(-1.7, 1.7)),
                                ball=(rng.uniform(-2.5, 2.5), rng.uniform(-1.7, 1.7))))
        a, b = drawn.render(), fast.render()
        assert b.shape == a.shape and b.dtype == np.uint8
        differ = np.any(a != b, axis=2)
        # Only along the floor's far edge (rasterisation of the edge) and z-fighting where a solid
        # stands on the floor: well under 1 % of the frame.
        assert differ.mean() < 0.01, differ.sum()
        assert (a[~differ] == b[~differ]).all()
        da = detector.detect_whole_image(a, 0.0, 0).detections
        db = detector.detect_whole_image(b, 0.0, 0).detections
        assert [d.name for d in da] == [d.name for d in db]
        for x, y in zip(da, db):
            assert max(abs(i - j) for i, j in zip(x.bbox, y.bbox)) <= 1
            assert y.area == pytest.approx(x.area, rel=0.01, abs=3)
            assert abs(x.u - y.u) < 0.5 and abs(x.v - y.v) < 0.5
        seen += len(da)
    assert seen >= 5  # the layouts do show objects


def test_floor_is_restored_and_the_view_follows_the_robot(world):
    world.reset(WorldLayout(observer=Pose2D(-2.0, 0.0, 0.0)))
    cam = RenderedCamera(world, "observer", INTR, MOUNT)
    first = cam.render()
    fid, _ = world.floor_body
    (rgba,) = [v[7] for v in p.getVisualShapeData(fid, physicsClientId=world.client_id)]
    assert rgba[3] == 1.0  # other cameras and GUIs see the floor as built
    assert (first[-1] == first[-1, 0]).all()  # the bottom row is floor, one colour
    assert first[-1, 0].tolist() != [255, 255, 255]
    world.set_robot_pose("observer", Pose2D(-2.0, 0.0, 1.0))
    turned = cam.render()
    assert np.any(turned != first)
    world.set_robot_pose("observer", Pose2D(-2.0, 0.0, 0.0))
    assert np.array_equal(cam.render(), first)
