"""Reliability g (paper section 2.4) and the selector's tie-breaks."""
import pytest
from hypothesis import example, given, settings, strategies as st

from inference.reliability import ReliabilityTracker, update_reliability
from inference.selector import select_intention

values = st.lists(st.floats(min_value=-1e3, max_value=1e3, allow_nan=False), min_size=1, max_size=60)


@pytest.mark.timeout(30)
@settings(max_examples=200, deadline=None)
@given(values, st.floats(min_value=0.0, max_value=1.0), st.floats(min_value=0.0, max_value=1.0))
def test_g_stays_within_bounds(vs, g0, beta):
    g, prev = g0, None
    for v in vs:
        g = update_reliability(g, prev, v, beta)
        prev = v
        assert 0.0 <= g <= 1.0


@pytest.mark.timeout(30)
@settings(max_examples=100, deadline=None)
@given(st.integers(min_value=11, max_value=40), st.floats(min_value=0.0, max_value=1.0))
def test_rising_v_drives_g_to_one_and_falling_to_zero(n, g0):
    g = g0
    for i in range(1, n):
        g = update_reliability(g, float(i - 1), float(i), 0.1)
    assert g == 1.0
    for i in range(1, n):
        g = update_reliability(g, float(-(i - 1)), float(-i), 0.1)
    assert g == 0.0


@pytest.mark.timeout(30)
@settings(max_examples=100, deadline=None)
@given(st.floats(min_value=-100, max_value=100, allow_nan=False), st.floats(min_value=0.0, max_value=1.0),
       st.integers(min_value=1, max_value=30))
@example(v=0.0, g0=1.9218688224297012e-10, n=1)  # found by hypothesis: a tiny g must not snap to 0
def test_constant_v_leaves_g(v, g0, n):
    g = g0
    for _ in range(n):
        g = update_reliability(g, v, v + 1e-12, 0.1)  # float residue is "equal"
    assert g == pytest.approx(g0)


def test_one_step_each_way_and_missing_v():
    assert update_reliability(0.5, 1.0, 2.0) == pytest.approx(0.6)
    assert update_reliability(0.5, 2.0, 1.0) == pytest.approx(0.4)
    assert update_reliability(0.5, 2.0, 2.0) == pytest.approx(0.5)
    assert update_reliability(0.5, None, 2.0) == pytest.approx(0.5)
    assert update_reliability(0.5, 1.0, float("nan")) == pytest.approx(0.5)
    assert update_reliability(1.0, 1.0, 2.0) == 1.0
    assert update_reliability(0.0, 2.0, 1.0) == 0.0


def test_tracker_per_module_and_missing_values_keep_the_last_v():
    tr = ReliabilityTracker(["A", "B"], beta=0.1)
    tr.update({"A": 1.0, "B": 5.0})
    tr.update({"A": 2.0, "B": 4.0})
    assert tr.g == {"A": pytest.approx(0.1), "B": 0.0}
    tr.update({"A": None})  # nothing estimated: unchanged
    g = tr.update({"A": 3.0, "B": 6.0})  # compared with the last known V (2.0, 4.0)
    assert g["A"] == pytest.approx(0.2) and g["B"] == pytest.approx(0.1)
    with pytest.raises(ValueError):
        ReliabilityTracker(["A"], beta=1.5)


def test_selector_unknown_when_nothing_rose():
    sel = select_intention({"GoToBall": 0.0, "ShootBlue": 0.0}, {"GoToBall": 1, "ShootBlue": 3})
    assert sel.intention is None and sel.candidates == ()


def test_selector_tie_at_one_prefers_the_module_explaining_more_variables():
    g = {"GoToBall": 1.0, "ShootBlue": 1.0, "GoToBlue": 0.3}
    nv = {"GoToBall": 1, "ShootBlue": 3, "GoToBlue": 1}
    sel = select_intention(g, nv, order=["GoToBall", "GoToBlue", "ShootBlue"])
    assert sel.intention == "ShootBlue"
    assert sel.candidates == ("ShootBlue", "GoToBall", "GoToBlue")


def test_selector_larger_g_beats_more_variables_and_rise_breaks_equal_variables():
    nv = {"GoToBall": 1, "ShootBlue": 3, "ShootYellow": 3}
    assert select_intention({"GoToBall": 0.9, "ShootBlue": 0.7, "ShootYellow": 0.0}, nv).intention == "GoToBall"
    g = {"GoToBall": 0.5, "ShootBlue": 0.8, "ShootYellow": 0.8}
    assert select_intention(g, nv, {"ShootBlue": 0.1, "ShootYellow": 0.3}).intention == "ShootYellow"
    assert select_intention(g, nv, {"ShootBlue": 0.3, "ShootYellow": 0.1}).intention == "ShootBlue"
    # Full tie: the given order decides, deterministically.
    assert select_intention(g, nv, order=["ShootYellow", "ShootBlue", "GoToBall"]).intention == "ShootYellow"


