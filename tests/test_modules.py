"""Module definitions and state quantisation (pure), and the artifact's refusal of bad input."""
import json
import math
import re
import shutil
import zipfile

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from inference.artifact import FORMAT_VERSION, SHIPPED_PATH, ArtifactError, load_artifact
from inference.modules import (MODULE_NAMES, ModuleSpec, ModuleSpecError, StateVariable, decode, encode, load_action_set,
                               load_module_specs, policy_state, spec_by_name, value_state)
from inference.view import ObjectView, SelfView
from robot.camera_model import CameraMount, Intrinsics, floor_row
from robot.observation import Visibility

pytestmark = pytest.mark.timeout(30)

SPECS = load_module_specs()


def ov(y, az, vis=Visibility.FULL):
    return ObjectView(y=y, azimuth=az, visibility=vis)


def test_the_seven_modules_of_table1_in_order():
    assert tuple(s.name for s in SPECS) == MODULE_NAMES
    for s in SPECS[:3]:
        assert [v.kind for v in s.variables] == ["y"]
        assert s.variables[0].n_bins == 6
    for s in SPECS[3:]:
        assert [v.kind for v in s.variables] == ["y", "y", "theta"]
        assert s.variables[2].n_bins == 5 and s.variables[0].n_bins == 6
        assert s.n_states == 7 * 7 * 6


def test_y_edges_are_the_documented_distances():
    rows = [floor_row(d, CameraMount(), Intrinsics()) for d in (2.4, 1.5, 1.0, 0.7, 0.45)]
    assert SPECS[0].variables[0].edges == pytest.approx(rows, abs=0.1)


def test_value_state_uses_only_table1_variables():
    spec = spec_by_name(SPECS, "ShootYellow")
    base = {"ball": ov(200.0, 0.05), "yellow_goal": ov(80.0, 0.1)}
    s = value_state(spec, SelfView(base))
    # Shifting both objects' azimuths by the same angle (the robot turned a little) keeps y and
    # theta, so the value state.
    shifted = {"ball": ov(200.0, 0.25), "yellow_goal": ov(80.0, 0.3)}
    assert value_state(spec, SelfView(shifted)) == s
    # The side the goal was lost on is policy-only: the value state cannot tell the two apart
    # (an outside observer cannot know it), the policy state can (it says which way to orbit).
    lost_left = SelfView({"ball": ov(200.0, 0.0), "yellow_goal": ObjectView(side=1)})
    lost_right = SelfView({"ball": ov(200.0, 0.0), "yellow_goal": ObjectView(side=-1)})
    assert value_state(spec, lost_left) == value_state(spec, lost_right)
    assert policy_state(spec, lost_left) != policy_state(spec, lost_right)


def test_out_of_sight_states_fig13():
    spec = spec_by_name(SPECS, "ShootBlue")
    ball_only = SelfView({"ball": ov(150.0, 0.0)})
    yb, yt, th = decode(spec.variables, value_state(spec, ball_only))
    assert yt == spec.variables[1].out_value and th == spec.variables[2].out_value
    assert yb == 3  # 150 px: between 0.7 and 1.0 m
    nothing = decode(spec.variables, value_state(spec, SelfView({})))
    assert nothing == (6, 6, 5)


def test_nearer_is_a_higher_bin():
    spec = SPECS[0]
    ys = [value_state(spec, SelfView({"ball": ov(y, 0.0)})) for y in (30, 70, 100, 130, 180, 239)]
    assert ys == sorted(ys) and len(set(ys)) == 6


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 239), st.floats(-0.6, 0.6), st.floats(0, 239), st.floats(-0.6, 0.6), st.booleans(), st.booleans())
def test_states_always_in_range_and_decode_roundtrip(yb, ab, yt, at, bin_, tin):
    objs = {}
    if bin_:
        objs["ball"] = ov(yb, ab)
    if tin:
        objs["teammate1"] = ov(yt, at)
    view = SelfView(objs)
    for spec in SPECS:
        s = value_state(spec, view)
        assert 0 <= s < spec.n_states
        assert encode(spec.variables, decode(spec.variables, s)) == s
        assert 0 <= policy_state(spec, view) < spec.n_policy_states


