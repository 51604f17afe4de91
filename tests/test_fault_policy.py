"""The fault policy: the table and the recovery budget (pure, manual clock), the table in
docs/deploy.md, and each fault class's reaction in the daemon, sim-in-the-loop (real PyBullet
world, simulated ODrive nodes on a python-can virtual bus, the real driver and its 100 Hz thread,
zenoh on loopback). Faults are injected where they arise on a robot: a node reporting an axis
error or going silent, the daemon's control loop hanging."""
import dataclasses
import re
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from drivers.odrive import faults
from drivers.odrive.faults import (BIT_RULES, FAULT_POLICY, RecoveryBudget, Reaction, latched_bits,
                                   policy_table_markdown, reaction_for_bits)
from drivers.odrive.protocol import ERROR_BITS, Cmd
from intentbot.daemon import Daemon, DaemonOptions
from intentbot.lifecycle import State
from intentbot.safety import Decision, Mode
from robot import wire, zenoh_net
from robot.config import load_config
from robot.health import Health
from robot.kinematics import Twist

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bus_timing import check_expiry, zero_timing  # noqa: E402
from conftest import wait_for  # noqa: E402
from zenoh_util import endpoint, free_port  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
BIT = {name: bit for bit, name in ERROR_BITS.items()}


# --- the table ---------------------------------------------------------------------------------

def test_every_odrive_error_bit_has_a_row_and_only_the_link_faults_recover():
    assert [r.fault for r in BIT_RULES] == list(ERROR_BITS.values())
    assert len({r.fault for r in FAULT_POLICY}) == len(FAULT_POLICY)
    recover = {r.fault for r in FAULT_POLICY if r.reaction is Reaction.RECOVER}
    assert recover == {faults.HEARTBEAT_LOST, faults.CAN_SEND_FAILURE, "WATCHDOG_TIMER_EXPIRED"}
    resume = {r.fault for r in FAULT_POLICY if r.reaction is Reaction.RESUME}
    assert resume == {faults.SETPOINT_EXPIRED, faults.STALE_INPUT}
    for name in ("DC_BUS_OVER_CURRENT", "CURRENT_LIMIT_VIOLATION", "DRV_FAULT", "MISSING_ESTIMATE", "MOTOR_OVER_TEMP",
                 "INVERTER_OVER_TEMP", "THERMISTOR_DISCONNECTED", "SPINOUT_DETECTED", "BRAKE_RESISTOR_DISARMED",
                 "DC_BUS_OVER_REGEN_CURRENT", "ESTOP_REQUESTED", "CALIBRATION_ERROR"):
        assert reaction_for_bits(BIT[name]) is Reaction.LATCH, name


def test_bits_combine_to_the_worst_reaction_and_unknown_bits_latch():
    wd, oc = BIT["WATCHDOG_TIMER_EXPIRED"], BIT["DC_BUS_OVER_CURRENT"]
    assert reaction_for_bits(0) is Reaction.RESUME
    assert reaction_for_bits(wd) is Reaction.RECOVER
    assert reaction_for_bits(wd | oc) is Reaction.LATCH
    assert latched_bits(wd | oc) == oc and latched_bits(wd) == 0
    for unknown in (0x80, 0x20000, 0x20000000, 0x80000000):
        assert unknown not in ERROR_BITS
        assert reaction_for_bits(unknown) is Reaction.LATCH and reaction_for_bits(wd | unknown) is Reaction.LATCH
        assert latched_bits(wd | unknown) == unknown
    ev = faults.FaultEvent("some_new_kind", 1, 0, "?")
    assert ev.reaction is Reaction.LATCH  # a kind without a row latches too
    assert faults.reaction_for_events([faults.FaultEvent(faults.HEARTBEAT_LOST, 1),
                                       faults.FaultEvent(faults.AXIS_ERROR, 1, oc)]) is Reaction.LATCH


def test_the_deploy_doc_shows_the_policy_table():
    doc = (ROOT / "docs" / "deploy.md").read_text()
    m = re.search(r"^## \d*\.? ?Fault policy\n(.*?)(?=^## |\Z)", doc, re.S | re.M)
    assert m, "docs/deploy.md has no 'Fault policy' section"
    assert policy_table_markdown() in m.group(1), "the table in docs/deploy.md differs from drivers/odrive/faults.py"


