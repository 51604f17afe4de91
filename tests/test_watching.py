"""The watching controller (inference/watching.py): what the observer turns toward, and that it
keeps clear of bodies within its bounds."""
import math

import pytest

from inference.memory import EgoMotion, ObjectMemory
from inference.watching import WatchController

HFOV = math.radians(60.0)


def _mem(**pts):
    m = ObjectMemory()
    for k, (x, y) in pts.items():
        m.observe(k.replace("_", ":") if k.startswith("performer") else k, x, y)
    return m


def _looked_round(w: WatchController) -> WatchController:
    """``w`` after one turn on the spot through a whole circle (2 s at pi rad/s, nothing seen),
    back at its start heading: all the ground round it seen, and clear."""
    m = ObjectMemory()
    for _ in range(60):
        w.command(m)
        w.moved(EgoMotion(0.0, 0.0, math.pi), 2.0 / 60)
    return w


def test_never_seen_waits_then_sweeps():
    w = WatchController(HFOV, search_delay_s=0.5)
    m = ObjectMemory()
    modes = []
    for _ in range(30):
        w.moved(EgoMotion(), 1 / 30)
        modes.append(w.command(m))
    assert modes[0].twist.wz == 0.0  # a track not confirmed yet: wait first
    assert modes[-1].mode == "sweep" and modes[-1].twist.wz == pytest.approx(w.sweep_rate)


def test_lost_performer_is_looked_for_where_it_was_last_seen():
    w = WatchController(HFOV)
    m = _mem(performer_1=(2.0, 0.0))
    m.advance(__import__("inference.memory", fromlist=["Displacement"]).Displacement(0.0, 0.0, 1.5), 0.5)
    d = w.command(m)
    assert d.mode == "reacquire" and d.twist.wz < 0.0  # it is now to the right: turn right
    assert abs(d.twist.wz) <= w.max_turn


def test_performer_and_candidate_objects_are_framed_together():
    w = WatchController(HFOV)
    # Performer at the left edge, the ball further left: both fit if the observer turns left.
    m = _mem(performer_1=(2.0, 2.0 * math.tan(0.4)), ball=(2.0, 2.0 * math.tan(0.6)))
    d = w.command(m, ("ball",))
    assert d.mode == "watch" and d.twist.wz > 0.0
    # Everything already inside the window: no turn (steady tracks).
    m2 = _mem(performer_1=(2.0, 0.1), ball=(2.0, -0.2))
    assert w.command(m2, ("ball",)).twist.wz == 0.0
    # An object that cannot fit with the performer is dropped: the performer stays in view.
    m3 = _mem(performer_1=(2.0, 0.0), blue_goal=(-2.0, 0.5))
    assert w.command(m3, ("blue_goal",)).twist.wz == 0.0


def test_keeps_clear_of_a_body_that_comes_near_and_stays_on_its_leash():
    w = WatchController(HFOV, clearance_m=0.75, max_speed=0.25, leash_m=0.5, brace_m=0.55)
    _looked_round(w)
    m = _mem(performer_1=(0.65, 0.0))  # inside the clearance, not yet braced for
    d = w.command(m)
    assert d.twist.vx < 0.0 and math.hypot(d.twist.vx, d.twist.vy) <= 0.25 + 1e-9
    for _ in range(200):  # back away for a while: the leash stops it
        w.moved(d.twist, 0.05)
        d = w.command(m)
    assert d.twist.vx == pytest.approx(0.0) and d.twist.vy == pytest.approx(0.0)
    assert math.hypot(*w._home) <= 0.5 + 0.25 * 0.05 + 1e-9


