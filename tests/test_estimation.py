"""The proposed state estimation on tracks made by projecting real field geometry through the
observer's camera model (the same pinhole the simulation renders with).

These synthetic tracks are unclipped point sets (a goal may reach far outside the image, the ball
is a cylinder), so their sizes are rough; they test the row, heading and in-view rules (every
object ranged by its apparent size); tests/test_fidelity.py checks the ranging on real simulated
trials against the performer's true view."""
import math

import numpy as np
import pytest

from inference.estimation import PerformerViewEstimator, local_scale
from robot.camera_model import CameraMount, Intrinsics, floor_row, project_field_points
from robot.field import FieldSpec, Pose2D
from robot.observation import Track, TrackFrame, TrackStatus

F = FieldSpec()
MOUNT, INTR = CameraMount(), Intrinsics()


def _disc_points(x, y, r, z0, z1, n=24):
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    ring = np.stack([x + r * np.cos(a), y + r * np.sin(a)], axis=1)
    return np.concatenate([np.c_[ring, np.full(n, z0)], np.c_[ring, np.full(n, z1)]])


def _track(tid, name, pts, obs: Pose2D):
    px, z = project_field_points(pts, obs.x, obs.y, obs.heading, MOUNT, INTR)
    ok = z > 0.05
    u, v = px[ok, 0], px[ok, 1]
    assert ok.any()
    return Track(tid, name, TrackStatus.CONFIRMED, float(u.mean()), float(v.mean()), float(v.max()),
                 float(u.max() - u.min()), float(v.max() - v.min()))


def _frame(stamp, obs, performer, ball, goal=True):
    tracks = [_track(1, "performer", _disc_points(performer.x, performer.y, F.robot_radius, 0.0, F.robot_height), obs),
              _track(2, "ball", _disc_points(ball[0], ball[1], F.ball_radius, 0.0, 2 * F.ball_radius), obs)]
    if goal:
        gx = F.blue_goal_x
        pts = np.array([[gx, yy, zz] for yy in (-0.6, 0.0, 0.6) for zz in (0.0, 0.4)])
        tracks.append(_track(3, "blue_goal", pts, obs))
    return TrackFrame(stamp, int(stamp * 30), INTR.width, INTR.height, tuple(tracks))


def _rel(obs: Pose2D, x: float, y: float) -> tuple[float, float]:
    """Field point (m) in the observer's body frame (+x forward, +y left)."""
    dx, dy = x - obs.x, y - obs.y
    c, s_ = math.cos(obs.heading), math.sin(obs.heading)
    return c * dx + s_ * dy, -s_ * dx + c * dy


def _est(est, fr, obs, performer, ball, goal=True):
    """One estimate with the TRUE floor points (the rules under test, not the ranging)."""
    pts = {"ball": _rel(obs, *ball)}
    if goal:
        pts["blue_goal"] = _rel(obs, F.blue_goal_x, 0.0)
    return est.estimate(fr, fr.of("performer")[0], pts, _rel(obs, performer.x, performer.y))


def test_local_scale_recovers_the_distance_of_a_robot_from_its_width():
    obs = Pose2D(2.0, 0.0, math.pi)
    t = _track(1, "performer", _disc_points(0.0, 0.0, F.robot_radius, 0.0, F.robot_height), obs)
    s = local_scale(t.width, 2 * F.robot_radius, MOUNT, INTR)
    assert s.distance == pytest.approx(2.0, rel=0.15)
    assert s.m_per_row > s.m_per_col  # rows are foreshortened


