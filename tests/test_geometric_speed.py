"""The fast geometric camera (sim_backend.geometric_camera.measure) against the frozen reference
copy of the implementation it replaced (tests/reference_geometric_camera.py): the same detections
over hundreds of random layouts, mounts and intrinsics.

Agreement is exact (to 1e-6 px) wherever no object straddles the camera's near plane. A solid that
straddles it is cut there and projects to vertices some 1e4 px outside the image; the
48-direction hull both versions take then breaks near-ties between such vertices by rounding, so
there the two may differ (measured: about 1 frame in 500). Those layouts are checked separately:
every object that does not straddle still agrees exactly, and the frames whose list of objects
differs stay rare."""
import math

import numpy as np
import pytest

from reference_geometric_camera import reference_measure
from robot.camera_model import CameraMount, Intrinsics, camera_pose_in_field
from robot.field import FieldSpec, Pose2D
from robot.observation import Visibility
from sim_backend.geometric_camera import NEAR_M, measure
from sim_backend.state import WorldState

pytestmark = pytest.mark.timeout(60)

FIELD = FieldSpec()
MOUNTS = [CameraMount(), CameraMount(0.1, 0.3, 0.1), CameraMount(0.0, 0.5, 0.6), CameraMount(0.05, 0.35, -0.1)]
INTRS = [Intrinsics(), Intrinsics.from_hfov(640, 480, 70.0), Intrinsics(160, 120, 150.0, 140.0, 70.0, 65.0)]


def _random_state(rng) -> WorldState:
    """Anything goes: objects near the observer (in front, beside, behind), far, overlapping, a
    third robot, a flying ball, now and then a non-finite position."""
    obs = Pose2D(rng.uniform(-3, 3), rng.uniform(-2, 2), rng.uniform(-math.pi, math.pi))

    def pick():
        if rng.random() < 0.02:
            return (math.nan, 0.0)
        if rng.random() < 0.4:
            return (obs.x + rng.normal(0, 0.6), obs.y + rng.normal(0, 0.6))
        return (rng.uniform(-3, 3), rng.uniform(-2, 2))

    robots = {"observer": obs, "performer": Pose2D(*pick(), rng.uniform(-3, 3))}
    if rng.random() < 0.3:
        robots["performer_b"] = Pose2D(*pick(), 0.0)
    ball_z = FIELD.ball_radius if rng.random() < 0.7 else rng.uniform(0.0, 0.6)
    return WorldState(robots=robots, ball=pick(), teammates={"teammate1": pick(), "teammate2": pick()},
                      ball_z=ball_z, time=rng.uniform(0, 10), field=FIELD)


def _straddlers(state: WorldState, mount: CameraMount) -> set[str]:
    """Objects whose bounding sphere reaches the near plane (m, camera z) from in front."""
    obs = state.robots["observer"]
    eye, rot = camera_pose_in_field(obs.x, obs.y, obs.heading, mount)
    f = state.field
    spheres = {"ball": ((*state.ball, state.ball_z), f.ball_radius),
               "yellow_goal": ((f.length / 2 + f.goal_depth / 2, 0.0, f.goal_height / 2), 0.66),
               "blue_goal": ((-f.length / 2 - f.goal_depth / 2, 0.0, f.goal_height / 2), 0.66)}
    for n, (x, y) in state.teammates.items():
        spheres[n] = ((x, y, f.teammate_height / 2), math.hypot(f.teammate_radius, f.teammate_height / 2))
    for n, q in state.robots.items():
        if n != "observer":
            spheres[n] = ((q.x, q.y, f.robot_height / 2), math.hypot(f.robot_radius, f.robot_height / 2))
    out = set()
    for n, (c, r) in spheres.items():
        z = float((np.asarray(c) - eye) @ rot[2])
        if z - r < NEAR_M + 0.03 and z + r > 0.0:
            out.add(n)
    return out


