"""Simulated ODrive 0.6 firmware: CANSimple nodes that sit on a python-can bus.

A :class:`SimulatedODriveNode` is the state machine of one axis (pure of I/O: it takes decoded
commands and returns the frames it would send); :class:`SimulatedODriveBus` runs nodes on a real
python-can bus with a receive thread and a 1 kHz stepping thread. The bytes on the bus are made
by :mod:`drivers.odrive.protocol`, the same functions the driver uses, so the driver cannot tell a
simulated node from a real one.

What the firmware does and the simulation copies:

* Set_Axis_State (4 bytes, or the DBC's 8) CLOSED_LOOP_CONTROL takes ``closed_loop_delay_s`` to
  take effect (a real axis checks its encoder and ramps its current loops first); it is refused
  while errors are latched.
* Velocity follows ``input_vel`` directly (PASSTHROUGH) or at ``vel_ramp_rate`` rev/s^2
  (VEL_RAMP), limited to ``vel_limit`` rev/s; only in closed loop and velocity control.
* The axis watchdog, once enabled (``axis0.config.enable_watchdog``; off on a factory node, as on
  a real one): in closed loop, no frame addressed to the node for ``watchdog_timeout_s`` disarms it
  to IDLE with WATCHDOG_TIMER_EXPIRED latched (active error and disarm reason).
* Get_Version (on RTR) answers the firmware and board of the endpoint table; RxSdo reads and
  writes the parameters the project uses (:data:`PARAMETERS`, ids from that table), a read
  answered with TxSdo. Reboot with action 1 saves them ("flash"), action 0 reboots into the saved
  ones, action 2 erases them back to what the node was built with.
* Estop disarms and latches ESTOP_REQUESTED; Clear_Errors clears active errors and the disarm
  reason; Reboot starts the node afresh.
* Heartbeat every ``heartbeat_period_s`` (axis error = active errors | disarm reason) and
  encoder estimates every ``encoder_period_s``; RTR requests are answered at once.

Run nodes in their own process (e.g. on udp_multicast in a private network namespace)::

    python -m sim_backend.odrive_node --interface udp_multicast --channel 239.74.163.2 --nodes 0,1,2 --seconds 8
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import threading
import time

import can

from drivers.odrive import endpoints as ep
from drivers.odrive import protocol as p
from drivers.odrive.protocol import AxisState, Cmd, Command, ControlMode, InputMode, ProcedureResult

log = logging.getLogger(__name__)

WATCHDOG_TIMER_EXPIRED = 0x1000000
ESTOP_REQUESTED = 0x2000000

#: Endpoint name -> (attribute of the node, endpoint value -> attribute, attribute -> endpoint value).
PARAMETERS: dict[str, tuple] = {
    ep.WATCHDOG_ENABLE: ("enable_watchdog", bool, bool),
    ep.WATCHDOG_TIMEOUT: ("watchdog_timeout_s", float, float),
    ep.HEARTBEAT_RATE: ("heartbeat_period_s", lambda ms: ms / 1000.0, lambda s: int(round(s * 1000.0))),
    ep.ENCODER_RATE: ("encoder_period_s", lambda ms: ms / 1000.0, lambda s: int(round(s * 1000.0))),
    ep.CONTROL_MODE: ("control_mode", int, int),
    ep.INPUT_MODE: ("input_mode", int, int),
    ep.VEL_LIMIT: ("vel_limit", float, float),
    ep.VEL_RAMP_RATE: ("vel_ramp_rate", float, float),
}
#: Get_Version's protocol_version byte as the simulation sends it (the checks do not read it).
SIM_PROTOCOL_VERSION = 2


class SimulatedODriveNode:
    """One simulated ODrive axis (firmware 0.6.x behaviour). Times in s, velocity in rev/s,
    position in rev (shaft)."""

    def __init__(self, node_id: int, *, closed_loop_delay_s: float = 0.05, watchdog_timeout_s: float = 0.0,
                 vel_ramp_rate: float = 40.0, vel_limit: float = 20.0, heartbeat_period_s: float = 0.1,
                 encoder_period_s: float = 0.01, enable_watchdog: bool = False,
                 endpoints: ep.EndpointTable | None = None, settings: dict | None = None):
        """``settings`` (endpoint name -> value, e.g. :func:`drivers.odrive.settings.recommended_settings`)
        are applied over the other arguments and saved, as a bench technician would have left the
        node; ``endpoints`` is the table whose ids and firmware the node speaks (default: the
        shipped one)."""
        if not 0 <= node_id <= p.MAX_NODE_ID:
            raise ValueError(f"node id {node_id} outside 0..{p.MAX_NODE_ID}")
        self.node_id = node_id
        self.closed_loop_delay_s = closed_loop_delay_s
        self.watchdog_timeout_s = watchdog_timeout_s
        self.vel_ramp_rate = vel_ramp_rate
        self.vel_limit = vel_limit
        self.heartbeat_period_s = heartbeat_period_s
        self.encoder_period_s = encoder_period_s
        self.online = True
        self.blocked = False  # fault injection: the shaft is held (set_blocked)
        self.bus_voltage = 24.0  # V
        self.counters: dict[str, int] = {}
        self._init_parameters(enable_watchdog, endpoints, settings)
        self._reset(now=None)

    def _reset(self, now: float | None) -> None:
        self.axis_state = int(AxisState.IDLE)
        self.axis_error = 0
        self.active_errors = 0
        self.disarm_reason = 0
        self.procedure_result = int(ProcedureResult.SUCCESS)
        self._load_parameters(self._saved)  # a boot reads the configuration from flash
        self.input_vel = 0.0
        self.velocity = 0.0
        self.position = 0.0
        self._pending_closed_loop_at: float | None = None
        self._last_rx = now
        self._next_heartbeat = now
        self._next_encoder = now

    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    # --- host frames -----------------------------------------------------------------------

    def handle(self, cmd: Command, now: float) -> list[can.Message]:
        """Act on one decoded host command addressed to this node; return the reply frames."""
        if not self.online:
            return []
        if cmd.node_id != self.node_id:
            self._count("drop_other_node")
            return []
        self._last_rx = now  # every frame addressed to the axis feeds its watchdog
        if cmd.request:
            return self._answer(cmd.cmd)
        c = cmd.cmd
        if c == Cmd.ESTOP:
            self._disarm(ESTOP_REQUESTED)
        elif c == Cmd.SET_AXIS_STATE:
            self._request_state(int(cmd.args[0]), now)
        elif c == Cmd.SET_CONTROLLER_MODE:
            control_mode, input_mode = (int(a) for a in cmd.args)
            if control_mode not in ControlMode._value2member_map_ or input_mode not in InputMode._value2member_map_:
                self._count("bad_controller_mode")  # the firmware keeps its configuration
            else:
                self.control_mode, self.input_mode = control_mode, input_mode
        elif c == Cmd.SET_INPUT_VEL:
            vel = float(cmd.args[0])
            if math.isfinite(vel):
                self.input_vel = vel
            else:  # a non-finite setpoint never changes the setpoint
                self._count("drop_non_finite")
        elif c == Cmd.CLEAR_ERRORS:
            self.active_errors = 0
            self.disarm_reason = 0
        elif c == Cmd.REBOOT:
            self._reboot_action(int(cmd.args[0]), now)
        elif c == Cmd.RX_SDO:
            return self._sdo(cmd)
        else:
            self._count("drop_unknown_cmd")
        return []

    def _answer(self, c: Cmd) -> list[can.Message]:
        if c == Cmd.GET_ERROR:
            return [p.encode_error_status(self.node_id, self.active_errors, self.disarm_reason)]
        if c == Cmd.GET_ENCODER_ESTIMATES:
            return [p.encode_encoder_estimates(self.node_id, self.position, self.velocity)]
        if c == Cmd.GET_BUS_VOLTAGE_CURRENT:
            current = 0.3 + 0.05 * abs(self.velocity) if self.axis_state == AxisState.CLOSED_LOOP_CONTROL else 0.05
            return [p.encode_bus_voltage_current(self.node_id, self.bus_voltage, current)]
        if c == Cmd.HEARTBEAT:
            return [self._heartbeat()]
        if c == Cmd.GET_VERSION:
            return [self._version()]
        self._count("drop_unknown_cmd")
        return []

    def _request_state(self, state: int, now: float) -> None:
        if state == AxisState.CLOSED_LOOP_CONTROL:
            if self.active_errors or self.disarm_reason:
                # 0.6 refuses to arm with latched errors; the heartbeat keeps saying IDLE + error.
                self.procedure_result = int(ProcedureResult.DISARMED)
                self._count("arm_refused")
                return
            if self.axis_state != AxisState.CLOSED_LOOP_CONTROL and self._pending_closed_loop_at is None:
                self._pending_closed_loop_at = now + self.closed_loop_delay_s
                self.procedure_result = int(ProcedureResult.BUSY)
        elif state == AxisState.IDLE:
            self._pending_closed_loop_at = None
            self.axis_state = int(AxisState.IDLE)
            self.input_vel = 0.0
            self.procedure_result = int(ProcedureResult.SUCCESS)
        else:
            self._count("unsupported_state")  # calibration etc.: not simulated

    def _disarm(self, reason: int) -> None:
        self._pending_closed_loop_at = None
        self.axis_state = int(AxisState.IDLE)
        self.input_vel = 0.0
        self.active_errors |= reason
        self.disarm_reason |= reason
        self.procedure_result = int(ProcedureResult.DISARMED)

    # --- time ------------------------------------------------------------------------------

    def advance(self, dt: float, now: float) -> None:
        """Advance the axis by ``dt`` s to time ``now``: state delays, watchdog, ramp, integration.

        An offline node keeps running (its CAN link is cut, not its power), so its watchdog fires."""
        if self._last_rx is None:
            self._last_rx = now
        if self._pending_closed_loop_at is not None and now >= self._pending_closed_loop_at:
            self._pending_closed_loop_at = None
            self.axis_state = int(AxisState.CLOSED_LOOP_CONTROL)
            self.procedure_result = int(ProcedureResult.SUCCESS)
            self._last_rx = now  # the watchdog starts counting when the axis arms
        closed = self.axis_state == AxisState.CLOSED_LOOP_CONTROL
        if closed and self.enable_watchdog and now - self._last_rx > self.watchdog_timeout_s:
            log.info("node %d: watchdog expired (%.3f s without a frame)", self.node_id, now - self._last_rx)
            self._disarm(WATCHDOG_TIMER_EXPIRED)
            closed = False
        if closed and self.control_mode == ControlMode.VELOCITY:
            target = max(-self.vel_limit, min(self.vel_limit, self.input_vel))
        else:
            target = 0.0  # idle: the wheel coasts to a stop (modelled as the ramp down)
        v0 = self.velocity
        if closed and self.input_mode == InputMode.PASSTHROUGH:
            v1 = target
        else:
            step = self.vel_ramp_rate * max(dt, 0.0)
            v1 = v0 + max(-step, min(step, target - v0))
        if self.blocked:
            v1 = 0.0  # held: the controller pushes at its current limit, the shaft does not turn
        self.velocity = v1
        self.position += 0.5 * (v0 + v1) * max(dt, 0.0)

    def _heartbeat(self) -> can.Message:
        return p.encode_heartbeat(self.node_id, self.active_errors | self.disarm_reason, self.axis_state,
                                  self.procedure_result, trajectory_done=True)

    def due_telemetry(self, now: float) -> list[can.Message]:
        """Heartbeat and encoder frames whose period has come round by ``now``."""
        if self._next_heartbeat is None:
            self._next_heartbeat = now
            self._next_encoder = now
        out: list[can.Message] = []
        if not self.online:
            return out
        if now >= self._next_heartbeat and self.heartbeat_period_s > 0:  # a rate of 0 ms: no heartbeat
            out.append(self._heartbeat())
            self._next_heartbeat = _next_due(self._next_heartbeat, self.heartbeat_period_s, now)
        if now >= self._next_encoder and self.encoder_period_s > 0:
            out.append(p.encode_encoder_estimates(self.node_id, self.position, self.velocity))
            self._next_encoder = _next_due(self._next_encoder, self.encoder_period_s, now)
        return out

    # --- parameters: Get_Version, SDO, save / erase ------------------------------------------------

    def _init_parameters(self, enable_watchdog: bool, endpoints: ep.EndpointTable | None,
                         settings: dict | None) -> None:
        self.endpoints = endpoints if endpoints is not None else _shipped_table()
        self.enable_watchdog = bool(enable_watchdog)
        # Factory defaults of 0.6 firmware: position control, passthrough.
        self.control_mode = int(ControlMode.POSITION)
        self.input_mode = int(InputMode.PASSTHROUGH)
        self._built = self.parameters()
        for name, value in (settings or {}).items():
            if name not in PARAMETERS:
                raise ValueError(f"node {self.node_id}: no simulated parameter {name!r}")
            self._set_parameter(name, value)
        self._saved = self.parameters()

    def parameters(self) -> dict:
        """The node's current parameters, endpoint name -> value as SDO would read it."""
        return {name: to_ep(getattr(self, attr)) for name, (attr, _, to_ep) in PARAMETERS.items()}

    def saved_parameters(self) -> dict:
        """What the node would boot with ("flash")."""
        return dict(self._saved)

    def _set_parameter(self, name: str, value) -> None:
        attr, from_ep, _ = PARAMETERS[name]
        setattr(self, attr, from_ep(value))

    def _load_parameters(self, values: dict) -> None:
        for name, value in values.items():
            self._set_parameter(name, value)

    def _version(self) -> can.Message:
        fw = [int(x) for x in self.endpoints.fw_version.split(".")]
        hw = [int(x) for x in self.endpoints.hw_version.split(".")]
        return p.encode_version(p.Version(self.node_id, SIM_PROTOCOL_VERSION, *hw, *fw, 0))

    def _reboot_action(self, action: int, now: float) -> None:
        if action == 0:    # reboot: back to the saved configuration
            self._reset(now)
        elif action == 1:  # save_configuration
            self._saved = self.parameters()
            self._count("saved")
        elif action == 2:  # erase_configuration, then reboot
            self._saved = dict(self._built)
            self._reset(now)
        else:
            self._count("bad_reboot_action")

    def _sdo(self, cmd: Command) -> list[can.Message]:
        """An RxSdo addressed to this node: a read is answered with TxSdo, a write is not."""
        opcode, endpoint_id, raw = cmd.args
        e = self.endpoints.by_id(int(endpoint_id))
        if e is None:
            self._count("sdo_unknown_endpoint")
            return []
        if e.name not in PARAMETERS:
            if e.name == ep.SAVE_CONFIGURATION and opcode == p.SDO_WRITE:
                self._saved = self.parameters()  # a call of the function endpoint saves too
                self._count("saved")
            else:
                self._count("sdo_unsupported_endpoint")
            return []
        if opcode == p.SDO_READ:
            return [p.encode_sdo_reply(self.node_id, e.id, e.type, self.parameters()[e.name])]
        try:
            value = p.unpack_sdo_value(e.type, raw)
        except p.ProtocolError:
            self._count("sdo_bad_value")
            return []
        if not self._acceptable(e.name, value):
            self._count("sdo_bad_value")  # the firmware keeps its configuration
            return []
        self._set_parameter(e.name, value)
        self._count("sdo_writes")
        return []

    @staticmethod
    def _acceptable(name: str, value) -> bool:
        if isinstance(value, float) and not math.isfinite(value):
            return False
        if name == ep.CONTROL_MODE:
            return value in ControlMode._value2member_map_
        if name == ep.INPUT_MODE:
            return value in InputMode._value2member_map_
        return True

    # --- fault injection (tests) -----------------------------------------------------------

    def inject_error(self, bits: int) -> None:
        """The firmware detects the ODriveError ``bits`` (e.g. 0x400 DC_BUS_OVER_CURRENT, 0x20
        DRV_FAULT, 0x2000000 ESTOP_REQUESTED): the axis disarms to IDLE and latches them as active
        errors and disarm reason, which the next heartbeat reports, until Clear_Errors."""
        self._disarm(int(bits) & 0xFFFFFFFF)

    def set_blocked(self, blocked: bool = True) -> None:
        """Hold (or free) the wheel: a robot pinned against something, a jammed gearbox. The axis
        stays in closed loop with no error (the firmware in velocity mode pushes at its current
        limit and reports nothing); its encoder reports the shaft standing still."""
        self.blocked = bool(blocked)

    def set_silent(self, silent: bool = True) -> None:
        """Cut (or restore) the node's CAN link: no heartbeats or telemetry, host frames ignored.
        The axis keeps running, so its watchdog fires as on a pulled cable."""
        self.online = not silent