@pytest.mark.timeout(20)
@pytest.mark.parametrize("side", [1.0, -1.0])
def test_performer_approaching_the_ball_makes_its_estimated_ball_row_rise(side):
    obs = Pose2D(0.5, 1.8 * side, -side * math.pi / 2)  # looking across the field
    ball = (-1.0, 0.0)
    est = PerformerViewEstimator(MOUNT, INTR, F)
    ys, dists = [], []
    for i in range(60):
        t = i / 30.0
        px = 0.6 - 0.6 * t  # drives toward the ball along -x at 0.6 m/s
        pose = Pose2D(px, 0.0, math.pi)
        fr = _frame(t, obs, pose, ball)
        view = _est(est, fr, obs, pose, ball)
        if i == 0:
            # Not moved yet: its heading is unknown, so is everything it sees.
            assert est.heading is None and not est.last_observed and not view.get("ball").in_view
            continue
        if est.heading is None:
            continue
        ov = view.get("ball")
        assert ov.in_view
        ys.append(ov.y)
        dists.append(px - ball[0])
    assert len(ys) > 45  # the heading is known within a few frames of moving
    ys = np.array(ys)
    assert np.all(np.diff(ys) >= -0.5)  # monotone up to rounding
    assert ys[-1] - ys[0] > 40
    # Topologically right: the estimate is near the performer's own true view of the ball.
    true_first = floor_row(dists[0] - F.ball_radius, MOUNT, INTR)
    assert abs(ys[0] - true_first) < 25


@pytest.mark.timeout(20)
def test_heading_from_motion_decides_what_is_in_view_and_theta_tracks_alignment():
    obs = Pose2D(0.0, 1.9, -math.pi / 2)
    est = PerformerViewEstimator(MOUNT, INTR, F)
    ball = (-1.2, 0.0)
    # The performer drives toward the blue goal (-x) behind the ball: ball and goal both ahead,
    # nearly aligned (theta small); a later segment it drives away (+x): both behind it, out of view.
    for i in range(30):
        t = i / 30.0
        pose = Pose2D(-0.2 - 0.5 * t, 0.05, math.pi)
        fr = _frame(t, obs, pose, ball)
        view = _est(est, fr, obs, pose, ball)
    b, g = view.get("ball"), view.get("blue_goal")
    assert b.in_view and g.in_view
    assert abs(g.azimuth - b.azimuth) < 0.4  # rough: a goal seen obliquely is located by its near corner
    for i in range(30, 75):
        t = i / 30.0
        pose = Pose2D(-0.7 + 0.6 * (t - 1.0), 0.05, 0.0)
        fr = _frame(t, obs, pose, ball)
        view = _est(est, fr, obs, pose, ball)
    assert not view.get("ball").in_view and not view.get("blue_goal").in_view
    assert view.get("blue_goal").side != 0


@pytest.mark.timeout(20)
def test_heading_is_the_direction_of_travel_not_toward_the_ball():
    """No rule about what the performer goes for: a performer driving past the ball (toward the
    blue goal, the ball off to its side) has the heading of its travel, and a still performer
    keeps the heading it had."""
    obs = Pose2D(0.0, 1.9, -math.pi / 2)  # looking along field -y: observer frame +x = field -y
    est = PerformerViewEstimator(MOUNT, INTR, F)
    ball = (0.0, -0.9)  # off to the performer's left as it drives along -x
    for i in range(45):
        t = i / 30.0
        pose = Pose2D(0.8 - 0.4 * t, 0.0, math.pi)
        fr = _frame(t, obs, pose, ball)
        _est(est, fr, obs, pose, ball)
    # Field -x is observer-frame -y: direction -pi/2 in the observer's frame.
    assert abs(math.atan2(math.sin(est.heading + math.pi / 2), math.cos(est.heading + math.pi / 2))) < 0.3
    held = est.heading
    for i in range(45, 90):  # stands still
        pose = Pose2D(0.8 - 0.4 * 1.5, 0.0, math.pi)
        fr = _frame(i / 30.0, obs, pose, ball)
        _est(est, fr, obs, pose, ball)
    assert abs(est.heading - held) < 0.3


