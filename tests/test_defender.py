"""The defender role: pure geometry (blocking points on the shot line and pass lane, hold on GoTo
and unknown, keep-out with clearance, bounded speeds and closing speeds round every body, a body
below the image kept near), losing the performer (hold still, search both ways, stop on stale
intentions through the real arbiter and through the whole daemon), the role refused when
unknown, the decision topic over a real zenoh session from a real daemon, the trial probe's touch
records in a real PyBullet world, and a small ``bench defend`` run (and its refused options)."""
import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from intentbot.roles.defender import (FIELD, Decision, DefenderParams, DefenderRole, Scene, approach_limit, ball_at_rest,
                                      ball_leads, base_twist, blocking_point, clearance, decide, drive_twist,
                                      intercept_point, keep_out, obstacles)
from intentbot.safety import BaseArbiter, Limits
from robot.camera_model import project_field_points
from robot.config import ConfigError, load_config
from robot.kinematics import Twist
from robot.observation import Track, TrackFrame, TrackStatus

sys.path.insert(0, str(Path(__file__).resolve().parent))
from conftest import wait_for  # noqa: E402
from zenoh_util import endpoint, free_port  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
P = DefenderParams()
coord = st.floats(-2.5, 2.5, allow_nan=False)
pose_st = st.tuples(coord, coord, st.floats(-math.pi, math.pi))


def _cross(a, b, c) -> float:
    """Distance of c from the line through a and b (m)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    return abs(dx * (c[1] - a[1]) - dy * (c[0] - a[0])) / math.hypot(dx, dy)


@settings(max_examples=200, deadline=None)
@given(me=st.tuples(coord, coord), ball=st.tuples(coord, coord), goal=st.tuples(coord, coord))
def test_blocking_point_is_on_the_segment_between_ball_and_goal(me, ball, goal):
    n = math.dist(ball, goal)
    if n < 1e-3:
        return
    for speed in (None, P.max_speed):
        p = blocking_point(me, ball, goal, P.standoff_min, P.standoff_max, speed, P.ball_speed, P.lead_margin_s)
        assert _cross(ball, goal, p) < 1e-6
        s = math.dist(ball, p)
        assert s <= n + 1e-9  # never beyond the goal
        assert (p[0] - ball[0]) * (goal[0] - ball[0]) + (p[1] - ball[1]) * (goal[1] - ball[1]) >= -1e-9  # goal side
        if n > P.standoff_min:
            assert P.standoff_min - 1e-9 <= s <= P.standoff_max + 1e-9
    # With its speed: reached before the ball, unless no point of the segment is (then the farthest).
    hi = min(P.standoff_max, n)
    if speed is not None and n > P.standoff_min and s < hi - 1e-6:
        assert math.dist(me, p) / speed + P.lead_margin_s <= s / P.ball_speed + 1e-9


def test_a_defender_beside_the_ball_gets_ahead_of_it_instead_of_racing_it():
    """Beside the ball, 0.6 m off its line to the goal: the nearest blocking point is one the
    ball would reach first; the one chosen lies farther toward the goal, where the defender
    arrives first."""
    ball, goal, me = (0.0, 0.0), (-3.0, 0.0), (-0.2, 0.6)
    clear = P.keepout_ball + P.slide_margin
    near = blocking_point(me, ball, goal, P.standoff_min, P.standoff_max)
    lead = blocking_point(me, ball, goal, P.standoff_min, P.standoff_max, P.max_speed, P.ball_speed, P.lead_margin_s,
                          clear)
    assert math.dist(ball, lead) > math.dist(ball, near) + 0.2
    assert math.dist(me, lead) / P.max_speed + P.lead_margin_s <= math.dist(ball, lead) / P.ball_speed + 1e-9
    # the straight way there passes the ball outside its keep-out and slide band
    t = max(0.0, min(1.0, ((ball[0] - me[0]) * (lead[0] - me[0]) + (ball[1] - me[1]) * (lead[1] - me[1]))
                     / math.dist(me, lead) ** 2))
    assert math.dist(ball, (me[0] + t * (lead[0] - me[0]), me[1] + t * (lead[1] - me[1]))) >= clear - 1e-9


def test_shot_targets_the_line_to_that_goal_and_a_pass_the_lane():
    ball, blue, mate = (0.0, 0.0), (-3.0, 0.0), (-1.0, 1.4)
    sc = Scene((1.0, 1.5, 0.0), ball=ball, performer=(0.0, -0.8), objects={"blue_goal": blue, "yellow_goal": (3.0, 0.0),
                                                                             "teammate1": mate})
    d = decide("intention", "ShootBlue", sc, P)
    assert d.target_xy is not None and _cross(ball, blue, d.target_xy) < 1e-6 and d.target_xy[0] < 0
    assert P.standoff_min - 1e-9 <= math.dist(ball, d.target_xy) <= P.standoff_max + 1e-9
    d = decide("intention", "ShootYellow", sc, P)
    assert d.target_xy[0] > 0 and abs(d.target_xy[1]) < 1e-6
    d = decide("oracle", "PassToTeammate1", sc, P)
    assert _cross(ball, mate, d.target_xy) < 1e-6
    assert math.dist(d.target_xy, mate) >= P.keepout_teammate - 1e-9  # short of the receiver
    # the goal or the receiver not known: hold and say why
    d = decide("intention", "PassToTeammate2", sc, P)
    assert d.target_xy is None and "teammate2 is not known" in d.reason


@pytest.mark.parametrize("intention", ["GoToBall", "GoToBlue", "GoToYellow", None])
def test_goto_and_unknown_hold_and_watch(intention):
    sc = Scene((1.0, 1.0, 0.3), ball=(0.0, 0.0), performer=(0.5, 0.0), objects={"blue_goal": (-3.0, 0.0)})
    d = decide("intention", intention, sc, P)
    assert d.target_xy is None and d.reason.startswith("hold")
    tw = drive_twist(sc, d, P)
    assert tw.vx == 0.0 and tw.vy == 0.0  # holds position
    facing = math.atan2(0.0 - 1.0, 0.5 - 1.0)
    assert abs(math.remainder(d.heading - facing, 2 * math.pi)) <= math.radians(22.0) + 1e-6  # the performer in view
    assert tw.wz != 0.0  # and turns toward it


def _odometry_velocity(pose, tw):
    """A robot-frame twist's translation in the odometry frame (m/s)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return c * tw.vx - s * tw.vy, s * tw.vx + c * tw.vy


@settings(max_examples=500, deadline=None)
@given(pose=pose_st, target=st.tuples(coord, coord), perf=st.tuples(coord, coord), mate1=st.tuples(coord, coord),
       mate2=st.tuples(coord, coord), ball=st.tuples(coord, coord), heading=st.floats(-math.pi, math.pi))
def test_speeds_bounded_and_never_closing_on_a_body_too_fast(pose, target, perf, mate1, mate2, ball, heading):
    """Whatever the target and wherever the performer, both teammates and the ball are: the speeds
    are bounded, the defender closes on no body faster than the approach limit (none within the
    slide margin of a keep-out rim, none inside a disc), and it is slow near a body."""
    sc = Scene(pose, ball=ball, performer=perf, objects={"teammate1": mate1, "teammate2": mate2})
    tw = drive_twist(sc, Decision(target, heading, "t"), P)
    assert math.hypot(tw.vx, tw.vy) <= P.max_speed + 1e-9
    assert abs(tw.wz) <= P.max_turn + 1e-9
    vx, vy = _odometry_velocity(pose, tw)
    near = False
    for (cx, cy), r in obstacles(sc, P, ball=True):
        d = math.hypot(cx - pose[0], cy - pose[1])
        if d < 1e-6:
            continue
        toward = (vx * (cx - pose[0]) + vy * (cy - pose[1])) / d
        assert toward <= approach_limit(d, r, P) + 1e-9, (d, r, toward)
        if d < r + P.slide_margin:
            assert toward <= 1e-9  # never closer to it
            near = True
    if near:
        assert math.hypot(vx, vy) <= P.near_speed + 1e-9


def test_approach_limit_slows_down_before_the_rim():
    r = P.keepout_performer
    assert approach_limit(r + P.slide_margin - 1e-9, r, P) == 0.0 == approach_limit(r - 0.1, r, P)
    assert 0.0 < approach_limit(r + P.slide_margin + 0.1, r, P) < approach_limit(r + P.slide_margin + 0.3, r, P)


def test_driving_at_a_standing_performer_stops_short_of_it_in_closed_loop():
    """The pure twist integrated in a loop (10 ms steps) toward a target behind the performer:
    the defender goes round, never nearer than the keep-out rim, and arrives."""
    perf, target = (1.0, 0.0), (2.0, 0.0)
    pose = (0.0, 0.02, 0.0)
    closest = math.inf
    for _ in range(2000):
        sc = Scene(pose, performer=perf, objects={"teammate1": (1.0, -0.9)})
        tw = drive_twist(sc, Decision(target, 0.0, "t"), P)
        vx, vy = _odometry_velocity(pose, tw)
        pose = (pose[0] + vx * 0.01, pose[1] + vy * 0.01, pose[2] + tw.wz * 0.01)
        closest = min(closest, math.dist(pose[:2], perf))
        assert math.dist(pose[:2], (1.0, -0.9)) >= P.keepout_teammate - 0.01
    assert closest >= P.keepout_performer - 0.01
    assert math.dist(pose[:2], target) < 0.1  # it got there, round the performer


@settings(max_examples=200, deadline=None)
@given(me=st.tuples(coord, coord), ball=st.tuples(coord, coord), perf=st.tuples(coord, coord),
       mate=st.tuples(coord, coord), intention=st.sampled_from(["ShootBlue", "ShootYellow", "PassToTeammate1"]))
