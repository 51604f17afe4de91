"""ODriveWheelMotors against SimulatedODriveBus on a python-can virtual bus, in process, with a
third bus object on the same channel that watches (and injects) frames; and the frame recorder."""
import math
import random
import struct
import sys
import threading
import time

import can
from can.interfaces.virtual import VirtualBus
import pytest

from drivers.can_bus import BusOpenError, RecordingBus, open_bus
from drivers.odrive import protocol as p
from drivers.odrive.driver import ODriveWheelMotors, scan
from drivers.odrive.protocol import AxisState, Cmd
from robot.hal import ArmError, MotorHealth, NotArmedError, SetpointError, WheelMotors
from sim_backend.odrive_node import ESTOP_REQUESTED, SimulatedODriveBus, SimulatedODriveNode

pytestmark = pytest.mark.timeout(30)

IDS = [0, 1, 2]


class Tap(can.Listener):
    """Records every frame seen on the bus by an independent bus object (what a CAN analyser sees)."""

    def __init__(self, bus):
        self.frames: list[can.Message] = []
        self.lock = threading.Lock()
        self.notifier = can.Notifier(bus, [self])

    def on_message_received(self, msg):
        with self.lock:
            self.frames.append(msg)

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


def wait_for(pred, timeout=2.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.002)
    return False


def test_is_a_wheel_motors_and_arms_with_confirmation(rig):
    drv, nodes, sim, tap, _, _ = rig()
    assert isinstance(drv, WheelMotors) and drv.wheel_count == 3
    assert not drv.armed
    t0 = time.monotonic()
    drv.arm()
    took = time.monotonic() - t0
    assert drv.armed
    # confirmed by a heartbeat: at least the closed-loop delay, at most a heartbeat period more
    assert 0.05 <= took < 0.05 + 0.1 + 0.1  # + scheduling slack on a loaded 2-core machine
    assert all(n.axis_state == AxisState.CLOSED_LOOP_CONTROL and n.control_mode == 2 and n.input_mode == 2 for n in nodes)
    assert all(s.health == MotorHealth.OK and s.axis_state == AxisState.CLOSED_LOOP_CONTROL for s in drv.states())
    drv.disarm()
    assert wait_for(lambda: all(n.axis_state == AxisState.IDLE for n in nodes))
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


def test_setpoints_reach_the_nodes_and_encoders_come_back(rig):
    drv, nodes, _, tap, _, _ = rig(directions=[1, -1, 1], input_mode="passthrough")
    drv.arm()
    drv.set_wheel_velocities([1.0, 2.0, -3.0])
    assert wait_for(lambda: [n.velocity for n in nodes] == [1.0, -2.0, -3.0])
    time.sleep(0.05)
    st = drv.states()
    assert [s.velocity for s in st] == pytest.approx([1.0, 2.0, -3.0])  # back in kinematic signs
    assert [s.commanded_velocity for s in st] == [1.0, 2.0, -3.0]
    assert st[1].position == pytest.approx(-nodes[1].position, abs=0.05)
    assert st[0].position > 0
    # one batch per tick: 100 Hz per wheel (give or take the edges of the window)
    t = time.time()
    time.sleep(0.5)
    per_node = [sum(1 for ts, n, _ in tap.setpoints(t) if n == k and ts < t + 0.5) for k in IDS]
    assert all(40 <= c <= 60 for c in per_node), per_node


def test_bad_setpoints_are_refused_and_never_move_a_wheel(rig):
    drv, nodes, _, _, _, _ = rig(max_wheel_speed=5.0, input_mode="passthrough")
    with pytest.raises(NotArmedError):
        drv.set_wheel_velocities([0.0, 0.0, 0.0])
    drv.arm()
    for bad in ([math.nan, 0, 0], [0, math.inf, 0], [0, 0, -math.inf], [1.0, 1.0], [1, 2, 3, 4], ["x", 0, 0], None):
        with pytest.raises(SetpointError):
            drv.set_wheel_velocities(bad)
    time.sleep(0.1)
    assert all(n.velocity == 0.0 and n.axis_state == AxisState.CLOSED_LOOP_CONTROL for n in nodes)
    drv.set_wheel_velocities([100.0, -100.0, 1.0])
    assert wait_for(lambda: [n.velocity for n in nodes] == [5.0, -5.0, 1.0])
    assert drv.counters["clamped"] == 1