@pytest.mark.timeout(20)
def test_observer_turning_does_not_turn_the_performers_heading():
    """The observer turns on the spot while the performer drives straight: with the observer's
    own motion given (advance), the estimated heading stays the performer's travel direction in
    the observer's current frame."""
    from inference.memory import EgoMotion, displacement

    est = PerformerViewEstimator(MOUNT, INTR, F)
    wz = 0.4  # rad/s, left
    errs = []
    for i in range(60):
        t = i / 30.0
        obs = Pose2D(0.0, 1.9, -math.pi / 2 + wz * t)
        if i:
            est.advance(displacement(EgoMotion(0.0, 0.0, wz), 1.0 / 30.0))
        pose = Pose2D(0.6 - 0.4 * t, 0.0, math.pi)
        fr = _frame(t, obs, pose, (-1.5, 0.0), goal=False)
        _est(est, fr, obs, pose, (-1.5, 0.0), goal=False)
        if i > 30:
            truth = math.pi - obs.heading  # field heading pi seen from the observer's frame
            errs.append(abs(math.atan2(math.sin(est.heading - truth), math.cos(est.heading - truth))))
    assert max(errs) < 0.3, errs


@pytest.mark.timeout(5)
def test_goal_ranged_by_its_width_unless_cut_or_narrowed():
    """A goal 5.8 m away, as the cameras draw it (measured: 22 px high, 62 px wide; the box's top
    and side add height): ranged by its width, nearer the truth than by its height; cut by the
    image side: by its height; a mouth narrowed by something in front: at most 1.15 x the height's."""
    from inference.estimation import apparent_range

    intr, field = Intrinsics(), FieldSpec()
    goal = lambda u, w: Track(3, "blue_goal", TrackStatus.CONFIRMED, u, 60.0, 70.0, w, 22.0)
    by_height = intr.fy * field.goal_height / 22.0
    seen = apparent_range(goal(160.0, 62.0), "blue_goal", field, intr)
    assert abs(seen - 5.8) < abs(by_height - 5.8)
    assert seen == pytest.approx(intr.fx * field.goal_width / 62.0)
    assert apparent_range(goal(20.0, 40.0), "blue_goal", field, intr) == pytest.approx(by_height)  # touches u=0
    narrowed = apparent_range(goal(160.0, 30.0), "blue_goal", field, intr)
    assert narrowed == pytest.approx(1.15 * by_height)


def test_a_goal_whose_lower_edge_a_nearer_teammate_hides_is_ranged_by_the_nearer_of_its_bounds():
    """As the rendered camera drew it: a goal 3.2 m away, its lower part behind a teammate that
    stands 0.55 m from the observer, its box cut by the image side. Its height (25 px of 34)
    alone ranges it at 4.4 m; width and height both bound it from above, and the nearer is
    taken. A teammate in front of only part of the goal leaves the rest to show its lowest row."""
    from inference.estimation import apparent_range, bottom_hidden

    intr, field = Intrinsics(), FieldSpec()
    goal = Track(3, "blue_goal", TrackStatus.CONFIRMED, 261.0, 25.0, 37.0, 117.0, 25.0)  # columns 202.5..319.5
    mate = Track(4, "teammate1", TrackStatus.CONFIRMED, 261.0, 110.0, 185.0, 123.0, 151.0)  # 199.5..322.5, top 34
    assert bottom_hidden(goal, [goal, mate])
    by_height = intr.fy * field.goal_height / 25.0
    assert by_height > 4.0  # what the height alone says
    hidden = apparent_range(goal, "blue_goal", field, intr, hidden=True)
    assert hidden == pytest.approx(min(by_height, intr.fx * field.goal_width / 117.0))
    assert abs(hidden - 3.2) < abs(by_height - 3.2)
    assert apparent_range(goal, "blue_goal", field, intr) == pytest.approx(by_height)  # not known hidden: cut, height
    # The teammate covers only the goal's right half: the left half shows the goal's lowest row.
    half = Track(4, "teammate1", TrackStatus.CONFIRMED, 290.0, 110.0, 185.0, 60.0, 151.0)
    assert not bottom_hidden(goal, [half])
    # A teammate farther than the goal (its lowest row above the goal's) hides nothing of it.
    far = Track(4, "teammate1", TrackStatus.CONFIRMED, 261.0, 20.0, 30.0, 130.0, 20.0)
    assert not bottom_hidden(goal, [far])
    # A teammate whose box lies below the goal's, not touching it, hides nothing either.
    below = Track(4, "teammate1", TrackStatus.CONFIRMED, 261.0, 110.0, 185.0, 130.0, 100.0)  # top 85
    assert not bottom_hidden(goal, [below])
    # A track lost longer ago than the goal's says nothing of this frame.
    stale = Track(4, "teammate1", TrackStatus.COASTING, 261.0, 110.0, 185.0, 123.0, 151.0, since_seen_s=0.5)
    assert not bottom_hidden(goal, [stale])


