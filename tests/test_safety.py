"""Command validation, teleop expiry and the teleop > watch > stop arbiter (pure, fake clock)."""
import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot.kinematics import Twist
from robot import wire
from intentbot.safety import (ENVELOPE_REFUSALS, BaseArbiter, CommandError, CommandPolicy, LifecycleRequest, Limits,
                              Mode, check_envelope, clamp_twist, decode_command, decode_twist_payload,
                              validate_lifecycle, validate_twist, watch_twist)

pytestmark = pytest.mark.timeout(30)

LIM = Limits(max_linear=0.8, max_angular=3.0)


class FakeClock:
    """The arbiter's injectable clock, moved by hand (s)."""

    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


anything = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True, allow_infinity=True),
                     st.text(max_size=5), st.lists(st.integers(), max_size=2))


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(["vx", "vy", "wz", "ttl_s", "x"]), anything, max_size=5))
def test_validate_twist_is_finite_clamped_or_a_command_error(obj):
    try:
        cmd = validate_twist(obj, LIM)
    except CommandError as exc:
        assert exc.reason in {"missing_field", "bad_type", "non_finite", "bad_value"}
        return
    t = cmd.twist
    assert t.is_finite()
    assert math.hypot(t.vx, t.vy) <= LIM.max_linear + 1e-9
    assert abs(t.wz) <= LIM.max_angular
    assert 0 < cmd.ttl_s <= LIM.max_ttl_s


@settings(max_examples=200, deadline=None)
@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(-50, 50))
def test_clamp_keeps_direction_and_passes_small_twists(vx, vy, wz):
    out, clamped = clamp_twist(Twist(vx, vy, wz), LIM)
    if math.hypot(vx, vy) <= LIM.max_linear and abs(wz) <= LIM.max_angular:
        assert out == Twist(vx, vy, wz) and not clamped
    else:
        assert clamped
    # direction of travel is kept: the cross product of in and out is ~0 and the dot is >= 0
    assert abs(vx * out.vy - vy * out.vx) <= 1e-6 * max(1.0, abs(vx) + abs(vy))
    assert vx * out.vx + vy * out.vy >= -1e-12
    assert math.copysign(1, out.wz) == math.copysign(1, wz) or out.wz == 0


def test_specific_rejections_and_ttl():
    with pytest.raises(CommandError, match="non_finite"):
        validate_twist({"vx": float("nan")}, LIM)
    with pytest.raises(CommandError, match="missing_field"):
        validate_twist({"ttl_s": 0.2}, LIM)
    with pytest.raises(CommandError, match="bad_type"):
        validate_twist({"vx": True}, LIM)
    with pytest.raises(CommandError, match="bad_value"):
        validate_twist({"vx": 0.1, "ttl_s": 0.0}, LIM)
    assert validate_twist({"vx": 0.1}, LIM).ttl_s == pytest.approx(0.3)
    long = validate_twist({"vx": 0.1, "ttl_s": 60.0}, LIM)
    assert long.ttl_s == LIM.max_ttl_s and long.clamped
    fast = validate_twist({"vx": 3.0, "vy": 4.0, "wz": -9.0}, LIM)
    assert fast.twist.vx == pytest.approx(0.48) and fast.twist.vy == pytest.approx(0.64) and fast.twist.wz == -3.0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=64) | st.text(max_size=64).map(str.encode))
def test_twist_payload_garbage_is_a_command_error(payload):
    try:
        cmd = decode_twist_payload(payload, LIM)
    except CommandError:
        return
    assert cmd.twist.is_finite()


def test_twist_payload_too_large():
    with pytest.raises(CommandError, match="too_large"):
        decode_twist_payload(b"{" + b" " * 10000 + b"}", LIM)


def test_lifecycle_requests():
    assert validate_lifecycle({"transition": "activate"}) is LifecycleRequest.ACTIVATE
    for bad, reason in [({}, "missing_field"), ({"transition": 3}, "bad_type"), ({"transition": "fly"}, "bad_value")]:
        with pytest.raises(CommandError, match=reason):
            validate_lifecycle(bad)
    with pytest.raises(CommandError, match="not_object"):
        validate_lifecycle([1, 2])


def test_teleop_expires_after_its_ttl():
    clock = FakeClock()
    arb = BaseArbiter(LIM, clock)
    arb.on_teleop(validate_twist({"vx": 0.5}, LIM))
    assert arb.decide().mode is Mode.TELEOP and arb.decide().twist.vx == 0.5
    clock.t += 0.29
    assert arb.decide().mode is Mode.TELEOP
    clock.t += 0.02
    d = arb.decide()
    assert d.mode is Mode.STOP and d.twist == Twist()


