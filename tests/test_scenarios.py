"""Scenario files: the shipped ones load; bad ones are refused with the field named."""
import random

import pytest

from intentbot.experiments.scenario import (SCENARIO_DIR, ScenarioError, WaypointController, load_scenario, scenario_from_dict,
                                  table2_scenarios)
from robot.field import Pose2D


def _good():
    return {"name": "t", "truth": "ShootBlue", "duration_s": 10.0,
            "performer": {"controller": "smooth:ShootBlue", "start": {"x": [0.8, 1.6], "y": [-1.0, 1.0], "heading_deg": [-180, 180]}},
            "observer": {"start": {"x": 2.7, "y": 0.8, "heading_deg": -168}},
            "noise": {"detection_px": 1.0, "drop_rate": 0.0}}


def test_shipped_scenarios_load_and_sample_valid_layouts():
    rows = table2_scenarios()
    assert [r for r, _ in rows] == ["ShootBlueGoal1", "ShootBlueGoal2", "ShootYellowGoal", "PassToTeammate1"]
    assert rows[0][1].controller == "learned:ShootBlue" and rows[1][1].controller == "smooth:ShootBlue"
    for path in sorted(SCENARIO_DIR.glob("*.toml")):
        sc = load_scenario(path)
        lay = sc.sample_layout(random.Random(3))
        assert sc.performer.x.lo <= lay.performer.x <= sc.performer.x.hi


def test_ranges_are_sampled_per_trial_and_numbers_fixed():
    sc = scenario_from_dict(_good())
    a, b = sc.sample_layout(random.Random(1)), sc.sample_layout(random.Random(2))
    assert a.performer != b.performer
    assert a.observer.x == b.observer.x == 2.7


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d.update(truth="ShootRed"), "truth"),
    (lambda d: d["performer"].update(controller="smooth:Dance"), "performer.controller"),
    (lambda d: d["performer"].update(controller="teleport"), "performer.controller"),
    (lambda d: d.pop("duration_s"), "duration_s"),
    (lambda d: d["performer"].pop("controller"), "performer.controller"),
    (lambda d: d["performer"].pop("start"), "performer.start"),
    (lambda d: d["performer"]["start"].pop("y"), "performer.start.y"),
    (lambda d: d.update(colour="red"), "colour"),
    (lambda d: d["noise"].update(sigma=2), "noise.sigma"),
    (lambda d: d["performer"]["start"].update(x=[1.6, 0.8]), "performer.start.x"),
    (lambda d: d["performer"]["start"].update(x=3.5, y=0.0), "performer.start"),  # outside the field
    (lambda d: d["performer"]["start"].update(x=0.05, y=0.0), "performer.start"),  # on the ball
    (lambda d: d["observer"]["start"].update(x=1.0, y=1.4), "observer.start"),  # on the performer
    (lambda d: d["performer"].update(controller="waypoints"), "performer.waypoints"),
    (lambda d: d["noise"].update(drop_rate=1.5), "noise.drop_rate"),
    (lambda d: d.update(duration_s="long"), "duration_s"),
])
def test_bad_scenarios_name_the_field(mutate, field):
    d = _good()
    if field == "observer.start":
        # the observer put on top of a fixed performer
        d["performer"]["start"] = {"x": 1.0, "y": 1.3, "heading_deg": 0}
    mutate(d)
    with pytest.raises(ScenarioError) as e:
        scenario_from_dict(d, "bad.toml")
    if field == "observer.start":  # an overlap names both bodies: the first in the message's field
        assert e.value.field == "performer.start" and "overlaps observer" in str(e.value)
    else:
        assert e.value.field == field, str(e.value)
        assert field in str(e.value)
    assert "bad.toml" in str(e.value)