def test_losing_a_node_is_reported_within_3_periods_and_all_wheels_go_to_zero(rig):
    drv, nodes, _, tap, _, faults = rig(input_mode="passthrough")
    drv.arm()
    drv.set_wheel_velocities([2.0, 2.0, 2.0])
    assert wait_for(lambda: all(n.velocity == 2.0 for n in nodes))
    t_off_wall, t_off = time.time(), time.monotonic()
    nodes[1].online = False
    assert wait_for(lambda: faults, timeout=1.0)
    t_fault, node, reason = faults[0]
    assert node == 1 and "heartbeat" in reason
    assert t_fault - t_off <= 3 * 0.1 + 0.03  # 3 heartbeat periods plus one control tick and slack
    assert t_fault - t_off >= 0.2  # and not before two periods had really passed without one
    assert drv.states()[1].health == MotorHealth.MISSING
    time.sleep(0.2)
    frames = tap.setpoints(t_off_wall)
    after = [(n, v) for ts, n, v in frames if ts > t_off_wall + (t_fault - t_off) + 0.011]
    before = [(n, v) for ts, n, v in frames if ts < t_off_wall + 0.1]
    assert before and all(v == 2.0 for _, v in before)
    assert len(after) >= 2 * 15 and all(v == 0.0 for _, v in after)  # every wheel commanded zero
    assert {n for n, _ in after} == set(IDS)
    assert nodes[0].velocity == 0.0 and nodes[2].velocity == 0.0
    drv.set_wheel_velocities([1.0, 1.0, 1.0])  # still "armed", but the safe stop holds
    time.sleep(0.05)
    assert nodes[0].velocity == 0.0 and drv.fault is not None
    assert len(faults) == 1  # reported once


def test_estop_request_errors_and_clear_errors(rig):
    drv, nodes, _, _, _, _ = rig()
    drv.arm()
    drv.estop()
    assert wait_for(lambda: all(n.axis_state == AxisState.IDLE for n in nodes))
    errs = drv.request_errors()
    assert set(errs) == set(IDS)
    assert all(e["active_errors"] == ESTOP_REQUESTED and e["disarm_reason_names"] == ["ESTOP_REQUESTED"] for e in errs.values())
    time.sleep(0.15)  # a heartbeat with the latched error
    t0 = time.monotonic()
    with pytest.raises(ArmError, match="ESTOP_REQUESTED"):
        drv.arm(timeout=1.5)
    assert time.monotonic() - t0 < 0.5  # refused at the first heartbeat, no waiting for the timeout
    drv.clear_errors()
    assert wait_for(lambda: all(n.active_errors == 0 for n in nodes))
    time.sleep(0.12)  # let every node's heartbeat show the cleared state
    drv.arm()
    assert drv.armed and all(s.axis_error == 0 for s in drv.states())


def test_node_watchdog_error_stops_the_others(rig):
    """A node whose watchdog fires (here: its own short timeout vs a stalled frame) reports an
    axis error; the driver treats it as a fault and zeroes every wheel."""
    nodes = [SimulatedODriveNode(0), SimulatedODriveNode(1), SimulatedODriveNode(2)]
    drv, nodes, _, _, _, faults = rig(nodes=nodes, input_mode="passthrough")
    drv.arm()
    drv.set_wheel_velocities([1.0, 1.0, 1.0])
    assert wait_for(lambda: all(n.velocity == 1.0 for n in nodes))
    nodes[2]._disarm(0x1000000)  # what the firmware does when its watchdog expires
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


def test_send_failures_are_counted_and_trigger_the_safe_stop(rig):
    drv, nodes, _, tap, _, faults = rig(driver_bus_cls=FlakyBus, input_mode="passthrough")
    drv.arm()
    drv.set_wheel_velocities([1.5, 1.5, 1.5])
    assert wait_for(lambda: all(n.velocity == 1.5 for n in nodes))
    drv.bus.fail = True
    assert wait_for(lambda: faults, timeout=0.5)
    assert faults[0][2] == "send failure"
    time.sleep(0.05)
    assert drv.counters["send_failures"] >= 3
    drv.bus.fail = False
    t = time.time()
    time.sleep(0.1)
    after = tap.setpoints(t)
    assert after and all(v == 0.0 for _, _, v in after)  # the bus is back, the wheels stay stopped
    assert drv._ctl_thread.is_alive()
    drv.arm()
    drv.set_wheel_velocities([0.5, 0.5, 0.5])
    assert wait_for(lambda: all(n.velocity == 0.5 for n in nodes))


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
    assert found[3].to_dict()["active_error_names"] == []


def test_from_config(can_channel):
    from robot.config import load_config

    cfg = load_config()
    bus = can.Bus(channel=can_channel, interface="virtual")
    try:
        with ODriveWheelMotors.from_config(cfg, bus) as drv:
            assert drv.node_ids == cfg.motors.node_ids and drv.max_wheel_speed == cfg.base.max_wheel_speed
            assert drv.period == pytest.approx(1.0 / cfg.motors.control_rate_hz)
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


def test_udp_multicast_refused_outside_a_private_namespace():
    import socket

    if all(name == "lo" for _, name in socket.if_nameindex()):
        pytest.skip("this namespace has only lo: the guard has nothing to refuse here")
    with pytest.raises(BusOpenError, match="private network namespace"):
        open_bus("udp_multicast", "239.74.163.9")


def test_open_bus_bad_interface_is_a_typed_error():
    with pytest.raises(BusOpenError):
        open_bus("no-such-interface", "x")