def _jittered(fr: TrackFrame, rng, px: float) -> TrackFrame:
    """The frame with Gaussian noise (px) on every track's rows and columns, as detection noise
    puts it on real tracks."""
    out = []
    for t in fr.tracks:
        du, dv = rng.normal(0.0, px, 2)
        out.append(Track(t.track_id, t.name, t.status, t.u + du, t.v + dv, t.bottom + dv, t.width, t.height))
    return TrackFrame(fr.stamp, fr.seq, fr.width, fr.height, tuple(out))


@pytest.mark.timeout(20)
def test_position_low_pass_steadies_the_heading_of_a_pushing_performer():
    """A performer pushing the ball at 0.3 m/s, its range jittered as 1.5 px of width noise
    jitters it: the position low-pass (motion_tau_s) must make the heading error clearly smaller than raw
    frame-to-frame positions do."""
    obs = Pose2D(0.0, 1.9, -math.pi / 2)
    errs = {}
    for tau in (0.0, 0.8):
        rng = np.random.default_rng(7)
        est = PerformerViewEstimator(MOUNT, INTR, F, motion_tau_s=tau)
        e = []
        for i in range(150):
            t = i / 30.0
            x = 0.5 - 0.3 * t  # toward the blue goal (-x), ball 0.3 m ahead
            pose = Pose2D(x, 0.0, math.pi)
            fr = _frame(t, obs, pose, (x - 0.3, 0.0))
            px_, py_ = _rel(obs, pose.x, pose.y)
            d = math.hypot(px_, py_)
            # 1.5 px of width noise on a ~20 px body is ~7 % of its range, along the line of sight.
            k = 1.0 + rng.normal(0.0, 0.07)
            est.estimate(fr, fr.of("performer")[0], {"ball": _rel(obs, x - 0.3, 0.0)}, (px_ * k, py_ * k))
            if i >= 45:  # after the smoothing has settled
                # Observer frame: field -x is -pi/2.
                e.append(abs(math.atan2(math.sin(est.heading + math.pi / 2), math.cos(est.heading + math.pi / 2))))
        errs[tau] = float(np.mean(e))
    assert errs[0.8] < 0.6 * errs[0.0], errs
    assert errs[0.8] < 0.35, errs


def test_a_goal_partly_hidden_behind_the_performer_is_centred_over_both_boxes():
    """The visible part of a goal box overlapping the performer's is thrown away from the
    performer; its mouth is taken to span both boxes. A goal clear of the performer keeps its
    own centre."""
    from inference.estimation import _unhidden_column

    perf = Track(1, "performer", TrackStatus.CONFIRMED, 150.0, 120.0, 140.0, 20.0, 24.0)
    hidden = Track(3, "blue_goal", TrackStatus.CONFIRMED, 170.0, 60.0, 70.0, 30.0, 22.0)  # 155..185 vs 140..160
    assert _unhidden_column(hidden, perf) == pytest.approx((140.0 + 185.0) / 2.0)
    clear = Track(3, "blue_goal", TrackStatus.CONFIRMED, 220.0, 60.0, 70.0, 30.0, 22.0)
    assert _unhidden_column(clear, perf) == 220.0


