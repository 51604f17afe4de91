"""ODriveWheelMotors against SimulatedODriveBus on a python-can virtual bus, in process, with a
third bus object on the same channel that watches (and injects) frames; and the frame recorder.

Two rigs: ``rig`` runs the driver's and the nodes' own threads on the wall clock; ``manual`` runs
no thread at all: one :class:`ManualClock` drives the simulated firmware (``step(now)``) and the
driver (``tick(now)``), and every frame is pumped in the test's thread, so a timing rule (one frame
per wheel per tick, a heartbeat missing after 3 periods, a setpoint expiring after its timeout) is
checked to the tick instead of within a wall-clock window."""
import math
import random
import struct
import sys
import threading
import time

import can
from can.interfaces.virtual import VirtualBus
import pytest

from bus_timing import check_expiry, zero_timing
from conftest import wait_for
from drivers.can_bus import BusOpenError, RecordingBus, open_bus
from drivers.odrive import faults
from drivers.odrive import protocol as p
from drivers.odrive.driver import ODriveWheelMotors, scan
from drivers.odrive.protocol import AxisState, Cmd
from robot.hal import ArmError, MotorHealth, NotArmedError, SetpointError, WheelMotors
from sim_backend.odrive_node import ESTOP_REQUESTED, WATCHDOG_TIMER_EXPIRED, SimulatedODriveBus, SimulatedODriveNode

DC_BUS_OVER_CURRENT = 0x400

pytestmark = pytest.mark.timeout(30)

IDS = [0, 1, 2]


def set_input_vel(m: can.Message) -> tuple[int, float] | None:
    """(node, vel rev/s) of a Set_Input_Vel frame, else None."""
    if m.is_extended_id or m.is_remote_frame or m.arbitration_id & 0x1F != Cmd.SET_INPUT_VEL or len(m.data) != 8:
        return None
    return m.arbitration_id >> 5, struct.unpack_from("<f", bytes(m.data))[0]


class Tap(can.Listener):
    """Records every frame seen on the bus by an independent bus object (what a CAN analyser sees)."""

    def __init__(self, bus):
        self.frames: list[can.Message] = []
        self.lock = threading.Lock()
        self.notifier = can.Notifier(bus, [self])

    def on_message_received(self, msg):
        with self.lock:
            self.frames.append(msg)

    def velocities(self, node: int) -> list[tuple[float, float]]:
        """(send time epoch s, vel) of every Set_Input_Vel to ``node``, in order."""
        with self.lock:
            frames = list(self.frames)
        return [(m.timestamp, sv[1]) for m in frames if (sv := set_input_vel(m)) is not None and sv[0] == node]

    def setpoints(self, since: float = 0.0) -> list[tuple[float, int, float]]:
        """(timestamp, node, vel) of every Set_Input_Vel frame after ``since`` (epoch s)."""
        out = []
        with self.lock:
            frames = list(self.frames)
        for m in frames:
            if m.timestamp >= since and not m.is_extended_id and m.arbitration_id & 0x1F == Cmd.SET_INPUT_VEL and len(m.data) == 8:
                node, _ = p.split_id(m.arbitration_id)
                out.append((m.timestamp, node, struct.unpack_from("<f", bytes(m.data))[0]))
        return out


class FlakyBus(VirtualBus):
    # A mock for what cannot exist here: a CAN controller that goes bus-off / has its TX buffer
    # full on demand. A virtual bus never fails to send by itself.
    fail = False

    def send(self, msg, timeout=None):
        if self.fail:
            raise can.CanOperationError("simulated bus-off")
        super().send(msg, timeout)


@pytest.fixture
def rig(can_channel):
    """(driver, nodes, sim, tap, injector) on one virtual channel; everything closed afterwards."""
    made = {}
    buses = []

    def build(nodes=None, driver_bus_cls=None, **kw):
        nodes = nodes or [SimulatedODriveNode(i) for i in IDS]
        node_bus = can.Bus(channel=can_channel, interface="virtual")
        drv_bus = (driver_bus_cls or VirtualBus)(channel=can_channel)
        tap_bus = can.Bus(channel=can_channel, interface="virtual")
        inj = can.Bus(channel=can_channel, interface="virtual")
        buses.extend([node_bus, drv_bus, tap_bus, inj])
        sim = SimulatedODriveBus(node_bus, nodes)
        sim.start()
        tap = Tap(tap_bus)
        faults = []
        drv = ODriveWheelMotors(drv_bus, [n.node_id for n in nodes], on_fault=lambda n, r: faults.append((time.monotonic(), n, r)), **kw)
        made.update(drv=drv, sim=sim, tap=tap)
        return drv, nodes, sim, tap, inj, faults

    yield build
    if "drv" in made:
        made["drv"].close()
        made["tap"].notifier.stop()
        made["sim"].stop()
    for b in buses:
        b.shutdown()


class EpochClock:
    """``time.time()``: the clock python-can's virtual bus stamps frames with."""

    def now(self) -> float:
        return time.time()