def test_a_blocking_target_keeps_its_clearance_from_the_performer(me, ball, perf, mate, intention):
    """The target of a shot or pass is never inside a keep-out disc grown by the clearance the drive
    needs to reach it (projected out; one disc at a time, as overlapping discs may leave no room),
    and a shot's never within the robot's radius of its goal (its body would reach into the
    mouth): with no such point it holds."""
    goals = {"blue_goal": (-3.0, 0.0), "yellow_goal": (3.0, 0.0)}
    sc = Scene((me[0], me[1], 0.0), ball=ball, performer=perf, objects={**goals, "teammate1": mate})
    d = decide("intention", intention, sc, P)
    goal = goals.get({"ShootBlue": "blue_goal", "ShootYellow": "yellow_goal"}.get(intention, ""))
    if goal is not None and d.target_xy is None:
        assert d.reason.startswith(f"hold: {intention}"), d.reason
        return
    assert d.target_xy is not None
    if goal is not None:
        assert math.dist(d.target_xy, goal) >= FIELD.robot_radius - 1e-9
    discs = obstacles(sc, P, ball=True)
    grown = [(c, r + clearance(P)) for c, r in discs]
    if all(math.dist(a[0], b[0]) > a[1] + b[1] for i, a in enumerate(grown) for b in grown[i + 1:]):
        for c, r in grown:
            assert math.dist(d.target_xy, c) >= r - 1e-6


@pytest.mark.parametrize("ball_x", [2.5, 2.72, 2.9], ids=["0.5-m", "0.28-m", "0.1-m"])
def test_a_shot_whose_ball_is_by_its_goal_is_held_not_followed_into_the_mouth(ball_x):
    """A shot's ball nearer its goal than the defender's body leaves room for (``goal_margin``
    in front of the goal plus the ball's keep-out): following the ball would drive the defender
    into the goal's frame, where the performer walking on after its ball meets it. It holds and
    says why; a ball farther out is still blocked, ``goal_margin`` or more in front of the goal."""
    goal = (3.0, 0.0)
    sc = Scene((1.8, -0.8, 0.0), ball=(ball_x, -0.1), ball_vel=(0.4, 0.05), performer=(ball_x - 0.5, -0.2),
               objects={"yellow_goal": goal})
    d = decide("intention", "ShootYellow", sc, P)
    assert d.target_xy is None and d.reason == "hold: ShootYellow, the ball too near yellow_goal to block", d
    far = Scene(sc.pose, ball=(1.9, -0.1), ball_vel=(0.4, 0.0), performer=(1.4, -0.2), objects={"yellow_goal": goal})
    d = decide("intention", "ShootYellow", far, P)
    assert d.target_xy is not None and math.dist(d.target_xy, goal) >= P.goal_margin - 1e-9
    # A defender behind the rolling ball races for the segment's far end, goal_margin in front
    # of the goal (2.7, 0): still a block (a bound at goal_margin itself flickers with rounding).
    race = Scene((1.5, -0.9, 0.0), ball=(1.7, 0.0), ball_vel=(0.5, 0.0), performer=(1.2, 0.3),
                 objects={"yellow_goal": goal})
    d = decide("intention", "ShootYellow", race, P)
    assert d.target_xy is not None and math.dist(d.target_xy, (2.7, 0.0)) < 1e-6, d


def test_a_holding_defender_steps_aside_no_faster_than_the_performer_closes():
    """Holding, a performer inside the slide band that closes at only 0.03 m/s (a low-passed
    velocity's noise, or a slow drift) moves the defender aside at no more than ``aside_gain``
    times that, not at ``near_speed``."""
    pose = (0.0, 0.0, 0.0)
    sc = Scene(pose, performer=(0.65, 0.0), performer_vel=(-0.03, 0.0))
    vx, vy = _odometry_velocity(pose, drive_twist(sc, Decision(None, 0.0, "hold"), P))
    assert vx <= -0.03 + 1e-9
    assert 0.0 < abs(vy) <= P.aside_gain * 0.03 + 1e-9, (vx, vy)


@settings(max_examples=200, deadline=None)
@given(target=st.tuples(coord, coord), perf=st.tuples(coord, coord))
def test_a_target_inside_a_keepout_moves_to_its_rim(target, perf):
    p = keep_out(target, [(perf, P.keepout_performer)])
    assert math.dist(p, perf) >= P.keepout_performer - 1e-9
    if math.dist(target, perf) >= P.keepout_performer:
        assert p == target


def test_intercept_point_is_on_the_ball_path_and_reachable_in_time():
    me, ball, vel = (0.0, 1.0), (-2.0, 0.0), (0.5, 0.0)
    p = intercept_point(me, ball, vel, 0.8, 3.0)
    assert abs(p[1]) < 1e-9 and p[0] > ball[0]
    t = (p[0] - ball[0]) / vel[0]
    assert math.dist(me, p) <= 0.8 * t + 1e-9
    sc = Scene((0.0, 1.0, 0.0), ball=ball, ball_vel=(0.0, 0.0), performer=(-2.5, 0.0))
    assert decide("reactive", None, sc, P).target_xy is None  # a ball at rest: no move
    sc = dataclasses.replace(sc, ball_vel=vel)
    assert decide("reactive", None, sc, P).target_xy is not None
    assert decide("still", "ShootBlue", sc, P).target_xy is None


def test_base_twist_obeys_the_arbiter():
    role = Twist(0.3, 0.2, 0.5)
    assert base_twist("watch", "watching the performer", Twist(), role) == (role, "role")
    assert base_twist("teleop", "teleop", Twist(0.1, 0, 0), role)[0] == Twist(0.1, 0, 0)
    assert base_twist("stop", "performer track stale", Twist(), role)[0] == Twist(0.0, 0.0, 0.5)  # search in place
    for reason in ("inference stale", "no inference yet", "estop"):
        assert base_twist("stop", reason, Twist(), role)[0] == Twist()


# --- losing the performer, with the real arbiter on a manual clock ----------------------------------

CFG = load_config(None)
MOUNT, INTR = CFG.mount(), CFG.intrinsics()


def _track(name, tid, xy, pose, stamp):
    """A confirmed track of a floor object at field point ``xy`` seen from ``pose``: its column
    and lowest row projected through the camera model (the object's near contact point)."""
    import numpy as np

    from robot.camera_model import sphere_centre_beyond

    r = {"ball": 0.11, "performer": 0.2}.get(name, 0.0)
    d = math.dist(xy, pose[:2])
    if name == "ball":  # a sphere's lowest row lands just short of the point below its centre
        back = 0.0
        for _ in range(20):
            back = sphere_centre_beyond(d - back - MOUNT.forward, r, MOUNT.height)
        r = back
    near = (xy[0] - (xy[0] - pose[0]) / d * r, xy[1] - (xy[1] - pose[1]) / d * r)
    px, _ = project_field_points(np.array([[near[0], near[1], 0.0]]), pose[0], pose[1], pose[2], MOUNT, INTR)
    u, v = float(px[0, 0]), float(px[0, 1])
    return Track(tid, name, TrackStatus.CONFIRMED, u, v - 5, v, 10, 10, age_s=1.0, since_seen_s=0.0)


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_the_tracks_give_positions_in_the_odometry_frame():
    role = DefenderRole(MOUNT, INTR)
    pose = (0.0, 0.0, 0.0)
    role.on_tracks(TrackFrame(0.0, 1, 320, 240, (_track("ball", 1, (1.5, 0.3), pose, 0.0),)), 0.0)
    bx, by = role.memory.pos["ball"]
    assert math.hypot(bx - 1.5, by - 0.3) < 0.03  # ground plane through the camera model
    role.set_pose((0.5, 0.0, 0.4))  # turned and moved: the ball stays where it is in the odometry frame
    pose2 = (0.5, 0.0, 0.4)
    role.on_tracks(TrackFrame(0.1, 2, 320, 240, (_track("ball", 1, (1.5, 0.3), pose2, 0.1),)), 0.1)
    bx, by = role.memory.pos["ball"]
    assert math.hypot(bx - 1.5, by - 0.3) < 0.03
    assert math.hypot(*role.memory.ball_vel) < 0.3


def test_the_defender_is_ready_only_once_it_has_seen_both_and_turned_to_face_them():
    """Before a play the defender must have the performer and the ball in sight and have finished
    turning to the heading it wants: a robot still turning sees the ball sweep across its view."""
    role = DefenderRole(MOUNT, INTR)
    pose = (0.0, 0.0, 0.0)
    frame = TrackFrame(0.0, 1, 320, 240, (_track("ball", 1, (1.5, 0.3), pose, 0.0),
                                          _track("performer", 2, (2.0, 0.0), pose, 0.0)))
    assert not role.ready(now=0.0)  # nothing seen yet
    role.on_tracks(frame, 0.0)
    assert role.ready(now=0.1)  # no heading wanted yet
    role.tick(0.1)
    want = role.last.heading
    assert want is not None and role.ready(now=0.1, facing_tol=abs(want) + 1e-6)
    role.set_pose((0.0, 0.0, want + 0.5))  # still half a radian to turn
    assert not role.ready(now=0.1)
    role.set_pose((0.0, 0.0, want + 0.05))
    assert role.ready(now=0.1)
    assert not role.ready(now=0.1 + P.lost_after_s + 0.1)  # seen too long ago