def test_a_body_nearer_than_the_brace_is_escaped_past_the_leash_but_only_so_far():
    w = WatchController(HFOV, clearance_m=0.75, max_speed=0.25, leash_m=0.5, brace_m=0.55, escape_leash_m=1.0,
                        escape_speed=0.5)
    _looked_round(w)
    m = _mem(performer_1=(0.45, 0.0))
    d = w.command(m)
    assert d.twist.vx == pytest.approx(-0.5) and d.twist.vy == pytest.approx(0.0)  # full escape speed, straight away
    for _ in range(200):
        w.moved(d.twist, 0.05)
        d = w.command(m)
    assert 0.5 < math.hypot(*w._home) <= 1.0 + 0.5 * 0.05 + 1e-9


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_a_performer_that_comes_at_the_observer_is_stepped_aside_from_early_and_fast(side):
    """A performer 1.1 m ahead driving at the observer at 0.5 m/s (it does not know the observer
    is there), a little to one side of the observer: outside the clearance of a body standing
    there, but near enough on its way: the observer steps out of its line of travel, square to
    it, to the side it is already on; nearer, faster than it watches, and inside the clearance
    it also backs away."""
    w = WatchController(HFOV, clearance_m=0.75, max_speed=0.25, escape_speed=0.5, lookahead_s=1.0)
    _looked_round(w)
    m = _mem(performer_1=(1.1, -0.1 * side))  # the observer lies to the +side of the performer's way
    assert w.command(m).twist.vx == 0.0 and w.command(m).twist.vy == 0.0  # standing: too far to mind
    d = w.command(m, velocities={"performer:1": (-0.5, 0.0)})
    assert d.twist.vx == pytest.approx(0.0) and d.twist.vy * side > 0.0  # square to its way
    slow = abs(d.twist.vy)
    # nearer (still outside the standing clearance): faster, beyond the watching bound
    m = _mem(performer_1=(0.8, -0.1 * side))
    d = w.command(m, velocities={"performer:1": (-0.5, 0.0)})
    assert d.twist.vy * side > 0.0 and 0.25 < math.hypot(d.twist.vx, d.twist.vy) <= 0.5 + 1e-9
    assert abs(d.twist.vy) > slow
    # inside the clearance it also backs away from where the performer is
    m = _mem(performer_1=(0.6, -0.1 * side))
    d = w.command(m, velocities={"performer:1": (-0.5, 0.0)})
    assert d.twist.vx < 0.0 and d.twist.vy * side > 0.0
    # head-on: to the left of its way (the observer's right as it faces the performer)
    d = w.command(_mem(performer_1=(1.0, 0.0)), velocities={"performer:1": (-0.5, 0.0)})
    assert d.twist.vy < 0.0
    # one that drives away is no reason to move
    d = w.command(_mem(performer_1=(1.1, -0.1 * side)), velocities={"performer:1": (0.5, 0.0)})
    assert d.twist.vx == 0.0 and d.twist.vy == 0.0


def test_at_its_leash_the_observer_still_slides_along_it():
    w = WatchController(HFOV, max_speed=0.25, leash_m=0.5)
    w.moved(EgoMotion(-0.5, 0.0, 0.0), 1.0)  # 0.5 m behind home: at the leash
    vx, vy = w._leashed(-0.2, 0.2)
    assert vx == pytest.approx(0.0, abs=1e-9) and vy == pytest.approx(0.2)


class _Estimator:
    """What ahead_bearings reads of a PerformerViewEstimator: its heading and position."""

    def __init__(self, heading, position):
        self.heading, self.position = heading, position


def test_frames_the_ground_ahead_of_the_performer_while_an_object_is_unknown():
    w = WatchController(HFOV)
    # A performer straight ahead at 2 m driving to the observer's left: the point 2 m ahead of
    # it is at 45 degrees, outside the view; framing it with the performer turns the observer left.
    ahead = w.ahead_bearings(_Estimator(math.pi / 2.0, (2.0, 0.0)))
    assert ahead == (pytest.approx(math.atan2(1.0, 2.0)), pytest.approx(math.pi / 4.0))
    m = _mem(performer_1=(2.0, 0.0))
    assert w.command(m).twist.wz == 0.0  # the performer centred: no turn without the look-ahead
    d = w.command(m, (), ahead)
    assert d.mode == "watch" and 0.0 < d.twist.wz <= w.max_turn
    # Heading unknown (it has not moved yet): nothing ahead to frame.
    assert w.ahead_bearings(_Estimator(None, (2.0, 0.0))) == ()


