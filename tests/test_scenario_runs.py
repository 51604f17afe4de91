"""The scenario runner with the additions, in the real PyBullet world (geometric camera): still
and wandering performers, phases, two performers, and the scoring of them."""
import math
import random

import pytest

from intentbot.commands.bench_table2 import summarise
from intentbot.experiments.performers import WANDER_CLEARANCE_M, WanderController, goal_mouth_distance
from intentbot.experiments.scenario import (SCENARIO_DIR, MethodResult, PerformerResult, TrialResult, load_scenario,
                                            run_trial, scenario_from_dict, switch_latency)
from robot.field import FieldSpec, Pose2D
from sim_backend.state import WorldState


@pytest.fixture(scope="module")
def modules():
    from inference.artifact import load_artifact

    return load_artifact()


def _poses(sc, seed, modules, robot="performer"):
    """(t, pose, world state) of ``robot`` at every frame of one trial."""
    out = []
    run_trial(sc, seed, modules=modules, probe=lambda state, tracks, e, b: out.append((state.time, state.robots[robot], state)))
    return out


def _clearance(state, pose):
    f = state.field
    d = [math.hypot(pose.x - state.ball[0], pose.y - state.ball[1]), goal_mouth_distance(f, pose.x, pose.y)]
    d += [math.hypot(pose.x - x, pose.y - y) for x, y in state.teammates.values()]
    return min(d)


def test_a_still_performer_stands_where_it_starts(modules):
    sc = load_scenario(SCENARIO_DIR / "still_none.toml")
    frames = _poses(sc, 3, modules)
    p0 = frames[0][1]
    assert frames[-1][0] > sc.duration_s - 0.1, frames[-1][0]  # ran the whole demonstration
    moved = [(t, round(math.hypot(p.x - p0.x, p.y - p0.y), 4)) for t, p, _ in frames]
    assert max(d for _, d in moved) < 0.005, [m for m in moved if m[1] >= 0.005][:5]
    turned = max(abs(math.remainder(p.heading - p0.heading, math.tau)) for _, p, _ in frames)
    assert turned < 0.01, turned


def test_a_wandering_performer_walks_at_its_speed_and_keeps_its_distance(modules):
    sc = load_scenario(SCENARIO_DIR / "wander_none.toml")
    frames = _poses(sc, 5, modules)
    steps = [(math.hypot(b[1].x - a[1].x, b[1].y - a[1].y), b[0] - a[0]) for a, b in zip(frames, frames[1:])]
    speeds = [d / dt for d, dt in steps]
    assert max(speeds) <= sc.speed * 1.05  # bounded by its speed
    path = sum(d for d, _ in steps)
    assert path > 0.6 * sc.speed * sc.duration_s  # and it does walk
    p0, p1 = frames[0][1], frames[-1][1]
    assert math.hypot(p1.x - p0.x, p1.y - p0.y) > 0.2
    assert min(_clearance(s, p) for _, p, s in frames) >= WANDER_CLEARANCE_M - 0.01


@pytest.mark.parametrize("seed", range(6))
def test_wander_controller_never_comes_within_its_clearance(seed):
    """The controller alone, integrated kinematically for 60 s in a crowded field."""
    f = FieldSpec()
    rng = random.Random(seed)
    mates = {"teammate1": (-1.0, 1.0), "teammate2": (0.8, -0.9)}
    ball = (0.2, 0.5)
    pose = Pose2D(-1.6, -0.6, rng.uniform(-3, 3))
    ctrl = WanderController(0.4, random.Random(seed))
    dt, worst, speeds = 1.0 / 30.0, math.inf, []
    for i in range(1800):
        ws = WorldState({"performer": pose}, ball, mates, time=i * dt, field=f)
        worst = min(worst, _clearance(ws, pose))
        tw = ctrl.command(ws, "performer", i)
        c, s = math.cos(pose.heading), math.sin(pose.heading)
        vx, vy = c * tw.vx - s * tw.vy, s * tw.vx + c * tw.vy
        speeds.append(math.hypot(vx, vy))
        pose = Pose2D(pose.x + vx * dt, pose.y + vy * dt, pose.heading + tw.wz * dt)
        assert abs(pose.x) < f.length / 2 - f.robot_radius and abs(pose.y) < f.width / 2 - f.robot_radius
    assert worst >= WANDER_CLEARANCE_M - 1e-6
    assert max(speeds) <= 0.4 + 1e-9 and sum(speeds) / len(speeds) > 0.25