def test_teleop_beats_watch_which_beats_stop_and_stale_inference_stops_then_resumes():
    clock = FakeClock()
    arb = BaseArbiter(LIM, clock)
    assert arb.decide().reason == "no inference yet"
    arb.on_intention()
    arb.on_performer_bearing(0.4)  # performer to the left
    d = arb.decide()
    assert d.mode is Mode.WATCH and d.twist.wz > 0 and d.twist.vx == 0
    arb.on_teleop(validate_twist({"wz": -1.0, "ttl_s": 0.2}, LIM))
    assert arb.decide().mode is Mode.TELEOP
    clock.t += 0.25  # teleop expired, inference still fresh (0.25 s old)
    assert arb.decide().mode is Mode.WATCH
    clock.t += 0.3  # 0.55 s since the last intention and track: both stale
    d = arb.decide()
    assert d.mode is Mode.STOP and d.reason == "inference stale"
    arb.on_intention()  # inference back but the track is stale
    assert arb.decide().reason == "performer track stale"
    arb.on_performer_bearing(-0.4)
    d = arb.decide()
    assert d.mode is Mode.WATCH and d.twist.wz < 0


def test_estop_latches_until_reset_and_reset_forgets_teleop():
    clock = FakeClock()
    arb = BaseArbiter(LIM, clock)
    arb.on_teleop(validate_twist({"vx": 0.5, "ttl_s": 1.0}, LIM))
    arb.estop()
    assert arb.decide().reason == "estop"
    arb.reset()
    assert not arb.estopped
    assert arb.decide().mode is Mode.STOP  # the earlier teleop does not come back after reset


def test_bad_payloads_are_counted_not_raised():
    arb = BaseArbiter(LIM, FakeClock())
    policy, now = CommandPolicy("observer"), 1_800_000_000.0
    assert arb.on_teleop_payload(b"\xff\xfe", policy, now) is None
    assert arb.on_teleop_payload(json.dumps({"vx": "fast"}).encode(), policy, now) is None
    stale = wire.encode(wire.TwistCmd(vx=0.2), robot_id="observer", sent=now - 10.0)
    other = wire.encode(wire.TwistCmd(vx=0.2), robot_id="performer", sent=now)
    assert arb.on_teleop_payload(stale, policy, now) is None and arb.on_teleop_payload(other, policy, now) is None
    assert arb.counters["rejected_stale"] == 1 and arb.counters["rejected_wrong_robot"] == 1
    assert sum(v for k, v in arb.counters.items() if k.startswith("rejected_")) == 4
    assert arb.decide().mode is Mode.STOP
    good = wire.encode(wire.TwistCmd(vx=0.2), robot_id="observer", sent=now)
    assert arb.on_teleop_payload(good, policy, now).twist.vx == 0.2 and arb.decide().mode is Mode.TELEOP


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_watch_twist_is_bounded(bearing):
    t = watch_twist(bearing, LIM)
    assert t.is_finite() and abs(t.wz) <= LIM.watch_max_angular and t.vx == 0 and t.vy == 0
    if math.isfinite(bearing) and abs(bearing) > LIM.watch_deadband:
        assert math.copysign(1, t.wz) == math.copysign(1, bearing)


# --- the envelope: addressee and stamp ------------------------------------------------------------

POLICY = CommandPolicy("observer", max_age_s=1.0, max_future_s=0.5)
NOW = 1_800_000_000.0  # s, wall clock


def _cmd(msg, robot_id="observer", stamp=NOW):
    return wire.encode(msg, robot_id=robot_id, sent=stamp)


@pytest.mark.parametrize("topic,msg", [("cmd/twist", wire.TwistCmd(vx=0.2)), ("cmd/estop", wire.EstopCmd("x")),
                                       ("cmd/lifecycle", wire.LifecycleCmd("activate"))])