def test_a_performer_lost_behind_a_nearer_teammate_is_looked_for_around_it():
    """The performer vanished where a nearer teammate covers its bearing: the observer turns to
    it and steps sideways to the side the performer was on (parallax opens the gap), bounded and
    on its leash; a performer lost where nothing covers it is only turned to."""
    from inference.memory import ZERO

    for perf_y, sign in ((0.15, 1.0), (-0.15, -1.0)):
        w = WatchController(HFOV, max_speed=0.25, leash_m=0.5)
        _looked_round(w)
        m = _mem(performer_1=(4.0, perf_y), teammate2=(1.3, 0.0))
        m.advance(ZERO, 0.1)  # neither seen this frame: remembered
        m.observe("teammate2", 1.3, 0.0)  # the teammate is in view, the performer is not
        d = w.command(m)
        assert d.mode == "look_around"
        assert d.twist.vy * sign > 0.0 and math.hypot(d.twist.vx, d.twist.vy) <= 0.25 + 1e-9
        # on its leash: once 0.5 m from home it steps no farther
        w.moved(EgoMotion(0.0, d.twist.vy, 0.0), 2.5)
        assert math.hypot(*w._home) >= 0.5
        d = w.command(m)
        assert d.mode == "look_around" and d.twist.vy == 0.0
    # seen moving across the line of sight, it is looked for where it comes out: the side it
    # moves to, though it was last seen on the other side of the teammate
    for vy_perf, sign in ((0.2, 1.0), (-0.2, -1.0)):
        w = WatchController(HFOV, max_speed=0.25, leash_m=0.5)
        _looked_round(w)
        m = _mem(performer_1=(4.0, -0.15 * sign), teammate2=(1.3, 0.0))
        m.advance(ZERO, 0.1)
        m.observe("teammate2", 1.3, 0.0)
        d = w.command(m, velocities={"performer:1": (0.0, vy_perf)})
        assert d.mode == "look_around" and d.twist.vy * sign > 0.0
    # nothing covers its bearing: reacquire, no step
    w = WatchController(HFOV)
    m = _mem(performer_1=(4.0, 1.5), teammate2=(1.3, 0.0))
    m.advance(ZERO, 0.1)
    d = w.command(m)
    assert d.mode == "reacquire" and d.twist.vx == 0.0 and d.twist.vy == 0.0
    # a teammate nearer than the clearance: keeping clear comes first
    w = WatchController(HFOV, clearance_m=0.75)
    _looked_round(w)
    m = _mem(performer_1=(4.0, 0.1), teammate2=(0.5, 0.0))
    m.advance(ZERO, 0.1)
    d = w.command(m)
    assert d.twist.vx < 0.0  # straight away from the teammate


class _Engine:
    """What WatchController.step reads of an IntentionEngine: the modules' objects, the memory,
    the robots' estimators, the sigma bound, and whether a track came to rest."""

    def __init__(self, memory, estimator, at_rest):
        self.objects = {"GoToBall": ("ball",)}
        self.memory, self.max_sigma_m = memory, 0.5
        self.robots = {1: type("R", (), {"estimator": estimator})()}
        self._at_rest = at_rest

    def came_to_rest(self, track_id):
        return self._at_rest


class _Estimate:
    track_id, candidates = 1, ()