def test_a_resting_ball_stays_at_rest_while_the_defender_turns_with_frames_that_come_late():
    """The defender turns in place (the yaw rate up to 0.8 rad/s in 0.1 s, held, and down again)
    while a ball lies still 1.5 m away; each frame is taken at the pose of its stamp and reaches
    the role 60 ms later, after newer odometry. Placed at the pose of its stamp, the ball keeps
    a speed under 0.05 m/s (at rest for every strategy); placed at the newest pose, its
    bearing swept with the turn's start and end: a ghost speed of about the reactive strategy's
    threshold (more with a longer delay)."""
    ball = (1.5, 0.3)
    dt, latency = 0.02, 0.06

    def rate(t):  # rad/s: the turn's profile
        return 0.8 * min(1.0, t / 0.1, max(0.0, (1.0 - t) / 0.1)) if 0.0 <= t <= 1.0 else 0.0

    def run(at_stamp: bool) -> float:
        role = DefenderRole(MOUNT, INTR)
        th, t, frames, worst = -0.2, -0.5, [], 0.0
        while t < 1.6:
            role.set_pose((0.0, 0.0, th), stamp=t)
            if round(t / dt) % 2 == 0:  # a frame every 40 ms, taken now
                frames.append((t, _track("ball", 1, ball, (0.0, 0.0, th), t)))
            while frames and frames[0][0] <= t - latency + 1e-9:  # delivered 60 ms later
                stamp, tr = frames.pop(0)
                frame = TrackFrame(stamp, 1, 320, 240, (tr,))
                if at_stamp:
                    role.on_tracks(frame, stamp)
                else:
                    role.memory.update(frame, role.pose, stamp)
                if role.memory.ball_vel is not None:
                    worst = max(worst, math.hypot(*role.memory.ball_vel))
            th += rate(t) * dt
            t = round(t + dt, 9)
        assert th > 0.5  # it turned
        return worst

    assert run(at_stamp=True) < 0.05
    assert run(at_stamp=False) > 0.6 * P.ball_moving  # the ghost, had the frame been placed at the newest pose


def test_a_resting_ball_leaving_the_view_by_its_side_does_not_seem_to_roll():
    """The geometric camera sees a resting ball 1.5 m away slide out of the view by the image's
    side while the defender turns at 0.8 rad/s; its box, cut by the side, narrows to a sliver
    whose lowest row rises. The role keeps the ball where it was last seen whole and at rest."""
    from robot.field import Pose2D
    from sim_backend.geometric_camera import measure
    from sim_backend.state import WorldState

    ball = (1.5, 0.0)
    role = DefenderRole(MOUNT, INTR)
    th, cut, worst, far, first = 0.0, 0, 0.0, 0.0, None
    for k in range(40):
        t = k / 30.0
        role.set_pose((0.0, 0.0, th), stamp=t)
        state = WorldState(robots={"observer": Pose2D(0.0, 0.0, th), "performer": Pose2D(-2.5, 1.5, 0.0)},
                           ball=ball, teammates={"teammate1": (-2.5, 1.8), "teammate2": (-2.8, 1.8)})
        dets = [d for d in measure(state, "observer", MOUNT, INTR).detections if d.name == "ball"]
        tracks = tuple(Track(1, "ball", TrackStatus.CONFIRMED, d.u, d.v, d.bottom, d.bbox[2], d.bbox[3],
                             age_s=1.0, since_seen_s=0.0) for d in dets)
        cut += any(d.bbox[0] <= 1.0 or d.bbox[0] + d.bbox[2] >= INTR.width - 1.0 for d in dets)
        role.on_tracks(TrackFrame(t, k + 1, INTR.width, INTR.height, tracks), t)
        if role.memory.ball_vel is not None:
            worst = max(worst, math.hypot(*role.memory.ball_vel))
        first = first if k else role.memory.pos["ball"]
        far = max(far, math.dist(role.memory.pos["ball"], first))
        th += 0.8 / 30.0
    assert cut >= 2  # it was seen cut by the side on its way out
    assert worst < 0.1 and far < 0.04  # it stays where it was first seen (whole)


def test_the_pose_of_a_frame_is_interpolated_between_the_odometry_around_its_stamp():
    role = DefenderRole(MOUNT, INTR)
    assert role.pose_at(5.0) == (0.0, 0.0, 0.0)  # nothing set yet: where it started
    role.set_pose((0.0, 0.0, 3.0), stamp=1.0)
    role.set_pose((1.0, 2.0, -3.0), stamp=2.0)  # across the +-pi seam
    x, y, th = role.pose_at(1.5)
    assert abs(x - 0.5) < 1e-9 and abs(y - 1.0) < 1e-9 and abs(abs(th) - math.pi) < 1e-6  # the short way round
    assert role.pose_at(0.0) == (0.0, 0.0, 3.0) and role.pose_at(9.0) == (1.0, 2.0, -3.0)
    for k in range(200):  # kept to about a second
        role.set_pose((0.0, 0.0, 0.0), stamp=2.0 + 0.02 * (k + 1))
    assert role.pose_at(2.0) == (0.0, 0.0, 0.0) and len(role._poses) <= 52
    role.set_pose((7.0, 0.0, 0.0), stamp=0.5)  # the clock went back: the history starts again
    assert role.pose_at(6.0) == (7.0, 0.0, 0.0)


def test_a_performer_cut_by_the_image_bottom_is_kept_near_not_at_its_old_range():
    """The performer seen whole at 1.5 m, then so near that its floor contact is below the image:
    the role keeps it on its new bearing no farther than the image's bottom row allows (inside
    the slide band of its keep-out), not at the old range, so it does not drive at it."""
    role = DefenderRole(MOUNT, INTR)
    pose = (0.0, 0.0, 0.0)
    role.on_tracks(TrackFrame(0.0, 1, 320, 240, (_track("performer", 2, (1.5, 0.0), pose, 0.0),)), 0.0)
    assert abs(math.dist(role.memory.pos["performer"], (1.5, 0.0))) < 0.05
    cut = Track(2, "performer", TrackStatus.CONFIRMED, 160.0, 200.0, 240.0, 60, 40, age_s=1.0, since_seen_s=0.0)
    role.on_tracks(TrackFrame(0.1, 2, 320, 240, (cut,)), 0.1)
    px, py = role.memory.pos["performer"]
    bound = role.memory.cut_range(cut)
    assert math.hypot(px, py) <= bound + 1e-9 < P.keepout_performer + P.slide_margin
    assert abs(py) < 0.02  # its bearing: straight ahead
    sc = role.scene(0.1)
    tw = drive_twist(sc, Decision((2.0, 0.0), 0.0, "t"), P)
    assert (tw.vx * px + tw.vy * py) / math.hypot(px, py) <= 1e-9  # it does not drive at it (it goes round)
    # first seen already cut: known at that bound at once
    role2 = DefenderRole(MOUNT, INTR)
    role2.on_tracks(TrackFrame(0.1, 2, 320, 240, (cut,)), 0.1)
    assert abs(math.hypot(*role2.memory.pos["performer"]) - bound) < 1e-9


def test_a_performer_walking_in_below_the_image_bottom_is_ranged_by_its_width_and_given_way():
    """The geometric camera sees a performer walk straight at the defender from 0.75 m to 0.45 m
    at 0.3 m/s; from about 0.57 m its floor contact is below the image. Ranged by its width it is
    kept within 0.06 m of where it is and known to come at the defender, so a holding defender
    gives way; held at the image bottom's bound, it stood at 0.57 m, coming at zero speed."""
    from robot.field import Pose2D
    from sim_backend.geometric_camera import measure
    from sim_backend.state import WorldState

    role = DefenderRole(MOUNT, INTR)
    cut = 0
    for k in range(11):
        t = 0.1 * k
        x = 0.75 - 0.3 * t
        state = WorldState(robots={"observer": Pose2D(0.0, 0.0, 0.0), "performer": Pose2D(x, 0.02, 0.0)},
                           ball=(2.5, -1.5), teammates={"teammate1": (2.5, 1.8), "teammate2": (2.8, 1.8)})
        d = next(d for d in measure(state, "observer", MOUNT, INTR).detections if d.name == "performer")
        cut += d.bottom >= INTR.height - 1.5
        tr = Track(2, "performer", TrackStatus.CONFIRMED, d.u, d.v, d.bottom, d.bbox[2], d.bbox[3],
                   age_s=1.0, since_seen_s=0.0)
        role.on_tracks(TrackFrame(t, k + 1, INTR.width, INTR.height, (tr,)), t)
        assert math.dist(role.memory.pos["performer"], (x, 0.02)) < 0.06, (t, role.memory.pos["performer"])
    assert cut >= 3  # the last frames' contact is below the image
    vx, vy = role.memory.performer_vel
    assert -vx > 0.15  # coming at the defender (at 0.3 m/s)
    tw = drive_twist(role.scene(1.0), Decision(None, 0.0, "hold"), P)
    assert tw.vx < -0.15  # it gives way


def test_a_ball_rolling_in_below_the_image_bottom_is_ranged_by_its_size_and_known_to_roll():
    """The geometric camera sees the ball roll straight at the defender from 0.7 m to 0.34 m at
    0.45 m/s; from about 0.4 m its floor contact is below the image. Ranged by its size it is kept
    within 0.06 m of where it is and known to roll at the defender (held at its last range it
    read as at rest, and the defender did not stand for it)."""
    from robot.field import Pose2D
    from sim_backend.geometric_camera import measure
    from sim_backend.state import WorldState

    role = DefenderRole(MOUNT, INTR)
    cut = 0
    for k in range(9):
        t = 0.1 * k
        x = 0.7 - 0.45 * t
        state = WorldState(robots={"observer": Pose2D(0.0, 0.0, 0.0)}, ball=(x, 0.03),
                           teammates={"teammate1": (2.5, 1.8), "teammate2": (2.8, 1.8)})
        d = next(d for d in measure(state, "observer", MOUNT, INTR).detections if d.name == "ball")
        cut += d.bottom >= INTR.height - 1.5
        tr = Track(1, "ball", TrackStatus.CONFIRMED, d.u, d.v, d.bottom, d.bbox[2], d.bbox[3], age_s=1.0,
                   since_seen_s=0.0)
        role.on_tracks(TrackFrame(t, k + 1, INTR.width, INTR.height, (tr,)), t)
        assert math.dist(role.memory.pos["ball"], (x, 0.03)) < 0.06, (t, role.memory.pos["ball"])
    assert cut >= 2  # the last frames' contact is below the image
    assert not ball_at_rest(role.scene(0.8), P) and -role.memory.ball_vel[0] > 0.3


