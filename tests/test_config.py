"""TOML configuration: the shipped files load; bad files stop with file, key and expectation."""
import dataclasses

import pytest
from hypothesis import given, settings, strategies as st

from robot.config import SAMPLE_REAL, SIM_DEFAULT, Config, ConfigError, config_from_dict, describe, load_config


def test_shipped_configs_load():
    sim = load_config(SIM_DEFAULT)
    real = load_config(SAMPLE_REAL)
    assert sim.can.interface == "virtual" and sim.camera.backend == "sim"
    assert real.can.interface == "socketcan" and real.can.channel == "can0"
    assert real.camera.device.startswith("/dev/v4l/by-id/")
    assert len(real.motors.node_ids) == len(real.base.wheel_angles_deg)


def test_default_intrinsics_give_60_degree_fov():
    intr = load_config().intrinsics()
    assert intr.fx == pytest.approx(160 / 0.57735, rel=1e-4)
    assert (intr.cx, intr.cy) == (159.5, 119.5)


@pytest.mark.parametrize("doc, key, words", [
    ({"base": {"wheel_radius": "big"}}, "base.wheel_radius", "expected a number"),
    ({"base": {"wheel_radius": -1.0}}, "base.wheel_radius", "expected >= 0.005"),
    ({"base": {"whel_radius": 0.03}}, "base.whel_radius", "unknown key"),
    ({"nonsense": {}}, "nonsense", "unknown key"),
    ({"can": {"interface": "carrier-pigeon"}}, "can.interface", "expected one of"),
    ({"motors": {"node_ids": [0, 1, 99]}}, "motors.node_ids[2]", "0..63"),
    ({"motors": {"node_ids": [0, 1, 1]}}, "motors.node_ids", "distinct"),
    ({"motors": {"node_ids": [0, 1, 2, 3], "direction": [1, 1, 1, 1]}}, "motors.node_ids", "one per wheel"),
    ({"motors": {"heartbeat_miss_periods": 2.5}}, "motors.heartbeat_miss_periods", "expected an integer"),
    ({"camera": {"intrinsics": {"width": True}}}, "camera.intrinsics.width", "expected an integer"),
    ({"camera": {"mount": {"pitch_deg": 120}}}, "camera.mount.pitch_deg", "<= 89"),
    ({"perception": {"colors": {"ball": {"h_max": 400}}}}, "perception.colors.ball.h_max", "<= 179"),
    ({"perception": {"colors": {"ball": {"hue": 3}}}}, "perception.colors.ball.hue", "unknown key"),
    ({"zenoh": {"listen": "tcp/127.0.0.1:7447"}}, "zenoh.listen", "expected an array"),
])
def test_bad_values_name_file_key_and_expectation(doc, key, words):
    with pytest.raises(ConfigError) as err:
        config_from_dict(doc, "robot.toml")
    assert err.value.key == key
    assert str(err.value).startswith(f"robot.toml: {key}: ")
    assert words in str(err.value)


def test_bad_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[base\nwheel_radius = ")
    with pytest.raises(ConfigError, match="broken.toml: <file>: not valid TOML"):
        load_config(p)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")


def test_partial_colour_table_merges_over_defaults():
    cfg = config_from_dict({"perception": {"colors": {"ball": {"h_min": 5}}}})
    assert cfg.perception.colors["ball"].h_min == 5
    assert cfg.perception.colors["ball"].h_max == Config().perception.colors["ball"].h_max
    assert "blue_goal" in cfg.perception.colors


def test_every_key_is_documented():
    rows = describe()
    assert len(rows) > 40
    undocumented = [key for key, _, _, doc in rows
                    if not doc and key.split(".")[-1] not in {"h_min", "h_max", "s_min", "s_max", "v_min", "v_max"}]
    assert undocumented == []


toml_scalars = st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=True), st.text(max_size=8), st.booleans(),
                         st.lists(st.integers(-5, 70), max_size=5))


@given(section=st.sampled_from([f.name for f in dataclasses.fields(Config) if f.name != "source"]),
       key=st.text(min_size=1, max_size=20), value=toml_scalars)
@settings(max_examples=300, deadline=None)
def test_fuzzed_documents_raise_only_config_error(section, key, value):
    try:
        config_from_dict({section: {key: value}})
    except ConfigError:
        pass
