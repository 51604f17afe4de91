"""What the base does about each fault, as data: resume, recover by itself (bounded), or latch.

:data:`FAULT_POLICY` has one row per fault the driver or the daemon can see: the events the driver
reports (a node's heartbeat lost, a CAN send failure or bus-off, a node leaving closed loop), the
stale inputs (a setpoint the caller stopped refreshing, teleop commands and intentions gone stale)
and every ODrive 0.6 ``ODriveError`` bit (:data:`drivers.odrive.protocol.ERROR_BITS`, the names of
the firmware's axis error / active errors / disarm reason). ``docs/deploy.md`` ("Fault policy")
shows the same table, checked by the tests against :func:`policy_table_markdown`.

Reactions (every one zeroes the wheels first):

* :attr:`Reaction.RESUME`: the wheels stay at zero while the input is stale and move again with the
  next fresh one; the axes stay armed, nothing is cleared, no recovery is counted.
* :attr:`Reaction.RECOVER`: the daemon's supervisor clears the errors and re-arms by itself, with
  back-off; at most ``motors.max_recoveries`` such recoveries in any ``motors.recovery_window_s``
  (a successful re-arm does not give one back), then it latches.
* :attr:`Reaction.LATCH`: the base leaves ACTIVE, health says FAULT with the reason, the node's
  errors stay as the firmware latched them; only an operator's ``activate`` clears and re-arms.

An error bit without a row (a newer firmware's) latches: the safe default.
:class:`RecoveryPolicy` is the daemon supervisor's decision logic on these rows (pure: the caller
passes the time), :class:`RecoveryBudget` its sliding window. Times in s.
"""
from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass
from typing import Iterable

from drivers.odrive.protocol import ERROR_BITS, error_names


class Reaction(str, enum.Enum):
    RESUME = "resume"
    RECOVER = "recover"
    LATCH = "latch"


_SEVERITY = {Reaction.RESUME: 0, Reaction.RECOVER: 1, Reaction.LATCH: 2}

# Fault kinds that are not error bits (what FaultEvent.kind says).
HEARTBEAT_LOST = "heartbeat_lost"
CAN_SEND_FAILURE = "can_send_failure"
LEFT_CLOSED_LOOP = "left_closed_loop"
INTERNAL_ERROR = "internal_error"
WHEEL_STALLED = "wheel_stalled"
SETPOINT_EXPIRED = "setpoint_expired"
STALE_INPUT = "stale_input"
AXIS_ERROR = "axis_error"  # the bits decide, row by row


@dataclass(frozen=True)
class Rule:
    """One row of the policy: ``fault`` (an event kind above or an ODriveError bit name), its
    ``category``, the ``reaction`` and why."""

    fault: str
    category: str
    reaction: Reaction
    why: str


_R, _L, _S = Reaction.RECOVER, Reaction.LATCH, Reaction.RESUME

EVENT_RULES: tuple[Rule, ...] = (
    Rule(SETPOINT_EXPIRED, "stale input", _S, "the caller stopped refreshing: zero until the next setpoint"),
    Rule(STALE_INPUT, "stale input", _S, "teleop command or intentions too old: the arbiter stops the base"),
    Rule(HEARTBEAT_LOST, "link", _R, "a node silent for the miss periods: the link, not the motor"),
    Rule(CAN_SEND_FAILURE, "link", _R, "a send failed (TX buffer full, bus-off): the kernel restarts the bus"),
    Rule(LEFT_CLOSED_LOOP, "unknown", _L, "a node left closed loop without an error: cause unknown"),
    Rule(INTERNAL_ERROR, "unknown", _L, "the driver's control tick raised: a bug, not the hardware"),
    Rule(WHEEL_STALLED, "motor", _L, "a wheel commanded to turn stood still: blocked, pinned against something or someone, or its encoder stopped"),
)