class ManualClock:
    """A clock moved by hand (s). Integer microseconds inside, so sums of ticks are exact."""

    def __init__(self, t: float = 100.0):
        self.us = round(t * 1e6)

    def now(self) -> float:
        return self.us / 1e6

    def advance(self, dt: float) -> float:
        self.us += round(dt * 1e6)
        return self.now()


class ManualRig:
    """Driver (``threaded=False``) and simulated nodes (no threads) on one virtual channel, both on
    one :class:`ManualClock`; the test's thread moves every frame. ``frames`` holds every frame
    the tap saw, with the manual time of the cycle it was sent in."""

    def __init__(self, channel, nodes=None, driver_bus_cls=None, **kw):
        self.clock = ManualClock()
        self.nodes = nodes or [SimulatedODriveNode(i) for i in IDS]
        self.node_bus = can.Bus(channel=channel, interface="virtual")
        self.drv_bus = (driver_bus_cls or VirtualBus)(channel=channel)
        self.tap_bus = can.Bus(channel=channel, interface="virtual")
        self.sim = SimulatedODriveBus(self.node_bus, self.nodes, clock=self.clock, step_hz=0)
        self.faults: list[tuple[float, int | None, str]] = []
        kw.setdefault("input_mode", "passthrough")
        self.drv = ODriveWheelMotors(self.drv_bus, [n.node_id for n in self.nodes], clock=self.clock, threaded=False,
                                     on_fault=lambda n, r: self.faults.append((self.clock.now(), n, r)), **kw)
        self.frames: list[tuple[float, can.Message]] = []
        self._lock = threading.Lock()  # arm() waits in another thread while this one cycles

    def _pump(self) -> None:
        while (m := self.node_bus.recv(timeout=0)) is not None:
            self.sim.receive_one(m)

    def cycle(self, dt: float = 0.01) -> float:
        """Advance ``dt`` s: the nodes act on the host frames and step, the driver ticks."""
        with self._lock:
            now = self.clock.advance(dt)
            self._pump()
            self.sim.step(now)
            self.drv.tick(now)
            while (m := self.tap_bus.recv(timeout=0)) is not None:
                self.frames.append((now, m))
            return now

    def run(self, seconds: float, dt: float = 0.01) -> float:
        for _ in range(round(seconds / dt)):
            now = self.cycle(dt)
        return self.clock.now()

    def during(self, fn, dt: float = 0.005):
        """Run ``fn()``, which waits for answers from the nodes (``arm``, ``request_errors``), in a
        helper thread while this one cycles by ``dt``; its result, or its exception raised here."""
        out, err = [], []

        def do():
            try:
                out.append(fn())
            except Exception as exc:
                err.append(exc)
            finally:
                # the manual time fn() ended at: this thread keeps cycling until it sees the end
                self.done_at = self.clock.now()

        th = threading.Thread(target=do)
        th.start()
        while th.is_alive():
            self.cycle(dt)
            time.sleep(0.001)
        th.join()
        if err:
            raise err[0]
        return out[0]

    def arm(self, timeout: float = 1.0) -> float:
        """Arm while cycling; the manual time it took."""
        t0 = self.clock.now()
        self.during(lambda: self.drv.arm(timeout=timeout))
        return self.clock.now() - t0

    def setpoints(self, since: float = -math.inf) -> list[tuple[float, int, float]]:
        """(manual time, node, vel) of every Set_Input_Vel frame sent after ``since``."""
        out = []
        for t, m in self.frames:
            sv = set_input_vel(m)
            if sv is not None and t > since:
                out.append((t, *sv))
        return out

    def close(self) -> None:
        self.drv.close()
        for b in (self.node_bus, self.drv_bus, self.tap_bus):
            b.shutdown()


@pytest.fixture
def manual(can_channel):
    made = []

    def build(**kw):
        r = ManualRig(can_channel, **kw)
        made.append(r)
        return r

    yield build
    for r in made:
        r.close()




def test_is_a_wheel_motors_and_arms_with_confirmation(manual):
    r = manual(input_mode="vel_ramp")
    drv, nodes = r.drv, r.nodes
    assert isinstance(drv, WheelMotors) and drv.wheel_count == 3
    assert not drv.armed
    took = r.arm()
    assert drv.armed
    # confirmed by a heartbeat: at least the closed-loop delay, at most a heartbeat period more
    # (plus the 5 ms cycle of the rig)
    assert 0.05 <= took <= 0.05 + 0.1 + 0.005 + 1e-9
    assert all(n.axis_state == AxisState.CLOSED_LOOP_CONTROL and n.control_mode == 2 and n.input_mode == 2 for n in nodes)
    assert all(s.health == MotorHealth.OK and s.axis_state == AxisState.CLOSED_LOOP_CONTROL for s in drv.states())
    drv.disarm()
    r.cycle()
    assert all(n.axis_state == AxisState.IDLE for n in nodes)
    assert not drv.armed


def test_arm_without_nodes_raises(can_channel):
    bus = can.Bus(channel=can_channel, interface="virtual")
    try:
        with ODriveWheelMotors(bus, [5]) as drv:
            with pytest.raises(ArmError, match="node 5: no heartbeat"):
                drv.arm(timeout=0.2)
            assert not drv.armed
    finally:
        bus.shutdown()


