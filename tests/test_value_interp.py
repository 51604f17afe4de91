"""V at the continuous estimated state (inference/value_interp.py), the per-module dead-band, the
selector's band of equal support, and the estimator's ball-at-feet and in-view hysteresis rules."""
import math

import pytest

from inference.artifact import load_artifact
from inference.estimation import PerformerViewEstimator, sized_offset
from inference.estimation import direction as est_direction
from inference.intention import IntentionEngine
from inference.modules import load_module_specs, spec_by_name, value_state
from inference.reliability import ReliabilityTracker
from inference.selector import select_intention
from inference.value_interp import ValueInterpolator, axis_weights, bin_centres
from inference.view import ObjectView, SelfView
from robot.observation import Track, TrackFrame, TrackStatus, Visibility

SPECS = load_module_specs()


def _view(**objs):
    return SelfView({k: ObjectView(y=y, azimuth=az, visibility=Visibility.FULL) for k, (y, az) in objs.items()})


@pytest.mark.timeout(10)
def test_axis_weights_sum_to_one_and_hold_outside_the_centres():
    c = (10.0, 20.0, 40.0)
    assert axis_weights(5.0, c) == ((0, 1.0),)
    assert axis_weights(50.0, c) == ((2, 1.0),)
    (i, a), (j, b) = axis_weights(30.0, c)
    assert (i, j) == (1, 2) and a == pytest.approx(0.5) and b == pytest.approx(0.5)


@pytest.mark.timeout(10)
def test_interpolated_v_is_the_table_at_bin_centres_and_between_neighbours_elsewhere():
    spec = spec_by_name(SPECS, "GoToBall")
    table = [0.1, 0.2, 0.4, 0.5, 0.7, 0.9, 0.3]
    vi = ValueInterpolator(spec, table)
    centres = bin_centres(spec.variables[0])
    for k, c in enumerate(centres):
        assert vi.value(_view(ball=(c, 0.0))) == pytest.approx(table[k])
    mid = (centres[2] + centres[3]) / 2
    assert vi.value(_view(ball=(mid, 0.0))) == pytest.approx((table[2] + table[3]) / 2)
    # Out of sight is not interpolated: the discrete "out" value.
    assert vi.value(SelfView({})) == pytest.approx(table[6])
    # V moves every time the row moves (the point of interpolating), monotone with this table.
    vs = [vi.value(_view(ball=(y, 0.0))) for y in range(int(centres[0]), int(centres[-1]), 3)]
    assert all(b > a for a, b in zip(vs, vs[1:]))


@pytest.mark.timeout(10)
def test_unvisited_corners_carry_no_value():
    spec = spec_by_name(SPECS, "GoToBall")
    c = bin_centres(spec.variables[0])
    vi = ValueInterpolator(spec, [0.1, 0.2, None, 0.5, 0.7, 0.9, 0.3])
    # Between bin 1 and the unvisited bin 2: only bin 1 counts, whatever the weight.
    assert vi.value(_view(ball=((c[1] + c[2]) / 2, 0.0))) == pytest.approx(0.2)
    assert vi.value(_view(ball=(c[2], 0.0))) is None  # no visited corner at all: no evidence


@pytest.mark.timeout(10)
def test_three_variable_module_agrees_with_the_discrete_table_at_a_cell_centre():
    spec = spec_by_name(SPECS, "ShootBlue")
    table = [float(i) for i in range(spec.n_states)]
    vi = ValueInterpolator(spec, table)
    cy, ct = bin_centres(spec.variables[0]), bin_centres(spec.variables[2])
    view = _view(ball=(cy[4], 0.0), blue_goal=(cy[2], ct[3]))
    assert vi.value(view) == pytest.approx(table[value_state(spec, view)])


@pytest.mark.timeout(10)
def test_per_module_dead_band():
    tr = ReliabilityTracker(["A", "B"], beta=0.1, eps={"A": 0.05, "B": 0.0})
    tr.update({"A": 0.0, "B": 0.0})
    g = tr.update({"A": 0.03, "B": 0.03})  # inside A's band: unchanged; a rise for B
    assert g == {"A": 0.0, "B": pytest.approx(0.1)}
    with pytest.raises(ValueError):
        ReliabilityTracker(["A"], eps=float("nan"))


@pytest.mark.timeout(10)
def test_selector_band_prefers_the_module_that_explains_more():
    g = {"GoToBall": 1.0, "ShootBlue": 0.7, "PassToTeammate1": 0.6}
    nv = {"GoToBall": 1, "ShootBlue": 3, "PassToTeammate1": 3}
    assert select_intention(g, nv).intention == "GoToBall"  # no band: the larger g
    sel = select_intention(g, nv, band=0.5)
    assert sel.intention == "ShootBlue" and sel.candidates[:2] == ("ShootBlue", "PassToTeammate1")
    # Outside the band the larger g still wins.
    assert select_intention({"GoToBall": 1.0, "ShootBlue": 0.3}, nv, band=0.5).intention == "GoToBall"
    assert select_intention({"GoToBall": 0.0, "ShootBlue": 0.0}, nv, band=0.5).intention is None


def eng_ticks(eng) -> int:
    """Frames (30 Hz) in one evidence period, plus one."""
    return int(round(eng.evidence_period_s * 30)) + 1


def _trk(tid, name, u, bottom, w, h, vis=Visibility.FULL):
    return Track(tid, name, TrackStatus.CONFIRMED, u, bottom - h / 2, bottom, w, h, visibility=vis)


