"""What the base is allowed to do: command validation, teleop expiry and the per-tick arbiter.

Everything that reaches the wheels passes through here. Commands arrive on
``intentbot/<id>/cmd/**`` from the network, so they are untrusted: :func:`validate_twist` refuses
non-finite or malformed values with a :class:`CommandError` (``reason`` is a short counter key)
and clamps the rest to the configured speed limits; a teleop command lives only for its ``ttl_s``
(default :data:`DEFAULT_TTL_S`, capped at :data:`MAX_TTL_S`) so a lost operator link stops the
robot instead of leaving it driving.

:class:`BaseArbiter` decides each control tick, by priority:

1. **stop** when e-stopped (latched until :meth:`BaseArbiter.reset`, i.e. a new activation);
2. **teleop** while a validated command is fresh;
3. **watch**: the observer's own behaviour while the inference messages are fresh (younger than
   ``stale_after_s``, default 0.5 s): the watching controller's command
   (:meth:`BaseArbiter.on_watch_command`, :mod:`inference.watching`: keep the performer and
   what its leading candidates look at in view, turn toward where a lost performer was, sweep)
   while that command is fresh too, clamped to ``watch_max_linear`` / ``watch_max_angular``;
   without one (an external inference process, or none yet), turning toward the performer while
   its track is fresh;
4. **stop** otherwise.

Before any of that, :func:`decode_command` checks every command's envelope against a
:class:`CommandPolicy`: a command whose ``robot_id`` names another robot (``wrong_robot``), or
whose ``stamp`` (wall clock, s) is older than ``max_age_s`` (``stale``) or further ahead than
``max_future_s`` (``future``) is refused, never executed. That needs the operator's and the
robot's clocks in sync (chrony/NTP, or the same host).

Stale inference means stop, not "keep watching without new intentions": the inference output is
the evidence that the whole perception -> inference chain is alive, and a robot that keeps turning
on a dead pipeline is what an operator does not expect. Watching resumes by itself as soon as fresh
messages return. All times are seconds on the injected clock; twists are in the robot frame
(vx, vy m/s, wz rad/s, counter-clockwise positive).
"""
from __future__ import annotations

import enum
import json
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from robot.kinematics import Twist

DEFAULT_TTL_S = 0.3
MAX_TTL_S = 1.0
STALE_AFTER_S = 0.5
MAX_COMMAND_BYTES = 4096


class CommandError(ValueError):
    """A command that cannot be accepted. ``reason``: not_json, not_object, missing_field,
    bad_type, non_finite, bad_value, too_large (and the wire's other reasons), or one of
    :data:`ENVELOPE_REFUSALS` (wrong_robot, stale, future)."""

    def __init__(self, reason: str, detail: str):
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


@dataclass(frozen=True)
class Limits:
    """Speed limits of the base: ``max_linear`` m/s (of the (vx, vy) vector), ``max_angular``
    rad/s, the teleop ``ttl`` bounds (s) and when messages count as stale (s)."""

    max_linear: float = 1.0
    max_angular: float = 4.0
    default_ttl_s: float = DEFAULT_TTL_S
    max_ttl_s: float = MAX_TTL_S
    stale_after_s: float = STALE_AFTER_S
    watch_gain: float = 2.0  # rad/s of turn per rad of bearing
    watch_max_angular: float = 1.5  # rad/s
    watch_deadband: float = 0.03  # rad: no hunting around the centre
    watch_max_linear: float = 0.5  # m/s: the watching controller's translation (its escape from a robot coming at it)

    @staticmethod
    def from_config(cfg) -> "Limits":
        """From a :class:`robot.config.Config` (its ``base`` section)."""
        return Limits(max_linear=cfg.base.max_linear_speed, max_angular=cfg.base.max_angular_speed,
                      watch_max_angular=min(1.5, cfg.base.max_angular_speed),
                      watch_max_linear=min(0.5, cfg.base.max_linear_speed))


@dataclass(frozen=True)
class TeleopCommand:
    """A validated, clamped velocity command: ``twist`` (robot frame), ``ttl_s`` (s),
    ``clamped`` True when a limit changed it."""

    twist: Twist
    ttl_s: float
    clamped: bool = False