def test_arm_on_a_clock_that_stands_still_gives_up_in_wall_time(can_channel):
    # the driver's clock is a simulation's that stopped stepping: arm() must not wait forever
    bus = can.Bus(channel=can_channel, interface="virtual")
    try:
        with ODriveWheelMotors(bus, [5], clock=ManualClock()) as drv:
            t0 = time.monotonic()
            with pytest.raises(ArmError, match="clock stood still"):
                drv.arm(timeout=0.2)
            assert time.monotonic() - t0 < 2.0 and not drv.armed
    finally:
        bus.shutdown()


def test_setpoints_reach_the_nodes_and_encoders_come_back(manual):
    r = manual(directions=[1, -1, 1])
    drv, nodes = r.drv, r.nodes
    r.arm()
    t0 = r.clock.now()
    ticks = 0
    for _ in range(5):  # refreshed every tick, as a control loop does
        drv.set_wheel_velocities([1.0, 2.0, -3.0])
        r.cycle(0.01)
        ticks += 1
    assert [n.velocity for n in nodes] == [1.0, -2.0, -3.0]
    r.cycle(0.01)  # the encoder estimates of that step reach the driver
    ticks += 1
    st = drv.states()
    assert [s.velocity for s in st] == pytest.approx([1.0, 2.0, -3.0])  # back in kinematic signs
    assert [s.commanded_velocity for s in st] == [1.0, 2.0, -3.0]
    assert st[1].position == pytest.approx(-nodes[1].position, abs=0.05)
    assert st[0].position > 0
    # one batch per tick: exactly one Set_Input_Vel per wheel per tick, in the motor's sign
    sent = r.setpoints(since=t0)
    assert [sum(1 for _, n, _ in sent if n == k) for k in IDS] == [ticks] * 3
    assert sorted({(n, v) for _, n, v in sent}) == [(0, 1.0), (1, -2.0), (2, -3.0)]
    assert drv.counters["setpoints_expired"] == 0


def test_bad_setpoints_are_refused_and_never_move_a_wheel(manual):
    r = manual(max_wheel_speed=5.0)
    drv, nodes = r.drv, r.nodes
    with pytest.raises(NotArmedError):
        drv.set_wheel_velocities([0.0, 0.0, 0.0])
    r.arm()
    for bad in ([math.nan, 0, 0], [0, math.inf, 0], [0, 0, -math.inf], [1.0, 1.0], [1, 2, 3, 4], ["x", 0, 0], None):
        with pytest.raises(SetpointError):
            drv.set_wheel_velocities(bad)
    r.run(0.05)
    assert all(n.velocity == 0.0 and n.axis_state == AxisState.CLOSED_LOOP_CONTROL for n in nodes)
    assert {v for _, _, v in r.setpoints()} == {0.0}
    drv.set_wheel_velocities([100.0, -100.0, 1.0])
    r.cycle()
    r.cycle()
    assert [n.velocity for n in nodes] == [5.0, -5.0, 1.0]
    assert drv.counters["clamped"] == 1


def test_losing_a_node_is_reported_after_3_periods_and_all_wheels_go_to_zero(manual):
    r = manual()
    drv, nodes = r.drv, r.nodes
    r.arm()
    for _ in range(3):
        drv.set_wheel_velocities([2.0, 2.0, 2.0])
        r.cycle()
    assert all(n.velocity == 2.0 for n in nodes)
    last_hb = drv.states()[1].heartbeat_stamp
    nodes[1].set_silent()
    t_off = r.clock.now()
    limit = 3 * 0.1
    while not r.faults:
        drv.set_wheel_velocities([2.0, 2.0, 2.0])  # the caller keeps driving: the fault must stop it
        now = r.cycle()
        assert now - last_hb <= limit + 0.01 + 1e-9, "not reported within 3 periods and one tick"
    t_fault, node, reason = r.faults[0]
    assert node == 1 and "heartbeat" in reason
    assert t_fault - last_hb > limit  # not before 3 periods had really passed without one
    assert drv.states()[1].health == MotorHealth.MISSING
    assert [e.kind for e in drv.fault_events] == [faults.HEARTBEAT_LOST]
    assert drv.fault_events[0].reaction is faults.Reaction.RECOVER
    for _ in range(20):
        drv.set_wheel_velocities([1.0, 1.0, 1.0])  # still "armed", but the safe stop holds
        r.cycle()
    before = [v for t, _, v in r.setpoints() if t_off < t < t_fault]
    after = r.setpoints(since=t_fault - 1e-9)  # from the tick that saw it: every wheel zero
    assert before and set(before) == {2.0}
    assert len(after) == 3 * 21 and {v for _, _, v in after} == {0.0} and {n for _, n, _ in after} == set(IDS)
    assert nodes[0].velocity == 0.0 and nodes[2].velocity == 0.0 and drv.fault is not None
    assert len(r.faults) == 1  # reported once