@pytest.mark.timeout(20)
def test_a_goal_beside_a_performer_in_front_of_its_post_is_in_view_as_a_mouth_not_a_point():
    """The mouth is 1.2 m wide: a performer just outside its post (y = 0.75 m, the post at 0.6 m)
    driving toward the goal line sees the near part of the mouth although the mouth's centre is
    34-56 degrees off its heading (the point model: out of view all the way)."""
    obs = Pose2D(0.0, 1.9, -math.pi / 2)
    ball = (0.0, -1.0)
    views = {}
    for extent in (True, False):
        est = PerformerViewEstimator(MOUNT, INTR, F, goal_extent=extent)
        for i in range(30):
            t = i / 30.0
            pose = Pose2D(F.blue_goal_x + 1.1 - 0.6 * t, 0.75, math.pi)  # ends 0.5 m in front
            fr = _frame(t, obs, pose, ball)
            # The observer knows both goals (it saw the yellow one earlier): the mouth lies across
            # the line between them.
            pts = {"ball": _rel(obs, *ball), "blue_goal": _rel(obs, F.blue_goal_x, 0.0),
                   "yellow_goal": _rel(obs, F.yellow_goal_x, 0.0)}
            views[extent] = est.estimate(fr, fr.of("performer")[0], pts, _rel(obs, pose.x, pose.y))
    seg, point = views[True].get("blue_goal"), views[False].get("blue_goal")
    assert not point.in_view
    assert seg.in_view and seg.azimuth > 0.0  # the mouth is to the performer's left (field -y, facing -x)
    # Its row is that of the nearest point of the mouth in view (the post, 0.54 m away at the end;
    # the offsets' low-pass lags a little), nearer than the centre (0.9 m).
    assert seg.y > floor_row(0.75, MOUNT, INTR)


def _wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


@pytest.mark.timeout(20)
def test_module_heading_reads_a_performer_orbiting_sideways_behind_its_ball():
    """An omni performer strafes sideways round the ball (travel at right angles to the ball):
    by its travel, ball and goal are out of its view; read under the shot's own hypothesis (the
    heading that shows the module its objects) both are in view and theta is small, since the
    performer stands on the line ball -> goal."""
    obs = Pose2D(0.0, 1.9, -math.pi / 2)
    ball = (-1.0, 0.0)
    est = PerformerViewEstimator(MOUNT, INTR, F, heading_mode="module")
    est.travel_view = True  # also the one view by travel, to compare
    r = 0.5
    for i in range(40):
        t = i / 30.0
        a = -0.4 + 0.3 * t  # swings round the ball through the point behind it (angle 0: +x of it)
        pose = Pose2D(ball[0] + r * math.cos(a), ball[1] + r * math.sin(a), math.pi)
        fr = _frame(t, obs, pose, ball)
        _est(est, fr, obs, pose, ball)
    # Travelling tangentially: the ball is about 90 degrees off the travel heading.
    assert est.heading is not None
    assert not est.last_view.get("ball").in_view
    shot = est.view_for(("ball", "blue_goal"))
    b, g = shot.get("ball"), shot.get("blue_goal")
    assert b.in_view and g.in_view
    assert abs(_wrap(g.azimuth - b.azimuth)) < 0.35
    assert b.y > floor_row(0.6, MOUNT, INTR)  # the ball half a metre away, near the image bottom
    assert est.view_for(("ball",)).get("ball").in_view
    assert est.view_for(("ball",)).get("ball").azimuth == pytest.approx(0.0, abs=1e-6)