# Per ODriveError bit name: (category, reaction, why). Only the watchdog is the link's fault.
_BIT_RULES: dict[str, tuple[str, Reaction, str]] = {
    "INITIALIZING": ("system", _L, "the node restarted or is reconfiguring while armed"),
    "SYSTEM_LEVEL": ("system", _L, "firmware system-level error"),
    "TIMING_ERROR": ("system", _L, "the firmware missed its control deadline"),
    "MISSING_ESTIMATE": ("encoder", _L, "no position/velocity estimate (encoder lost or uncalibrated)"),
    "BAD_CONFIG": ("system", _L, "the node's configuration is invalid"),
    "DRV_FAULT": ("driver", _L, "the gate driver (DRV) reported a fault"),
    "MISSING_INPUT": ("system", _L, "the input the controller needs is missing"),
    "DC_BUS_OVER_VOLTAGE": ("power", _L, "supply above its limit (regeneration, brake resistor)"),
    "DC_BUS_UNDER_VOLTAGE": ("power", _L, "supply below its limit (battery, wiring)"),
    "DC_BUS_OVER_CURRENT": ("motor", _L, "bus current above its limit (stalled or shorted motor)"),
    "DC_BUS_OVER_REGEN_CURRENT": ("brake", _L, "too much current fed back into the supply"),
    "CURRENT_LIMIT_VIOLATION": ("motor", _L, "phase current above the motor's limit"),
    "MOTOR_OVER_TEMP": ("thermal", _L, "motor too hot"),
    "INVERTER_OVER_TEMP": ("thermal", _L, "inverter too hot"),
    "VELOCITY_LIMIT_VIOLATION": ("motor", _L, "velocity above the limit"),
    "POSITION_LIMIT_VIOLATION": ("motor", _L, "position outside the limits"),
    "WATCHDOG_TIMER_EXPIRED": ("link", _R, "no frame within the axis watchdog timeout: the setpoint stream stopped"),
    "ESTOP_REQUESTED": ("estop", _L, "an Estop frame or input: a person or a tool asked for a stop"),
    "SPINOUT_DETECTED": ("motor", _L, "mechanical and electrical power disagree (slipping encoder, spin-out)"),
    "BRAKE_RESISTOR_DISARMED": ("brake", _L, "the brake resistor is disarmed"),
    "THERMISTOR_DISCONNECTED": ("thermal", _L, "a thermistor is disconnected"),
    "CALIBRATION_ERROR": ("motor", _L, "a calibration failed (motor or encoder)"),
}

BIT_RULES: tuple[Rule, ...] = tuple(Rule(name, *_BIT_RULES[name]) for name in ERROR_BITS.values())

FAULT_POLICY: tuple[Rule, ...] = EVENT_RULES + BIT_RULES

_BY_FAULT = {r.fault: r for r in FAULT_POLICY}
_BIT_OF = {name: bit for bit, name in ERROR_BITS.items()}
UNKNOWN_BIT_REACTION = Reaction.LATCH


def worst(reactions: Iterable[Reaction]) -> Reaction:
    """The most severe reaction (RESUME when there is none)."""
    return max(reactions, key=_SEVERITY.__getitem__, default=Reaction.RESUME)


def reaction_for_bits(bits: int) -> Reaction:
    """The reaction to a node reporting ``bits`` (ODriveError; 0 = nothing: RESUME). An unknown bit
    latches."""
    bits = int(bits)
    if not bits:
        return Reaction.RESUME
    out = []
    for bit, name in ERROR_BITS.items():
        if bits & bit:
            out.append(_BY_FAULT[name].reaction)
    if bits & ~sum(ERROR_BITS):
        out.append(UNKNOWN_BIT_REACTION)
    return worst(out)


def latched_bits(bits: int) -> int:
    """The bits of ``bits`` that latch (unknown bits included)."""
    bits = int(bits)
    keep = bits & ~sum(ERROR_BITS)
    for bit, name in ERROR_BITS.items():
        if bits & bit and _BY_FAULT[name].reaction is Reaction.LATCH:
            keep |= bit
    return keep


@dataclass(frozen=True)
class FaultEvent:
    """A fault the driver saw: ``kind`` (a kind above), the node (None for the whole bus), the
    ODriveError ``bits`` of an axis error, and a text for people."""

    kind: str
    node_id: int | None = None
    bits: int = 0
    text: str = ""

    @property
    def reaction(self) -> Reaction:
        if self.kind == AXIS_ERROR:
            return reaction_for_bits(self.bits)
        rule = _BY_FAULT.get(self.kind)
        return rule.reaction if rule is not None else Reaction.LATCH

    def describe(self) -> str:
        return f"node {self.node_id}: {self.text}" if self.node_id is not None else self.text