def test_recovery_budget_is_a_sliding_window_that_a_success_does_not_refill():
    b = RecoveryBudget(3, 60.0)
    assert [b.try_spend(t) for t in (0.0, 10.0, 20.0)] == [True, True, True]
    assert b.used(30.0) == 3
    assert not b.try_spend(30.0) and not b.try_spend(59.9)  # the 4th in the window latches
    assert b.used(59.9) == 3  # a refused one is not spent
    assert b.try_spend(60.0)  # the one at 0 s left the window
    assert not b.try_spend(65.0)
    assert b.try_spend(80.0) and b.try_spend(80.0) and not b.try_spend(80.0)  # 10 s and 20 s left it too
    b.reset()  # an operator's activation
    assert b.used(80.0) == 0 and b.try_spend(80.0)
    assert not RecoveryBudget(0, 60.0).try_spend(0.0)  # 0: never recover automatically
    with pytest.raises(ValueError):
        RecoveryBudget(3, 0.0)


def test_flapping_link_fault_latches_at_the_window_bound_manual_clock():
    """The supervisor's decisions on a manual clock: a heartbeat that comes and goes every 5 s is
    recovered 3 times, the 4th within 60 s latches although every re-arm in between succeeded;
    after the window it recovers again; an operator's activation gives the budget back."""
    policy = faults.RecoveryPolicy(3, 60.0)
    lost = [faults.FaultEvent(faults.HEARTBEAT_LOST, 1, 0, "heartbeat missing")]
    verdicts = [policy.on_fault(lost, t) for t in (0.0, 5.0, 10.0, 15.0)]  # re-armed fine in between
    assert [v.reaction for v in verdicts] == [Reaction.RECOVER] * 3 + [Reaction.LATCH]
    assert verdicts[3].reason == "node 1: heartbeat missing (already 3 automatic recoveries within 60 s)"
    assert policy.on_fault(lost, 59.9).reaction is Reaction.LATCH
    assert policy.on_fault(lost, 60.0).reaction is Reaction.RECOVER  # the one at 0 s left the window
    policy.reset()
    assert [policy.on_fault(lost, 61.0).reaction for _ in range(4)] == [Reaction.RECOVER] * 3 + [Reaction.LATCH]


def test_the_supervisor_latches_what_the_policy_latches_and_never_spends_a_recovery_on_it():
    policy = faults.RecoveryPolicy(3, 60.0)
    oc = faults.FaultEvent(faults.AXIS_ERROR, 2, BIT["DC_BUS_OVER_CURRENT"], "axis error DC_BUS_OVER_CURRENT")
    lost = faults.FaultEvent(faults.HEARTBEAT_LOST, 1, 0, "heartbeat missing")
    v = policy.on_fault([lost, oc], 0.0)
    assert v.reaction is Reaction.LATCH and v.reason == "node 2: axis error DC_BUS_OVER_CURRENT"
    assert policy.budget.used(0.0) == 0
    # before clearing: a node that answers Get_Error with a latching bit latches the episode
    assert policy.on_node_errors({0: 0, 1: BIT["WATCHDOG_TIMER_EXPIRED"]}) is None
    v = policy.on_node_errors({0: BIT["WATCHDOG_TIMER_EXPIRED"] | BIT["ESTOP_REQUESTED"], 1: 0})
    assert v.reaction is Reaction.LATCH and v.reason == "node 0: axis error ESTOP_REQUESTED"


# --- the daemon --------------------------------------------------------------------------------

def sim_cfg(channel: str, **motors):
    cfg = load_config(None)
    return dataclasses.replace(cfg, can=dataclasses.replace(cfg.can, channel=channel),
                               camera=dataclasses.replace(cfg.camera, render="geometric"),
                               motors=dataclasses.replace(cfg.motors, **motors))