def test_a_file_that_is_not_toml_is_refused(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("name = \n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(p)
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")


def test_waypoint_controller_moves_toward_its_waypoints_then_stops():
    c = WaypointController([(1.0, 0.0, 0.0), (1.0, 1.0, 90.0)], speed=0.5)
    tw = c.command(Pose2D(0.0, 0.0, 0.0))
    assert tw.vx > 0.4 and abs(tw.vy) < 1e-9
    tw = c.command(Pose2D(1.0, 0.0, 0.0))  # first reached: heads for the second (left of it)
    assert c.i == 1 and tw.vy > 0 and tw.wz > 0
    tw = c.command(Pose2D(1.0, 1.0, 1.5708))
    assert c.i == 2 and tw.vx == tw.vy == tw.wz == 0.0


# --- additions: no intention, still / wander, phases, several performers ---------------------------

def _none(controller="still", **kw):
    return {"name": "n", "truth": "none", "duration_s": 5.0,
            "performer": {"controller": controller, "start": {"x": 1.2, "y": -0.8, "heading_deg": 0}, **kw}}


def _phased():
    return {"name": "p",
            "performer": {"start": {"x": [-1.4, -0.9], "y": [-0.9, 0.9], "heading_deg": [-180, 180]},
                          "phases": [{"controller": "learned:GoToBall", "duration_s": 3.0, "truth": "GoToBall"},
                                     {"controller": "smooth:ShootYellow", "duration_s": 13.0, "truth": "ShootYellow"}]},
            "observer": {"start": {"x": -2.75, "y": -0.8, "heading_deg": 12}}}


def _two():
    return {"name": "two", "duration_s": 10.0,
            "performers": [{"truth": "ShootBlue", "controller": "smooth:ShootBlue",
                            "start": {"x": [0.7, 1.1], "y": [-0.5, 0.1], "heading_deg": [-180, 180]}},
                           {"truth": "GoToYellow", "controller": "learned:GoToYellow",
                            "start": {"x": [0.9, 1.4], "y": [1.1, 1.5], "heading_deg": [-180, 180]}}]}


def test_no_intention_still_and_wander_parse():
    sc = scenario_from_dict(_none())
    assert sc.truth == "none" and sc.controller == "still"
    sc = scenario_from_dict(_none("wander", speed=0.25))
    assert sc.controller == "wander" and sc.speed == 0.25
    assert scenario_from_dict(_none("wander")).speed == 0.3  # the default walking speed


def test_phases_parse_with_the_last_phase_as_truth_and_summed_duration():
    sc = scenario_from_dict(_phased())
    p = sc.performers[0]
    assert sc.truth == "ShootYellow" and sc.duration_s == 16.0 and p.phased
    assert [ph.controller for ph in p.phases] == ["learned:GoToBall", "smooth:ShootYellow"]
    assert p.last_phase_start_s == 3.0
    assert [p.phase_at(t) for t in (0.0, 2.99, 3.0, 15.0, 99.0)] == [0, 0, 1, 1, 1]  # the last runs on
    d = _phased()
    d["truth"], d["duration_s"] = "ShootYellow", 12.0  # an agreeing truth and a shorter demonstration
    assert scenario_from_dict(d).duration_s == 12.0


def test_several_performers_parse_each_with_its_truth_and_start():
    sc = scenario_from_dict(_two())
    assert [p.truth for p in sc.performers] == ["ShootBlue", "GoToYellow"]
    assert sc.truth == "ShootBlue"
    scene = sc.sample_scene(random.Random(4))
    assert len(scene.performers) == 2 and scene.world.performer == scene.performers[0]
    assert 0.9 <= scene.performers[1].x <= 1.4 and 1.1 <= scene.performers[1].y <= 1.5


def _set(path, value):
    def f(d):
        node = d
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
    return f


def _pop(path):
    def f(d):
        node = d
        for k in path[:-1]:
            node = node[k]
        node.pop(path[-1])
    return f


@pytest.mark.parametrize("make, mutate, field", [
    (_phased, _pop(("performer", "phases", 0, "duration_s")), "performer.phases[0].duration_s"),
    (_phased, _pop(("performer", "phases", 1, "truth")), "performer.phases[1].truth"),
    (_phased, _set(("performer", "phases", 1, "controller"), "teleport"), "performer.phases[1].controller"),
    (_phased, _set(("performer", "phases", 0, "controller"), "smooth:Dance"), "performer.phases[0].controller"),
    (_phased, _set(("performer", "phases", 0, "duration_s"), -1.0), "performer.phases[0].duration_s"),
    (_phased, _set(("performer", "phases", 0, "colour"), "red"), "performer.phases[0].colour"),
    (_phased, _set(("truth",), "none"), "truth"),
    (_phased, _set(("truth",), "ShootBlue"), "truth"),
    (_phased, _set(("performer", "phases", 1), {"controller": "still", "duration_s": 2.0, "truth": "none"}),
     "performer.phases[1].truth"),
    (_phased, _set(("performer", "controller"), "still"), "performer.controller"),
    (_phased, _set(("performer", "phases"), []), "performer.phases"),
    (_phased, _set(("duration_s",), 2.0), "duration_s"),  # ends before the last phase starts
    (_none, _set(("performer", "controller"), "learned:ShootBlue"), "performer.controller"),
    (_none, _set(("performer", "controller"), "dance"), "performer.controller"),
    (lambda: _none("wander"), _set(("performer", "speed"), 5.0), "performer.speed"),
    (_none, _set(("performer", "speed"), 0.3), "performer.speed"),  # still has no speed
    (_none, _pop(("truth",)), "truth"),
    (_good, _set(("performer", "controller"), "still"), "performer.controller"),  # still has no intention
    (_two, _set(("performers", 1, "start"), {"x": [1.0, 1.2], "y": [0.2, 0.5], "heading_deg": 0}), "performers[1].start"),
    (_two, _pop(("performers", 1, "truth")), "performers[1].truth"),
    (_two, _set(("truth",), "ShootBlue"), "truth"),
    (_two, _set(("performer",), {"controller": "still", "start": {"x": 0, "y": 1}}), "performers"),
    (_two, _set(("performers",), []), "performers"),
    (_two, lambda d: d["performers"].extend([{"truth": "none", "controller": "still", "start": {"x": x, "y": -1.5}}
                                             for x in (-2.0, -1.0, 0.0)]), "performers"),
    (_two, _set(("performers", 1, "controller"), "learned:Fly"), "performers[1].controller"),
])
def test_bad_additions_name_the_field(make, mutate, field):
    d = make()
    mutate(d)
    with pytest.raises(ScenarioError) as e:
        scenario_from_dict(d, "bad.toml")
    assert e.value.field == field, str(e.value)
    assert field in str(e.value) and "bad.toml" in str(e.value)


def test_two_performers_whose_boxes_only_just_clear_are_accepted():
    d = _two()
    d["performers"][1]["start"] = {"x": [0.7, 1.1], "y": [0.5, 1.0], "heading_deg": 0}  # 0.4 m = two radii
    assert len(scenario_from_dict(d).performers) == 2
    d["performers"][1]["start"]["y"] = [0.49, 1.0]
    with pytest.raises(ScenarioError, match="two robot radii"):
        scenario_from_dict(d)


def test_shipped_additions_load():
    for stem, n, truth in (("still_none", 1, "none"), ("wander_none", 1, "none"),
                           ("change_of_mind_yellow", 1, "ShootYellow"), ("two_performers", 2, "ShootBlue")):
        sc = load_scenario(SCENARIO_DIR / f"{stem}.toml")
        assert len(sc.performers) == n and sc.truth == truth


@pytest.mark.timeout(120)
def test_a_performer_that_reached_the_ball_stands_and_the_demonstration_goes_on():
    """Reaching the ball ends a GoToBall performer's behaviour: it stands from then on (driving
    on it would push the ball along, a dribble). The demonstration goes on to its end."""
    import math

    from intentbot.experiments.learning_env import task_outcome
    from intentbot.experiments.scenario import run_trial

    sc = scenario_from_dict({
        "name": "reach", "truth": "GoToBall", "duration_s": 6.0,
        "performer": {"controller": "learned:GoToBall", "start": {"x": 0.9, "y": 0.0, "heading_deg": 180.0}},
        "ball": {"start": {"x": 0.0, "y": 0.0}},
        "observer": {"start": {"x": 2.6, "y": 0.6, "heading_deg": -165.0}},
    })
    arrived, after = [], []

    def probe(state, tracks, engine, baseline):
        if not arrived and task_outcome(engine.modules.spec("GoToBall"), state, "performer") == "success":
            arrived.append((state.time, state.robots["performer"], state.ball))
        elif arrived:
            after.append((state.time, state.robots["performer"], state.ball))

    r = run_trial(sc, 0, camera="geometric", probe=probe)
    assert arrived and r.task_done and after and after[-1][0] > arrived[0][0] + 2.0  # it goes on
    # a frame or two to stop, then neither it nor the ball moves
    for _, p, b in after[10:]:
        assert math.hypot(p.x - after[10][1].x, p.y - after[10][1].y) < 0.02
        assert math.hypot(b[0] - after[10][2][0], b[1] - after[10][2][1]) < 0.02