def test_a_wheel_that_stands_still_while_sent_to_turn_latches_a_stall_fault(manual):
    """A wheel held (the robot pinned against something or someone): the firmware reports no
    error, so the driver sees it by the encoder: sent 2 rev/s, turning slower than 0.1 rev/s
    for 0.5 s. Every wheel goes to zero and stays there, whatever the caller sends, until a
    person re-arms; a wheel that turns, that is sent too little, or that reverses is no stall."""
    r = manual(stall_s=0.5, stall_command=0.5, stall_speed=0.1, input_mode="vel_ramp")
    drv, nodes = r.drv, r.nodes
    r.arm()
    for v in (2.0, -2.0, 2.0, 0.3):  # reversals and a slow setpoint: no stall
        for _ in range(80):
            drv.set_wheel_velocities([v, v, v])
            r.cycle()
    assert not r.faults and drv.fault is None
    nodes[2].set_blocked()
    t_block = r.clock.now()
    while not r.faults and r.clock.now() - t_block < 0.3:
        drv.set_wheel_velocities([0.3, 0.3, 0.3])  # below stall_command: not checked
        r.cycle()
    assert not r.faults
    t_sent = r.clock.now()
    while not r.faults and r.clock.now() - t_sent < 2.0:
        drv.set_wheel_velocities([2.0, 2.0, 2.0])
        r.cycle()
    t_fault, node, reason = r.faults[0]
    assert node == 2 and "stalled" in reason
    assert 0.5 <= t_fault - t_sent <= 0.5 + 0.02 + 1e-9  # after stall_s, within two ticks
    assert [e.kind for e in drv.fault_events] == [faults.WHEEL_STALLED]
    assert drv.fault_events[0].reaction is faults.Reaction.LATCH
    nodes[2].set_blocked(False)  # freed: the fault holds all the same
    for _ in range(30):
        drv.set_wheel_velocities([2.0, 2.0, 2.0])
        r.cycle()
    assert {v for t, _, v in r.setpoints() if t > t_fault} == {0.0}
    assert all(n.velocity == 0.0 for n in nodes) and drv.fault is not None and len(r.faults) == 1
    r.arm()  # a person re-arms: moving again
    for _ in range(10):
        drv.set_wheel_velocities([2.0, 2.0, 2.0])
        r.cycle()
    assert drv.fault is None and all(n.velocity == 2.0 for n in nodes)


def test_a_wheel_that_turns_the_other_way_is_a_stall_that_names_the_direction(manual):
    """A wheel whose motors.direction is wrong turns against its setpoint: the base would not do
    what it is sent. The stall check latches it and says what to look at."""
    r = manual()  # passthrough: a node's velocity is its setpoint at once
    r.arm()
    node = r.nodes[2]
    orig = node.advance

    def wired_the_other_way(dt, now):  # the motor turns against what the node is sent
        orig(dt, now)
        node.velocity = -node.velocity

    node.advance = wired_the_other_way
    t0 = r.clock.now()
    while not r.faults and r.clock.now() - t0 < 2.0:
        r.drv.set_wheel_velocities([2.0, 2.0, 2.0])
        r.cycle()
    _, node, reason = r.faults[0]
    assert node == 2 and "other way" in reason and "motors.direction" in reason


def test_a_slow_ramp_through_a_reversal_is_no_stall(manual):
    """A node ramping at 4 rev/s^2 takes 1 s from +2 to -2 rev/s, below 0.1 rev/s the way it is
    sent for about 0.5 s: the stall check waits what the ramp needs on top of stall_s. Held, the
    wheel is still a stall, the ramp's time later."""
    nodes = [SimulatedODriveNode(i, vel_ramp_rate=4.0) for i in IDS]
    r = manual(nodes=nodes, input_mode="vel_ramp", stall_s=0.4, ramp_rate=4.0)
    r.arm()
    for v in (2.0, -2.0, 2.0, -2.0):
        for _ in range(150):
            r.drv.set_wheel_velocities([v, v, v])
            r.cycle()
    assert not r.faults and all(n.velocity == -2.0 for n in nodes)
    nodes[0].set_blocked()
    t0 = r.clock.now()
    while not r.faults and r.clock.now() - t0 < 3.0:
        r.drv.set_wheel_velocities([2.0, 2.0, 2.0])
        r.cycle()
    t_fault, node, reason = r.faults[0]
    assert node == 0 and "stalled" in reason
    assert t_fault - t0 <= 0.4 + 2.0 / 4.0 + 0.03  # stall_s + the ramp from 0 to 2 rev/s


def test_the_stall_check_is_off_at_zero_and_its_bounds_are_checked(manual, can_channel):
    r = manual(stall_s=0.0)
    r.arm()
    r.nodes[0].set_blocked()
    for _ in range(200):
        r.drv.set_wheel_velocities([2.0, 2.0, 2.0])
        r.cycle()
    assert not r.faults
    bus = can.Bus(channel=can_channel, interface="virtual")
    try:
        with pytest.raises(ValueError, match="stall"):
            ODriveWheelMotors(bus, [1], stall_speed=0.5, stall_command=0.5, threaded=False)
    finally:
        bus.shutdown()