@pytest.fixture
def make_daemon(can_channel):
    made = []

    def make(motors=None, **kw):
        d = Daemon(sim_cfg(can_channel, **(motors or {})), DaemonOptions(sim=True, listen=[endpoint(free_port())], **kw))
        made.append(d)
        return d.start()

    yield make
    for d in made:
        d.stop()


class Tap(can.Listener):
    """Every Set_Input_Vel on the bus as (send time epoch s, node, vel), from its own bus object."""

    def __init__(self, channel: str):
        self.bus = can.Bus(channel=channel, interface="virtual")
        self.frames: list[tuple[float, int, float]] = []
        self.lock = threading.Lock()
        self.notifier = can.Notifier(self.bus, [self])

    def on_message_received(self, m):
        if not m.is_extended_id and not m.is_remote_frame and m.arbitration_id & 0x1F == Cmd.SET_INPUT_VEL:
            import struct

            with self.lock:
                self.frames.append((m.timestamp, m.arbitration_id >> 5, struct.unpack_from("<f", bytes(m.data))[0]))

    def velocities(self, node: int) -> list[tuple[float, float]]:
        with self.lock:
            return [(t, v) for t, n, v in self.frames if n == node]

    def close(self):
        self.notifier.stop()
        self.bus.shutdown()


def all_still(d) -> bool:
    return all(n.velocity == 0.0 for n in d.sim.node_bus.nodes.values())


@pytest.mark.timeout(40)
def test_hung_daemon_control_loop_zero_on_the_bus_within_timeout_and_one_tick(make_daemon, can_channel):
    d = make_daemon()
    assert d.lifecycle.state is State.ACTIVE, d.health.snapshot().get("base")
    hang, release = threading.Event(), threading.Event()
    last = {}

    def decide():  # the control loop's first step; the test makes it hang here
        if hang.is_set():
            release.wait()
        last["t"] = time.time()  # epoch s: the clock of the frames' stamps; the refresh follows at once
        return Decision(Mode.TELEOP, Twist(0.0, 0.0, 1.0), "test: turning")

    d.arbiter.decide = decide
    tap = Tap(can_channel)
    try:
        assert wait_for(lambda: all(abs(n.velocity) > 0.5 for n in d.sim.node_bus.nodes.values()), 3.0) is not None
        expired0 = d.motors.counters["setpoints_expired"]  # a starved loop may have let one expire already
        hang.set()
        time.sleep(0.05)  # the loop is now stuck inside decide(); its last refresh was at last["t"]
        t_last = last["t"]
        timeout, period = d.cfg.motors.setpoint_timeout_s, d.motors.period
        ids = sorted(d.sim.node_bus.nodes)

        def zeros():
            got = {k: zero_timing(tap.velocities(k), t_last, period) for k in ids}
            return got if None not in got.values() else None

        assert wait_for(lambda: zeros() is not None, 1.0), "no zero on the bus"
        for k, tm in zeros().items():
            why = check_expiry(tm, timeout, period)
            assert why is None, f"node {k}: {why}"
        took = max(tm.took for tm in zeros().values())
        bound = timeout + period
        assert wait_for(lambda: all_still(d), 1.0) is not None  # the wheels really stop (ramp)
        # the expiry is counted and visible in health while the loop is still stuck
        assert wait_for(lambda: d.health.snapshot()["base"].counters.get("setpoints_expired") == expired0 + 1, 1.0)
        assert wait_for(lambda: d.health.state("control") is Health.DEGRADED, 1.0) is not None
        assert d.lifecycle.state is State.ACTIVE and d.motors.armed and d.base_fault is None  # resume, not a fault
        hang.clear()
        release.set()
        assert wait_for(lambda: all(abs(n.velocity) > 0.5 for n in d.sim.node_bus.nodes.values()), 2.0) is not None
        assert wait_for(lambda: d.health.state("control") is Health.OK, 1.0) is not None
    finally:
        hang.clear()
        release.set()
        tap.close()
    print(f"\nhung control loop -> zero on the bus {took * 1e3:.1f} ms after the last refresh (bound {bound * 1e3:.0f} ms)")