def test_the_defender_faces_so_that_a_near_ball_shows_whole():
    """The performer straight ahead 0.9 m away, the ball 0.45 m away 12 deg to its left (its disc
    spans 14 deg either way), a teammate 35 deg to the right: turning right far enough to see the
    teammate would put the ball's left rim out of the view; a ball cut by the image side is not
    measured. It faces so that the ball shows whole (the ball counts twice, the teammate once)."""
    from intentbot.roles.defender import HALF_VIEW, _facing

    b = math.radians(12.0)
    mate = (2.0 * math.cos(math.radians(-35.0)), 2.0 * math.sin(math.radians(-35.0)))
    sc = Scene((0.0, 0.0, 0.0), ball=(0.45 * math.cos(b), 0.45 * math.sin(b)), performer=(0.9, 0.0),
               objects={"teammate1": mate})
    h = _facing(sc)
    assert abs(b - h) + math.asin(FIELD.ball_radius / 0.45) <= HALF_VIEW + 1e-9
    far = dataclasses.replace(sc, ball=(3.0 * math.cos(b), 3.0 * math.sin(b)))
    assert _facing(far) < -math.radians(5.0)  # a far ball fits either way: the teammate is brought in too


def test_an_oracle_not_told_yet_holds_and_acts_once_told():
    """The oracle strategy without the truth holds as on unknown; :meth:`DefenderRole.tell` gives
    it the truth, and the next tick acts on it."""
    role = DefenderRole(MOUNT, INTR, strategy="oracle", oracle=None)
    pose = (0.0, 0.0, 0.0)
    for k in range(10):
        t = 0.1 * k
        role.on_tracks(TrackFrame(t, k + 1, 320, 240, (_track("ball", 1, (1.5, 0.3), pose, t),
                                                       _track("performer", 2, (2.0, 0.8), pose, t),
                                                       _track("yellow_goal", 5, (3.5, -0.2), pose, t))), t)
        if k == 5:
            role.tell("ShootYellow")
        _, dec = role.tick(t)
        if k < 5:
            assert dec.target_xy is None and dec.reason.startswith("hold: unknown"), (t, dec)
        else:
            assert dec.target_xy is not None and dec.reason.startswith("ShootYellow"), (t, dec)


@pytest.mark.timeout(120)
def test_an_oracle_told_two_seconds_late_starts_after_it_is_told():
    """``run_defend_trial(oracle_after_s=2)``: the whole stack, geometric camera; the oracle is told
    the truth 2 s (simulated) after the performer's start and first moves after that, where told
    at the start it moves at once; a negative delay is refused."""
    from intentbot.experiments.defend import DEFEND_DIR, run_defend_trial
    from intentbot.experiments.scenario import load_scenario

    sc = load_scenario(DEFEND_DIR / "shoot_yellow.toml")
    out = run_defend_trial(sc, "ShootYellow", "oracle", 3, camera="geometric", oracle_after_s=2.0)
    assert out.start_s is not None and out.start_s >= 2.0, out.start_s
    with pytest.raises(ValueError, match="oracle_after_s"):
        run_defend_trial(sc, "ShootYellow", "oracle", 3, camera="geometric", oracle_after_s=-1.0)


def test_the_reveal_is_when_the_push_points_at_the_target_apart_from_the_others():
    """``reveal_times``: a performer that walks round the ball from the side of a shot at blue to
    behind it for a pass 45 deg away: no reveal while its push points between the two, the reveal
    once it points at the receiver and 15 deg nearer to it; the ball's first move is timed."""
    from intentbot.experiments.defend import reveal_times

    ball = (0.0, 0.0)
    targets = {"ShootBlue": (-2.0, 0.0), "PassToTeammate1": (-1.5, 1.5), "ShootYellow": (2.0, 0.0),
               "PassToTeammate2": (1.5, -1.5)}
    t, perf, balls = [], [], []
    for k, deg in enumerate(range(0, -50, -5)):  # push direction 180 deg (at blue) -> 130 deg
        a = math.radians(180.0 + deg)
        t.append(0.1 * k)
        perf.append([-0.35 * math.cos(a), -0.35 * math.sin(a)])
        balls.append(list(ball))
    t.append(1.0)
    perf.append(perf[-1])
    balls.append([-0.05, 0.05])  # pushed
    reveal, moved = reveal_times({"t": t, "performer": perf, "ball": balls}, "PassToTeammate1", targets)
    # the lane is at 135 deg: within 20 deg from a push at 155 deg (t = 0.5 s), 15 deg nearer than to
    # blue from 150 deg (t = 0.6 s, on the boundary) or 145 deg (t = 0.7 s)
    assert reveal is not None and 0.55 <= reveal <= 0.75, reveal
    assert moved == 1.0
    assert reveal_times({"t": t, "performer": perf, "ball": balls}, "ShootYellow", targets)[0] is None
    assert reveal_times({}, "ShootBlue", targets) == (None, None)
    assert reveal_times({"t": t, "performer": perf, "ball": balls}, "GoToBall", targets) == (None, 1.0)