_SHIPPED: list = []


def _shipped_table() -> ep.EndpointTable:
    """The shipped endpoint table, read once per process."""
    if not _SHIPPED:
        _SHIPPED.append(ep.load_endpoints(None))
    return _SHIPPED[0]


def _next_due(due: float, period: float, now: float) -> float:
    due += period
    if due <= now:  # fell behind (a stalled thread): resume the rhythm from now, no burst
        due = now + period
    return due


class SimulatedODriveBus:
    """Runs nodes on a python-can bus: a thread receives and decodes host frames (counted drops
    per reason in :attr:`counters` for garbage, wrong lengths, unknown ids, NaN), another advances
    the nodes at ``step_hz`` (1 kHz) and sends their telemetry.

    ``clock``: an object with ``now()`` in s (default ``time.monotonic``). ``step_hz=0`` starts no
    stepping thread: a lock-step simulator then calls :meth:`step` itself."""

    def __init__(self, bus: can.BusABC, nodes: list[SimulatedODriveNode], clock=None, *, step_hz: float = 1000.0):
        self.bus = bus
        self.nodes: dict[int, SimulatedODriveNode] = {n.node_id: n for n in nodes}
        if len(self.nodes) != len(nodes):
            raise ValueError("node ids must be distinct")
        self.clock = clock
        self.step_hz = step_hz
        self.counters: dict[str, int] = {"rx": 0, "tx": 0, "send_failures": 0, "recv_errors": 0}
        self.lock = threading.RLock()  # nodes are touched by both threads (and by a physics loop)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._last_step: float | None = None

    def now(self) -> float:
        return self.clock.now() if self.clock is not None else time.monotonic()

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def _send(self, frames: list[can.Message]) -> None:
        for msg in frames:
            try:
                self.bus.send(msg, timeout=0.01)
                self._count("tx")
            except can.CanError as exc:
                self._count("send_failures")
                log.debug("simulated node send failed: %s", exc)

    def receive_one(self, msg: can.Message) -> None:
        """Decode one frame from the bus and let its node act on it (drops counted by reason)."""
        self._count("rx")
        try:
            cmd = p.decode_command(msg)
        except p.ProtocolError as exc:
            self._count(f"drop_{exc.reason}")
            return
        node = self.nodes.get(cmd.node_id)
        if node is None:
            self._count("drop_other_node")  # another device's frame on a shared bus
            return
        with self.lock:
            replies = node.handle(cmd, self.now())
        self._send(replies)

    def step(self, now: float | None = None) -> None:
        """Advance every node to ``now`` and send the telemetry that is due."""
        now = self.now() if now is None else now
        dt = 0.0 if self._last_step is None else now - self._last_step
        self._last_step = now
        out: list[can.Message] = []
        with self.lock:
            for node in self.nodes.values():
                node.advance(dt, now)
                out += node.due_telemetry(now)
        self._send(out)

    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.05)
            except can.CanError as exc:
                self._count("recv_errors")
                log.debug("simulated nodes: receive failed: %s", exc)
                self._stop.wait(0.01)
                continue
            except Exception:  # a closed bus during stop(): leave quietly
                if self._stop.is_set():
                    return
                raise
            if msg is not None:
                try:
                    self.receive_one(msg)
                except Exception:  # never let one frame kill the simulated firmware
                    self._count("drop_internal")
                    log.exception("simulated nodes: frame %s", msg)

    def _step_loop(self) -> None:
        period = 1.0 / self.step_hz
        deadline = time.monotonic()
        while not self._stop.is_set():
            self.step()
            deadline += period
            delay = deadline - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            elif delay < -0.05:
                deadline = time.monotonic()  # stalled: do not try to catch up in a burst

    def start(self) -> None:
        if self._threads:
            return
        self._stop.clear()
        self._threads = [threading.Thread(target=self._rx_loop, name="sim-odrive-rx", daemon=True)]
        if self.step_hz > 0:
            self._threads.append(threading.Thread(target=self._step_loop, name="sim-odrive-step", daemon=True))
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        self._threads = []

    def __enter__(self) -> "SimulatedODriveBus":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def main(argv: list[str] | None = None) -> int:
    """Entry point: run simulated nodes on a bus for a while, then print their final state (JSON)."""
    from drivers.can_bus import open_bus

    ap = argparse.ArgumentParser(prog="python -m sim_backend.odrive_node",
                                 description="Simulated ODrive 0.6 CANSimple nodes on a python-can bus.")
    ap.add_argument("--interface", default="virtual", help="python-can interface (virtual, socketcan, udp_multicast)")
    ap.add_argument("--channel", default="intentbot-sim", help="python-can channel (vcan0, a multicast group, ...)")
    ap.add_argument("--nodes", default="0,1,2", help="comma-separated node ids (default 0,1,2)")
    ap.add_argument("--seconds", type=float, default=10.0, help="run this long, then exit (s)")
    ap.add_argument("--watchdog", type=float, default=0.2,
                    help="bench-set axis watchdog timeout (s, enabled and saved); 0 = a factory node, watchdog off")
    ap.add_argument("--offline-after", type=float, default=-1.0, help="fault injection: the first node goes silent after this many s")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    ids = [int(x) for x in args.nodes.split(",") if x.strip()]
    bus = open_bus(args.interface, args.channel)
    nodes = [SimulatedODriveNode(i, watchdog_timeout_s=args.watchdog, enable_watchdog=args.watchdog > 0) for i in ids]
    sim = SimulatedODriveBus(bus, nodes)
    t0 = time.monotonic()
    try:
        with sim:
            while time.monotonic() - t0 < args.seconds:
                if 0 <= args.offline_after <= time.monotonic() - t0:
                    nodes[0].online = False
                time.sleep(0.02)
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    print(json.dumps({"nodes": {n.node_id: {"axis_state": n.axis_state, "velocity": n.velocity, "position": n.position,
                                            "active_errors": n.active_errors, "disarm_reason": n.disarm_reason,
                                            "parameters": n.parameters(), "saved_parameters": n.saved_parameters()}
                                for n in nodes}, "counters": sim.counters}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