def _activate_over_zenoh(d) -> None:
    with zenoh_net.open_session(connect=[d.opt.listen[0]]) as tool:
        lc = zenoh_net.Publisher(tool, d.robot_id, "cmd/lifecycle")
        assert wait_for(lambda: lc.matched), "the daemon's command subscription never matched"
        lc.put(wire.LifecycleCmd("activate", robot_id=d.robot_id))
        assert wait_for(lambda: d.lifecycle.state is State.ACTIVE, 3.0), d.health.snapshot().get("base")


@pytest.mark.timeout(40)
@pytest.mark.parametrize("name", ["DC_BUS_OVER_CURRENT", "ESTOP_REQUESTED", "DRV_FAULT"])
def test_a_latching_axis_error_leaves_active_until_an_operator_activates(make_daemon, name):
    d = make_daemon()
    nodes = d.sim.node_bus.nodes
    assert d.lifecycle.state is State.ACTIVE, d.health.snapshot().get("base")
    with d.sim.node_bus.lock:
        nodes[1].inject_error(BIT[name])
    assert wait_for(lambda: d.lifecycle.state is State.CONFIGURED and d.base_latched, 2.0) is not None
    assert name in d.base_latched and not d.motors.armed
    base = d.health.snapshot()["base"]
    assert base.state is Health.FAULT and name in base.last_error and "latched" in base.last_error
    assert wait_for(lambda: all_still(d), 2.0) is not None
    assert d.lifecycle.history[-1].reason.startswith("latched")
    time.sleep(1.0)  # nothing clears it by itself
    assert d.lifecycle.state is State.CONFIGURED and d.counters["rearm_tries"] == 0 and d.counters["recoveries"] == 0
    assert nodes[1].active_errors & BIT[name] and d.health.state("base") is Health.FAULT
    _activate_over_zenoh(d)  # the operator
    assert wait_for(lambda: d.lifecycle.state is State.ACTIVE and d.motors.armed, 3.0) is not None
    assert nodes[1].active_errors == 0 and d.base_latched is None and d.health.state("base") is Health.OK


@pytest.mark.timeout(40)
def test_watchdog_expiry_is_recovered_by_itself(make_daemon):
    d = make_daemon()
    node = d.sim.node_bus.nodes[2]
    with d.sim.node_bus.lock:
        node.inject_error(BIT["WATCHDOG_TIMER_EXPIRED"])
    assert wait_for(lambda: d.counters["recoveries"] == 1, 2.0) is not None
    assert wait_for(lambda: d.base_fault is None and d.motors.armed and d.counters["rearms"] == 1, 3.0) is not None
    assert d.lifecycle.state is State.ACTIVE and d.base_latched is None and node.active_errors == 0


@pytest.mark.timeout(60)
def test_flapping_heartbeat_latches_at_the_recovery_bound(make_daemon):
    """Heartbeat lost and back, again and again: recovered max_recoveries times (each re-arm a
    success), then latched; an operator's activate gives the budget back."""
    d = make_daemon(motors={"max_recoveries": 2, "recovery_window_s": 60.0})
    node = d.sim.node_bus.nodes[1]
    for k in range(2):
        node.set_silent(True)
        assert wait_for(lambda: d.base_fault is not None, 2.0) is not None
        node.set_silent(False)
        assert wait_for(lambda: d.base_fault is None and d.motors.armed, 5.0) is not None, f"flap {k}: {d.counters}"
        assert d.counters["rearms"] == k + 1 and d.lifecycle.state is State.ACTIVE
    node.set_silent(True)
    assert wait_for(lambda: d.lifecycle.state is State.CONFIGURED, 2.0) is not None
    assert "heartbeat" in d.base_latched and "2 automatic recoveries" in d.base_latched
    assert d.counters["recoveries"] == 2 and d.health.state("base") is Health.FAULT
    node.set_silent(False)
    time.sleep(0.5)
    assert d.lifecycle.state is State.CONFIGURED  # the link is back, but it stays latched
    _activate_over_zenoh(d)
    assert wait_for(lambda: d.lifecycle.state is State.ACTIVE and d.motors.armed, 3.0) is not None
    node.set_silent(True)  # a fresh budget after the operator's activation
    assert wait_for(lambda: d.counters["recoveries"] == 3, 2.0) is not None
    node.set_silent(False)
    assert wait_for(lambda: d.base_fault is None and d.motors.armed, 5.0) is not None