@pytest.mark.timeout(10)
def test_in_view_hysteresis_keeps_an_object_until_past_the_margin():
    # The goal as its centre point: the hysteresis rule itself (a mouth's extent, which keeps a
    # part of it in view further round, is tested in tests/test_estimation.py).
    est = PerformerViewEstimator(view_margin_rad=0.3, goal_extent=False)
    half = est.hfov / 2
    perf = _trk(1, "performer", 160.0, 150.0, 40.0, 20.0)
    goal = _trk(3, "blue_goal", 60.0, 110.0, 60.0, 20.0)
    k = [0]

    def look(off):
        """The goal at azimuth ``off`` (rad) from the performer's heading (set directly: with
        nothing moving, the estimator holds the heading it has)."""
        est.heading = direction - off
        k[0] += 1
        return est.estimate(TrackFrame(k[0] / 30.0, k[0], 320, 240, (perf, goal)), perf).get("blue_goal")

    direction = est_direction(*sized_offset(perf, goal, "blue_goal", est.field, est.intr))
    assert look(0.0).in_view
    edge = look(half + 0.15)  # just past the border, but it was in view: held at the border
    assert edge.in_view and edge.azimuth == pytest.approx(half)
    assert not look(half + 0.4).in_view  # beyond the margin: out
    assert not look(half + 0.15).in_view  # and it comes back only inside the field of view
    assert look(half - 0.1).in_view


@pytest.mark.timeout(20)
def test_interp_engine_gets_evidence_inside_one_bin_and_none_without_objects():
    modules = load_artifact()
    # interp mode, the default; no memory (memory_s=0), so a ball out of view is gone at once
    # (tests/test_memory.py covers the remembered case)
    eng = IntentionEngine(modules, memory_s=0.0, forget_after_s=2.0)
    disc = IntentionEngine(modules, value_mode="discrete", memory_s=0.0, forget_after_s=2.0)
    ball = _trk(9, "ball", 100.0, 160.0, 22.0, 22.0)
    seen_v, seen_d = set(), set()
    for i in range(30):
        perf = _trk(1, "performer", 220.0 - 1.0 * i, 150.0, 40.0, 20.0)
        f = TrackFrame(i / 30.0, i, 320, 240, (perf, ball))
        (e,) = eng.step(f)
        (d,) = disc.step(f)
        seen_v.add(round(e.values["GoToBall"] or -1, 6))
        seen_d.add(round(d.values["GoToBall"] or -1, 6))
    assert len(seen_v) > len(seen_d)  # V moves between bin crossings
    gs = []
    for i in range(30, 60):  # the observer loses the ball: no evidence, g must stay
        perf = _trk(1, "performer", 190.0 - 3.0 * (i - 30), 150.0, 40.0, 20.0)
        (e,) = eng.step(TrackFrame(i / 30.0, i, 320, 240, (perf,)))
        gs.append(e.g["GoToBall"])
    # The first tick after the loss still applies the frames WITH the ball of its period; after
    # that nothing moves g.
    assert len(set(gs[eng_ticks(eng):])) == 1
    with pytest.raises(ValueError):
        IntentionEngine(modules, value_mode="bogus")


@pytest.mark.timeout(20)
def test_one_reading_gives_the_value_state_and_the_interpolated_v_of_every_module():
    """ValueInterpolator.state_and_value reads each variable once for both; its state must be
    value_state's and its V value()'s, in view, out of view, at the edges and between bins."""
    import random

    rng = random.Random(7)
    names = sorted({o for s in SPECS for o in s.objects})
    for spec in SPECS:
        table = [None if rng.random() < 0.2 else rng.uniform(-1.0, 1.0) for _ in range(spec.n_states)]
        vi = ValueInterpolator(spec, table)
        for _ in range(400):
            objs = {}
            for name in names:
                r = rng.random()
                if r < 0.25:
                    continue  # not listed: out of view
                if r < 0.35:
                    objs[name] = ObjectView(side=rng.choice((-1, 0, 1)))
                    continue
                y = rng.choice((rng.uniform(-20.0, 260.0), float(rng.randrange(0, 240))))
                objs[name] = ObjectView(y=y, azimuth=rng.uniform(-0.6, 0.6),
                                        visibility=rng.choice((Visibility.FULL, Visibility.PARTIAL)))
            view = SelfView(objs)
            state, v = vi.state_and_value(view)
            assert state == value_state(spec, view)
            ref = _multilinear(vi, view)
            assert (v is None) == (ref is None)
            if v is not None:
                assert v == pytest.approx(ref, abs=1e-12)


def _multilinear(vi, view):
    """V by the definition, written out independently: every corner of the cell of the ordered
    variables (the product of their two nearest bins), weights renormalised over visited ones."""
    from itertools import product

    from inference.modules import encode
    from inference.value_interp import continuous_value

    axes = []
    for var, c in zip(vi.vars, vi.centres):
        x = continuous_value(var, view) if c else None
        axes.append(((var.out_value, 1.0),) if x is None else axis_weights(x, c))
    num = den = 0.0
    for corner in product(*axes):
        w = math.prod(wi for _, wi in corner)
        t = vi.table[encode(vi.vars, [i for i, _ in corner])]
        if t is not None and w > 0.0:
            num, den = num + w * t, den + w
    return num / den if den > 0.0 else None