def test_nan_and_missing_fields_are_out_of_sight_not_a_crash():
    spec = spec_by_name(SPECS, "PassToTeammate1")
    view = SelfView({"ball": ov(float("nan"), 0.0), "teammate1": ObjectView(y=100.0, azimuth=None, visibility=Visibility.FULL)})
    yb, yt, th = decode(spec.variables, value_state(spec, view))
    assert yb == spec.variables[0].out_value and th == spec.variables[2].out_value


def _write_toml(tmp_path, text):
    src = (SHIPPED_PATH.parent.parent / "modules.toml").read_text()
    p = tmp_path / "modules.toml"
    p.write_text(text(src))
    return p


def test_bad_module_definitions_are_refused_with_the_key(tmp_path):
    p = _write_toml(tmp_path, lambda s: s.replace("discount = 0.95\n", "discount = 1.5\n", 1))
    with pytest.raises(ModuleSpecError, match="GoToBall.discount"):
        load_module_specs(p)
    p = _write_toml(tmp_path, lambda s: s.replace('kind = "y", objects = ["ball"], edges = "y" }]\npolicy', 'kind = "z", objects = ["ball"], edges = "y" }]\npolicy', 1))
    with pytest.raises(ModuleSpecError, match="kind"):
        load_module_specs(p)
    p = _write_toml(tmp_path, lambda s: s.replace("y = [62.1, 86.1, 116.1, 151.4, 208.9]", "y = [62.1, 50.0, 116.1]"))
    with pytest.raises(ModuleSpecError, match="ascending"):
        load_module_specs(p)


def test_bad_unseen_search_is_refused_with_the_key(tmp_path):
    from inference.modules import load_action_set

    for bad in ("[0.4, 0.0]", '["fast", 0.0, 1.0]', "[0.4, 0.0, nan]"):
        def put(src, bad=bad):
            src = re.sub(r"(?m)^unseen_search = .*\n", "", src)
            return src.replace("min_hold = 3\n", f"min_hold = 3\nunseen_search = {bad}\n", 1)

        p = _write_toml(tmp_path, put)
        with pytest.raises(ModuleSpecError, match="actions.unseen_search"):
            load_action_set(p)


def test_an_eighth_module_needs_no_code(tmp_path):
    extra = ('\n[[module]]\nname = "GoToTeammate1"\ndiscount = 0.9\nreward = { event = "at_goal", target = "yellow_goal" }\n'
             'variables = [{ kind = "y", objects = ["teammate1"], edges = "y" }]\n')
    p = _write_toml(tmp_path, lambda s: s + extra)
    specs = load_module_specs(p)
    assert specs[-1].name == "GoToTeammate1" and specs[-1].n_states == 7
    assert value_state(specs[-1], SelfView({"teammate1": ov(239.0, 0.0)})) == 5


# --- the artifact: refused when missing, damaged or mismatched ---------------------------------

def test_shipped_artifact_loads_and_is_small():
    m = load_artifact()
    assert m.names == list(MODULE_NAMES)
    assert SHIPPED_PATH.stat().st_size < 2_000_000
    for name in m.names:
        spec = m.spec(name)
        assert m.value_table(name).shape == (spec.n_states,)
        p = m.transition_matrix(name)
        assert p.shape == (spec.n_states, spec.n_states)
        assert np.allclose(p.sum(axis=1), 1.0)
    assert m.meta["seed"] == 1 and m.meta["format_version"] == FORMAT_VERSION


def test_missing_artifact_refused(tmp_path):
    with pytest.raises(ArtifactError, match="missing"):
        load_artifact(tmp_path / "nope.npz")


def test_truncated_artifact_refused(tmp_path):
    data = SHIPPED_PATH.read_bytes()
    p = tmp_path / "cut.npz"
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(ArtifactError, match="unreadable or truncated"):
        load_artifact(p)
    p.write_bytes(b"not a zip at all")
    with pytest.raises(ArtifactError):
        load_artifact(p)