def test_estop_request_errors_and_clear_errors(manual):
    r = manual()
    drv, nodes = r.drv, r.nodes
    r.arm()
    drv.estop()
    r.cycle()
    assert all(n.axis_state == AxisState.IDLE for n in nodes) and not drv.armed
    errs = r.during(drv.request_errors)
    assert set(errs) == set(IDS)
    assert all(e["active_errors"] == ESTOP_REQUESTED and e["disarm_reason_names"] == ["ESTOP_REQUESTED"] for e in errs.values())
    r.run(0.15)  # a heartbeat with the latched error
    t0 = r.clock.now()
    with pytest.raises(ArmError, match="ESTOP_REQUESTED"):
        r.during(lambda: drv.arm(timeout=1.5))
    # refused at the second heartbeat after the request (the first may predate it), not at the
    # 1.5 s timeout. arm() polls every 5 ms of REAL time while this thread cycles the manual clock,
    # so its answer may come a few cycles after that heartbeat: 50 ms of manual time is allowed.
    assert r.done_at - t0 <= 2 * 0.1 + 0.05
    assert all(n.active_errors == ESTOP_REQUESTED for n in nodes)  # refusing clears nothing
    drv.clear_errors()
    r.cycle()
    assert all(n.active_errors == 0 for n in nodes)
    r.arm()
    assert drv.armed and all(s.axis_error == 0 for s in drv.states())


def test_node_watchdog_error_stops_the_others(rig):
    """A node whose watchdog fires (here: its own short timeout vs a stalled frame) reports an
    axis error; the driver treats it as a fault and zeroes every wheel."""
    nodes = [SimulatedODriveNode(0), SimulatedODriveNode(1), SimulatedODriveNode(2)]
    drv, nodes, _, _, _, faults = rig(nodes=nodes, input_mode="passthrough")
    drv.arm()
    drv.set_wheel_velocities([1.0, 1.0, 1.0])
    assert wait_for(lambda: all(n.velocity == 1.0 for n in nodes))
    nodes[2].inject_error(WATCHDOG_TIMER_EXPIRED)  # what the firmware does when its watchdog expires
    assert wait_for(lambda: faults, timeout=0.5)
    assert faults[0][1] == 2 and "WATCHDOG_TIMER_EXPIRED" in faults[0][2]
    assert wait_for(lambda: nodes[0].velocity == 0.0 and nodes[1].velocity == 0.0, timeout=0.5)


def test_garbage_on_the_bus_is_counted_and_moves_nothing(rig):
    drv, nodes, sim, _, inj, _ = rig(input_mode="passthrough")
    drv.arm()
    rng = random.Random(1234)
    sent = 0
    for _ in range(300):
        kind = rng.randrange(6)
        node = rng.choice(IDS)
        if kind == 0:    # extended ids, any content
            m = can.Message(arbitration_id=rng.randrange(1 << 29), is_extended_id=True, data=rng.randbytes(rng.randrange(9)))
        elif kind == 1:  # wrong lengths for known commands and telemetry
            c = rng.choice([Cmd.SET_INPUT_VEL, Cmd.SET_AXIS_STATE, Cmd.SET_CONTROLLER_MODE, Cmd.HEARTBEAT, Cmd.GET_ENCODER_ESTIMATES])
            m = can.Message(arbitration_id=(node << 5) | c, is_extended_id=False, data=rng.randbytes(rng.choice([1, 2, 3, 5, 6])))
        elif kind == 2:  # unknown command ids
            c = rng.choice([0x00, 0x04, 0x05, 0x06, 0x0A, 0x0F, 0x10, 0x1F])
            m = can.Message(arbitration_id=(node << 5) | c, is_extended_id=False, data=rng.randbytes(8))
        elif kind == 3:  # NaN / inf velocity setpoints
            v = rng.choice([math.nan, math.inf, -math.inf])
            m = can.Message(arbitration_id=(node << 5) | Cmd.SET_INPUT_VEL, is_extended_id=False,
                            data=struct.pack("<ff", v, 0.0))
        elif kind == 4:  # node ids of nobody here (valid frames for nodes 10..63)
            m = p.encode_set_input_vel(rng.randrange(10, 64), 9.0)
        else:            # NaN encoder estimates claiming to be from our nodes
            m = can.Message(arbitration_id=(node << 5) | Cmd.GET_ENCODER_ESTIMATES, is_extended_id=False,
                            data=struct.pack("<ff", math.nan, math.nan))
        inj.send(m)
        sent += 1
    time.sleep(0.3)
    assert all(n.velocity == 0.0 and n.axis_state == AxisState.CLOSED_LOOP_CONTROL for n in nodes)
    assert drv.armed and drv.fault is None
    dc, sc = drv.counters, sim.counters
    assert sum(v for k, v in dc.items() if k.startswith("drop_")) >= sent * 0.9  # nearly all are junk to the host too
    assert sum(v for k, v in sc.items() if k.startswith("drop_")) >= sent * 0.9
    assert dc.get("drop_extended_id", 0) > 0 and dc.get("drop_non_finite", 0) > 0
    assert sc.get("drop_non_finite", 0) > 0 and sc.get("drop_other_node", 0) > 0 and sc.get("drop_bad_length", 0) > 0
    # and the driver still drives
    drv.set_wheel_velocities([1.0, 1.0, 1.0])
    assert wait_for(lambda: all(n.velocity == 1.0 for n in nodes))


