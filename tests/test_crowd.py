"""Robots of one colour side by side: one blob, cut by the robots' known size
(perception/crowd.py). On frames RENDERED by the simulation: one robot alone is never cut, from
0.7 m to 6 m, on and off the optical axis; two side by side far away (where their blobs merge)
become two detections at their own columns, with the width one robot has there; a nearer and a
farther robot overlapping are cut at the edge of the nearer one. The cut itself is a pure
function, checked on masks drawn here."""
import math

import numpy as np
import pytest

from perception.crowd import SPLIT_RATIO, RobotSize, cut_columns
from perception.detection import ColorDetector
from perception.pipeline import Perception, robot_size_of
from robot.camera_model import project_field_points
from robot.config import load_config
from robot.field import FieldSpec, Pose2D, WorldLayout
from sim_backend.sim_camera import RenderedCamera
from sim_backend.world import World

CFG = load_config()
INTR, MOUNT = CFG.intrinsics(), CFG.mount()
SIZE = robot_size_of(CFG)
ME = Pose2D(2.8, 0.0, math.pi)  # the observer, looking down the field (-x)
FAR_AWAY = (9.0, 9.0)  # the ball, off the field: out of every view here


@pytest.fixture(scope="module")
def pair_world():
    w = World(robots=("observer", "performer", "performer_b"), robot_colors={"performer_b": "performer"})
    yield w
    w.close()


def _place(world, a: tuple[float, float], b: tuple[float, float]):
    world.reset(WorldLayout(observer=ME, performer=Pose2D(*a, 0.0), ball=FAR_AWAY))
    world.set_robot_pose("performer_b", Pose2D(*b, 0.0))
    world.step(1)


def _columns(world, names):
    pts = [[world.robot_pose(n).x, world.robot_pose(n).y, world.field.robot_height / 2] for n in names]
    uv, _ = project_field_points(np.array(pts), ME.x, ME.y, ME.heading, MOUNT, INTR)
    return [float(u) for u, _v in uv]


def test_the_expected_width_falls_with_range_and_is_none_above_the_horizon():
    near = SIZE.expected_width_px(INTR.cx, 200.0)
    far = SIZE.expected_width_px(INTR.cx, 60.0)
    assert near > far > 0
    assert SIZE.expected_width_px(INTR.cx, 0.0) is None  # the top row looks above the horizon


@pytest.mark.rendered
@pytest.mark.timeout(60)
def test_one_robot_alone_is_never_cut(pair_world):
    detector = ColorDetector(CFG.perception.colors)
    camera = RenderedCamera(pair_world, "observer", INTR, MOUNT)
    ratios = []
    for r in (0.7, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0):
        for off in (0.0, 0.3):
            _place(pair_world, (ME.x - r, off * r), (-9.0, -9.0))  # the second robot out of view
            frame = camera.capture()
            dets = detector.detect(frame.image, 0.0, 0, SIZE).of("performer")
            assert len(dets) == 1, (r, off, dets)
            d = dets[0]
            ratios.append(d.bbox[2] / SIZE.expected_width_px(d.u, d.bottom))
    assert max(ratios) < SPLIT_RATIO, ratios  # (the smallest: a robot partly behind a goal post)
    print(f"\none robot's width over its expected width: {min(ratios):.2f}-{max(ratios):.2f}")


@pytest.mark.rendered
@pytest.mark.timeout(60)
@pytest.mark.parametrize("depth", [4.0, 5.0])
def test_two_robots_side_by_side_far_away_are_two_detections(pair_world, depth):
    x = ME.x - depth
    _place(pair_world, (x, 0.0), (x, 0.40))  # touching: 0.40 m centre to centre
    camera = RenderedCamera(pair_world, "observer", INTR, MOUNT)
    frame = camera.capture()
    merged = ColorDetector(CFG.perception.colors).detect(frame.image, 0.0, 0).of("performer")
    assert len(merged) == 1  # without their size they are one blob
    perception = Perception.from_config(CFG)
    dets, _ = perception.process(frame)
    got = sorted(d.u for d in dets.of("performer"))
    truth = sorted(_columns(pair_world, ("performer", "performer_b")))
    assert len(got) == 2, dets
    assert all(abs(g - t) < 3.0 for g, t in zip(got, truth)), (got, truth)
    for d in dets.of("performer"):  # each piece is as wide as one robot there: the range comes out right
        assert 0.8 < d.bbox[2] / SIZE.expected_width_px(d.u, d.bottom) < 1.25, d


@pytest.mark.rendered
@pytest.mark.timeout(60)
def test_a_nearer_robot_overlapping_a_farther_one_is_cut_at_its_edge(pair_world):
    _place(pair_world, (ME.x - 2.5, 0.0), (ME.x - 2.9, 0.40))  # the far one partly behind the near one
    camera = RenderedCamera(pair_world, "observer", INTR, MOUNT)
    frame = camera.capture()
    assert len(ColorDetector(CFG.perception.colors).detect(frame.image, 0.0, 0).of("performer")) == 1
    dets, _ = Perception.from_config(CFG).process(frame)
    pieces = sorted(dets.of("performer"), key=lambda d: -d.bbox[2])
    assert len(pieces) == 2, dets
    near, far = pieces
    u_near, u_far = _columns(pair_world, ("performer", "performer_b"))
    assert abs(near.u - u_near) < 3.0, (near, u_near)
    assert near.bottom > far.bottom  # each piece keeps its own lowest row
    assert (far.u - near.u) * (u_far - u_near) > 0  # on the far robot's side