def test_debounce_state_needs_consecutive_sightings():
    from inference.intention import debounce_state

    state, pending = debounce_state(None, (None, 0), 4, 3)
    assert state == 4  # the first state is taken at once
    for expected in (4, 4):  # 7 seen twice: not yet
        state, pending = debounce_state(state, pending, 7, 3)
        assert state == expected
    state, pending = debounce_state(state, pending, 4, 3)  # back to 4: the count restarts
    assert (state, pending) == (4, (None, 0))
    for _ in range(3):
        state, pending = debounce_state(state, pending, 7, 3)
    assert (state, pending) == (7, (None, 0))


def test_hysteresis_counts_slow_rises_that_steps_inside_the_band_lose():
    # Steps of 0.4 with a band of 1.0: each step is "unchanged", but every 3 steps add up to more.
    plain = ReliabilityTracker(["A"], beta=0.1, eps=1.0)
    schmitt = ReliabilityTracker(["A"], beta=0.1, eps=1.0, hysteresis=True)
    for i in range(13):
        plain.update({"A": 0.4 * i})
        schmitt.update({"A": 0.4 * i})
    assert plain.g["A"] == 0.0
    assert schmitt.g["A"] == pytest.approx(0.4)  # 4.8 in all: crossings at 1.2, 2.4, 3.6, 4.8


def test_plain_band_climbs_on_a_lopsided_cycle_the_hysteresis_does_not():
    # One rise of 2 then two falls of 1 (inside a band of 1.5): the plain band counts +1 a cycle.
    cycle = [0.0, 2.0, 1.0]
    plain = ReliabilityTracker(["A"], beta=0.1, eps=1.5)
    schmitt = ReliabilityTracker(["A"], beta=0.1, eps=1.5, hysteresis=True)
    for _ in range(6):
        for v in cycle:
            plain.update({"A": v})
            schmitt.update({"A": v})
    assert plain.g["A"] >= 0.5
    assert schmitt.g["A"] <= 0.1 + 1e-9


def test_a_stall_costs_g_unless_the_performer_has_arrived():
    # V rises three times, then stands still: once the last stall_after updates' mean is no
    # higher than the stall_after before, g falls by stall_beta each update, down to 0; with
    # the module "arrived" it keeps its g.
    stalled = ReliabilityTracker(["A"], beta=0.1, stall_after=2, stall_beta=0.1)
    arrived = ReliabilityTracker(["A"], beta=0.1, stall_after=2, stall_beta=0.1)
    for v in (0.0, 1.0, 2.0, 3.0):
        stalled.update({"A": v})
        arrived.update({"A": v}, {"A": v == 3.0})  # arrives with the last rise
    assert stalled.g["A"] == pytest.approx(0.3) and arrived.g["A"] == pytest.approx(0.3)
    gs = []
    for _ in range(6):
        gs.append(stalled.update({"A": 3.0})["A"])
        arrived.update({"A": 3.0}, {"A": True})
    assert gs[:2] == [pytest.approx(0.3)] * 2  # the window still holds the rises: progress
    assert gs[2] == pytest.approx(0.2) and gs[-1] == 0.0
    assert arrived.g["A"] == pytest.approx(0.3)
    # No evidence is not a stall: g stays, and the count starts again.
    t = ReliabilityTracker(["A"], beta=0.1, stall_after=1, stall_beta=0.1)
    for v in (0.0, 1.0, 2.0):
        t.update({"A": v})
    for _ in range(5):
        t.update({"A": None})
    assert t.g["A"] == pytest.approx(0.2)
    # Off by default: the paper's rule.
    plain = ReliabilityTracker(["A"], beta=0.1)
    for v in (0.0, 1.0) + (1.0,) * 20:
        plain.update({"A": v})
    assert plain.g["A"] == pytest.approx(0.1)


def test_stall_parameters_are_checked():
    with pytest.raises(ValueError):
        ReliabilityTracker(["A"], stall_after=-1)
    with pytest.raises(ValueError):
        ReliabilityTracker(["A"], stall_beta=float("nan"))


def test_a_weakly_supported_specific_module_never_hides_a_nameable_one():
    # GoToYellow has reached the name level; ShootYellow (more specific, inside the band of equal
    # support) has not: GoToYellow is named, ShootYellow stays a candidate behind it.
    g = {"GoToYellow": 0.5, "ShootYellow": 0.1}
    nv = {"GoToYellow": 1, "ShootYellow": 3}
    sel = select_intention(g, nv, level=0.1, band=0.5, name_level=0.3)
    assert sel.intention == "GoToYellow" and sel.candidates == ("GoToYellow", "ShootYellow")
    # Both nameable and equally supported: the more specific one wins, as before.
    sel = select_intention({"GoToYellow": 0.5, "ShootYellow": 0.3}, nv, level=0.1, band=0.5, name_level=0.3)
    assert sel.intention == "ShootYellow"
    # Nothing nameable: unknown, the candidates still listed for the watcher.
    sel = select_intention({"GoToYellow": 0.2, "ShootYellow": 0.1}, nv, level=0.1, band=0.5, name_level=0.3)
    assert sel.intention is None and sel.candidates == ("ShootYellow", "GoToYellow")