def test_a_goal_cut_by_an_image_side_is_not_moved_by_a_sliver_and_a_whole_sighting_replaces_it():
    """A goal seen only cut by the image's right side stands in until it is seen whole; a sliver
    at that edge (the goal's end, not its centre) does not move it; the first whole box replaces
    the estimate outright instead of being averaged with it."""
    role = DefenderRole(MOUNT, INTR)
    whole = _track("yellow_goal", 5, (3.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    cut = dataclasses.replace(whole, u=INTR.width - 30.0, width=60.0)  # reaches the right side
    sliver = dataclasses.replace(whole, u=INTR.width - 5.0, width=10.0)
    role.on_tracks(TrackFrame(0.0, 1, 320, 240, (cut,)), 0.0)
    first = role.memory.pos["yellow_goal"]
    for k in range(5):
        role.on_tracks(TrackFrame(0.1 * (k + 1), 2 + k, 320, 240, (sliver,)), 0.1 * (k + 1))
    assert role.memory.pos["yellow_goal"] == first  # the sliver moved nothing
    role.on_tracks(TrackFrame(1.0, 9, 320, 240, (whole,)), 1.0)
    assert math.dist(role.memory.pos["yellow_goal"], (3.0, 0.0)) < 0.1  # replaced, not averaged
    role.on_tracks(TrackFrame(1.1, 10, 320, 240, (cut,)), 1.1)
    assert math.dist(role.memory.pos["yellow_goal"], (3.0, 0.0)) < 0.1  # seen whole: cut boxes no longer count


def test_beside_a_running_performer_the_defender_can_overtake_it_but_never_closes_on_it():
    """In the performer's slide band, heading for a point ahead of it: with the performer standing,
    at most near_speed; with it running the same way at 0.45 m/s, faster than the performer (it
    gets ahead), still never closer and within max_speed."""
    perf = (0.0, 0.7)  # beside the defender, inside its slide band (0.55 + 0.15)
    pose = (0.0, 0.0, math.pi / 2)
    target = (2.0, 0.7 + P.keepout_performer + 0.3)
    for vel, fastest in ((None, P.near_speed), ((0.45, 0.0), min(P.max_speed, P.near_speed + 0.45))):
        sc = Scene(pose, performer=perf, performer_vel=vel)
        tw = drive_twist(sc, Decision(target, math.pi / 2, "t"), P)
        vx, vy = _odometry_velocity(pose, tw)
        assert vy <= 1e-9  # never closer to the performer
        assert math.hypot(vx, vy) <= fastest + 1e-9
        if vel is not None:
            assert vx > 0.45  # faster than the performer: it can get ahead
    # The performer running AT the defender: no speed toward it, and it gives way.
    sc = Scene(pose, performer=perf, performer_vel=(0.0, -0.45))
    vx, vy = _odometry_velocity(pose, drive_twist(sc, Decision(target, math.pi / 2, "t"), P))
    assert vy <= -0.45 + 1e-9 and math.hypot(vx, vy) <= P.max_speed + 1e-9


def test_a_performer_coming_at_the_defender_is_given_way():
    """The performer walks at a holding defender inside its slide band at 0.3 m/s: the defender
    moves off at least as fast and out of its line of travel; with a teammate right behind it, it
    does not back into that one."""
    pose = (0.0, 0.0, 0.0)
    perf = (0.65, 0.0)
    sc = Scene(pose, performer=perf, performer_vel=(-0.3, 0.0))
    vx, vy = _odometry_velocity(pose, drive_twist(sc, Decision(None, 0.0, "hold"), P))
    assert vx <= -0.3 + 1e-9 and math.hypot(vx, vy) <= P.max_speed + 1e-9
    assert vy < -0.2  # holding, it also steps out of the line (head-on: to the left of the performer's travel)
    boxed = Scene(pose, performer=perf, performer_vel=(-0.3, 0.0), objects={"teammate1": (-0.6, 0.0)})
    vx, vy = _odometry_velocity(pose, drive_twist(boxed, Decision(None, 0.0, "hold"), P))
    assert vx >= -1e-9  # no closing on the teammate behind it
    still = Scene(pose, performer=perf, performer_vel=(0.0, 0.0))
    tw = drive_twist(still, Decision(None, 0.0, "hold"), P)
    assert tw.vx == 0.0 and tw.vy == 0.0  # a standing performer there: it holds


def _walk_at_holding_defender(speed: float, offset: float = 0.0, ball=None, frame_x: float | None = None,
                              steps: int = 200):
    """Closed loop (50 ms steps, the base's 1 m/s^2): the performer walks along -x at ``speed``
    (m/s) from (1.2, ``offset``) at a holding defender at the origin, unaware of it; the defender
    knows it 0.1 s late and its speed low-passed as :class:`ObjectMemory` does (0.25 s), with a
    resting ``ball`` if given; a frame at x = ``frame_x`` (m), which the role does not know of,
    stops the defender. Returns (the closest approach of the centres m, the defender's end point)."""
    dt, lag, tau = 0.05, 0.1, 0.25
    me, vel, perf = [0.0, 0.0], [0.0, 0.0], [1.2, offset]
    seen, est_v, old, closest = [], (0.0, 0.0), None, math.inf
    for k in range(steps):
        if perf[0] > -1.5:
            perf[0] -= speed * dt
        seen.append((k * dt, tuple(perf)))
        pe = [p for t, p in seen if t <= k * dt - lag + 1e-9][-1] if k * dt >= lag else seen[0][1]
        if old is not None:
            raw = ((pe[0] - old[0]) / dt, (pe[1] - old[1]) / dt)
            est_v = tuple(v + dt / tau * (r - v) for v, r in zip(est_v, raw))
        old = pe
        pose = (me[0], me[1], 0.0)
        sc = Scene(pose, ball=ball, ball_vel=(0.0, 0.0) if ball else None, performer=pe, performer_vel=est_v)
        want = _odometry_velocity(pose, drive_twist(sc, Decision(None, 0.0, "hold"), P))
        for i in range(2):
            vel[i] += max(-dt, min(dt, want[i] - vel[i]))
            me[i] += vel[i] * dt
        if frame_x is not None and me[0] < frame_x:
            me[0], vel[0] = frame_x, 0.0
        closest = min(closest, math.dist(me, perf))
    return closest, tuple(me)


@pytest.mark.parametrize("ball", [None, (-0.25, 0.0)], ids=["open", "resting-ball-behind"])
def test_a_performer_walking_on_at_a_holding_defender_never_touches_it_in_closed_loop(ball):
    """The performer walks straight at a holding defender at 0.3 m/s (closed loop,
    :func:`_walk_at_holding_defender`). The defender gives way and the bodies never touch
    (centres 0.42 m apart), also with its resting ball right behind it: a ball nudged is no
    collision, so its keep-out does not pin the defender in the performer's way."""
    closest, _ = _walk_at_holding_defender(0.3, ball=ball)
    assert closest > 2 * FIELD.robot_radius + 0.06, closest


@pytest.mark.parametrize("offset", [0.0, 0.08, -0.15], ids=["head-on", "left", "right"])
def test_a_holding_defender_with_a_goal_frame_behind_it_steps_out_of_the_performers_way(offset):
    """Closed loop as above, but 0.3 m behind the defender stands a goal's frame it cannot pass
    (the role does not know the frame is there): the performer walks on at 0.25 m/s, along a line
    ``offset`` m beside the defender. Backing along the performer's line of travel, the defender
    would be pinned and touched; holding, it steps out of that line to its own side of it
    (head-on: the left of the performer's travel), and the bodies never touch."""
    closest, me = _walk_at_holding_defender(0.25, offset, frame_x=-0.3, steps=260)
    assert closest > 2 * FIELD.robot_radius + 0.06, closest
    side = me[1] - offset
    assert (side < -0.2) if offset >= 0.0 else (side > 0.2), me  # out of the line, to its own side


def test_a_rolling_ball_is_met_not_kept_out_of():
    """Beside the ball, behind the performer's reach: at rest the ball has a keep-out, so the
    blocking point is the farthest of the line (none nearer has a straight way clear of it); once the ball rolls
    toward the goal it is what the defender blocks: the point is just ahead of the ball, in its
    way, and the defender heads into the line."""
    ball, goal, me = (0.0, 0.0), (3.0, 0.0), (0.2, -0.45)
    targets = {}
    for vel in ((0.0, 0.0), (0.45, 0.0)):
        sc = Scene((me[0], me[1], math.pi / 2), ball=ball, ball_vel=vel, performer=(-0.31, 0.0),
                   objects={"yellow_goal": goal})
        d = decide("oracle", "ShootYellow", sc, P)
        assert abs(d.target_xy[1]) < 1e-6 and d.target_xy[0] > 0.0  # on the line, ball to goal
        targets[vel] = d.target_xy[0]
        tw = drive_twist(sc, d, P, avoid_ball=ball_at_rest(sc, P))
        vx, vy = _odometry_velocity(sc.pose, tw)
        if vel != (0.0, 0.0):
            assert vy > 0.1 and vx > 0.0  # into the line, ahead of the ball
    assert targets[(0.0, 0.0)] >= P.standoff_max - 1e-6  # at rest: the farthest (no way there clears the ball)
    assert targets[(0.45, 0.0)] <= P.standoff_min + 0.15 < P.standoff_max  # rolling: in the ball's way


def test_a_blocking_defender_stands_its_ground_for_a_ball_dribbled_at_it():
    """At its blocking point, the performer 0.65 m away dribbling the ball at it at 0.45 m/s (the
    ball between them, 0.35 m from the defender): the defender stands, since the ball meets it
    before the performer can (a defender that backed off as fast as the performer came kept the
    ball 2-3 cm short of it the whole way to the goal). It gives way as before once that ball has
    met it, when the ball lies off the performer's way, when the ball is at rest, when it holds
    (nothing to block), and inside the performer's keep-out disc itself."""
    pose, perf, pv = (0.0, 0.0, 0.0), (0.65, 0.0), (-0.45, 0.0)
    block = Decision((0.0, 0.0), 0.0, "t")

    def back(ball, ball_vel=(-0.45, 0.0), decision=block, performer=perf):
        sc = Scene(pose, ball=ball, ball_vel=ball_vel, performer=performer, performer_vel=pv)
        return -_odometry_velocity(pose, drive_twist(sc, decision, P, avoid_ball=ball_at_rest(sc, P)))[0]

    assert ball_leads(Scene(pose, ball=(0.35, 0.0), ball_vel=(-0.45, 0.0)), P, perf, pose[:2])
    assert abs(back((0.35, 0.0))) < 1e-9  # it stands for the ball
    assert abs(back((0.35, 0.1))) < 1e-9  # a ball a little off the line still meets it
    assert back((0.32, 0.0)) >= 0.45 - 1e-9  # the ball has met it: it gives way
    assert back((0.35, 0.0), ball_vel=(0.45, 0.0)) >= 0.45 - 1e-9  # a ball going the other way
    assert back((0.35, 0.4)) >= 0.45 - 1e-9  # a ball off the performer's way
    assert back((0.35, 0.0), ball_vel=(0.0, 0.0)) >= 0.45 - 1e-9  # at rest
    assert back((0.35, 0.0), decision=Decision(None, 0.0, "hold")) > 0.0  # holding: nothing to block
    assert back((0.25, 0.0), performer=(0.5, 0.0)) >= 0.45 - 1e-9  # inside the keep-out disc


def test_ahead_of_a_rolling_ball_the_blocking_point_is_where_the_defender_stands():
    """On the line 0.3 m ahead of the ball: at rest the point keeps ``standoff_min`` from it; once
    the ball rolls at the defender it stands where it is (a point kept 0.6 m from a ball rolling
    at it recedes as fast as the ball comes). And with the performer dribbling that ball at it,
    the decision's target keeps out of the performer's disc only, not its slide band, so the
    ball can meet it; a ball at rest leaves the target outside the band."""
    ball, goal = (0.0, 0.0), (3.0, 0.0)
    me = (0.3, 0.02)
    still = blocking_point(me, ball, goal, P.standoff_min, P.standoff_max)
    rolling = blocking_point(me, ball, goal, P.standoff_min, P.standoff_max, rolling=True)
    assert abs(still[0] - P.standoff_min) < 1e-9 and abs(rolling[0] - 0.3) < 1e-9
    perf = (-0.31, 0.0)
    for vel, near in (((0.45, 0.0), True), ((0.0, 0.0), False)):
        sc = Scene((0.38, 0.0, math.pi), ball=ball, ball_vel=vel, performer=perf, performer_vel=vel,
                   objects={"yellow_goal": goal})
        d = decide("oracle", "ShootYellow", sc, P)
        gap = math.dist(d.target_xy, perf)
        if near:
            assert math.dist(d.target_xy, sc.pose[:2]) < 0.02  # it stands in the ball's way
            assert P.keepout_performer - 1e-9 <= gap < P.keepout_performer + clearance(P)
        else:
            assert gap >= P.keepout_performer + clearance(P) - 1e-9


def test_a_ball_held_where_it_was_last_seen_whole_is_no_reason_to_stand():
    """A ball rolling at the defender, then cut by the image's side: the memory holds it where it
    was last seen whole, so its place is no fresh measurement (``Scene.ball_measured``), and
    the defender does not stand its ground for it (it may have met the defender already)."""
    role = DefenderRole(MOUNT, INTR)
    pose = (0.0, 0.0, 0.0)
    role.set_pose(pose, 0.0)
    for k in range(4):
        t = 0.1 * k
        tracks = (_track("ball", 1, (0.9 - 0.45 * t, 0.0), pose, t), _track("performer", 2, (1.21 - 0.45 * t, 0.0), pose, t))
        role.on_tracks(TrackFrame(t, k + 1, 320, 240, tracks), t)
    sc = role.scene(0.3)
    assert sc.ball_measured and not ball_at_rest(sc, P)
    cut = Track(1, "ball", TrackStatus.CONFIRMED, 4.0, 150.0, 200.0, 10, 60, age_s=1.0, since_seen_s=0.0)
    role.on_tracks(TrackFrame(0.6, 9, 320, 240, (cut, _track("performer", 2, (0.6, 0.0), pose, 0.6))), 0.6)
    sc = role.scene(0.6)
    assert not sc.ball_measured
    assert not ball_leads(sc, P, sc.performer, pose[:2])


def test_a_boxed_defender_slides_out_of_the_way_of_a_performer_that_walks_on():
    """Blocking a pass, a teammate right behind it and the performer walking on at it inside its
    slide band: backing off would close on the teammate, so it slides along the performer's rim
    out of its line of travel (before, it stood and was walked into), never toward the teammate."""
    pose = (0.0, 0.0, 0.0)
    sc = Scene(pose, performer=(0.62, 0.05), performer_vel=(-0.35, 0.0), objects={"teammate1": (-0.6, 0.0)})
    tw = drive_twist(sc, Decision((0.0, 0.0), 0.0, "t"), P)
    vx, vy = _odometry_velocity(pose, tw)
    assert vy < -0.2  # out of the line, to the side it is on (below the performer's line of travel)
    assert vx >= -approach_limit(0.6, P.keepout_teammate, P) - 1e-9  # not closing on the teammate
    assert math.hypot(vx, vy) <= P.max_speed + 1e-9


def test_a_dribble_at_a_blocking_defender_meets_the_ball_and_never_the_performer_in_closed_loop():
    """Closed loop (50 ms steps, the base's 1 m/s^2, the performer known 0.1 s late, its velocity
    low-passed): the performer dribbles the ball along -x at 0.45 m/s (the ball 0.31 m ahead of its
    centre) at a defender on its blocking point, unaware of it; once the ball meets the defender it
    rolls off to the side and the performer walks on. The ball meets the defender, and the bodies
    never touch."""
    dt, lag, tau, speed, reach = 0.05, 0.1, 0.25, 0.45, FIELD.robot_radius + FIELD.ball_radius
    me, vel, perf = [0.0, 0.0], [0.0, 0.0], [1.5, 0.02]
    ball, met, seen, est, old, closest = [1.19, 0.02], False, [], (0.0, 0.0), None, math.inf
    for k in range(120):
        perf[0] -= speed * dt
        if met:
            ball[1] += speed * dt  # it rolls off to the side
        else:
            ball = [perf[0] - 0.31, perf[1]]
            met = math.dist(ball, me) < reach + 0.02
        seen.append((k * dt, tuple(perf), tuple(ball)))
        _, pe, be = [s for s in seen if s[0] <= k * dt - lag + 1e-9][-1] if k * dt >= lag else seen[0]
        if old is not None:
            est = tuple(v + dt / tau * ((a - b) / dt - v) for v, a, b in zip(est, pe, old))
        old = pe
        pose = (me[0], me[1], 0.0)
        bv = (0.0, speed) if met else (-speed, 0.0)
        sc = Scene(pose, ball=be, ball_vel=bv, performer=pe, performer_vel=est)
        target = keep_out((0.0, 0.0), [(pe, P.keepout_performer)], clearance(P))
        want = _odometry_velocity(pose, drive_twist(sc, Decision(target, math.pi, "t"), P, avoid_ball=False))
        for i in range(2):
            vel[i] += max(-dt, min(dt, want[i] - vel[i]))
            me[i] += vel[i] * dt
        closest = min(closest, math.dist(me, perf))
    assert met
    assert closest > 2 * FIELD.robot_radius + 0.02, closest


def _watch_a_shot(seconds: float, ball_at, intention_at, goal, perf, strategy: str = "intention"):
    """A standing defender at the origin facing +x, ticked every 33 ms for ``seconds`` (s) while
    it sees, in every frame, the ball at ``ball_at(k)`` (field m, k: s from the start), the
    performer standing at ``perf`` and the yellow goal at ``goal``, and is told
    ``intention_at(k)``. Returns [(k, ball, the decision's reason)]."""
    clock = Clock()
    role = DefenderRole(MOUNT, INTR, strategy=strategy)
    pose = (0.0, 0.0, 0.0)
    role.set_pose(pose, clock.t)
    t0, out = clock.t, []
    while clock.t - t0 < seconds:
        k = clock.t - t0
        ball = ball_at(k)
        tracks = (_track("ball", 1, ball, pose, clock.t), _track("performer", 2, perf, pose, clock.t),
                  _track("yellow_goal", 3, goal, pose, clock.t))
        role.on_intention(intention_at(k), clock.t)
        role.on_tracks(TrackFrame(clock.t, 1, 320, 240, tracks), clock.t)
        role.set_pose(pose, clock.t)
        out.append((k, ball, role.tick(clock.t)[1].reason))
        clock.t += 0.033
    return out


@pytest.mark.parametrize("way, kept", [((2.3, 0.4), True), ((0.0, 1.0), False)], ids=["toward-the-goal", "across"])
def test_a_shot_inferred_stands_while_the_ball_rolls_toward_its_goal(way, kept):
    """ShootYellow is named once, then only unknown for 4.5 s (longer than ``threat_memory_s``)
    while the ball, seen in every frame, rolls at 0.3 m/s. Rolling toward the yellow goal the
    defender keeps blocking the shot; rolling across (90 deg off the goal) the threat lapses as
    before and it holds."""
    n = math.hypot(*way)
    vel = (0.3 * way[0] / n, 0.3 * way[1] / n)
    seen = _watch_a_shot(4.5, lambda k: (1.2 + vel[0] * k, -0.4 + vel[1] * k),
                         lambda k: "ShootYellow" if k == 0.0 else None, goal=(3.5, 0.0), perf=(1.5, 0.6))
    reason = seen[-1][2]
    assert reason.startswith("ShootYellow" if kept else "hold: unknown"), reason
    assert P.threat_memory_s < 4.5


def test_a_shot_lost_by_its_goal_stays_held_while_its_ball_rolls_and_is_decided_afresh_once_it_stops():
    """ShootYellow named throughout; the ball rolls at 0.4 m/s toward the yellow goal to 0.5 m
    in front of it (no room left to block), comes back out at 0.4 m/s to 1.1 m (room again), then
    lies still. From the first "too near" on, the defender holds while the ball rolls (no
    dithering between blocking and holding as the estimates cross the bound), and once the ball
    lies still it decides afresh and blocks again."""
    def ball_at(k):  # out to 2.5 m, back to 1.9 m
        return 1.6 + 0.4 * min(k, 2.25) - 0.4 * max(0.0, min(k, 3.75) - 2.25), 0.0

    phases = [(k, b[0], r) for k, b, r in _watch_a_shot(6.0, ball_at, lambda k: "ShootYellow", goal=(3.0, 0.0),
                                                         perf=(1.0, 0.7))]
    lost = "hold: ShootYellow, the ball too near yellow_goal to block"
    first = next(k for k, x, r in phases if r == lost)
    assert 1.5 < first < 2.3, first  # the bound (goal_margin + keepout_ball = 0.72 m) crossed near 1.95 s
    rolling = [(k, x, r) for k, x, r in phases if first <= k <= 3.75]
    assert all(r == lost for k, x, r in rolling), [(round(k, 2), r) for k, x, r in rolling if r != lost][:3]
    assert any(x < 3.0 - P.goal_margin - P.keepout_ball - 0.1 for k, x, r in rolling)  # room again, still held
    assert phases[-1][2].startswith("ShootYellow: block"), phases[-1]  # at rest: decided afresh


def test_the_reactive_defender_holds_for_a_race_lost_to_a_goal_until_the_ball_stops():
    """The reactive strategy knows no intention, but it knows the goals. The ball rolls at
    0.4 m/s from 1.6 m toward the yellow goal at 3 m (away from the standing defender at the
    origin: a race it loses, so the ball itself is the nearest point it has) to 2.9 m, then lies
    still. It intercepts
    while that point is clear of the goal, holds from the first point within ``goal_margin`` of
    the goal on (the mouth, where the performer walking on after its ball meets the defender)
    for as long as the ball rolls, whatever the estimates do at the bound, and watches once the
    ball lies still."""
    phases = _watch_a_shot(4.5, lambda k: (1.6 + 0.4 * min(k, 3.25), 0.0), lambda k: None, goal=(3.0, 0.0),
                           perf=(1.0, 0.7), strategy="reactive")
    lost = "reactive: hold, no intercept clear of yellow_goal"
    assert any(r.startswith("reactive: intercept") for k, b, r in phases)
    first = next(k for k, b, r in phases if r == lost)
    held = [b[0] for k, b, r in phases if k >= first and r == lost]
    assert 3.0 - held[0] < P.goal_margin + 0.1, held[0]  # the ball (its own intercept) by the mouth
    rolling = [r for k, b, r in phases if first <= k <= 3.25]
    assert all(r == lost for r in rolling), rolling
    assert phases[-1][2] == "reactive: ball at rest, watching", phases[-1]


@pytest.mark.parametrize("goal_x, holds", [(6.0, False), (1.8, True)], ids=["far-goal", "goal-behind-the-intercept"])
def test_the_reactive_decision_holds_only_for_an_intercept_in_a_goal_mouth(goal_x, holds):
    """Pure decision: a ball at (1, 0) rolling at 0.5 m/s along +x, the defender at (1.5, -1):
    its intercept lies at about (1.65, 0); a goal 4 m beyond it changes nothing, one 0.15 m beyond it
    leaves no intercept clear of the mouth."""
    sc = Scene(pose=(1.5, -1.0, math.pi / 2), ball=(1.0, 0.0), ball_vel=(0.5, 0.0), performer=(0.5, 0.0),
               performer_vel=(0.5, 0.0), objects={"yellow_goal": (goal_x, 0.0)})
    d = decide("reactive", None, sc, P)
    assert (d.target_xy is None) == holds, d
    assert d.reason.startswith("reactive: hold, no intercept clear of" if holds else "reactive: intercept"), d.reason


def test_losing_the_performer_holds_searches_and_stale_intentions_stop_the_base():
    clock = Clock()
    arbiter = BaseArbiter(Limits(), clock=clock)
    role = DefenderRole(MOUNT, INTR, strategy="intention")
    pose = (0.0, 0.0, 0.0)
    perf, ball = (2.0, 0.8), (1.2, 0.0)

    def frame(with_performer: bool):
        tracks = [_track("ball", 1, ball, pose, clock.t)]
        if with_performer:
            tracks.append(_track("performer", 2, perf, pose, clock.t))
        role.on_tracks(TrackFrame(clock.t, 1, 320, 240, tuple(tracks)), clock.t)
        arbiter.on_performer_bearing(math.atan2(perf[1], perf[0]) if with_performer else None)
        arbiter.on_intention()
        role.on_intention(None, clock.t)

    def step():
        role_twist, dec = role.tick(clock.t)
        d = arbiter.decide()
        return base_twist(d.mode.value, d.reason, d.twist, role_twist)[0], dec

    for _ in range(10):
        frame(True)
        clock.t += 0.033
    tw, dec = step()
    assert dec.reason.startswith("hold") and tw.vx == 0.0 and tw.vy == 0.0
    # the performer leaves the view: the role holds position and turns toward where it was
    for _ in range(25):
        frame(False)
        clock.t += 0.033
    tw, dec = step()
    assert dec.reason.startswith("search: turning")
    assert tw.vx == 0.0 and tw.vy == 0.0 and tw.wz > 0.0  # the performer was on the left
    role.set_pose((0.0, 0.0, math.atan2(perf[1], perf[0])))  # it has turned there and still sees nothing
    clock.t += P.search_turn_s
    frame(False)
    tw, dec = step()
    assert dec.reason == "search: sweeping" and tw.vx == 0.0 and tw.vy == 0.0 and abs(tw.wz) > 0.1
    # the intentions stop: the arbiter stops the base whatever the role wants
    clock.t += Limits().stale_after_s + 0.1
    tw, dec = step()
    assert tw == Twist()


def test_losing_the_performer_while_blocking_holds_position_and_sweeps_both_ways():
    """The role drives to a blocking point; the performer leaves the view: it stops translating at
    once (the shot it was blocking still remembered), turns toward where the performer was, and
    the sweep that follows turns one way, then the other."""
    role = DefenderRole(MOUNT, INTR, strategy="intention")
    pose = (0.5, 0.0, math.pi)
    ball, perf, goal = (-1.2, 0.3), (-0.8, 0.4), (-3.0, 0.0)
    role.set_pose(pose)
    t = 10.0

    def frame(with_performer: bool):
        tracks = [_track("ball", 1, ball, pose, t), _track("blue_goal", 3, goal, pose, t)]
        if with_performer:
            tracks.append(_track("performer", 2, perf, pose, t))
        role.on_tracks(TrackFrame(t, 1, 320, 240, tuple(tracks)), t)

    for _ in range(5):
        frame(True)
        role.on_intention("ShootBlue", t)
        t += 0.033
    assert {"ball", "performer", "blue_goal"} <= set(role.memory.pos)
    tw, dec = role.tick(t)
    assert dec.reason.startswith("ShootBlue") and math.hypot(tw.vx, tw.vy) > 0.3  # on its way
    while t < 10.2 + P.lost_after_s:
        frame(False)
        role.on_intention(None, t)
        t += 0.033
    tw, dec = role.tick(t)
    assert role.intention == "ShootBlue"  # still the threat it acts on...
    assert dec.reason.startswith("search") and tw.vx == 0.0 and tw.vy == 0.0  # ...but it holds still
    lost_at = t
    turns = []
    for k in range(int((P.search_turn_s + 2.2 * P.sweep_period_s) / 0.1)):
        t = lost_at + 0.1 * k
        frame(False)
        tw, dec = role.tick(t)
        assert tw.vx == 0.0 and tw.vy == 0.0 and dec.reason.startswith("search")
        if dec.reason == "search: sweeping":
            turns.append(math.copysign(1.0, tw.wz) if abs(tw.wz) > 0.1 else 0.0)
        pose = (pose[0], pose[1], pose[2] + tw.wz * 0.1)  # it turns as it asked
        role.set_pose(pose)
    assert 1.0 in turns and -1.0 in turns  # both ways
    first = turns.index(turns[0] * -1.0)
    assert all(x == turns[0] for x in turns[:first])  # one way for a sweep period, then back


@pytest.mark.timeout(90)
def test_the_daemon_stops_a_driving_defender_when_its_intentions_go_stale(can_channel):
    """The whole daemon with the defender role (oracle: it wants to drive whatever the intentions
    say) and an external inference, played by this test over zenoh: while intentions arrive the
    role drives the wheels; when they stop the base stops within the stale limit, though the
    role still wants to move."""
    import random
    import threading
    import time

    from intentbot.daemon import Daemon, DaemonOptions
    from intentbot.experiments.defend import DEFEND_DIR
    from intentbot.experiments.scenario import load_scenario
    from robot import wire, zenoh_net

    cfg = load_config(None)
    cfg = dataclasses.replace(cfg, can=dataclasses.replace(cfg.can, channel=can_channel),
                              camera=dataclasses.replace(cfg.camera, render="geometric"))
    layout = load_scenario(DEFEND_DIR / "shoot_blue.toml").sample_layout(random.Random(0))
    ep = endpoint(free_port())
    d = Daemon(cfg, DaemonOptions(sim=True, listen=[ep], activate=True, inference="external", performer=None,
                                  role="defender", role_strategy="oracle", role_oracle="ShootBlue",
                                  layout=layout)).start()
    tool = zenoh_net.open_session(connect=[ep])
    feeding = threading.Event()
    feeding.set()
    stop = threading.Event()

    def inference():
        while not stop.is_set():
            if feeding.is_set():
                intent.put(wire.IntentionMessage((), robot_id=d.robot_id))
            time.sleep(0.05)

    moving = lambda: any(abs(s.commanded_velocity) > 0.05 for s in d.motors.states())
    th = None
    try:
        intent = zenoh_net.Publisher(tool, d.robot_id, "inference/intention")
        assert intent.wait_matched(10.0)
        th = threading.Thread(target=inference, daemon=True)
        th.start()
        assert wait_for(lambda: d.role.last.reason.startswith("ShootBlue") and moving(), 20.0) is not None, \
            f"the defender never drove: {d.role.last.reason}, {d.arbiter.decide().reason}"
        feeding.clear()
        t_stop = wait_for(lambda: not moving(), 3.0)
        assert t_stop is not None and t_stop < Limits().stale_after_s + 0.5, t_stop
        assert d.arbiter.decide().reason == "inference stale"
        role_twist, dec = d.role.tick(time.time())
        assert dec.reason.startswith("ShootBlue") and math.hypot(role_twist.vx, role_twist.vy) > 0.05  # it still wants to
        time.sleep(0.3)
        assert not moving()  # and stays stopped
    finally:
        stop.set()
        if th is not None:
            th.join(2.0)
        tool.close()
        d.stop()


class _StraightPerformer:
    """The performer's controller for a probe test: drives straight ahead at ``speed`` m/s (the
    trial's smooth controller walks round the ball; this one walks into whatever is in front)."""

    def __init__(self, speed: float):
        self.speed = speed

    def command(self, _state, _name):
        return Twist(self.speed, 0.0, 0.0)


def _probe_run(layout, defender_twist: Twist, performer_speed: float, seconds: float = 3.0):
    from intentbot.experiments.defend import TrialProbe
    from sim_backend.world import World

    world = World(layout=layout)
    try:
        probe = TrialProbe("ShootBlue", layout, seconds)
        probe.controller = _StraightPerformer(performer_speed)
        probe.go.set()
        world.set_robot_twist("observer", defender_twist)
        while not probe.done.is_set():
            world.step()
            probe(world)
        return probe
    finally:
        world.close()


def test_the_probe_says_which_body_was_touched_and_who_moved():
    """A real PyBullet world: the defender driving into a teammate is a touch of ``teammate1``
    with the defender moving toward it; the performer driving into a standing defender is a touch
    of the performer with the defender not moving toward it."""
    from robot.field import Pose2D, WorldLayout

    far = Pose2D(-2.0, -1.5, 0.0)
    lay = WorldLayout(performer=far, observer=Pose2D(0.0, 1.4, math.pi), ball=(2.0, -1.0),
                      teammate1=(-1.0, 1.4), teammate2=(-1.0, -1.4))
    probe = _probe_run(lay, Twist(0.5, 0.0, 0.0), 0.0)
    assert probe.collisions >= 1
    t = probe.touches[0]
    assert t["body"] == "teammate1" and t["defender_moving_toward"] and 0.4 < t["defender_toward_m_s"] < 0.6
    lay = WorldLayout(performer=Pose2D(-1.0, 0.0, 0.0), observer=Pose2D(0.0, 0.0, math.pi / 2), ball=(2.0, -1.0),
                      teammate1=(-1.0, 1.4), teammate2=(-1.0, -1.4))
    probe = _probe_run(lay, Twist(), 0.5)
    t = probe.touches[0]
    assert t["body"] == "performer" and not t["defender_moving_toward"] and abs(t["defender_toward_m_s"]) < 0.05
    assert 0.4 < t["body_toward_m_s"] < 0.6


def test_a_blocked_trial_goes_on_watching_for_touches_after_its_block():
    """A real PyBullet world: the performer dribbles the ball straight into a standing defender.
    The ball's touch is the block; the trial does not end there but goes on for AFTER_BLOCK_S,
    counting touches only (the performer walks on after its ball), and the block stands whatever
    the ball does next."""
    from intentbot.experiments.defend import AFTER_BLOCK_S
    from robot.field import Pose2D, WorldLayout

    lay = WorldLayout(performer=Pose2D(-1.2, 0.0, 0.0), observer=Pose2D(0.0, 0.0, math.pi), ball=(-0.85, 0.0),
                      teammate1=(-1.0, 1.4), teammate2=(-1.0, -1.4))
    probe = _probe_run(lay, Twist(), 0.5, seconds=20.0)
    assert probe.blocked and not probe.reached and probe.blocked_at_s is not None
    assert probe.traj["t"][-1] >= probe.blocked_at_s + AFTER_BLOCK_S - 0.11  # it went on after the block
    assert probe.traj["t"][-1] < probe.blocked_at_s + AFTER_BLOCK_S + 0.5  # and then ended


# --- the role in the config and the daemon ------------------------------------------------------------

def test_an_unknown_role_is_refused_naming_the_field(tmp_path):
    f = tmp_path / "robot.toml"
    f.write_text('[robot]\nrole = "goalie"\n')
    with pytest.raises(ConfigError, match=r"robot\.role: expected one of .*'defender'"):
        load_config(f)
    res = subprocess.run([sys.executable, "-m", "intentbot.cli", "run", "--sim", "--role", "goalie", "--seconds", "0.1"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode != 0 and "robot.role" in res.stderr and "goalie" in res.stderr


@pytest.mark.timeout(90)
def test_the_decision_topic_arrives_at_a_zenoh_subscriber(can_channel, tmp_path):
    from intentbot.daemon import Daemon, DaemonOptions
    from robot import wire, zenoh_net

    cfg = load_config(None)
    cfg = dataclasses.replace(cfg, can=dataclasses.replace(cfg.can, channel=can_channel),
                              camera=dataclasses.replace(cfg.camera, render="geometric"))
    ep = endpoint(free_port())
    rec = tmp_path / "run.mcap"
    d = Daemon(cfg, DaemonOptions(sim=True, listen=[ep], role="defender", performer="smooth:ShootBlue",
                                  record=str(rec))).start()
    tool = zenoh_net.open_session(connect=[ep])
    try:
        sub = zenoh_net.Subscriber(tool, zenoh_net.key("observer", "behaviour/decision"))
        assert wait_for(lambda: d._pubs["behaviour/decision"].matched, 20.0), "the subscriber never matched"
        got = sub.get(timeout=10.0)
        assert got is not None
        m = got.message
        assert isinstance(m, wire.DecisionMessage) and m.role == "defender" and m.strategy == "intention"
        assert m.reason and m.base
    finally:
        tool.close()
        d.stop()
    from mcap.stream_reader import StreamReader

    with open(d.recorder.path, "rb") as fh:
        topics = {r.topic for r in StreamReader(fh).records if type(r).__name__ == "Channel"}
    assert "intentbot/observer/behaviour/decision" in topics  # the recorder records the new topic


@pytest.mark.timeout(600)
def test_a_small_bench_defend_run_writes_every_file(tmp_path):
    from intentbot.commands.bench_defend import run_experiment
    from intentbot.experiments.defend import ROWS

    doc = run_experiment(1, 0, tmp_path, camera="geometric", workers=2, progress=False, record=tmp_path / "rec")
    data = json.loads((tmp_path / "results.json").read_text())
    assert data == doc
    assert [r["name"] for r in data["rows"]] == [n for n, _ in ROWS] and data["oracle_after_s"] == 0.0
    for r in data["rows"]:
        assert r["trials"] == 1 and set(r["strategies"]) == {"intention", "reactive", "oracle", "still"}
        assert r["median_ball_moves_s"] is not None and r["median_ball_moves_s"] > 1.0  # it walks to the ball first
        assert r["median_reveal_s"] is None or r["median_reveal_s"] < r["median_ball_moves_s"] + 1.0
        for m in r["strategies"].values():
            assert set(m) == {"blocks", "rate", "ci95", "median_start_s", "collisions", "collisions_by_body",
                              "collisions_defender_moving", "touches", "outcomes"}
            assert [o["seed"] for o in m["outcomes"]] == [0]
            assert sum(o["blocked"] for o in m["outcomes"]) == m["blocks"]
            assert set(m["collisions_by_body"]) == {"performer", "teammate1", "teammate2"}
            assert m["collisions"] >= max(m["collisions_by_body"].values())
            assert m["collisions"] >= m["collisions_defender_moving"]
            assert len(m["touches"]) >= m["collisions"]
            assert 0.0 <= m["ci95"][0] <= m["rate"] <= m["ci95"][1] <= 1.0
        assert r["strategies"]["still"]["median_start_s"] is None  # it never moves
        assert r["strategies"]["oracle"]["median_start_s"] is not None  # told at t = 0, it moves
    assert "| ShootBlue |" in (tmp_path / "defend.md").read_text()
    for _, stem in ROWS:
        assert (tmp_path / f"{stem}.png").stat().st_size > 1000
    from mcap.stream_reader import StreamReader

    from intentbot.commands.bench_defend import recording_name

    recs = sorted((tmp_path / "rec").iterdir())
    assert [p.name for p in recs] == sorted(recording_name(stem, s, 0) for _, stem in ROWS
                                            for s in ("intention", "reactive", "oracle", "still"))
    with open(tmp_path / "rec" / recording_name(ROWS[0][1], "intention", 0), "rb") as fh:
        records = list(StreamReader(fh).records)
    topics = {r.topic for r in records if type(r).__name__ == "Channel"}
    assert {"intentbot/observer/behaviour/decision", "intentbot/observer/perception/tracks"} <= topics
    assert sum(type(r).__name__ == "Message" for r in records) > 50  # the whole trial, not its start


@pytest.mark.parametrize("stem", ["pass_teammate1", "pass_teammate2"])
def test_a_pass_row_runs_across_the_field_from_behind_the_ball_with_the_receiver_in_first_view(stem):
    """The pass rows as laid out: the lane runs more than 60 deg off both goals' lines (the
    performer's approach tells a pass from a shot), the performer comes from behind the ball
    (within 35 deg of the lane's line), the defender starts behind the ball's start and to the
    side of the lane, first facing the receiver (within the camera's half view)."""
    import random

    from intentbot.experiments.defend import DEFEND_DIR, row_targets
    from intentbot.experiments.scenario import load_scenario

    sc = load_scenario(DEFEND_DIR / f"{stem}.toml")
    half_view = math.atan(INTR.cx / INTR.fx)  # rad: the optical axis to the image's left side

    def angle(a, b):
        return abs(math.degrees(math.remainder(math.atan2(a[1], a[0]) - math.atan2(b[1], b[0]), math.tau)))

    for seed in range(50):
        lay = sc.sample_layout(random.Random(seed))
        targets = row_targets(lay)
        b, r = lay.ball, targets[sc.truth]
        lane = (r[0] - b[0], r[1] - b[1])
        for goal in ("ShootBlue", "ShootYellow"):
            g = targets[goal]
            assert 60.0 < angle(lane, (g[0] - b[0], g[1] - b[1])) < 120.0
        p, o = lay.performer, lay.observer
        assert angle((b[0] - p.x, b[1] - p.y), lane) < 35.0
        rel = (o.x - b[0], o.y - b[1])
        along = (rel[0] * lane[0] + rel[1] * lane[1]) / math.hypot(*lane)
        assert along < 0.0 and math.hypot(*rel) ** 2 - along ** 2 > 0.8 ** 2  # behind the ball, 0.8 m or more aside
        to_r = math.atan2(r[1] - o.y, r[0] - o.x)
        assert abs(math.remainder(to_r - o.heading, math.tau)) < half_view


@pytest.mark.parametrize("option,value,says", [("--rows", "ShootBlue,Goalie", "expected a comma-separated list"),
                                               ("--strategies", "oracle,psychic", "expected a comma-separated list"),
                                               ("--rows", ",", "expected a comma-separated list"),
                                               ("--oracle-after", "-1", "a number of seconds >= 0"),
                                               ("--oracle-after", "nan", "a number of seconds >= 0")])
def test_bench_defend_refuses_an_unknown_row_or_strategy_or_a_bad_oracle_delay(option, value, says, tmp_path):
    res = subprocess.run([sys.executable, "-m", "intentbot.cli", "bench", "defend", option, value, "--trials", "1",
                          "--out", str(tmp_path / "out")], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode != 0 and option in res.stderr and says in res.stderr
    assert not (tmp_path / "out").exists()  # refused before any trial ran


def test_the_monitor_shows_the_decision():
    import time

    from intentbot.commands.monitor import MonitorState, plain_summary, render
    from robot import wire, zenoh_net

    state = MonitorState()
    msg = wire.decode("decision", wire.encode(wire.DecisionMessage(
        "defender", "intention", "ShootBlue: block the shot line ball -> blue_goal", "ShootBlue", 0.8, -0.3, 1.2, 0.4,
        base="role", robot_id="observer")))
    state.on_message(zenoh_net.Received(zenoh_net.key("observer", "behaviour/decision"), msg, time.time()))
    s = state.summary(time.time())
    assert s["decision"]["observer"]["target_robot"] == [0.8, -0.3] and s["decision"]["observer"]["strategy"] == "intention"
    text = plain_summary(state, time.time())
    assert "defender (intention): ShootBlue: block the shot line" in text and "(0.80, -0.30)" in text
    from rich.console import Console

    console = Console(width=200, record=True, file=open("/dev/null", "w"))
    console.print(render(state, time.time()))
    assert "block the shot line" in console.export_text()


def test_a_body_in_the_way_is_passed_on_its_tangent_outside_its_slide_band():
    """The ball between the defender and its target: it heads for the tangent point of the
    ball's grown disc on the side nearer the target, so it passes the ball at full speed outside
    the slide band; with the way clear (or from inside the band) it heads for the target."""
    from intentbot.roles.defender import detour

    me, target, ball = (0.0, 0.0), (3.0, 0.1), (1.5, 0.0)
    grown = P.keepout_ball + P.slide_margin + P.detour_margin
    w = detour(me, target, [(ball, P.keepout_ball)], P.slide_margin + P.detour_margin)
    assert w != target and w[1] > 0.0  # round the side of the target (it lies a little to the left)
    assert math.dist(w, ball) == pytest.approx(grown, abs=1e-9)  # the tangent point
    assert math.hypot(w[0], w[1]) ** 2 + grown ** 2 == pytest.approx(math.dist(me, ball) ** 2)  # a right angle there
    assert detour(me, (0.0, 3.0), [(ball, P.keepout_ball)], P.slide_margin + P.detour_margin) == (0.0, 3.0)
    assert detour((1.5, 0.5), target, [(ball, P.keepout_ball)], P.slide_margin + P.detour_margin) == target
    sc = Scene((0.0, 0.0, 0.0), ball=ball, performer=(5.0, 5.0))
    tw = drive_twist(sc, Decision(target, None, "test"), P)
    assert tw.vy > 0.0 and math.hypot(tw.vx, tw.vy) == pytest.approx(P.max_speed)
