"""ODrive 0.6 wheel motors over CANSimple: :class:`robot.hal.WheelMotors` on any python-can bus.

Two threads per driver, started at construction (the *configured* state: telemetry is read,
nothing is commanded):

* the receive thread decodes every frame (:mod:`drivers.odrive.protocol`); a bad frame is a
  counted drop (``counters["drop_<reason>"]``), never an exception out of the thread;
* the control thread wakes on absolute deadlines (``t0 + k * period``, so sleep errors do not
  accumulate) and calls :meth:`ODriveWheelMotors.tick` with the clock's time: one control cycle,
  in the manner of moteus's ``cycle()``. ``threaded=False`` starts neither thread: the caller
  calls ``tick(now)`` itself (a manual clock in tests), and each tick first reads the frames
  waiting on the bus.

A tick checks the heartbeats against ``now`` and, while arming or armed, sends one batch: every
wheel's Set_Input_Vel, once.

Setpoint expiry: a setpoint older than ``setpoint_timeout_s`` (its age on ``clock`` since
:meth:`~ODriveWheelMotors.set_wheel_velocities`) is replaced by zero on the bus until the next
one arrives (counter ``setpoints_expired``, once per expiry; ``expired_ticks`` per tick). A caller
must refresh every tick, even an unchanged value: a hung control loop then stops the wheels
instead of the driver feeding the ODrive watchdog with the last speed forever.

Safe stop: while any node is missing (no heartbeat for ``miss_periods`` periods), reports an axis
error, drops out of closed loop, or a send fails, every wheel is commanded to zero (the healthy
nodes keep their watchdog fed, at zero) until :meth:`ODriveWheelMotors.arm` is called again. Each
fault is logged, counted, recorded in :attr:`~ODriveWheelMotors.fault_events` (what
:mod:`drivers.odrive.faults` decides on) and the first one passed to ``on_fault(node_id, reason)``.

Units: wheel velocities in rev/s, positions in rev, times in s on ``clock``: the monotonic clock
on hardware; in an in-process simulation the world's clock, the one the simulated nodes' firmware
runs on, so a simulation slower than real time is not read as missing heartbeats. A wheel's sign
(``directions``) maps the kinematic drive direction to the motor's positive direction.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, replace
from typing import Callable, Sequence

import can

from drivers.odrive import faults as f
from drivers.odrive import protocol as p
from drivers.odrive.faults import FaultEvent
from drivers.odrive.protocol import AxisState, ControlMode, InputMode
from robot.hal import ArmError, MonotonicClock, MotorHealth, MotorState, NotArmedError, SetpointError

log = logging.getLogger(__name__)

_INPUT_MODES = {"passthrough": InputMode.PASSTHROUGH, "vel_ramp": InputMode.VEL_RAMP}


@dataclass(frozen=True)
class NodeInfo:
    """What :func:`scan` learnt about one node: its last heartbeat and, if it answered, Get_Error."""

    heartbeat: p.Heartbeat
    error: p.ErrorStatus | None = None

    def to_dict(self) -> dict:
        hb = self.heartbeat
        out = {"node_id": hb.node_id, "axis_state": hb.axis_state, "axis_state_name": _state_name(hb.axis_state),
               "axis_error": hb.axis_error, "axis_error_names": p.error_names(hb.axis_error),
               "procedure_result": hb.procedure_result}
        bits = hb.axis_error
        if self.error is not None:
            out.update(error_status_dict(self.error))
            bits |= self.error.active_errors | self.error.disarm_reason
        # what the daemon would do about these errors (drivers/odrive/faults.py); None: no error
        out["fault_reaction"] = f.reaction_for_bits(bits).value if bits else None
        return out


def _state_name(state: int) -> str:
    try:
        return AxisState(state).name
    except ValueError:
        return f"UNKNOWN_{state}"


def error_status_dict(err: p.ErrorStatus) -> dict:
    """Get_Error as a JSON-able dict with the error names."""
    return {"active_errors": err.active_errors, "active_error_names": p.error_names(err.active_errors),
            "disarm_reason": err.disarm_reason, "disarm_reason_names": p.error_names(err.disarm_reason)}


class ODriveWheelMotors:
    """The base's wheel motors, one ODrive axis per wheel, in kinematics order."""

    def __init__(self, bus: can.BusABC, node_ids: Sequence[int], *, directions: Sequence[int] | None = None,
                 control_rate_hz: float = 100.0, heartbeat_period_s: float = 0.1, miss_periods: int = 3,
                 input_mode: str = "vel_ramp", clock=None, max_wheel_speed: float = float("inf"),
                 arm_timeout_s: float = 2.0, on_fault: Callable[[int | None, str], None] | None = None,
                 realtime_priority: int | None = None, setpoint_timeout_s: float = 0.1, threaded: bool = True,
                 stall_s: float = 0.5, stall_command: float = 0.5, stall_speed: float = 0.1,
                 ramp_rate: float = float("inf")):
        ids = [int(n) for n in node_ids]
        if not ids or len(set(ids)) != len(ids) or not all(0 <= n <= p.MAX_NODE_ID for n in ids):
            raise ValueError(f"node ids must be distinct, in 0..{p.MAX_NODE_ID}, got {list(node_ids)}")
        dirs = [1] * len(ids) if directions is None else [int(d) for d in directions]
        if len(dirs) != len(ids) or any(d not in (1, -1) for d in dirs):
            raise ValueError(f"directions must be +1/-1, one per node, got {directions}")
        if input_mode not in _INPUT_MODES:
            raise ValueError(f"input_mode must be one of {sorted(_INPUT_MODES)}, got {input_mode!r}")
        if not control_rate_hz > 0 or not heartbeat_period_s > 0 or miss_periods < 1:
            raise ValueError("control rate, heartbeat period and miss periods must be positive")
        if not setpoint_timeout_s > 0:
            raise ValueError(f"setpoint_timeout_s must be > 0, got {setpoint_timeout_s}")
        if not (math.isfinite(stall_s) and stall_s >= 0 and 0 <= stall_speed < stall_command):
            raise ValueError(f"stall_s must be >= 0 and 0 <= stall_speed < stall_command, got {stall_s}, {stall_speed}, {stall_command}")
        self.bus = bus
        self.node_ids = ids
        self.directions = dirs
        self.period = 1.0 / control_rate_hz
        self.heartbeat_period_s = heartbeat_period_s
        self.miss_periods = miss_periods
        self.input_mode = _INPUT_MODES[input_mode]
        self.clock = clock or MonotonicClock()
        self.max_wheel_speed = float(max_wheel_speed)
        self.arm_timeout_s = arm_timeout_s
        self.on_fault = on_fault
        self.realtime_priority = realtime_priority
        self.setpoint_timeout_s = float(setpoint_timeout_s)
        self.threaded = bool(threaded)
        #: The stall check (0 s: off): a wheel sent at least ``stall_command`` rev/s that turns
        #: slower than ``stall_speed`` rev/s that way (its encoder estimate, younger than
        #: ``stall_s``) for ``stall_s`` s, plus the time the node's ramp (``ramp_rate``, rev/s^2,
        #: the firmware's vel_ramp_rate in vel_ramp mode; inf: none) needs from where the wheel
        #: was to the setpoint (a reversal), is a fault that latches.
        self.stall_s, self.stall_command, self.stall_speed = float(stall_s), float(stall_command), float(stall_speed)
        if not ramp_rate > 0:
            raise ValueError(f"ramp_rate must be > 0 (inf: no ramp), got {ramp_rate}")
        self.ramp_rate = float(ramp_rate)

        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._index = {n: i for i, n in enumerate(ids)}
        self._states = [MotorState(node_id=n) for n in ids]
        self._heartbeats = [0] * len(ids)  # heartbeats received per node
        self._errors: dict[int, tuple[float, p.ErrorStatus]] = {}
        self._setpoints = [0.0] * len(ids)
        #: Per wheel, while it looks stalled: (s on clock since when, its velocity then, rev/s).
        self._stalled_since: list[tuple[float, float] | None] = [None] * len(ids)
        self._setpoint_stamp = self.clock.now()  # s on clock, when the setpoints were last given
        self._expired = False  # the setpoints are older than setpoint_timeout_s: zero on the bus
        self._phase = "configured"  # configured | arming | armed
        self._fault: str | None = None
        self._events: list[FaultEvent] = []  # every distinct fault since the last arm
        self._counters: dict[str, int] = {"sent": 0, "send_failures": 0, "received": 0, "ticks": 0,
                                          "tick_overruns": 0, "safe_stop_ticks": 0, "faults": 0, "clamped": 0,
                                          "setpoints_expired": 0, "expired_ticks": 0}
        self._stop = threading.Event()
        self._rx_thread = threading.Thread(target=self._rx_loop, name="odrive-rx", daemon=True)
        self._ctl_thread = threading.Thread(target=self._control_loop, name="odrive-control", daemon=True)
        if self.threaded:
            self._rx_thread.start()
            self._ctl_thread.start()

    @classmethod
    def from_config(cls, cfg, bus: can.BusABC, **overrides) -> "ODriveWheelMotors":
        """From a :class:`robot.config.Config` (``[motors]`` and ``base.max_wheel_speed``)."""
        m = cfg.motors
        kwargs = dict(directions=m.direction, control_rate_hz=m.control_rate_hz,
                      heartbeat_period_s=m.heartbeat_period_s, miss_periods=m.heartbeat_miss_periods,
                      input_mode=m.input_mode, max_wheel_speed=cfg.base.max_wheel_speed,
                      arm_timeout_s=m.arm_timeout_s, setpoint_timeout_s=m.setpoint_timeout_s,
                      realtime_priority=getattr(m, "realtime_priority", 0) or None,
                      stall_s=m.stall_s, stall_command=m.stall_command, stall_speed=m.stall_speed,
                      ramp_rate=m.vel_ramp_rate if m.input_mode == "vel_ramp" else float("inf"))
        kwargs.update(overrides)
        return cls(bus, m.node_ids, **kwargs)

    # --- WheelMotors --------------------------------------------------------------------------

    @property
    def wheel_count(self) -> int:
        return len(self.node_ids)

    @property
    def armed(self) -> bool:
        return self._phase == "armed"

    @property
    def fault(self) -> str | None:
        """Why the driver is in safe stop (None when it is not)."""
        return self._fault

    @property
    def fault_events(self) -> tuple[FaultEvent, ...]:
        """Every distinct fault seen since the last :meth:`arm` (the first is :attr:`fault`)."""
        with self._lock:
            return tuple(self._events)

    @property
    def setpoint_stamp(self) -> float:
        """When the setpoints were last given (s on ``clock``)."""
        return self._setpoint_stamp

    @property
    def counters(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counters)

    def arm(self, timeout: float | None = None) -> None:
        """Zero the setpoints, set velocity control, request closed loop on every node and wait
        until each one's heartbeat confirms it. Raises :class:`ArmError` (and disarms) if a node
        does not confirm within ``timeout`` s, or confirms an error instead."""
        timeout = self.arm_timeout_s if timeout is None else timeout
        with self._lock:
            self._setpoints = [0.0] * len(self.node_ids)
            self._fault = None
            self._events = []
            self._phase = "arming"  # the control thread sends zeros from now on: the watchdog is fed
            hb0 = list(self._heartbeats)
        t_req = self.clock.now()
        try:
            for n in self.node_ids:
                self._send(p.encode_set_controller_mode(n, ControlMode.VELOCITY, self.input_mode))
                self._send(p.encode_set_input_vel(n, 0.0))
                self._send(p.encode_set_axis_state(n, AxisState.CLOSED_LOOP_CONTROL))
        except can.CanError as exc:
            self.disarm()
            raise ArmError(f"cannot send the arming frames: {exc}") from exc
        deadline = t_req + timeout
        # A clock that stops (a simulation that stopped stepping) must not hold arm() forever:
        # give up once it has not advanced for ``timeout`` wall seconds.
        last_now, last_moved = t_req, time.monotonic()
        while True:
            pending, refused = [], []
            with self._lock:
                for i, s in enumerate(self._states):
                    fresh = s.heartbeat_stamp == s.heartbeat_stamp and s.heartbeat_stamp > t_req
                    if fresh and s.axis_state == AxisState.CLOSED_LOOP_CONTROL and not s.axis_error:
                        continue
                    pending.append(s)
                    # 0.6 refuses closed loop while an error is latched: no point in waiting for it.
                    # Not on the first heartbeat after the request: it may have left the node before
                    # the node acted on Clear_Errors and the request (in flight, or queued here).
                    second = self._heartbeats[i] - hb0[i] >= 2
                    if fresh and second and s.axis_error and s.axis_state != AxisState.CLOSED_LOOP_CONTROL:
                        refused.append(s)
                if not pending and self._fault is None:
                    self._phase = "armed"
                    # the caller's first setpoint is due within the timeout from now, not from the request
                    self._setpoint_stamp, self._expired = self.clock.now(), False
                    break
            now = self.clock.now()
            if now != last_now:
                last_now, last_moved = now, time.monotonic()
            elif time.monotonic() - last_moved > timeout:
                self.disarm()
                raise ArmError(f"the driver's clock stood still for {timeout:.2f} s while arming")
            if refused or now > deadline:
                self.disarm()
                why = "; ".join(self._describe(s) for s in (refused or pending)) or f"fault {self._fault}"
                raise ArmError(f"ODrive node(s) did not confirm closed loop within {timeout:.2f} s: {why}")
            time.sleep(0.005)
        log.info("armed nodes %s", self.node_ids)

    def _describe(self, s: MotorState) -> str:
        if s.heartbeat_stamp != s.heartbeat_stamp:
            return f"node {s.node_id}: no heartbeat"
        names = ",".join(p.error_names(s.axis_error)) or "no error"
        hint = " (clear_errors first)" if s.axis_error else ""
        return f"node {s.node_id}: state {_state_name(s.axis_state)}, {names}{hint}"

    def disarm(self) -> None:
        """Zero every wheel, then put every axis to IDLE. Safe to call at any time, repeatedly;
        send failures are counted, not raised."""
        with self._lock:
            self._phase = "configured"
            self._setpoints = [0.0] * len(self.node_ids)
        for n in self.node_ids:
            self._try_send(p.encode_set_input_vel(n, 0.0))
        for n in self.node_ids:
            self._try_send(p.encode_set_axis_state(n, AxisState.IDLE))

    def set_wheel_velocities(self, velocities: Sequence[float]) -> None:
        """Every wheel's velocity (rev/s, kinematic drive direction), sent on every tick until it is
        ``setpoint_timeout_s`` old, then zero: call it every control tick. Clamped to
        ``max_wheel_speed``; :class:`SetpointError` for a wrong count or a non-finite value
        (nothing changes then), :class:`NotArmedError` when not armed."""
        try:
            values = [float(v) for v in velocities]
        except (TypeError, ValueError) as exc:
            raise SetpointError(f"wheel velocities must be numbers: {exc}") from None
        if len(values) != len(self.node_ids):
            raise SetpointError(f"expected {len(self.node_ids)} wheel velocities, got {len(values)}")
        if not all(math.isfinite(v) for v in values):
            raise SetpointError(f"wheel velocities must be finite, got {values}")
        limit = self.max_wheel_speed
        clamped = [max(-limit, min(limit, v)) for v in values]
        with self._lock:
            if self._phase != "armed":
                raise NotArmedError("the wheel motors are not armed")
            if clamped != values:
                self._counters["clamped"] += 1
            self._setpoints = clamped
            self._setpoint_stamp, self._expired = self.clock.now(), False

    def states(self) -> list[MotorState]:
        with self._lock:
            live = self._fault is None and not self._expired
            return [replace(s, commanded_velocity=self._setpoints[i] if live else 0.0)
                    for i, s in enumerate(self._states)]

    def estop(self) -> None:
        """Estop every node (they disarm and latch ESTOP_REQUESTED); the driver leaves armed."""
        with self._lock:
            self._phase = "configured"
            self._setpoints = [0.0] * len(self.node_ids)
        for n in self.node_ids:
            self._try_send(p.encode_estop(n))

    def clear_errors(self) -> None:
        """Clear latched errors on every node (arm again afterwards)."""
        for n in self.node_ids:
            self._try_send(p.encode_clear_errors(n))

    def request_errors(self, timeout: float = 0.5) -> dict[int, dict]:
        """Ask every node for Get_Error; per answering node the active errors and the disarm
        reason, with names. Nodes that do not answer within ``timeout`` s are left out."""
        t_req = self.clock.now()
        for n in self.node_ids:
            self._try_send(p.encode_request(n, p.Cmd.GET_ERROR))
        deadline = t_req + timeout
        while self.clock.now() < deadline:
            with self._lock:
                got = {n: e for n, (t, e) in self._errors.items() if t >= t_req}
            if len(got) == len(self.node_ids):
                break
            time.sleep(0.005)
        return {n: error_status_dict(e) for n, e in sorted(got.items())}

    def close(self) -> None:
        """Disarm and stop the threads (the bus stays open: its owner shuts it down)."""
        if not self._stop.is_set():
            self.disarm()
            self._stop.set()
            for t in (self._ctl_thread, self._rx_thread):
                if t.is_alive() and t is not threading.current_thread():
                    t.join(timeout=1.0)

    def __enter__(self) -> "ODriveWheelMotors":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- sending ------------------------------------------------------------------------------

    def _send(self, msg: can.Message) -> None:
        with self._send_lock:
            self.bus.send(msg, timeout=self.period)
        with self._lock:
            self._counters["sent"] += 1

    def _try_send(self, msg: can.Message) -> bool:
        try:
            self._send(msg)
            return True
        except can.CanError as exc:
            with self._lock:
                self._counters["send_failures"] += 1
            log.warning("CAN send failed (0x%03x): %s", msg.arbitration_id, exc)
            return False

    # --- faults -------------------------------------------------------------------------------

    def _raise_fault(self, event: FaultEvent) -> None:
        """Enter safe stop (caller holds no lock). Each distinct fault is recorded until the next
        arm; the first one is reported (log, ``on_fault``)."""
        with self._lock:
            if self._phase == "configured":
                return
            key = (event.kind, event.node_id, event.bits)
            if any((e.kind, e.node_id, e.bits) == key for e in self._events):
                return
            self._events.append(event)
            first = self._fault is None
            if first:
                self._fault = event.describe()
                self._counters["faults"] += 1
        if first:
            log.warning("safe stop, all wheels to zero: %s", event.describe())
            if self.on_fault is not None:
                try:
                    self.on_fault(event.node_id, event.text)
                except Exception:  # a user's callback must not stop the control loop
                    log.exception("on_fault callback failed")
        else:
            log.warning("also, in safe stop: %s", event.describe())

    # --- control thread -----------------------------------------------------------------------

    def _make_realtime(self) -> None:
        """SCHED_FIFO for the calling driver thread (Linux, needs CAP_SYS_NICE), as ros2_control
        does for its loop: on a loaded machine the OS scheduler, not Python, is the jitter's main
        source. Both driver threads get it, since either may hold the GIL the other waits for."""
        import os

        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(self.realtime_priority)))
            log.info("%s runs SCHED_FIFO priority %d", threading.current_thread().name, self.realtime_priority)
        except (AttributeError, OSError, ValueError) as exc:
            log.warning("cannot give the driver threads real-time priority %s: %s", self.realtime_priority, exc)

    def _control_loop(self) -> None:
        if self.realtime_priority is not None:
            self._make_realtime()
        t0 = time.monotonic()
        k = 0
        while not self._stop.is_set():
            k += 1
            deadline = t0 + k * self.period
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # absolute deadline: a late wake-up does not shift later ticks
            try:
                self.tick(self.clock.now())
            except Exception:  # the loop must survive anything; the fault stops the wheels
                log.exception("control tick failed")
                self._raise_fault(FaultEvent(f.INTERNAL_ERROR, None, 0, "internal error"))
            late = time.monotonic() - (t0 + (k + 1) * self.period)
            if late > 0:
                with self._lock:
                    self._counters["tick_overruns"] += 1
                k += int(late / self.period) + 1  # skip the missed ticks instead of bursting

    def tick(self, now: float | None = None) -> None:
        """One control cycle at ``now`` (s on ``clock``; default ``clock.now()``): read the waiting
        frames (``threaded=False`` only), check every heartbeat's age against ``now``, then, while
        arming or armed, send each wheel's Set_Input_Vel once: the setpoint while it is younger than
        ``setpoint_timeout_s`` and no fault holds, else zero. The driver's own thread calls it at
        the control rate."""
        now = self.clock.now() if now is None else float(now)
        if not self.threaded:
            self._drain()
        self._check_health(now)
        expired_now = None
        with self._lock:
            self._counters["ticks"] += 1
            phase = self._phase
            if phase == "configured":
                return
            if self._fault is not None or phase == "arming":
                if self._fault is not None:
                    self._counters["safe_stop_ticks"] += 1
                setpoints = [0.0] * len(self.node_ids)
            elif now - self._setpoint_stamp > self.setpoint_timeout_s:
                if not self._expired:
                    self._expired = True
                    self._counters["setpoints_expired"] += 1
                    expired_now = now - self._setpoint_stamp
                self._counters["expired_ticks"] += 1
                setpoints = [0.0] * len(self.node_ids)
            else:
                setpoints = list(self._setpoints)
            live = self._fault is None and phase == "armed" and not self._expired
            stalled = self._check_stall(now, setpoints if live else None)
        if stalled is not None:
            i, cmd, since, got = stalled
            how = (f"turned the other way ({got:+.2f} rev/s; motors.direction?)" if got * cmd < 0 and abs(got) >= self.stall_speed
                   else f"turned slower than {self.stall_speed:.2f} rev/s")
            self._raise_fault(FaultEvent(f.WHEEL_STALLED, self.node_ids[i], 0,
                                         f"wheel stalled: sent {cmd:+.2f} rev/s, {how} for {now - since:.2f} s"))
        if expired_now is not None:
            log.warning("setpoints %.3f s old (limit %.3f s): every wheel to zero until the next setpoint",
                        expired_now, self.setpoint_timeout_s)
        failed = False
        for n, d, v in zip(self.node_ids, self.directions, setpoints):
            if not self._try_send(p.encode_set_input_vel(n, d * v)):
                failed = True
        if failed:
            self._raise_fault(FaultEvent(f.CAN_SEND_FAILURE, None, 0, "send failure"))

    def _check_stall(self, now: float, setpoints: list[float] | None) -> tuple[int, float, float, float] | None:
        """The stall check of one tick (caller holds the lock): ``setpoints`` the wheels are sent
        now (None: zero, or not live). The first wheel stalled for ``stall_s`` as (index,
        setpoint, since when, its measured velocity), or None. A wheel that turns the other way
        (a wrong ``motors.direction``) is stalled too: it does not do what it is sent."""
        if not self.stall_s or setpoints is None:
            self._stalled_since = [None] * len(self.node_ids)
            return None
        out = None
        for i, cmd in enumerate(setpoints):
            s = self._states[i]
            fresh = now - s.stamp <= self.stall_s  # NaN (never heard): False
            turning = fresh and math.copysign(1.0, cmd) * s.velocity >= self.stall_speed
            if abs(cmd) < self.stall_command or not fresh or turning:
                self._stalled_since[i] = None
                continue
            if self._stalled_since[i] is None:
                self._stalled_since[i] = (now, s.velocity)
            since, v0 = self._stalled_since[i]
            if out is None and now - since >= self.stall_s + abs(cmd - v0) / self.ramp_rate:
                out = (i, cmd, since, s.velocity)
        return out

    def _drain(self, limit: int = 10_000) -> None:
        """Decode the frames waiting on the bus (``threaded=False``: no receive thread)."""
        for _ in range(limit):
            try:
                msg = self.bus.recv(timeout=0)
            except can.CanError as exc:
                with self._lock:
                    self._counters["recv_errors"] = self._counters.get("recv_errors", 0) + 1
                log.debug("CAN receive failed: %s", exc)
                return
            if msg is None:
                return
            try:
                self.receive_one(msg)
            except Exception:
                self._drop("internal")
                log.exception("frame %s", msg)

    def _check_health(self, now: float) -> None:
        """Mark nodes whose heartbeat is older than ``miss_periods`` periods MISSING (errors and
        leaving closed loop are seen by the receive thread as the heartbeats arrive)."""
        limit = self.miss_periods * self.heartbeat_period_s
        newly_missing = []
        with self._lock:
            for s in self._states:
                if s.heartbeat_stamp != s.heartbeat_stamp:
                    continue  # never heard: UNKNOWN (arm() refuses it)
                if now - s.heartbeat_stamp > limit and s.health != MotorHealth.MISSING:
                    s.health = MotorHealth.MISSING
                    newly_missing.append(s.node_id)
        for n in newly_missing:
            log.warning("ODrive node %d: no heartbeat for %d periods (%.2f s)", n, self.miss_periods, limit)
            self._raise_fault(FaultEvent(f.HEARTBEAT_LOST, n, 0, "heartbeat missing"))

    # --- receive thread -----------------------------------------------------------------------

    def _rx_loop(self) -> None:
        if self.realtime_priority is not None:
            self._make_realtime()  # same priority: a preempted receive thread holding the GIL would stall the loop
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.05)
            except can.CanError as exc:
                with self._lock:
                    self._counters["recv_errors"] = self._counters.get("recv_errors", 0) + 1
                log.debug("CAN receive failed: %s", exc)
                self._stop.wait(0.01)
                continue
            except Exception:
                if self._stop.is_set():
                    return
                log.exception("CAN receive failed")
                self._stop.wait(0.01)
                continue
            if msg is None:
                continue
            try:
                self.receive_one(msg)
            except Exception:  # never an exception out of the receive thread
                self._drop("internal")
                log.exception("frame %s", msg)

    def _drop(self, reason: str) -> None:
        with self._lock:
            key = f"drop_{reason}"
            self._counters[key] = self._counters.get(key, 0) + 1

    def receive_one(self, msg: can.Message) -> None:
        """Decode one frame and update the node it comes from (bad frames: counted drops)."""
        with self._lock:
            self._counters["received"] += 1
        try:
            t = p.decode_telemetry(msg)
        except p.ProtocolError as exc:
            self._drop(exc.reason)
            return
        i = self._index.get(t.node_id)
        if i is None:
            self._drop("other_node")
            return
        now = self.clock.now()
        fault: FaultEvent | None = None
        with self._lock:
            s = self._states[i]
            d = self.directions[i]
            if isinstance(t, p.Heartbeat):
                s.axis_state, s.axis_error = t.axis_state, t.axis_error
                self._heartbeats[i] += 1
                s.heartbeat_stamp = now
                was_ok = s.health in (MotorHealth.OK, MotorHealth.UNKNOWN)
                s.health = MotorHealth.ERROR if t.axis_error else MotorHealth.OK
                if self._phase == "armed":
                    if t.axis_error:
                        fault = FaultEvent(f.AXIS_ERROR, t.node_id, t.axis_error,
                                           f"axis error {','.join(p.error_names(t.axis_error))}")
                    elif t.axis_state != AxisState.CLOSED_LOOP_CONTROL and was_ok:
                        fault = FaultEvent(f.LEFT_CLOSED_LOOP, t.node_id, 0,
                                           f"left closed loop ({_state_name(t.axis_state)})")
            elif isinstance(t, p.EncoderEstimates):
                if not (math.isfinite(t.pos_rev) and math.isfinite(t.vel_rev_s)):
                    self._counters["drop_non_finite"] = self._counters.get("drop_non_finite", 0) + 1
                    return
                s.position, s.velocity, s.stamp = d * t.pos_rev, d * t.vel_rev_s, now
            elif isinstance(t, p.ErrorStatus):
                s.active_errors, s.disarm_reason = t.active_errors, t.disarm_reason
                self._errors[t.node_id] = (now, t)
        if fault is not None:
            self._raise_fault(fault)