def test_decode_command_refuses_other_robots_stale_and_future_stamps(topic, msg):
    assert decode_command(topic, _cmd(msg), POLICY, NOW).robot_id == "observer"
    assert decode_command(topic, _cmd(msg, stamp=NOW - 0.99), POLICY, NOW)  # inside the window
    assert decode_command(topic, _cmd(msg, stamp=NOW + 0.49), POLICY, NOW)
    for payload, reason in [(_cmd(msg, robot_id="performer"), "wrong_robot"),
                            (_cmd(msg, robot_id="observer2"), "wrong_robot"),
                            (_cmd(msg, stamp=NOW - 3600.0), "stale"),
                            (_cmd(msg, stamp=NOW - 1.01), "stale"),
                            (_cmd(msg, stamp=NOW + 0.51), "future"),
                            (_cmd(msg, stamp=NOW + 3600.0), "future")]:
        with pytest.raises(CommandError) as err:
            decode_command(topic, payload, POLICY, NOW)
        assert err.value.reason == reason and reason in ENVELOPE_REFUSALS


def test_decode_command_schema_and_topic_errors_are_command_errors():
    with pytest.raises(CommandError) as err:  # an estop payload on the twist key
        decode_command("cmd/twist", _cmd(wire.EstopCmd()), POLICY, NOW)
    assert err.value.reason == "wrong_schema"
    with pytest.raises(CommandError) as err:
        decode_command("cmd/fly", _cmd(wire.EstopCmd()), POLICY, NOW)
    assert err.value.reason == "unknown_topic"
    with pytest.raises(CommandError):
        decode_command("cmd/estop", b"\xff", POLICY, NOW)


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=12), st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e4, 1e4))
def test_check_envelope_accepts_only_this_robot_inside_the_window(robot_id, stamp, now_offset):
    class Msg:
        pass

    m = Msg()
    m.robot_id, m.stamp = robot_id, stamp
    now = NOW + now_offset
    try:
        check_envelope(m, POLICY, now)
    except CommandError as exc:
        assert exc.reason in ENVELOPE_REFUSALS + ("bad_type",)
        return
    assert robot_id == "observer"
    assert -POLICY.max_future_s <= now - stamp <= POLICY.max_age_s


def test_policy_from_config():
    from robot.config import config_from_dict

    cfg = config_from_dict({"robot": {"id": "r2"}, "commands": {"max_age_s": 0.25, "max_future_s": 0.1}})
    assert CommandPolicy.from_config(cfg) == CommandPolicy("r2", 0.25, 0.1)
    from robot.config import ConfigError

    with pytest.raises(ConfigError, match="commands.max_age_s"):
        config_from_dict({"commands": {"max_age_s": -1}})
    with pytest.raises(ConfigError, match="commands.max_agee"):
        config_from_dict({"commands": {"max_agee": 1}})
    with pytest.raises(ConfigError, match="zenoh.allow_unauthenticated"):
        config_from_dict({"zenoh": {"allow_unauthenticated": "yes"}})


def test_the_watching_controllers_command_is_used_while_fresh_clamped_and_never_without_inference():
    """The watcher's twist (from the in-process inference node) drives the base while it and the
    intentions are fresh: clamped to the watch limits, and searching even with no performer
    track. Stale, it falls back to turning toward the performer; without fresh intentions the
    base stops whatever the watcher says. A non-finite command is counted and dropped."""
    clock = FakeClock()
    arb = BaseArbiter(LIM, clock)
    assert arb.on_watch_command(Twist(1.0, 1.0, 9.0), "watch")
    assert arb.decide().mode is Mode.STOP  # no intention yet
    arb.on_intention()
    d = arb.decide()
    assert d.mode is Mode.WATCH and d.reason == "watching: watch"
    assert math.hypot(d.twist.vx, d.twist.vy) == pytest.approx(LIM.watch_max_linear)
    assert d.twist.wz == pytest.approx(LIM.watch_max_angular)
    arb.on_watch_command(Twist(0.0, 0.0, 0.9), "sweep")  # performer lost: it searches
    assert arb.decide().reason == "watching: sweep" and arb.decide().twist.wz == pytest.approx(0.9)
    assert not arb.on_watch_command(Twist(float("nan"), 0.0, 0.0))
    assert arb.counters["rejected_watch"] == 1 and arb.decide().twist.wz == pytest.approx(0.9)
    clock.t += 0.3
    arb.on_intention()
    arb.on_performer_bearing(-0.4)
    clock.t += 0.3  # the watcher's command is 0.6 s old: stale; the bearing rule takes over
    d = arb.decide()
    assert d.mode is Mode.WATCH and d.reason == "watching the performer" and d.twist.wz < 0 and d.twist.vx == 0
    arb.on_watch_command(Twist(0.0, 0.0, 0.5), "watch")
    clock.t += 0.3  # intentions 0.6 s old: stop, though the watcher's command is fresh
    assert arb.decide().reason == "inference stale" and arb.decide().twist == Twist()