@pytest.mark.rendered
@pytest.mark.timeout(60)
def test_a_robot_behind_the_ball_is_one_detection_not_its_two_sides(pair_world):
    """A ball between the observer and a robot hides the robot's middle: its colour shows in two
    pieces, one each side of the ball. They are one robot, as wide as one there; two robots
    side by side with the ball before the gap between them stay two."""
    pair_world.reset(WorldLayout(observer=ME, performer=Pose2D(ME.x - 2.0, 0.0, 0.0), ball=(ME.x - 1.3, 0.0)))
    pair_world.set_robot_pose("performer_b", Pose2D(-9.0, -9.0, 0.0))
    pair_world.step(1)
    camera = RenderedCamera(pair_world, "observer", INTR, MOUNT)
    frame = camera.capture()
    detector = ColorDetector(CFG.perception.colors)
    sides = detector.detect(frame.image, 0.0, 0).of("performer")  # without the robots' size: as drawn
    assert len(sides) == 2, sides
    (ball,) = detector.detect(frame.image, 0.0, 0).of("ball")
    assert ball.bottom > max(d.bottom for d in sides)  # the ball is nearer
    dets = detector.detect(frame.image, 0.0, 0, SIZE).of("performer")
    assert len(dets) == 1, dets
    d = dets[0]
    (u_true,) = _columns(pair_world, ("performer",))
    assert abs(d.u - u_true) < 3.0, (d, u_true)
    assert 0.8 < d.bbox[2] / SIZE.expected_width_px(d.u, d.bottom) < 1.25, d
    # Two robots 0.6 m apart with the ball in front of the gap: the union is two robots wide.
    pair_world.reset(WorldLayout(observer=ME, performer=Pose2D(ME.x - 2.0, -0.3, 0.0), ball=(ME.x - 1.3, 0.0)))
    pair_world.set_robot_pose("performer_b", Pose2D(ME.x - 2.0, 0.3, 0.0))
    pair_world.step(1)
    frame = camera.capture()
    assert len(detector.detect(frame.image, 0.0, 0, SIZE).of("performer")) == 2


def _rect(mask, left, top, w, h):
    mask[top:top + h, left:left + w] = True


def test_cut_columns_on_drawn_masks():
    size = RobotSize(MOUNT, INTR.pinhole(), FieldSpec().robot_radius)
    bottom = 60  # rows below this are the floor 3 m or so away
    e = size.expected_width_px(INTR.cx, bottom)
    w = int(round(e))
    # one robot: one piece
    one = np.zeros((12, w), bool)
    _rect(one, 0, 0, w, 12)
    assert cut_columns(one, int(INTR.cx - w / 2), bottom - 11, size, 4) == [(0, w)]
    # two side by side: cut in the middle
    two = np.zeros((12, 2 * w), bool)
    _rect(two, 0, 0, 2 * w, 12)
    (a0, a1), (b0, b1) = cut_columns(two, int(INTR.cx - w), bottom - 11, size, 4)
    assert a0 == 0 and b1 == 2 * w and abs(a1 - w) <= 1 and a1 == b0
    # two allowed at most one more: never cut beyond the class's count
    assert cut_columns(two, int(INTR.cx - w), bottom - 11, size, 1) == [(0, 2 * w)]
    # a nearer robot (lower, wider) and a farther one beside it, higher and narrower
    e_far = size.expected_width_px(INTR.cx, bottom - 8)
    wf = int(round(0.8 * e_far))  # a fifth of it hidden
    mix = np.zeros((14, w + wf), bool)
    _rect(mix, 0, 2, w, 12)
    _rect(mix, w, 0, wf, 6)
    cuts = cut_columns(mix, int(INTR.cx - w / 2), bottom - 13, size, 4)
    assert len(cuts) == 2 and abs(cuts[0][1] - w) <= 1, (cuts, w, wf)


def test_the_centre_lies_behind_the_contact_along_the_cameras_ray_on_a_forward_mount():
    from robot.camera_model import CameraMount, floor_centre_of, pixel_to_floor

    mount = CameraMount(forward=0.15, height=0.35, pitch=math.radians(20.0))
    intr = INTR.pinhole()
    u, v = 60.0, 180.0  # off to the left, below the horizon
    fx, fy = pixel_to_floor(u, v, mount, intr)
    cx, cy = floor_centre_of(u, v, 0.2, mount, intr)
    assert math.hypot(cx - fx, cy - fy) == pytest.approx(0.2)
    # on the same ray from below the camera, not from the robot's centre
    assert math.atan2(cy, cx - mount.forward) == pytest.approx(math.atan2(fy, fx - mount.forward))