def test_phases_switch_controllers_at_their_times(modules):
    sc = scenario_from_dict({
        "name": "still-then-wander",
        "performer": {"start": {"x": 1.2, "y": -0.8, "heading_deg": 90},
                      "phases": [{"controller": "still", "duration_s": 2.0, "truth": "none"},
                                 {"controller": "wander", "speed": 0.3, "duration_s": 2.0, "truth": "none"},
                                 {"controller": "smooth:GoToBlue", "duration_s": 2.0, "truth": "GoToBlue"}]},
        "observer": {"start": {"x": 2.75, "y": 0.8, "heading_deg": -168}}})
    frames = _poses(sc, 1, modules)
    p0 = frames[0][1]
    moved = [(t, math.hypot(p.x - p0.x, p.y - p0.y)) for t, p, _ in frames]
    assert max(d for t, d in moved if t <= 2.0 + 1e-6) < 0.003  # still for exactly its 2 s
    first_move = next(t for t, d in moved if d > 0.003)
    assert 2.0 < first_move <= 2.0 + 3.5 / 30  # then the wanderer takes over (within a few frames)
    # in the last phase it heads for the blue goal: x falls steadily
    xs = [p.x for t, p, _ in frames if t >= 4.0]
    at4 = next(p for t, p, _ in frames if t >= 4.0)
    assert xs[-1] < at4.x - 0.3


def test_switch_latency_on_a_synthetic_answer_timeline():
    times = [0.5 * k for k in range(21)]  # 0 .. 10 s
    answers = [None] * 3 + ["ShootYellow"] + ["GoToBall"] * 5 + ["ShootYellow"] * 12  # named at 1.5 s, then from 4.5 s
    assert switch_latency(times, answers, "ShootYellow", 3.0) == pytest.approx(1.5)  # before the phase does not count
    assert switch_latency(times, answers, "ShootYellow", 1.5) == pytest.approx(0.0)
    assert switch_latency(times, answers, "PassToTeammate1", 3.0) is None
    assert switch_latency(times, [None] * 21, "none", 3.0) == pytest.approx(0.0)


def _fake(truth, final, latency, done=False):
    m = MethodResult(final, final == truth, None, 0.0, switch_latency_s=latency)
    return PerformerResult("performer", truth, {"value": m, "transition": m}, done)


def test_summary_counts_every_performer_and_takes_the_median_switch_latency():
    trials = [TrialResult("s", "ShootYellow", k, 10.0, False, {}, performers=[p]) for k, p in enumerate(
        [_fake("ShootYellow", "ShootYellow", 0.5), _fake("ShootYellow", "GoToBall", None),
         _fake("ShootYellow", "ShootYellow", 2.5, True), _fake("ShootYellow", "ShootYellow", 1.0)])]
    e = summarise("s", "ShootYellow", trials, phased=True)
    assert e["trials"] == 4 and e["methods"]["value"]["successes"] == 3 and e["task_completed"] == 1
    assert e["methods"]["value"]["median_switch_latency_s"] == 1.0
    assert "median_switch_latency_s" not in summarise("s", "ShootYellow", trials)["methods"]["value"]
    two = [TrialResult("t", "A", 0, 1.0, False, {}, performers=[_fake("ShootBlue", "ShootBlue", None), _fake("GoToYellow", None, None)])]
    e = summarise("t", "ShootBlue+GoToYellow", two)
    assert e["trials"] == 2 and e["methods"]["value"]["successes"] == 1