def _number(obj: Mapping, name: str, default: float | None = None) -> float:
    if name not in obj:
        if default is None:
            raise CommandError("missing_field", f"'{name}' is required")
        return default
    v = obj[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise CommandError("bad_type", f"'{name}' must be a number, got {type(v).__name__}")
    v = float(v)
    if not math.isfinite(v):
        raise CommandError("non_finite", f"'{name}' must be finite, got {v!r}")
    return v


def _fields(cmd: Any) -> Mapping:
    """A mapping view of a command: a dict, or a decoded wire dataclass (attributes)."""
    if isinstance(cmd, Mapping):
        return cmd
    if hasattr(cmd, "__dataclass_fields__"):
        return {k: getattr(cmd, k) for k in cmd.__dataclass_fields__}
    raise CommandError("not_object", f"expected an object, got {type(cmd).__name__}")


def clamp_twist(twist: Twist, limits: Limits) -> tuple[Twist, bool]:
    """Scale (vx, vy) so its norm is at most ``max_linear`` (direction kept) and clip wz to
    ``max_angular``. Returns the clamped twist and whether anything changed."""
    speed = math.hypot(twist.vx, twist.vy)
    vx, vy, wz = twist.vx, twist.vy, twist.wz
    clamped = False
    if speed > limits.max_linear:
        k = limits.max_linear / speed if speed > 0 else 0.0
        vx, vy, clamped = vx * k, vy * k, True
    if abs(wz) > limits.max_angular:
        wz, clamped = math.copysign(limits.max_angular, wz), True
    return Twist(vx, vy, wz), clamped


def validate_twist(cmd: Any, limits: Limits) -> TeleopCommand:
    """Validate a twist command (a mapping or decoded object with ``vx``, ``vy``, ``wz`` in m/s,
    m/s, rad/s and optional ``ttl_s`` s). Raises :class:`CommandError`; clamps to ``limits``.
    Missing components count as 0 except that at least one must be present."""
    obj = _fields(cmd)
    if not any(k in obj for k in ("vx", "vy", "wz")):
        raise CommandError("missing_field", "a twist needs at least one of vx, vy, wz")
    twist = Twist(_number(obj, "vx", 0.0), _number(obj, "vy", 0.0), _number(obj, "wz", 0.0))
    ttl = obj.get("ttl_s")
    if ttl is None:
        ttl_s = limits.default_ttl_s
    else:
        ttl_s = _number(obj, "ttl_s")
        if ttl_s <= 0.0:
            raise CommandError("bad_value", f"ttl_s must be > 0, got {ttl_s}")
    ttl_clamped = ttl_s > limits.max_ttl_s
    ttl_s = min(ttl_s, limits.max_ttl_s)
    twist, clamped = clamp_twist(twist, limits)
    return TeleopCommand(twist, ttl_s, clamped or ttl_clamped)


class LifecycleRequest(str, enum.Enum):
    ACTIVATE = "activate"
    DEACTIVATE = "deactivate"


def validate_lifecycle(cmd: Any) -> LifecycleRequest:
    """An ``activate`` / ``deactivate`` request from a mapping (or object) with ``transition``
    (or ``command``). Raises :class:`CommandError`."""
    obj = _fields(cmd)
    value = obj.get("transition", obj.get("command", obj.get("request")))
    if value is None:
        raise CommandError("missing_field", "'transition' is required")
    if not isinstance(value, str):
        raise CommandError("bad_type", f"'transition' must be a string, got {type(value).__name__}")
    try:
        return LifecycleRequest(value)
    except ValueError:
        raise CommandError("bad_value", f"unknown transition {value[:40]!r}") from None


#: Why a well-formed command is refused by its envelope (also health counter keys ``rejected_<reason>``).
ENVELOPE_REFUSALS = ("wrong_robot", "stale", "future")

#: cmd topic (after intentbot/<id>/) -> the wire schema it carries.
COMMAND_SCHEMAS = {"cmd/twist": "twist_cmd", "cmd/lifecycle": "lifecycle_cmd", "cmd/estop": "estop_cmd"}


@dataclass(frozen=True)
class CommandPolicy:
    """Which commands this robot executes: addressed to ``robot_id`` and stamped within
    [now - ``max_age_s``, now + ``max_future_s``] (s, wall clock: the ``stamp`` of the envelope)."""

    robot_id: str
    max_age_s: float = 1.0
    max_future_s: float = 0.5

    @staticmethod
    def from_config(cfg) -> "CommandPolicy":
        """From a :class:`robot.config.Config` (``robot.id`` and the ``commands`` section)."""
        return CommandPolicy(cfg.robot.id, cfg.commands.max_age_s, cfg.commands.max_future_s)


#: The reasons :func:`check_envelope` refuses a command for (its body may still be valid).
ENVELOPE_REASONS = frozenset({"wrong_robot", "stale", "future"})


def check_envelope(msg: Any, policy: CommandPolicy, now: float) -> None:
    """Refuse (:class:`CommandError` ``wrong_robot`` / ``stale`` / ``future``) a decoded command
    whose envelope names another robot or whose ``stamp`` is outside the policy's window around
    ``now`` (s, the same wall clock as the stamp, ``time.time()``)."""
    rid = getattr(msg, "robot_id", None)
    if rid != policy.robot_id:
        raise CommandError("wrong_robot", f"addressed to {str(rid)[:40]!r}, this robot is {policy.robot_id!r}")
    stamp = getattr(msg, "stamp", None)
    if isinstance(stamp, bool) or not isinstance(stamp, (int, float)) or not math.isfinite(stamp):
        raise CommandError("bad_type", f"stamp must be a finite number, got {stamp!r}")
    age = now - float(stamp)
    if age > policy.max_age_s:
        raise CommandError("stale", f"stamped {age:.3f} s ago (max_age_s {policy.max_age_s:g})")
    if -age > policy.max_future_s:
        raise CommandError("future", f"stamped {-age:.3f} s ahead of this robot's clock (max_future_s {policy.max_future_s:g})")


def decode_command(topic: str, payload: bytes, policy: CommandPolicy, now: float) -> Any:
    """Bytes that arrived on ``intentbot/<id>/<topic>`` (``cmd/twist``, ``cmd/lifecycle``,
    ``cmd/estop``) to their decoded wire message, schema and envelope checked (see
    :func:`check_envelope`). Raises :class:`CommandError` and nothing else; the caller then
    validates the body (:func:`validate_twist`, :func:`validate_lifecycle`)."""
    schema = COMMAND_SCHEMAS.get(topic)
    if schema is None:
        raise CommandError("unknown_topic", f"no command on {topic[:60]!r}")
    msg = _wire_decode(schema, payload)
    check_envelope(msg, policy, now)
    return msg


def parse_json_object(payload: bytes) -> dict:
    """The JSON object in ``payload`` (bytes). Raises :class:`CommandError` for anything else.
    The fallback decoder when :mod:`robot.wire` has no schema for a command."""
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise CommandError("bad_type", f"payload must be bytes, got {type(payload).__name__}")
    if len(payload) > MAX_COMMAND_BYTES:
        raise CommandError("too_large", f"{len(payload)} bytes > {MAX_COMMAND_BYTES}")
    try:
        obj = json.loads(bytes(payload).decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise CommandError("not_json", str(exc)[:80]) from None
    if not isinstance(obj, dict):
        raise CommandError("not_object", f"expected a JSON object, got {type(obj).__name__}")
    return obj


def decode_twist_payload(payload: bytes, limits: Limits) -> TeleopCommand:
    """Bytes from ``cmd/twist`` to a validated :class:`TeleopCommand`, schema and body only: the
    envelope (addressee, stamp) is :func:`decode_command`'s, which everything that executes
    commands goes through. The wire schema is checked by :mod:`robot.wire` when it defines
    ``twist_cmd``; its error becomes a :class:`CommandError` with the same reason."""
    decoded = _wire_decode("twist_cmd", payload)
    return validate_twist(decoded, limits)


def _wire_decode(schema: str, payload: bytes) -> Any:
    if isinstance(payload, (bytes, bytearray, memoryview)) and len(payload) > MAX_COMMAND_BYTES:
        raise CommandError("too_large", f"{len(payload)} bytes > {MAX_COMMAND_BYTES}")
    try:
        from robot import wire
    except ImportError:  # the wire module is optional for this layer; plain JSON then
        return parse_json_object(payload)
    decoder = getattr(wire, "decode", None)
    if decoder is None:
        return parse_json_object(payload)
    try:
        return decoder(schema, bytes(payload)) if _takes_schema(decoder) else decoder(bytes(payload))
    except getattr(wire, "WireError", ValueError) as exc:
        raise CommandError(getattr(exc, "reason", "bad_value"), str(exc)[:120]) from None


def _takes_schema(fn: Callable) -> bool:
    import inspect

    try:
        return len(inspect.signature(fn).parameters) >= 2
    except (TypeError, ValueError):
        return False


# --- the arbiter ---------------------------------------------------------------------------------

class Mode(str, enum.Enum):
    STOP = "stop"
    TELEOP = "teleop"
    WATCH = "watch"


@dataclass(frozen=True)
class Decision:
    """What the base does this tick: ``mode``, the body ``twist`` (robot frame) and why."""

    mode: Mode
    twist: Twist
    reason: str


STOP = Twist(0.0, 0.0, 0.0)


def watch_twist(bearing: float, limits: Limits) -> Twist:
    """Turn in place toward a target at ``bearing`` (rad, + left of the optical axis / robot +x):
    proportional, clipped to ``watch_max_angular``, zero inside the dead band."""
    if not math.isfinite(bearing) or abs(bearing) < limits.watch_deadband:
        return STOP
    wz = max(-limits.watch_max_angular, min(limits.watch_max_angular, limits.watch_gain * bearing))
    return Twist(0.0, 0.0, wz)


class BaseArbiter:
    """Chooses teleop > watch > stop each tick (see the module docstring). Thread-safe: the
    zenoh callbacks feed it, the control loop asks :meth:`decide`. ``clock()`` returns s."""

    def __init__(self, limits: Limits | None = None, clock: Callable[[], float] | None = None):
        self.limits = limits or Limits()
        self._clock = clock or time.monotonic
        self._lock = threading.Lock()
        self.counters: dict[str, int] = {}
        self.reset()

    def reset(self) -> None:
        """Forget every command and latch (called on every activation: a stale command must never
        make the robot jump)."""
        with self._lock:
            self._teleop: TeleopCommand | None = None
            self._teleop_until = -math.inf
            self._bearing: float | None = None
            self._bearing_at = -math.inf
            self._inference_at = -math.inf
            self._watch: Twist | None = None
            self._watch_reason = ""
            self._watch_at = -math.inf
            self._estopped = False
            self._last_mode: Mode | None = None

    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def on_teleop(self, cmd: TeleopCommand) -> None:
        """A validated teleop command, received now."""
        with self._lock:
            self._teleop = cmd
            self._teleop_until = self._clock() + cmd.ttl_s
            self._count("teleop")

    def on_teleop_payload(self, payload: bytes, policy: CommandPolicy, now: float) -> TeleopCommand | None:
        """Decode, check the envelope against ``policy`` at wall-clock ``now`` (s), validate and
        apply raw ``cmd/twist`` bytes; a bad one is counted (``rejected_<reason>``) and dropped,
        never raised."""
        try:
            cmd = validate_twist(decode_command("cmd/twist", payload, policy, now), self.limits)
        except CommandError as exc:
            with self._lock:
                self._count(f"rejected_{exc.reason}")
            return None
        self.on_teleop(cmd)
        return cmd

    def on_performer_bearing(self, bearing: float | None) -> None:
        """The performer's bearing (rad, robot frame, + left) from the latest track message;
        None when the track message came but the performer is not in it."""
        with self._lock:
            now = self._clock()
            if bearing is not None and math.isfinite(bearing):
                self._bearing, self._bearing_at = float(bearing), now
            self._count("tracks")

    def on_watch_command(self, twist: Twist, mode: str = "watch") -> bool:
        """The watching controller's command for now (robot frame, m/s and rad/s; ``mode``: its
        rule, e.g. "watch", "reacquire", "look_around", "sweep"). Clamped to the watch limits; a non-finite one
        is counted (``rejected_watch``) and dropped. Returns whether it was taken."""
        vals = (getattr(twist, "vx", None), getattr(twist, "vy", None), getattr(twist, "wz", None))
        ok = all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals)
        with self._lock:
            if not ok:
                self._count("rejected_watch")
                return False
            vx, vy, wz = (float(v) for v in vals)
            lin, lim = math.hypot(vx, vy), min(self.limits.watch_max_linear, self.limits.max_linear)
            if lin > lim:
                vx, vy = vx * lim / lin, vy * lim / lin
            wz = max(-self.limits.watch_max_angular, min(self.limits.watch_max_angular, wz))
            self._watch, self._watch_reason, self._watch_at = Twist(vx, vy, wz), str(mode), self._clock()
            self._count("watch_commands")
            return True

    def on_intention(self) -> None:
        """An intention message arrived (the inference is alive)."""
        with self._lock:
            self._inference_at = self._clock()
            self._count("intentions")

    def estop(self) -> None:
        """Latch a stop until :meth:`reset`."""
        with self._lock:
            self._estopped = True
            self._count("estop")

    @property
    def estopped(self) -> bool:
        return self._estopped

    def decide(self) -> Decision:
        """This tick's decision."""
        with self._lock:
            now = self._clock()
            if self._estopped:
                d = Decision(Mode.STOP, STOP, "estop")
            elif self._teleop is not None and now < self._teleop_until:
                d = Decision(Mode.TELEOP, self._teleop.twist, "teleop")
            else:
                stale = self.limits.stale_after_s
                track_fresh = self._bearing is not None and now - self._bearing_at <= stale
                inference_fresh = now - self._inference_at <= stale
                watch_fresh = self._watch is not None and now - self._watch_at <= stale
                if watch_fresh and inference_fresh:
                    d = Decision(Mode.WATCH, self._watch, f"watching: {self._watch_reason}")
                elif track_fresh and inference_fresh:
                    d = Decision(Mode.WATCH, watch_twist(self._bearing, self.limits), "watching the performer")
                elif not inference_fresh:
                    d = Decision(Mode.STOP, STOP, "inference stale" if self._inference_at > -math.inf else "no inference yet")
                else:
                    d = Decision(Mode.STOP, STOP, "performer track stale")
            self._last_mode = d.mode
            return d