@pytest.mark.timeout(20)
def test_module_heading_faces_the_first_object_when_both_do_not_fit():
    """Ball and goal on opposite sides of the performer: the module's view faces its first
    object (the servoed actions keep it centred) and has the second out of view on its side;
    an object the observer does not know is out of view, side unknown. The observed set does
    not wait for the performer to move: the heading does not come from its motion."""
    obs = Pose2D(0.0, 1.9, -math.pi / 2)
    ball = (0.5, 0.3)  # +x of the performer, the blue goal at -x
    est = PerformerViewEstimator(MOUNT, INTR, F, heading_mode="module")
    pose = Pose2D(0.0, 0.0, 0.0)
    fr = _frame(0.0, obs, pose, ball)
    _est(est, fr, obs, pose, ball)
    assert est.heading is None and est.last_observed == {"ball", "blue_goal"}
    shot = est.view_for(("ball", "blue_goal"))
    assert shot.get("ball").in_view and not shot.get("blue_goal").in_view
    assert shot.get("blue_goal").side in (1, -1)
    assert not est.view_for(("ball", "teammate1")).get("teammate1").in_view
    assert est.view_for(("ball", "teammate1")).get("teammate1").side == 0
    with pytest.raises(ValueError, match="heading_mode"):
        PerformerViewEstimator(MOUNT, INTR, F, heading_mode="ball")


# --- a performer partly hidden by a nearer object ------------------------------------------------

def _detected(i, name, det):
    return Track(i, name, TrackStatus.CONFIRMED, det.u, det.v, det.bottom, det.bbox[2], det.bbox[3])


def _rendered_tracks(layout):
    """One rendered frame of ``layout`` seen by its observer, through the shipped config's camera
    and perception: (one confirmed track per detection, intrinsics, mount)."""
    from perception.pipeline import Perception
    from robot.config import load_config
    from sim_backend.sim_camera import RenderedCamera
    from sim_backend.world import World

    cfg = load_config()
    intr, mount = cfg.intrinsics(), cfg.mount()
    world = World(layout=layout)
    try:
        dets, _ = Perception.from_config(cfg).process(RenderedCamera(world, "observer", intr, mount).capture())
    finally:
        world.close()
    return [_detected(i, d.name, d) for i, d in enumerate(dets.detections)], intr, mount


@pytest.mark.rendered
def test_a_performer_partly_behind_the_ball_is_ranged_by_its_floor_row_not_its_cut_width():
    """Rendered: the performer 4.07 m from the observer with the ball 3.73 m away hiding its
    right side (the performer at the ball, seen past it). Its width is cut (23 px for about 28),
    so ranged by its width it is 0.75 m too far; by its lowest row on the floor, within 0.25 m."""
    from inference.estimation import hidden_body_point, hidden_side, observer_point
    from robot.field import WorldLayout

    me = Pose2D(-2.375, -1.543, math.radians(39.98))
    tracks, intr, mount = _rendered_tracks(WorldLayout(observer=me, performer=Pose2D(0.8, 1.0, 0.0), ball=(0.653, 0.649),
                                                       teammate1=(-1.843, -0.124), teammate2=(-0.943, 0.056)))
    perf = next(t for t in tracks if t.name == "performer")
    dx, dy = 0.8 - me.x, 1.0 - me.y
    truth = math.hypot(dx, dy)
    side = hidden_side(perf, tracks)
    assert side == 1  # the ball is on its right, in front
    q = hidden_body_point(perf, side, FieldSpec().robot_radius, intr, mount)
    assert q is not None and abs(math.hypot(*q) - truth) < 0.25, (q, truth)
    by_width = observer_point(perf, "performer", FieldSpec(), intr, mount)
    assert math.hypot(*by_width) - truth > 0.5  # what it was ranged at before
    bearing = math.atan2(dy, dx) - me.heading
    assert abs(math.atan2(q[1], q[0]) - bearing) < math.radians(1.5)