def test_phases_trial_reports_a_switch_latency(modules):
    sc = load_scenario(SCENARIO_DIR / "change_of_mind_yellow.toml")
    r = run_trial(sc, 0, modules=modules, record=True)
    m = r.methods["value"]
    assert r.truth == "ShootYellow" and r.performers[0].truth == "ShootYellow"
    ts, ans = r.series["t"], r.series["intention"]["value"]
    expected = next((t - 3.0 for t, a in zip(ts, ans) if t >= 3.0 - 1e-9 and a == "ShootYellow"), None)
    assert m.switch_latency_s == expected
    assert m.switch_latency_s is not None  # this seed names the shot


def test_two_performers_in_one_scene_get_two_estimates(modules):
    sc = load_scenario(SCENARIO_DIR / "two_performers.toml")
    per_frame = []
    r = run_trial(sc, 0, modules=modules, probe=lambda s, tracks, engine, b: per_frame.append(
        (len(s.robots), sum(t.status.value == "confirmed" for t in tracks.of("performer")))))
    assert all(n == 3 for n, _ in per_frame)  # observer + two performer bodies
    assert sum(k >= 2 for _, k in per_frame) > len(per_frame) / 2  # two performer tracks, most of the time
    assert [p.robot for p in r.performers] == ["performer", "performer2"]
    assert [p.truth for p in r.performers] == ["ShootBlue", "GoToBlue"]
    # each is scored on the tracks matched to it: both got answers, and the shot was recognised
    assert r.performers[0].methods["value"].time_to_correct_s is not None
    assert r.performers[1].methods["value"].final is not None
    e = summarise("TwoPerformers", "ShootBlue+GoToBlue", [r])
    assert e["trials"] == 2


def test_the_observer_moves_only_by_make_observer_controller(modules, monkeypatch):
    import intentbot.experiments.scenario as scenario_mod
    from robot.kinematics import Twist

    calls = []

    def spinning(intr, mount):
        def step(engine, tracks, estimates, dt):
            calls.append((dt, len(estimates)))
            return Twist(0.0, 0.0, 0.5)
        return step

    monkeypatch.setattr(scenario_mod, "make_observer_controller", spinning)
    sc = load_scenario(SCENARIO_DIR / "still_none.toml")
    headings = []
    run_trial(sc, 0, modules=modules, probe=lambda s, t, e, b: headings.append(s.robots["observer"].heading))
    assert len(calls) == len(headings) and calls[0][0] == pytest.approx(1 / 30)
    turned = sum(math.remainder(b - a, math.tau) for a, b in zip(headings, headings[1:]))
    assert turned == pytest.approx(0.5 * (len(headings) - 1) / 30, rel=0.1)  # 0.5 rad/s, as commanded


def test_intention_probabilities_published_or_from_g():
    from types import SimpleNamespace

    from intentbot.experiments.scenario import intention_probabilities

    names = ("A", "B")
    assert intention_probabilities(None, names) == {"A": 0.0, "B": 0.0, "none": 1.0}
    p = intention_probabilities(SimpleNamespace(g={"A": 1.0, "B": 0.5}, probabilities={}), names)
    assert p == pytest.approx({"A": 2 / 3, "B": 1 / 3, "none": 0.0})  # from g: nothing published
    p = intention_probabilities(SimpleNamespace(g={"A": 0.0, "B": 0.0}), names)
    assert p == {"A": 0.0, "B": 0.0, "none": 1.0}
    p = intention_probabilities(SimpleNamespace(g={"A": 1.0, "B": 1.0}, probabilities={"A": 0.6, "B": 0.1}), names)
    assert p == pytest.approx({"A": 0.6, "B": 0.1, "none": 0.3})  # published: the rest is "none"


def test_the_answer_for_a_performer_out_of_view_is_the_last_belief_while_remembered():
    from types import SimpleNamespace

    from intentbot.experiments.scenario import believed_estimate

    now, last = SimpleNamespace(stamp=5.0, intention="GoToBall"), SimpleNamespace(stamp=2.0, intention="ShootBlue")
    assert believed_estimate(now, last, 5.0, 10.0) is now  # in view: this frame's estimate
    assert believed_estimate(None, last, 11.9, 10.0) is last  # out of view: what it still believes
    assert believed_estimate(None, last, 12.1, 10.0) is None  # forgotten: unknown
    assert believed_estimate(None, None, 1.0, 10.0) is None


