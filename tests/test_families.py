"""Procedural families: the generator's scenes are valid and as specified; a small run writes
every file, and each written TOML re-runs the same trial."""
import json
import math

import pytest

from intentbot.experiments.families import (FAMILY_NONE, HFOV_DEG, brier, confusion, families, generate, reliability,
                                            scenario_toml)
from intentbot.experiments.performers import goal_mouth_distance
from intentbot.experiments.scenario import load_scenario, run_trial, scenario_from_dict
from robot.field import FieldSpec


def test_generated_scenes_are_valid_feasible_and_balanced():
    f = FieldSpec()
    for seed in (1, 2):
        for fam in families():
            manners, out = [], 0
            for i in range(10):
                doc, facts = generate(fam, i, seed)
                sc = scenario_from_dict(doc, f"{fam}{i}")  # valid: inside the field, no overlaps
                assert sc.truth == fam and facts == generate(fam, i, seed)[1]  # deterministic
                lay = sc.sample_layout(__import__("random").Random(0))
                manners.append(facts["manner"])
                assert 0.5 <= sc.detection_px <= 3.0 and 0.0 <= sc.drop_rate <= 0.15
                o, p = lay.observer, lay.performer
                off = abs(math.degrees(math.remainder(math.atan2(p.y - o.y, p.x - o.x) - o.heading, math.tau)))
                if facts["out_of_view"]:
                    out += 1
                    assert off >= HFOV_DEG / 2 + 15 - 0.1
                else:
                    assert off <= 15.0 + 0.1
                first = (lay.ball if fam not in ("GoToYellow", "GoToBlue")
                         else ((1.0 if fam == "GoToYellow" else -1.0) * f.length / 2.0, 0.0))
                assert facts["start_distance_m"] == pytest.approx(math.hypot(p.x - first[0], p.y - first[1]), abs=2e-3)
                if fam == FAMILY_NONE:
                    assert sc.controller in ("still", "wander")
                    assert min(math.hypot(p.x - b[0], p.y - b[1]) for b in (lay.ball, lay.teammate1, lay.teammate2)) >= 0.9
                    assert goal_mouth_distance(f, p.x, p.y) >= 0.9
                else:
                    assert sc.controller in (f"learned:{fam}", f"smooth:{fam}", "waypoints")
            assert out == 2  # a fifth start out of view
            kinds = ("still", "wander") if fam == FAMILY_NONE else ("learned", "smooth", "waypoints")
            counts = [manners.count(k) for k in kinds]
            assert sum(counts) == 10 and max(counts) - min(counts) <= 1  # the manners take turns


def test_the_toml_text_round_trips():
    import tomllib

    doc, _ = generate("ShootBlue", 3, 7)
    text = scenario_toml(doc, "a header\nsecond line")
    assert text.startswith("# a header\n# second line\n")
    assert tomllib.loads(text) == doc


def test_confusion_brier_and_reliability():
    pairs = [("ShootBlue", "ShootBlue"), ("ShootBlue", None), ("none", None)]
    assert confusion(pairs) == {"ShootBlue": {"ShootBlue": 1, "unknown": 1}, "none": {"unknown": 1}}
    sure = {"ShootBlue": 1.0, "none": 0.0}
    assert brier([("ShootBlue", sure)]) == 0.0
    assert brier([("none", sure)]) == 2.0
    assert brier([("none", {"ShootBlue": 0.5, "none": 0.5})]) == 0.5
    bins = reliability([("ShootBlue", sure), ("none", {"ShootBlue": 0.55, "none": 0.45})])
    assert bins[9]["count"] == 1 and bins[9]["accuracy"] == 1.0
    assert bins[5]["count"] == 1 and bins[5]["accuracy"] == 0.0 and bins[5]["confidence"] == 0.55


def test_a_small_families_run_writes_everything_and_its_tomls_rerun(tmp_path, capsys):
    from intentbot.cli import main

    out = tmp_path / "fam"
    assert main(["bench", "families", "--per-module", "1", "--seed", "3", "--camera", "geometric", "--out", str(out),
                 "--no-progress"]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert [s["name"] for s in doc["scenarios"]] == list(families())
    assert all(s["trials"] == 1 and set(s["methods"]) == {"value", "transition"} for s in doc["scenarios"])
    assert sum(sum(row.values()) for row in doc["confusion"].values()) == 8
    assert set(doc["confusion"]) == set(families())
    assert doc["brier"]["value"] is not None and 0.0 <= doc["brier"]["value"] <= 2.0
    for s in doc["scenarios"]:  # how near the watching observer came to the other bodies
        ob = s["observer"]
        assert set(ob) == {"trials", "contacts", "contacts_observer_moving", "min_gap_m", "median_min_gap_m"}
        assert ob["trials"] == 1 and ob["contacts"] in (0, 1)
        d = next(d for d in doc["demonstrations"] if d["family"] == s["name"])
        assert d["observer_gap_m"] == ob["min_gap_m"] and d["observer_gap_to"]
        from intentbot.experiments.scenario import CONTACT_M

        assert ob["contacts"] == (d["observer_gap_m"] <= CONTACT_M)
        assert bool(d["observer_touches"]) == bool(ob["contacts"])
        assert ob["contacts_observer_moving"] == any(c["observer_moving_toward"] for c in d["observer_touches"])
    for s in doc["scenarios"]:  # right answers split by whether the performer did its task
        if s["name"] == "none":
            assert "by_task_done" not in s
            continue
        split = s["by_task_done"]
        assert set(split) <= {"done", "not_done"} and sum(g["trials"] for g in split.values()) == 1
        assert sum(g["successes"] for g in split.values()) == s["methods"]["value"]["successes"]
        done = next(d for d in doc["demonstrations"] if d["family"] == s["name"])["task_done"]
        assert ("done" if done else "not_done") in split
    for name in ("confusion.png", "calibration.png", "none.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    tomls = sorted((out / "scenarios").glob("*.toml"))
    assert len(tomls) == 8 and len(doc["demonstrations"]) == 8
    assert all(0.45 <= d["start_distance_m"] <= 8.0 for d in doc["demonstrations"])
    by_file = {d["file"]: d for d in doc["demonstrations"]}
    for path in tomls:  # the same trial again, from the file alone and its seed
        d = by_file[str(path)]
        assert f"--seed {d['seed']}" in path.read_text().splitlines()[1]
        r = run_trial(load_scenario(path), d["seed"])
        assert {m: r.methods[m].final for m in r.methods} == d["final"]
        assert {m: r.methods[m].time_to_correct_s for m in r.methods} == d["time_to_correct_s"]
        assert round(r.duration_s, 3) == d["duration_s"]
    # and through `bench scenario`, as the header says
    d = doc["demonstrations"][0]
    assert main(["bench", "scenario", d["file"], "--trials", "1", "--seed", str(d["seed"]), "--camera", "geometric",
                 "--out", str(tmp_path / "again"), "--workers", "1", "--no-progress"]) == 0
    again = json.loads((tmp_path / "again" / "results.json").read_text())["scenarios"][0]
    assert again["methods"]["value"]["successes"] == int(d["success"]["value"])
    assert again["methods"]["transition"]["successes"] == int(d["success"]["transition"])


def test_families_refuses_a_bad_count(capsys):
    from intentbot.cli import main

    assert main(["bench", "families", "--per-module", "0", "--out", "/nonexistent/x"]) != 0
    assert "--per-module" in capsys.readouterr().err