def _rewrite(tmp_path, change_meta=None, drop=None):
    with np.load(SHIPPED_PATH) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    if change_meta:
        change_meta(meta)
    arrays["meta"] = np.array(json.dumps(meta))
    if drop:
        arrays.pop(drop)
    p = tmp_path / "changed.npz"
    np.savez(p, **arrays)
    return p


def test_other_version_refused(tmp_path):
    p = _rewrite(tmp_path, lambda m: m.update(format_version=FORMAT_VERSION + 1))
    with pytest.raises(ArtifactError, match="format version"):
        load_artifact(p)


def test_other_bins_refused(tmp_path):
    def change(m):
        m["modules"][0]["variables"][0]["edges"][0] = 70.0
    with pytest.raises(ArtifactError, match="GoToBall.*variables"):
        load_artifact(_rewrite(tmp_path, change))


def test_other_module_set_refused(tmp_path):
    with pytest.raises(ArtifactError, match="module set"):
        load_artifact(_rewrite(tmp_path, lambda m: m["modules"].pop()))


def test_missing_array_refused(tmp_path):
    with pytest.raises(ArtifactError, match="GoToBlue/v missing"):
        load_artifact(_rewrite(tmp_path, drop="GoToBlue/v"))


def test_artifact_against_other_toml_refused(tmp_path):
    p = _write_toml(tmp_path, lambda s: s.replace("theta = [-0.35, -0.10, 0.10, 0.35]", "theta = [-0.4, -0.10, 0.10, 0.4]"))
    with pytest.raises(ArtifactError, match="ShootYellow"):
        load_artifact(None, p)


def test_per_module_learning_options_and_unseen_search(tmp_path):
    from inference.modules import load_action_set

    opts = ('learning = { mirror = true, explore_fraction = 0.3, refine_epsilons = [0.3, 0.1] }\n'
            'unseen_search = [0.4, 0.0, 1.2]\n')
    def put(src, extra):  # the shipped file's own options out first, then only GoToBall's
        src = re.sub(r"(?m)^(learning|unseen_search) = .*\n", "", src)
        return src.replace("max_steps = 100\n", "max_steps = 100\n" + extra, 1)

    p = _write_toml(tmp_path, lambda s: put(s, opts))
    specs = load_module_specs(p)
    (spec,) = [s for s in specs if s.learning]
    other = specs[0] if specs[0] is not spec else specs[1]
    assert spec.learning == {"mirror": True, "explore_fraction": 0.3, "refine_epsilons": [0.3, 0.1]}
    acts = load_action_set(p)
    assert acts.for_module(spec).unseen_search == (0.4, 0.0, 1.2)
    assert acts.for_module(other) is acts  # a module without its own keeps the set's
    assert "learning" not in other.to_dict()  # unset: the artifact's spec check is unchanged
    for bad, key in (("learning = { mirror = 1 }\n", "learning.mirror"), ("learning = { speed = 2 }\n", "learning"),
                     ("learning = { refine_epsilons = [1.5] }\n", "learning.refine_epsilons"),
                     ("unseen_search = [0.4]\n", "unseen_search")):
        p = _write_toml(tmp_path, lambda s, bad=bad: put(s, bad))
        with pytest.raises(ModuleSpecError, match=key):
            load_module_specs(p)


def test_value_prior_failures_is_global_validated_and_recorded(tmp_path):
    def put(src, k):
        src = re.sub(r"(?m)^value_prior_failures = .*\n", "", src)
        return src.replace("format = 1\n", f"format = 1\nvalue_prior_failures = {k}\n", 1)

    p = _write_toml(tmp_path, lambda s: put(s, 2))
    specs = load_module_specs(p)
    assert all(s.value_prior_failures == 2.0 for s in specs)
    assert specs[0].to_dict()["value_prior_failures"] == 2.0  # in the artifact's metadata
    assert ModuleSpec.from_dict(specs[0].to_dict()) == specs[0]
    for bad in ("-1", "true", '"one"', "nan", "1e9"):
        p = _write_toml(tmp_path, lambda s, bad=bad: put(s, bad))
        with pytest.raises(ModuleSpecError, match="value_prior_failures"):
            load_module_specs(p)