def test_moving_between_arrival_states_is_neither_progress_nor_regress():
    # A go-to module's V peaks one bin before the goal (a learned table: 0.79, 0.78, 0.76 in its
    # three arrival states): a performer that arrives and drives on to the goal line must not
    # lose g for it; leaving the arrival states is a fall again.
    t = ReliabilityTracker(["A"], beta=0.1, eps=0.001, hysteresis=True)
    for v in (0.2, 0.4, 0.6):
        t.update({"A": v}, {"A": False})
    t.update({"A": 0.79}, {"A": True})  # arriving is a rise
    assert t.g["A"] == pytest.approx(0.3)
    for v in (0.78, 0.76, 0.78, 0.76):
        t.update({"A": v}, {"A": True})
    assert t.g["A"] == pytest.approx(0.3)
    t.update({"A": 0.6}, {"A": False})  # drove away from the goal
    assert t.g["A"] == pytest.approx(0.2)


def test_a_jittering_v_without_net_progress_stalls_and_a_jittering_rise_does_not():
    # A performer standing at the ball (or wandering): V jitters up and down by more than the
    # dead-band, so the rises and falls balance and the paper's rule leaves g where the
    # approach put it; the stall takes it down. The same jitter on a rising V (a performer
    # making progress) costs nothing.
    import random

    rng = random.Random(3)
    jitter = [rng.uniform(-0.05, 0.05) for _ in range(60)]
    flat = ReliabilityTracker(["A"], beta=0.1, eps=0.01, hysteresis=True, stall_after=4, stall_beta=0.1)
    plain = ReliabilityTracker(["A"], beta=0.1, eps=0.01, hysteresis=True)
    rising = ReliabilityTracker(["A"], beta=0.1, eps=0.01, hysteresis=True, stall_after=4, stall_beta=0.1)
    for k in range(8):  # the approach: eight clear rises
        for t in (flat, plain, rising):
            t.update({"A": 0.1 * k})
    assert flat.g["A"] == pytest.approx(0.7) == rising.g["A"]
    for k, j in enumerate(jitter):
        flat.update({"A": 0.7 + j})
        plain.update({"A": 0.7 + j})
        rising.update({"A": 0.7 + 0.03 * k + j})
    assert plain.g["A"] >= 0.3  # the paper's rule: jitter balances, g stays up
    assert flat.g["A"] == 0.0
    assert rising.g["A"] == 1.0


def test_no_stall_while_a_part_of_the_task_makes_progress():
    # A dribble toward a goal: the shot's V (S) stays nearly flat, the go-to-goal's (G, whose
    # objects are among the shot's) rises. The performer is making progress on the shot, so S
    # keeps the g its approach gave it; once G stops too (and has not arrived), both fall. The
    # other way round, S's progress does not spare G.
    def approached():
        t = ReliabilityTracker(["S", "G"], beta=0.1, eps=0.01, hysteresis=True, stall_after=3, stall_beta=0.1,
                               related={"S": ("S", "G"), "G": ("G",)})
        for k in range(6):
            t.update({"S": 0.1 * k, "G": 0.1 * k})
        return t

    t = approached()
    g0 = t.g["S"]
    for k in range(12):
        t.update({"S": 0.5, "G": 0.5 + 0.05 * k})
    assert t.g["S"] == pytest.approx(g0) and t.g["G"] == 1.0
    for _ in range(12):
        t.update({"S": 0.5, "G": 1.05})
    assert t.g["S"] == 0.0 and t.g["G"] < 1.0
    u = approached()
    g_g = u.g["G"]
    for k in range(12):
        u.update({"S": 0.5 + 0.05 * k, "G": 0.5})
    assert u.g["S"] == 1.0 and u.g["G"] < g_g


def test_an_arrival_whose_progress_ended_lets_the_modules_it_is_a_part_of_stall():
    # A go-to module (B) arrives and the performer stays there: B's g is kept (its task is
    # done). Once its progress has ended there (at the ball, the performer came to rest: a
    # shot's next step is its own push), B shows none when the window has passed, so a shot (S,
    # of which B is a part) whose V stands still loses its g; while it has not (a performer
    # walking round its ball, or at a goal it brought its ball to), B's last rise keeps counting.
    def run(ended):
        t = ReliabilityTracker(["S", "B"], beta=0.1, eps=0.01, hysteresis=True, stall_after=3, stall_beta=0.1,
                               related={"S": ("S", "B"), "B": ("B",)})
        for k in range(5):  # the approach: both rise
            t.update({"S": 0.1 * k, "B": 0.15 * k}, {"S": False, "B": False})
        t.update({"S": 0.45, "B": 1.0}, {"S": False, "B": True})  # arriving is a rise
        g0 = dict(t.g)
        assert g0["S"] > 0.3 and g0["B"] > 0.3
        for _ in range(12):  # standing there
            t.update({"S": 0.45, "B": 1.0}, {"S": False, "B": True}, {"B": ended})
        assert t.g["B"] == pytest.approx(g0["B"])  # arrived: kept either way
        return t.g["S"], g0["S"]

    s_ended, _ = run(True)
    s_kept, s0 = run(False)
    assert s_ended == 0.0 and s_kept == pytest.approx(s0)