def reaction_for_events(events: Iterable[FaultEvent]) -> Reaction:
    """The reaction to everything seen in one fault episode: the worst of its events."""
    return worst(e.reaction for e in events)


def describe_bits(bits: int) -> str:
    return ",".join(error_names(bits)) or "no error"


class RecoveryBudget:
    """At most ``max_recoveries`` automatic recoveries in any ``window_s`` s (a sliding window on
    the caller's clock). A recovery is spent when it starts, whether or not the re-arm succeeds;
    only :meth:`reset` (an operator's activation) gives them back."""

    def __init__(self, max_recoveries: int, window_s: float):
        if max_recoveries < 0 or not window_s > 0:
            raise ValueError("max_recoveries must be >= 0 and window_s > 0")
        self.max_recoveries = int(max_recoveries)
        self.window_s = float(window_s)
        self._spent: deque[float] = deque()

    def _expire(self, now: float) -> None:
        while self._spent and now - self._spent[0] >= self.window_s:
            self._spent.popleft()

    def used(self, now: float) -> int:
        """Recoveries spent in the window ending at ``now``."""
        self._expire(now)
        return len(self._spent)

    def try_spend(self, now: float) -> bool:
        """Spend one recovery at ``now``; False (nothing spent) when the window is full."""
        self._expire(now)
        if len(self._spent) >= self.max_recoveries:
            return False
        self._spent.append(now)
        return True

    def reset(self) -> None:
        self._spent.clear()


@dataclass(frozen=True)
class Verdict:
    """What to do about a fault episode: LATCH or RECOVER, and the reason for people."""

    reaction: Reaction
    reason: str


class RecoveryPolicy:
    """The supervisor's decisions, pure (times in s on the caller's clock): :meth:`on_fault` when
    the driver enters safe stop, :meth:`on_node_errors` with what the nodes answer to Get_Error
    before anything is cleared, :meth:`reset` on an operator's activation."""

    def __init__(self, max_recoveries: int, window_s: float):
        self.budget = RecoveryBudget(max_recoveries, window_s)

    def on_fault(self, events: Iterable[FaultEvent], now: float) -> Verdict:
        """A new episode (the driver's fault events since its last arm) at ``now``: LATCH if any
        event latches or the recovery budget is spent, else RECOVER (one recovery spent)."""
        events = list(events)
        latching = [e.describe() for e in events if e.reaction is Reaction.LATCH]
        if latching:
            return Verdict(Reaction.LATCH, "; ".join(latching))
        text = "; ".join(e.describe() for e in events) or "safe stop"
        if not self.budget.try_spend(now):
            return Verdict(Reaction.LATCH, f"{text} (already {self.budget.max_recoveries} automatic recoveries "
                                           f"within {self.budget.window_s:g} s)")
        return Verdict(Reaction.RECOVER, text)

    def on_node_errors(self, errors: dict[int, int]) -> Verdict | None:
        """``errors``: node -> active errors | disarm reason (Get_Error). LATCH if any node holds
        a latching bit (then nothing may be cleared), else None."""
        latched = {n: latched_bits(b) for n, b in errors.items()}
        latched = {n: b for n, b in sorted(latched.items()) if b}
        if not latched:
            return None
        return Verdict(Reaction.LATCH, "; ".join(f"node {n}: axis error {describe_bits(b)}" for n, b in latched.items()))

    def reset(self) -> None:
        self.budget.reset()


_REACTION_TEXT = {
    Reaction.RESUME: "resume: zero while stale, moves again with fresh input",
    Reaction.RECOVER: "recover: clear errors and re-arm, bounded",
    Reaction.LATCH: "latch: until an operator activates",
}


def policy_table_markdown() -> str:
    """The policy as the Markdown table of ``docs/deploy.md``."""
    rows = ["| fault | category | reaction | why |", "| --- | --- | --- | --- |"]
    for r in FAULT_POLICY:
        name = f"`{r.fault}` (0x{_BIT_OF[r.fault]:x})" if r.fault in _BIT_OF else f"`{r.fault}`"
        rows.append(f"| {name} | {r.category} | {_REACTION_TEXT[r.reaction]} | {r.why} |")
    rows.append(f"| any other error bit | unknown | {_REACTION_TEXT[UNKNOWN_BIT_REACTION]} | the safe default |")
    return "\n".join(rows)