def test_body_gap_is_surface_to_surface_and_names_the_nearest_body():
    from intentbot.experiments.scenario import body_gap

    f = FieldSpec()
    s = WorldState(robots={"observer": Pose2D(0.0, 0.0), "performer": Pose2D(1.0, 0.0)}, ball=(0.0, 0.5),
                   teammates={"teammate1": (-2.0, 0.0)})
    gap, name = body_gap(s)
    assert name == "ball" and gap == pytest.approx(0.5 - f.ball_radius - f.robot_radius)
    s = WorldState(robots={"observer": Pose2D(0.0, 0.0), "performer": Pose2D(2 * f.robot_radius, 0.0)}, ball=(0.0, 3.0),
                   teammates={})
    assert body_gap(s) == (pytest.approx(0.0), "performer")
    assert body_gap(s, "nobody") is None


def test_a_contact_records_whether_the_observer_moved_into_the_body():
    """The contact log (scoring only): a contact is recorded once when it begins, with the
    observer's own speed toward the body; a body that comes to an observer standing still is not
    one it moved into."""
    from intentbot.experiments.scenario import ContactLog

    f = FieldSpec()
    touch = 2 * f.robot_radius

    def run(observer_x, performer_x):
        log = ContactLog(window_s=0.2)
        for k, (ox, px) in enumerate(zip(observer_x, performer_x)):
            log.update(WorldState(robots={"observer": Pose2D(ox, 0.0), "performer": Pose2D(px, 0.0)},
                                  ball=(0.0, 3.0), teammates={}), k * 0.1)
        return log.touches

    # the observer drives at 0.5 m/s into a performer that stands
    (c,) = run([0.0, 0.05, 0.1, 0.1, 0.1], [0.1 + touch] * 5)
    assert c["body"] == "performer" and c["t_s"] == pytest.approx(0.2)
    assert c["observer_toward_m_s"] == pytest.approx(0.5) and c["observer_moving_toward"]
    # the performer drives into an observer that stands: one contact, not the observer's doing
    (c,) = run([0.0] * 5, [touch + 0.1, touch + 0.05, touch, touch, touch])
    assert c["observer_toward_m_s"] == pytest.approx(0.0) and not c["observer_moving_toward"]
    # apart and touching again: a second contact
    assert len(run([0.0] * 5, [touch, touch + 0.1, touch, touch + 0.2, touch + 0.2])) == 2


@pytest.mark.parametrize("offset_m", [0.0, 0.15])
def test_a_performer_that_drives_at_the_watching_observer_passes_it_without_a_touch(modules, offset_m):
    """A performer that does not know the observer is there drives along a straight line through
    where the observer stands (head-on, and a little to one side), at 0.45 m/s: the observer
    keeps watching it and steps out of its way; the performer never touches it (the simulator's
    ground truth). Before the observer stepped aside by where the performer would pass, it
    backed away on its leash and was driven into in both."""
    from intentbot.experiments.scenario import CONTACT_M

    sc = scenario_from_dict({
        "name": "drives_at_the_observer", "truth": "GoToYellow", "duration_s": 9.0,
        "performer": {"controller": "waypoints", "speed": 0.45, "waypoints": [[2.6, offset_m, 0.0]],
                      "start": {"x": -1.2, "y": offset_m, "heading_deg": 0.0}},
        "ball": {"start": {"x": -1.0, "y": -1.3}},
        "observer": {"start": {"x": 0.8, "y": 0.0, "heading_deg": 180.0}},
        "teammate1": {"start": {"x": -2.0, "y": 1.3}}, "teammate2": {"start": {"x": -2.0, "y": -1.3}},
        "noise": {"detection_px": 1.0, "drop_rate": 0.0}})
    r = run_trial(sc, 1, modules=modules)
    assert r.observer_gap_m is not None and r.observer_gap_m > CONTACT_M + 0.05, (r.observer_gap_m, r.observer_gap_to)
    assert r.duration_s > 8.0  # it watched the whole pass