def scan(bus: can.BusABC, listen_s: float = 0.5, error_timeout_s: float = 0.2) -> dict[int, NodeInfo]:
    """Listen ``listen_s`` s for heartbeats, then ask every node heard for Get_Error.

    Returns ``{node_id: NodeInfo}``; frames that are not valid telemetry are ignored. Reads the bus
    directly: do not run it while a driver owns the same bus object."""
    heard: dict[int, p.Heartbeat] = {}
    errors: dict[int, p.ErrorStatus] = {}

    def listen(until: float, want_errors: bool) -> None:
        while True:
            left = until - time.monotonic()
            if left <= 0 or (want_errors and set(errors) >= set(heard)):
                return
            msg = bus.recv(timeout=left)
            if msg is None:
                continue
            try:
                t = p.decode_telemetry(msg)
            except p.ProtocolError:
                continue
            if isinstance(t, p.Heartbeat):
                heard[t.node_id] = t
            elif isinstance(t, p.ErrorStatus) and want_errors:
                errors[t.node_id] = t

    listen(time.monotonic() + listen_s, False)
    for n in sorted(heard):
        try:
            bus.send(p.encode_request(n, p.Cmd.GET_ERROR), timeout=0.05)
        except can.CanError as exc:
            log.warning("scan: cannot ask node %d for its errors: %s", n, exc)
    if heard:
        listen(time.monotonic() + error_timeout_s, True)
    return {n: NodeInfo(heard[n], errors.get(n)) for n in sorted(heard)}