@pytest.mark.timeout(40)
def test_an_over_current_behind_a_lost_heartbeat_is_never_cleared(make_daemon):
    d = make_daemon()
    node = d.sim.node_bus.nodes[0]
    node.set_silent(True)
    assert wait_for(lambda: d.base_fault is not None and d.counters["rearm_tries"] >= 1, 3.0) is not None
    with d.sim.node_bus.lock:
        node.inject_error(BIT["DC_BUS_OVER_CURRENT"])  # while nobody can hear it
    node.set_silent(False)
    assert wait_for(lambda: d.lifecycle.state is State.CONFIGURED, 5.0) is not None
    assert "DC_BUS_OVER_CURRENT" in d.base_latched
    time.sleep(0.3)
    assert node.active_errors & BIT["DC_BUS_OVER_CURRENT"] and d.counters["rearms"] == 0


@pytest.mark.timeout(40)
def test_an_estop_during_an_automatic_re_arm_wins(make_daemon):
    """The operator's estop arrives while the supervisor re-arms after a recoverable fault: the
    estop's latch holds, nothing stays armed, the re-arm is not counted as one."""
    d = make_daemon()
    real_arm = d.motors.arm

    def arm_then_estop(timeout=None):  # the estop lands just as the nodes confirm closed loop
        real_arm(timeout)
        d.estop("operator estop")

    d.motors.arm = arm_then_estop
    with d.sim.node_bus.lock:
        d.sim.node_bus.nodes[0].inject_error(BIT["WATCHDOG_TIMER_EXPIRED"])
    assert wait_for(lambda: d.lifecycle.state is State.CONFIGURED, 3.0), d.counters
    time.sleep(0.3)
    assert d.arbiter.estopped and not d.motors.armed and d.counters["rearms"] == 0
    assert d.health.state("base") is Health.FAULT  # not "re-armed"
    assert all(n.axis_state == 1 for n in d.sim.node_bus.nodes.values())  # IDLE


@pytest.mark.timeout(40)
def test_a_stalled_wheel_stops_the_base_until_an_operator_activates(make_daemon):
    """The whole daemon on the simulated nodes: a wheel held while the base is driven (the robot
    pinned against something) latches the stall fault: every wheel to zero, the base leaves
    active; freeing the wheel changes nothing until an operator activates."""
    d = make_daemon()
    assert d.lifecycle.state is State.ACTIVE, d.health.snapshot().get("base")
    d.arbiter.decide = lambda: Decision(Mode.TELEOP, Twist(0.0, 0.0, 2.0), "test: turning")
    nodes = d.sim.node_bus.nodes
    assert wait_for(lambda: all(abs(n.velocity) > 1.0 for n in nodes.values()), 3.0) is not None
    with d.sim.node_bus.lock:
        nodes[1].set_blocked()
    t_block = time.monotonic()
    assert wait_for(lambda: d.base_latched, 3.0) is not None
    took = time.monotonic() - t_block
    # the supervisor latches, then leaves active and disarms
    assert wait_for(lambda: d.lifecycle.state is State.CONFIGURED and not d.motors.armed, 2.0) is not None
    assert "stalled" in d.base_latched
    base = d.health.snapshot()["base"]
    assert base.state is Health.FAULT and "stalled" in base.last_error
    assert wait_for(lambda: all_still(d), 2.0) is not None
    with d.sim.node_bus.lock:
        nodes[1].set_blocked(False)
    time.sleep(1.0)  # nothing clears it by itself
    assert d.lifecycle.state is State.CONFIGURED and all_still(d) and d.counters["recoveries"] == 0
    _activate_over_zenoh(d)  # the operator
    assert wait_for(lambda: d.lifecycle.state is State.ACTIVE and d.motors.armed, 3.0) is not None
    assert wait_for(lambda: all(abs(n.velocity) > 1.0 for n in nodes.values()), 3.0) is not None
    print(f"\nwheel held while driven -> latched after {took:.3f} s (stall_s {d.cfg.motors.stall_s} s)")