def test_send_failures_are_counted_and_trigger_the_safe_stop(manual):
    r = manual(driver_bus_cls=FlakyBus)
    drv, nodes = r.drv, r.nodes
    r.arm()
    drv.set_wheel_velocities([1.5, 1.5, 1.5])
    r.cycle()
    r.cycle()
    assert all(n.velocity == 1.5 for n in nodes)
    drv.bus.fail = True
    drv.set_wheel_velocities([1.5, 1.5, 1.5])
    t_fail = r.cycle()
    assert r.faults and r.faults[0][0] == t_fail and r.faults[0][2] == "send failure"  # in that very tick
    assert drv.counters["send_failures"] == 3  # one per wheel of the tick
    assert drv.fault_events[0].kind == faults.CAN_SEND_FAILURE and drv.fault_events[0].reaction is faults.Reaction.RECOVER
    r.cycle()
    assert drv.counters["send_failures"] == 6
    drv.bus.fail = False
    t_back = r.clock.now()
    for _ in range(5):
        drv.set_wheel_velocities([1.5, 1.5, 1.5])
        r.cycle()
    after = r.setpoints(since=t_back)
    assert len(after) == 15 and {v for _, _, v in after} == {0.0}  # the bus is back, the wheels stay stopped
    assert nodes[0].velocity == 0.0
    r.arm()
    drv.set_wheel_velocities([0.5, 0.5, 0.5])
    r.cycle()
    r.cycle()
    assert all(n.velocity == 0.5 for n in nodes)


def test_scan_finds_nodes_with_state_and_errors(rig, can_channel):
    nodes = [SimulatedODriveNode(3), SimulatedODriveNode(7)]
    nodes[1].active_errors = nodes[1].disarm_reason = ESTOP_REQUESTED
    sim_bus = can.Bus(channel=can_channel, interface="virtual")
    host = can.Bus(channel=can_channel, interface="virtual")
    try:
        with SimulatedODriveBus(sim_bus, nodes):
            found = scan(host, listen_s=0.25)
    finally:
        host.shutdown()
        sim_bus.shutdown()
    assert sorted(found) == [3, 7]
    d7 = found[7].to_dict()
    assert d7["axis_state_name"] == "IDLE" and d7["axis_error_names"] == ["ESTOP_REQUESTED"]
    assert d7["disarm_reason_names"] == ["ESTOP_REQUESTED"]
    assert d7["fault_reaction"] == "latch"
    assert found[3].to_dict()["active_error_names"] == [] and found[3].to_dict()["fault_reaction"] is None


def test_from_config(can_channel):
    from robot.config import load_config

    cfg = load_config()
    bus = can.Bus(channel=can_channel, interface="virtual")
    try:
        with ODriveWheelMotors.from_config(cfg, bus) as drv:
            assert drv.node_ids == cfg.motors.node_ids and drv.max_wheel_speed == cfg.base.max_wheel_speed
            assert drv.period == pytest.approx(1.0 / cfg.motors.control_rate_hz)
            assert (drv.stall_s, drv.stall_command, drv.stall_speed) == (cfg.motors.stall_s, cfg.motors.stall_command,
                                                                        cfg.motors.stall_speed)
            assert drv.ramp_rate == cfg.motors.vel_ramp_rate and cfg.motors.input_mode == "vel_ramp"
        from dataclasses import replace

        off = replace(cfg, motors=replace(cfg.motors, stall_s=0.0, input_mode="passthrough"))
        with ODriveWheelMotors.from_config(off, bus) as drv:
            assert drv.stall_s == 0.0 and drv.ramp_rate == float("inf")
    finally:
        bus.shutdown()


# --- recording ---------------------------------------------------------------------------------

@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_recording_round_trip_and_replay(tmp_path, can_channel, monkeypatch, suffix):
    path = tmp_path / f"drive{suffix}"
    peer = can.Bus(channel=can_channel, interface="virtual")
    bus = open_bus("virtual", can_channel, record=path)
    assert isinstance(bus, RecordingBus)
    sent = [p.encode_set_input_vel(1, 1.5), p.encode_set_axis_state(2, 8), p.encode_request(0, Cmd.GET_ERROR)]
    received = [p.encode_heartbeat(1, 0, 8), p.encode_encoder_estimates(1, 0.25, 1.5)]
    for m in sent:
        bus.send(m)
    for m in received:
        peer.send(m)
    got = [bus.recv(timeout=1.0) for _ in received]
    assert all(g is not None for g in got)
    bus.shutdown()
    frames = list(can.LogReader(str(path)))
    assert len(frames) == 5
    key = lambda m: (m.arbitration_id, bytes(m.data) if not m.is_remote_frame else b"RTR", m.is_remote_frame)
    assert sorted(map(key, frames)) == sorted(map(key, sent + received))
    tx = [m for m in frames if m.arbitration_id in (0x02D, 0x047, 0x003)]
    assert p.decode_command(tx[0]).args == (1.5, 0.0)
    assert p.decode_telemetry([m for m in frames if m.arbitration_id == 0x029][0]) == p.EncoderEstimates(1, 0.25, 1.5)

    # python -m can.player, in process, into a virtual bus on a fresh channel
    from can import player as can_player

    listener = can.Bus(channel=can_channel + "-replay", interface="virtual")
    try:
        monkeypatch.setattr(sys, "argv", ["can.player", "-i", "virtual", "-c", can_channel + "-replay",
                                          "--ignore-timestamps", str(path)])
        can_player.main()
        replayed = []
        while (m := listener.recv(timeout=0.2)) is not None:
            replayed.append(m)
    finally:
        listener.shutdown()
        peer.shutdown()
    assert sorted(map(key, replayed)) == sorted(map(key, sent + received))