def test_a_performer_come_to_rest_has_the_ground_within_its_reach_framed_first():
    """The ball never seen, the performer 0.84 m away at 20 deg right, having come to rest facing
    to the observer's right (the ground 1 and 2 m ahead of it fits no window with it): while it
    walked the observer held still; once it came to rest, the floor point REACH_AHEAD_M ahead of
    it fits with it, and the observer turns right to frame both."""
    from inference.watching import REACH_AHEAD_M

    b = math.radians(-20.0)
    pos = (0.84 * math.cos(b), 0.84 * math.sin(b))
    est = _Estimator(math.radians(-128.0), pos)
    for at_rest in (False, True):
        w = WatchController(HFOV)
        twist = w.step(_Engine(_mem(performer_1=pos), est, at_rest), [_Estimate()], 1 / 30)
        if not at_rest:
            assert twist.wz == 0.0
        else:
            near = w.ahead_bearings(est, (REACH_AHEAD_M,))[0]
            assert near < -w.hfov / 2.0 + w.margin  # outside the window until the observer turns
            assert w.last.mode == "watch" and w.last.target == pytest.approx((b + near) / 2.0)
            assert -w.max_turn <= twist.wz < 0.0


def _looked_half(wz: float) -> WatchController:
    """A watcher that turned through a half circle at ``wz`` (rad/s, sign: the side) and back:
    with its 60 degree view it saw all but the other side's 30-150 degrees."""
    w = WatchController(HFOV, clearance_m=0.75, brace_m=0.55, escape_speed=0.5)
    for turn in (wz, -wz):
        for _ in range(30):
            w.command(ObjectMemory())
            w.moved(EgoMotion(0.0, 0.0, turn), 1.0 / 30)
    return w


def test_the_observer_moves_only_over_ground_it_has_seen():
    """A body inside the clearance straight ahead: an observer that has seen only what lies
    ahead does not back away into ground it never saw (a teammate may stand there); once it has
    looked round, it does. A way partly seen is turned to the nearest seen direction; with
    nothing seen within 75 degrees of it, the observer stands. A body nearer than the brace is
    escaped from, seen or not."""
    m = _mem(performer_1=(0.65, 0.0))
    fresh = WatchController(HFOV, clearance_m=0.75, brace_m=0.55)
    fresh.command(ObjectMemory())
    assert fresh.ground_seen(0.0) and not fresh.ground_seen(math.pi)
    d = fresh.command(m)
    assert d.twist.vx == 0.0 and d.twist.vy == 0.0
    assert fresh.command(_mem(performer_1=(0.45, 0.0))).twist.vx < 0.0  # braced: escapes blind
    d = _looked_round(WatchController(HFOV, clearance_m=0.75, brace_m=0.55)).command(m)
    assert d.twist.vx < 0.0
    w = _looked_half(-math.pi)  # it turned right: the left is unseen
    assert w.ground_seen(math.radians(-100.0)) and not w.ground_seen(math.radians(100.0))
    d = w.command(_mem(performer_1=(0.0, 0.65)))  # a body at its left: away is to its right, seen
    assert d.twist.vy < 0.0 and d.twist.vx == pytest.approx(0.0, abs=1e-9)
    d = w.command(_mem(performer_1=(0.65 * math.cos(0.5), 0.65 * math.sin(0.5))))
    # away from it is back and to the right (seen): straight there
    assert d.twist.vx < 0.0 and d.twist.vy < 0.0
    d = w.command(_mem(performer_1=(0.65 * math.cos(-0.6), 0.65 * math.sin(-0.6))))
    # away from it is back-left, never seen: turned to the nearest seen ground behind it
    away = math.pi - 0.6
    assert not w.ground_seen(away)
    way = math.atan2(d.twist.vy, d.twist.vx)
    assert d.twist.vx < 0.0 and w.ground_seen(way) and abs(way - away) <= math.radians(75.0) + 1e-9
    d = w.command(_mem(performer_1=(0.0, -0.65)))  # a body at its right: away is the unseen left
    assert d.twist.vx == 0.0 and d.twist.vy == 0.0
    # Ground seen long ago is not known to be clear any more.
    for _ in range(int(w.seen_s) + 1):
        w.moved(EgoMotion(), 1.0)
    assert not w.ground_seen(math.radians(-100.0))