@pytest.mark.rendered
@pytest.mark.parametrize("bearing_deg", [30.0, 32.0])
def test_a_teammate_cut_by_the_side_of_the_image_is_ranged_by_its_floor_row(bearing_deg):
    """Rendered: a teammate 3 m away at the left side of the image, only a slice of it in view
    (22 px, then 10 px of about 50). By its width it reads 5 m and 11 m away (a memory kept
    such a point 8 m off while the observer looked elsewhere); by its lowest row, within 0.15 m."""
    from inference.estimation import apparent_range, observer_point, side_cut
    from robot.config import load_config
    from robot.field import WorldLayout

    me = Pose2D(-2.0, -1.0, 0.0)
    b = math.radians(bearing_deg)
    forward = load_config().mount().forward
    mate = (me.x + forward + 3.0 * math.cos(b), me.y + 3.0 * math.sin(b))
    tracks, intr, mount = _rendered_tracks(WorldLayout(observer=me, performer=Pose2D(2.5, -1.8, 0.0), ball=(2.5, -1.5),
                                                       teammate1=mate, teammate2=(2.8, 1.8)))
    t = next(t for t in tracks if t.name == "teammate1")
    assert side_cut(t, intr) == -1
    q = observer_point(t, "teammate1", FieldSpec(), intr, mount, None, tracks)
    truth = (mate[0] - me.x, mate[1] - me.y)
    assert math.hypot(q[0] - truth[0], q[1] - truth[1]) < 0.15, (q, truth)
    assert apparent_range(t, "teammate1", FieldSpec(), intr) - math.hypot(*truth) > 1.5  # by its width


def test_side_cut_names_the_side_of_the_image_that_cuts_a_box():
    from inference.estimation import side_cut

    def box(left, width):
        return Track(1, "teammate1", TrackStatus.CONFIRMED, left + width / 2.0, 50.0, 60.0, width, 20.0)

    assert side_cut(box(0, 12), INTR) == -1
    assert side_cut(box(INTR.width - 12, 12), INTR) == 1
    assert side_cut(box(100, 30), INTR) == 0
    assert side_cut(box(0, INTR.width), INTR) == 0  # both sides: no edge of the body is seen


def test_a_box_still_as_wide_as_the_body_keeps_its_width_and_a_farther_ball_hides_nothing():
    from inference.estimation import hidden_body_point, hidden_side

    field = FieldSpec()
    # a performer 3 m ahead, its box as wide as a whole body there (the geometric camera keeps it)
    uv, _ = project_field_points(np.array([[3.0, 0.0, 0.0]]), 0.0, 0.0, 0.0, MOUNT, INTR)
    bottom = float(uv[0, 1])
    whole = 2 * field.robot_radius * INTR.fx / 3.0
    perf = Track(1, "performer", TrackStatus.CONFIRMED, INTR.cx, bottom - 8, bottom, whole, 16)
    near_ball = Track(2, "ball", TrackStatus.CONFIRMED, INTR.cx + whole / 2 + 5, bottom - 5, bottom + 4, 12, 12)
    far_ball = Track(3, "ball", TrackStatus.CONFIRMED, INTR.cx + whole / 2 + 5, bottom - 9, bottom - 4, 10, 10)
    goal = Track(4, "blue_goal", TrackStatus.CONFIRMED, INTR.cx + whole / 2 + 20, bottom - 10, bottom + 6, 40, 20)
    assert hidden_side(perf, [perf, near_ball]) == 1
    assert hidden_side(perf, [perf, far_ball]) == 0  # behind it: the performer hides the ball
    assert hidden_side(perf, [perf, goal]) == 0  # a goal is never in front of a performer
    assert hidden_body_point(perf, 1, field.robot_radius, INTR, MOUNT) is None  # not cut: its width ranges it