def test_blf_recording_takes_a_channel_whose_number_is_beyond_16_bits(tmp_path, can_channel):
    # BLF numbers channels from the name's trailing digits in 16 bits; a virtual bus named
    # "...-684173" used to raise struct.error out of recv(), into the driver's receive thread
    channel = can_channel + "-684173"
    path = tmp_path / "drive.blf"
    peer = can.Bus(channel=channel, interface="virtual")
    bus = open_bus("virtual", channel, record=path)
    try:
        bus.send(p.encode_set_input_vel(1, 1.5))
        peer.send(p.encode_heartbeat(1, 0, 8))
        assert bus.recv(timeout=1.0) is not None
    finally:
        bus.shutdown()
        peer.shutdown()
    assert bus.recorder.write_errors == 0
    assert sorted(m.arbitration_id for m in can.LogReader(str(path))) == [0x021, 0x02D]


def test_a_recording_that_cannot_write_counts_the_drop_and_the_bus_goes_on(tmp_path, can_channel):
    path = tmp_path / "drive.log"
    peer = can.Bus(channel=can_channel, interface="virtual")
    bus = open_bus("virtual", can_channel, record=path)
    try:
        bus.recorder._writer.file.close()  # the file went away under the writer (a full or pulled disk)
        bus.send(p.encode_set_input_vel(1, 1.5))
        peer.send(p.encode_heartbeat(1, 0, 8))
        got = bus.recv(timeout=1.0)
        assert got is not None and got.arbitration_id == 0x021
        assert peer.recv(timeout=1.0).arbitration_id == 0x02D  # the send went out all the same
    finally:
        bus.shutdown()
        peer.shutdown()
    assert bus.recorder.write_errors == 2 and bus.recorder.frames == 0


def test_udp_multicast_refused_outside_a_private_namespace():
    import socket

    if all(name == "lo" for _, name in socket.if_nameindex()):
        pytest.skip("this namespace has only lo: the guard has nothing to refuse here")
    with pytest.raises(BusOpenError, match="private network namespace"):
        open_bus("udp_multicast", "239.74.163.9")


def test_open_bus_bad_interface_is_a_typed_error():
    with pytest.raises(BusOpenError):
        open_bus("no-such-interface", "x")


# --- setpoint expiry and fault events ------------------------------------------------------------

def test_a_setpoint_expires_to_zero_after_its_timeout_manual_clock(manual):
    timeout = 0.095  # between two ticks, so float rounding cannot move the expiry by a tick
    r = manual(setpoint_timeout_s=timeout)
    drv, nodes = r.drv, r.nodes
    r.arm()
    # refreshed every tick, an unchanged setpoint lives as long as the caller does
    for _ in range(50):
        drv.set_wheel_velocities([2.0, 2.0, 2.0])
        r.cycle(0.01)
    assert drv.counters["setpoints_expired"] == 0 and all(n.velocity == 2.0 for n in nodes)
    t_set = drv.setpoint_stamp
    assert t_set == pytest.approx(r.clock.now() - 0.01)  # given just before the last tick
    # the caller stops refreshing: the setpoint goes on the bus while it is at most the timeout old,
    # zero from the first tick at which it is older
    r.run(0.2, dt=0.01)
    sent = r.setpoints(since=t_set)
    live = [(t, v) for t, n, v in sent if n == 0 and t - t_set < timeout]
    dead = [(t, v) for t, n, v in sent if n == 0 and t - t_set > timeout]
    assert {v for _, v in live} == {2.0} and len(live) == 9  # the ticks at 0.01 .. 0.09 s
    assert dead and {v for _, v in dead} == {0.0} and len(live) + len(dead) == 21
    assert dead[0][0] - t_set <= timeout + 0.01 + 1e-9  # within the timeout and one tick
    assert all(n.velocity == 0.0 for n in nodes)
    assert [s.commanded_velocity for s in drv.states()] == [0.0] * 3  # what is on the bus
    c = drv.counters
    assert c["setpoints_expired"] == 1 and c["expired_ticks"] == len(dead)
    assert drv.armed and drv.fault is None  # not a fault: the next setpoint moves the wheels again
    drv.set_wheel_velocities([1.0, 1.0, 1.0])
    r.cycle()
    assert [v for _, _, v in r.setpoints()[-3:]] == [1.0] * 3 and drv.counters["setpoints_expired"] == 1
    r.run(0.2)
    assert drv.counters["setpoints_expired"] == 2