@pytest.mark.parametrize("seen_side", [1.0, -1.0])
def test_a_performer_coming_head_on_is_stepped_aside_from_on_the_side_seen(seen_side):
    """Head-on, either side will do: the observer steps to the side whose ground it saw."""
    w = _looked_half(seen_side * math.pi)
    d = w.command(_mem(performer_1=(1.0, 0.0)), velocities={"performer:1": (-0.5, 0.0)})
    assert d.twist.vy * seen_side > 0.0


def test_a_remembered_body_is_kept_clear_of_as_near_as_its_uncertainty_allows():
    """A teammate remembered 0.85 m away (outside the 0.75 m clearance) and unseen for 8 s: its
    uncertainty grew 0.16 m, so it may stand 0.69 m away: the observer moves away from it and
    never toward it, as for one seen at that distance."""
    from inference.memory import ZERO

    w = _looked_round(WatchController(HFOV, clearance_m=0.75))
    m = ObjectMemory(growth={"teammate1": 0.02})
    m.observe("teammate1", -0.85, 0.0)
    assert w.command(m).twist.vx == 0.0  # seen now: outside the clearance
    m.advance(ZERO, 8.0)
    assert m.get("teammate1").sigma == pytest.approx(m.sigma0 + 0.16)
    d = w.command(m)
    assert d.twist.vx > 0.0  # away from it
    vx, vy = w._clear_of(m, -0.2, 0.1)
    assert vx == pytest.approx(0.0) and vy == pytest.approx(0.1)  # nothing of a step toward it


def test_a_step_round_a_hiding_body_over_unseen_ground_first_looks_there():
    """The performer hidden behind a teammate ahead, the ground to the side never seen: the
    observer does not step blind; it turns to look where the step goes (the performer is hidden:
    the glance costs nothing), and steps once that ground was seen."""
    from inference.memory import ZERO, displacement

    w = WatchController(HFOV, max_speed=0.25, leash_m=0.5)
    m = _mem(performer_1=(4.0, 0.15), teammate2=(1.3, 0.0))
    m.advance(ZERO, 0.1)
    m.observe("teammate2", 1.3, 0.0)
    d = w.command(m)
    assert d.mode == "look_around" and d.twist.vx == 0.0 and d.twist.vy == 0.0
    assert d.twist.wz > 0.0  # the step would go left: it looks left first
    for _ in range(90):  # turn as it says (the memory moves with it), until it steps
        w.moved(d.twist, 1.0 / 30)
        m.advance(displacement(d.twist, 1.0 / 30), 1.0 / 30)
        d = w.command(m)
        if d.twist.vy or d.twist.vx:
            break
    assert d.mode == "look_around" and math.hypot(d.twist.vx, d.twist.vy) > 0.0
    assert w.ground_seen(math.atan2(d.twist.vy, d.twist.vx))


def test_a_body_only_doubted_near_is_no_reason_to_move_blind():
    """A ball remembered 0.75 m away and unseen for 2 s may be 0.3 m nearer (its uncertainty
    grew): that widens the push away from it, but does not brace the observer for it, so it
    never moves over ground it has not seen for it."""
    from inference.memory import ZERO

    w = WatchController(HFOV, clearance_m=0.75, brace_m=0.55)
    m = ObjectMemory(growth={"ball": 0.5})
    m.observe("ball", 0.6, 0.45)
    m.advance(ZERO, 2.0)
    d = w.command(m)  # only what lies ahead was seen; away from the ball is back and right
    assert d.twist.vx == 0.0 and d.twist.vy == 0.0
    d = _looked_round(WatchController(HFOV, clearance_m=0.75, brace_m=0.55)).command(m)
    assert d.twist.vx < 0.0 and d.twist.vy < 0.0  # all seen: it backs away from where it may be