def test_in_a_dropped_frame_the_coasting_boxes_still_say_who_hides_whom():
    """Every track coasts through a frame whose detections were dropped: an occluder coasting
    as long as the performer still hides it; one staler than the performer's box does not."""
    import dataclasses

    from inference.estimation import hidden_side

    field = FieldSpec()
    uv, _ = project_field_points(np.array([[3.0, 0.0, 0.0]]), 0.0, 0.0, 0.0, MOUNT, INTR)
    bottom = float(uv[0, 1])
    whole = 2 * field.robot_radius * INTR.fx / 3.0
    perf = Track(1, "performer", TrackStatus.COASTING, INTR.cx, bottom - 8, bottom, whole / 4, 16, since_seen_s=1 / 30)
    mate = Track(2, "teammate1", TrackStatus.COASTING, INTR.cx + whole / 2, bottom - 20, bottom + 30, whole * 1.5, 60,
                 since_seen_s=1 / 30)
    assert hidden_side(perf, [perf, mate]) == 1
    stale = dataclasses.replace(mate, since_seen_s=0.2)
    assert hidden_side(perf, [perf, stale]) == 0
    measured = dataclasses.replace(perf, status=TrackStatus.CONFIRMED, since_seen_s=0.0)
    assert hidden_side(measured, [measured, mate]) == 0  # a coasting box next to a measured one: not evidence


def test_the_goal_mouth_shortcuts_give_what_scanning_every_point_gives():
    """_goal_in_view skips its scan of the mouth's points when the whole mouth lies off the
    heading or within the view, and _mouth sums the mouth up from its ends and the points
    around the perpendicular's foot; the answers must be the full scan's, at any geometry."""
    from inference.estimation import _TWO_PI, point_direction, wrap
    from robot.field import BLUE_GOAL, YELLOW_GOAL

    rng = np.random.default_rng(3)
    est = PerformerViewEstimator(MOUNT, INTR, F)
    cases = {"out": 0, "in": 0, "partly": 0}
    for _ in range(4000):
        p = tuple(rng.uniform(-3.0, 3.0, 2))
        goals = {YELLOW_GOAL: tuple(rng.uniform(-5.0, 5.0, 2)), BLUE_GOAL: tuple(rng.uniform(-5.0, 5.0, 2))}
        name = YELLOW_GOAL if rng.random() < 0.5 else BLUE_GOAL
        dx, dy = goals[name][0] - p[0], goals[name][1] - p[1]
        heading, limit = rng.uniform(-math.pi, math.pi), rng.uniform(0.2, 1.2)
        got = est._goal_in_view(name, dx, dy, goals, p, heading, limit)
        mouth = est._mouth(name, dx, dy, goals, p)
        pts = mouth.points()
        # the mouth's summary is its 9 points' (the nearest, the extreme directions, the span)
        assert mouth.near == pytest.approx(min(d for d, _ in pts), abs=1e-12)
        assert mouth.span == pytest.approx(max(abs(wrap(a - mouth.mid)) for _, a in pts), abs=1e-12)
        if mouth.high - mouth.low < math.pi:
            assert (mouth.low, mouth.high) == pytest.approx((min(a for _, a in pts), max(a for _, a in pts)), abs=1e-12)
        inside = []
        for d, a in pts:
            az = a - heading
            az = az - _TWO_PI if az > math.pi else az + _TWO_PI if az <= -math.pi else az
            if -limit <= az <= limit:
                inside.append((d, az))
        if inside:
            want = (min(d for d, _ in inside),
                    (min(az for _, az in inside) + max(az for _, az in inside)) / 2.0)
        else:
            want = (math.hypot(dx, dy), wrap(point_direction(dx, dy) - heading))
        cases["out" if not inside else "in" if len(inside) == len(pts) else "partly"] += 1
        assert got == pytest.approx(want, abs=1e-12)
    assert min(cases.values()) > 100, cases  # every branch was taken


def test_wrap_keeps_an_angle_in_range_and_wraps_the_rest():
    from inference.estimation import wrap

    assert wrap(0.3) == 0.3 and wrap(math.pi) == math.pi
    assert abs(wrap(-math.pi)) == pytest.approx(math.pi)
    assert wrap(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap(-7.0) == pytest.approx(-7.0 + 2 * math.pi)
    assert math.isnan(wrap(float("nan")))