def test_setpoint_timeout_must_be_positive(can_channel):
    bus = can.Bus(channel=can_channel, interface="virtual")
    try:
        for bad in (0.0, -0.1, math.nan):
            with pytest.raises(ValueError, match="setpoint_timeout_s"):
                ODriveWheelMotors(bus, [0], setpoint_timeout_s=bad, threaded=False)
    finally:
        bus.shutdown()


def test_a_blocked_control_loop_puts_zero_on_the_bus_within_timeout_and_one_tick(rig):
    """A caller's control loop (50 Hz, refreshing every tick) hangs on an event the test holds;
    the driver's own 100 Hz thread keeps running and must put Set_Input_Vel 0 on the bus for every
    wheel within setpoint_timeout_s + one control period of the last refresh (plus the scheduler's
    allowance), or, if its own thread woke late, in its first tick after the timeout."""
    # the driver on the frames' clock (epoch s), so its stamp of the last refresh compares with them
    drv, nodes, _, tap, _, faults_seen = rig(input_mode="passthrough", setpoint_timeout_s=0.1, clock=EpochClock())
    drv.arm()
    hang, release, stop = threading.Event(), threading.Event(), threading.Event()

    def control_loop():
        while not stop.is_set():
            if hang.is_set():
                release.wait()  # the hung loop
                continue
            drv.set_wheel_velocities([2.0, 2.0, 2.0])
            time.sleep(0.02)

    th = threading.Thread(target=control_loop, daemon=True)
    th.start()
    try:
        assert wait_for(lambda: all(n.velocity == 2.0 for n in nodes), 2.0)
        expired0 = drv.counters["setpoints_expired"]  # a starved caller may have let one expire already
        hang.set()
        time.sleep(0.03)  # the loop is now blocked
        t_last = drv.setpoint_stamp  # its last refresh, as the driver stamped it
        def zeros():
            got = {k: zero_timing(tap.velocities(k), t_last, drv.period) for k in IDS}
            return got if None not in got.values() else None

        assert wait_for(lambda: zeros() is not None, 1.0), "no zero on the bus"
        timings = zeros()
        for k, tm in timings.items():
            why = check_expiry(tm, 0.1, drv.period)
            assert why is None, f"node {k}: {why}"
            assert tm.took > 0.1  # and not before the setpoint was really that old
        took = max(tm.took for tm in timings.values())
        assert wait_for(lambda: all(n.velocity == 0.0 for n in nodes), 0.5)
        assert drv.counters["setpoints_expired"] == expired0 + 1 and not faults_seen and drv.armed
        release.set()
        hang.clear()
        assert wait_for(lambda: all(n.velocity == 2.0 for n in nodes), 1.0)  # resumes with fresh setpoints
    finally:
        stop.set()
        release.set()
        th.join(1.0)
    print(f"\nblocked loop -> zero on the bus {took * 1e3:.1f} ms after the last setpoint (bound 110 ms)")


@pytest.mark.parametrize("bits, reaction", [(DC_BUS_OVER_CURRENT, faults.Reaction.LATCH),
                                            (ESTOP_REQUESTED, faults.Reaction.LATCH),
                                            (0x20, faults.Reaction.LATCH),  # DRV_FAULT
                                            (WATCHDOG_TIMER_EXPIRED, faults.Reaction.RECOVER)])
def test_a_node_reporting_an_axis_error_stops_every_wheel_with_the_policy_s_reaction(manual, bits, reaction):
    r = manual()
    drv, nodes = r.drv, r.nodes
    r.arm()
    for _ in range(3):
        drv.set_wheel_velocities([1.0, 1.0, 1.0])
        r.cycle()
    nodes[1].inject_error(bits)
    for _ in range(15):  # a heartbeat period and a half
        drv.set_wheel_velocities([1.0, 1.0, 1.0])
        r.cycle()
    assert r.faults and r.faults[0][1] == 1
    ev = drv.fault_events[0]
    assert ev.kind == faults.AXIS_ERROR and ev.node_id == 1 and ev.bits == bits and ev.reaction is reaction
    assert p.error_names(bits)[0] in drv.fault
    assert all(n.velocity == 0.0 for n in nodes)
    assert {v for _, _, v in r.setpoints()[-9:]} == {0.0}


@pytest.mark.parametrize("key, value, expected", [("setpoint_timeout_s", 0.0, "expected >= 0.001"),
                                                  ("setpoint_timeout_s", -0.1, "expected >= 0.001"),
                                                  ("setpoint_timeout_s", 0.005, "expected at least one control period"),
                                                  ("max_recoveries", -1, "expected >= 0"),
                                                  ("max_recoveries", 1.5, "expected an integer"),
                                                  ("recovery_window_s", 0.0, "expected >= 1.0")])
def test_fault_policy_config_is_validated(key, value, expected):
    from robot.config import ConfigError, config_from_dict

    with pytest.raises(ConfigError, match=f"robot.toml: motors.{key}: {expected}"):
        config_from_dict({"motors": {key: value}}, "robot.toml")
    cfg = config_from_dict({"motors": {"setpoint_timeout_s": 0.25, "max_recoveries": 0, "recovery_window_s": 5}})
    assert (cfg.motors.setpoint_timeout_s, cfg.motors.max_recoveries, cfg.motors.recovery_window_s) == (0.25, 0, 5.0)