def _assert_same(a, b):
    assert (a.name, a.visibility) == (b.name, b.visibility)
    assert a.u == pytest.approx(b.u, abs=1e-6) and a.v == pytest.approx(b.v, abs=1e-6)
    assert a.bottom == b.bottom and a.bbox == b.bbox
    assert a.area == pytest.approx(b.area, rel=1e-9, abs=1e-6)


def test_fast_measure_matches_the_reference_over_random_layouts():
    rng = np.random.default_rng(20261212)
    clean = straddling = differing = detections = 0
    for k in range(2400):
        state = _random_state(rng)
        mount, intr = MOUNTS[k % len(MOUNTS)], INTRS[k % len(INTRS)]
        ref = reference_measure(state, "observer", mount, intr, seq=k)
        new = measure(state, "observer", mount, intr, seq=k)
        assert (new.stamp, new.seq, new.width, new.height) == (ref.stamp, ref.seq, ref.width, ref.height)
        near = _straddlers(state, mount)
        detections += len(ref.detections)
        if not near:
            clean += 1
            assert [d.name for d in new.detections] == [d.name for d in ref.detections], k
            for a, b in zip(new.detections, ref.detections):
                _assert_same(a, b)
            continue
        straddling += 1
        ref_by = {d.name: d for d in ref.detections}
        new_by = {d.name: d for d in new.detections}
        if set(ref_by) != set(new_by):
            differing += 1
        for name in set(ref_by) & set(new_by) - near:
            a, b = new_by[name], ref_by[name]
            # visibility may differ: a straddler's silhouette decides what it overlaps
            assert a.u == pytest.approx(b.u, abs=1e-6) and a.bbox == b.bbox and a.area == pytest.approx(b.area, rel=1e-9)
    assert clean >= 500 and straddling >= 500, (clean, straddling)
    assert detections >= 1500  # the layouts do show things
    assert differing <= 0.02 * straddling, (differing, straddling)


def test_early_outs_drop_only_what_cannot_be_seen():
    """Objects behind the camera, beside it or far outside the view are not reported; the same
    objects in front are, with a bbox inside the image."""
    intr, mount = Intrinsics(), CameraMount()
    obs = Pose2D(0.0, 0.0, 0.0)
    behind = WorldState(robots={"observer": obs, "performer": Pose2D(-1.5, 0.0)}, ball=(-1.0, 0.2),
                        teammates={"teammate1": (0.0, 1.5), "teammate2": (0.0, -1.5)}, field=FIELD)
    seen = [d.name for d in measure(behind, "observer", mount, intr).detections]
    assert seen == ["yellow_goal"]
    front = WorldState(robots={"observer": obs, "performer": Pose2D(1.5, 0.0)}, ball=(1.0, 0.2),
                       teammates={"teammate1": (2.0, 0.6), "teammate2": (2.0, -0.6)}, field=FIELD)
    frame = measure(front, "observer", mount, intr)
    assert {d.name for d in frame.detections} >= {"ball", "teammate1", "teammate2"}
    for d in frame.detections:
        l, t, w, h = d.bbox
        assert 0 <= l and l + w <= intr.width and 0 <= t and t + h <= intr.height


def test_robot_wholly_behind_a_near_teammate_is_hidden_and_beside_it_is_partial():
    """A tall teammate right in front of the camera (its silhouette cut by the image's bottom
    border) hides a low robot straight behind it; moved aside, the robot is seen again."""
    intr, mount = Intrinsics(), CameraMount()

    def frame(robot_y):
        state = WorldState(robots={"observer": Pose2D(0.0, 0.0, 0.0), "performer": Pose2D(1.2, robot_y)},
                           ball=(-2.0, 0.0), teammates={"teammate1": (0.55, 0.0), "teammate2": (-2.0, -1.5)}, field=FIELD)
        return measure(state, "observer", mount, intr)

    hidden = frame(0.0)
    assert "performer" not in [d.name for d in hidden.detections]
    (mate,) = hidden.of("teammate1")
    assert mate.visibility is Visibility.PARTIAL and mate.bottom == intr.height - 1
    aside = frame(0.75)
    (robot,) = aside.of("performer")
    assert robot.area > 100
