"""The daemon in sim-in-the-loop: real PyBullet world, simulated ODrive nodes on a python-can
virtual bus, the real driver, real zenoh sessions on loopback. Faults are injected at the parts
that would fail on a robot (a node going silent, the bus refusing frames, the camera freezing,
the inference messages stopping) and the recovery times are printed (-s to see them)."""
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from conftest import wait_for
from harness.sim import sim_config
from harness.zenoh import endpoint, free_port
from intentbot.daemon import Daemon, DaemonOptions
from intentbot.lifecycle import State
from intentbot.safety import Mode
from robot import wire, zenoh_net
from robot.health import Health

ROOT = Path(__file__).resolve().parent.parent


class FlakyBus:
    """Fault injection for CAN: wraps the real virtual bus; while ``failing`` every send raises
    ``can.CanOperationError`` as a bus-off socketcan interface does (there is no kernel CAN here
    to take a real bus off)."""

    def __init__(self, inner):
        self.inner = inner
        self.failing = False

    def send(self, msg, timeout=None):
        if self.failing:
            raise can.CanOperationError("bus-off (injected)")
        return self.inner.send(msg, timeout)

    def __getattr__(self, name):
        return getattr(self.inner, name)


@pytest.fixture
def make_daemon(can_channel):
    made = []

    def make(**kw):
        opts = DaemonOptions(sim=True, listen=[endpoint(free_port())], **kw)
        d = Daemon(sim_config(can_channel), opts).start()
        made.append(d)
        return d

    yield make
    for d in made:
        d.stop()


def commanded_zero(d) -> bool:
    return all(s.commanded_velocity == 0.0 for s in d.motors.states())


@pytest.mark.timeout(30)
def test_heartbeat_lost_stops_and_rearms_when_back(make_daemon):
    d = make_daemon()
    assert d.lifecycle.state is State.ACTIVE
    node = d.sim.node_bus.nodes[1]
    node.online = False
    t_fault = wait_for(lambda: d.base_fault is not None and d.health.state("base") is Health.FAULT, 3.0)
    assert t_fault is not None, "heartbeat loss was not reported"
    assert commanded_zero(d)
    tries_before = d.counters["rearm_tries"]
    time.sleep(1.5)  # each try waits up to 0.5 s for the node, then backs off
    assert d.base_fault is not None and d.counters["rearm_tries"] > tries_before  # trying, bounded
    assert not d.motors.armed or commanded_zero(d)
    node.online = True
    t_back = wait_for(lambda: d.base_fault is None and d.motors.armed and d.health.state("base") is Health.OK, 6.0)
    assert t_back is not None, f"not re-armed: {d.base_fault} {d.counters}"
    assert d.counters["rearms"] >= 1 and d.lifecycle.state is State.ACTIVE
    print(f"\nheartbeat loss: fault reported after {t_fault:.3f} s, re-armed {t_back:.3f} s after the node returned")


@pytest.mark.timeout(30)
def test_a_simulation_slower_than_real_time_is_not_a_lost_heartbeat(make_daemon):
    # A loaded machine runs the world behind real time; the simulated nodes' heartbeats come on
    # the world's clock (0.1 simulated s apart, 0.4 wall s at a quarter of real time). The driver
    # judges them on that clock: the base arms and stays up, with no fault.
    d = make_daemon(realtime_factor=0.25)
    assert d.lifecycle.state is State.ACTIVE and d.motors.armed, d.base_fault
    t0 = d.sim.world.time
    time.sleep(2.0)
    assert 0.2 < d.sim.world.time - t0 < 1.0  # the world did run slow
    assert d.base_fault is None and d.motors.fault is None and d.motors.counters["faults"] == 0
    assert d.health.state("base") is Health.OK


@pytest.mark.timeout(30)
def test_bus_off_safe_stop_back_off_and_recovery(make_daemon):
    flaky = {}

    def wrap(bus):
        flaky["bus"] = FlakyBus(bus)
        return flaky["bus"]

    d = make_daemon(bus_wrapper=wrap, max_rearm_tries=50)
    bus = flaky["bus"]
    bus.failing = True
    t_fault = wait_for(lambda: d.base_fault is not None, 2.0)
    assert t_fault is not None
    time.sleep(1.0)
    tries = d.counters["rearm_tries"]
    assert 2 <= tries <= 8, f"back-off: {tries} tries in ~1 s"  # exponential, not a busy loop
    assert d.motors.counters["send_failures"] > 0
    bus.failing = False
    t_back = wait_for(lambda: d.base_fault is None and d.motors.armed, 5.0)
    assert t_back is not None, f"no recovery: {d.base_fault}"
    assert all(t.is_alive() for t in d._threads), "a stage died on the CAN errors"
    print(f"\nbus-off: safe stop after {t_fault:.3f} s, recovered {t_back:.3f} s after the bus returned")


@pytest.mark.timeout(40)
def test_camera_freeze_inference_pause_teleop_and_commands(make_daemon):
    port = free_port()
    d = make_daemon(inference="external")  # this test is the inference process
    d_listen = d.opt.listen[0]
    with zenoh_net.open_session(connect=[d_listen]) as tool:
        intent = zenoh_net.Publisher(tool, d.robot_id, "inference/intention")
        twist = zenoh_net.Publisher(tool, d.robot_id, "cmd/twist")
        lc = zenoh_net.Publisher(tool, d.robot_id, "cmd/lifecycle")
        # the daemon's subscriptions reached this session: no put below goes to nobody
        assert intent.wait_matched(5.0) and twist.wait_matched(5.0) and lc.wait_matched(5.0)
        stop_inference = threading.Event()

        def inference():
            while not stop_inference.is_set():
                intent.put(wire.IntentionMessage((), robot_id=d.robot_id))
                time.sleep(0.05)

        th = threading.Thread(target=inference, daemon=True)
        th.start()
        assert wait_for(lambda: d._mode is Mode.WATCH, 5.0) is not None, "never watched the performer"
        # the inference stops: the base stops within the stale limit, and resumes when it is back
        stop_inference.set()
        th.join()
        t_stop = wait_for(lambda: d._mode is Mode.STOP, 2.0)
        assert t_stop is not None and t_stop < 1.0
        assert d.arbiter.decide().reason == "inference stale"
        stop_inference.clear()
        th = threading.Thread(target=inference, daemon=True)
        th.start()
        t_resume = wait_for(lambda: d._mode is Mode.WATCH, 2.0)
        assert t_resume is not None
        # camera freeze: degraded, no more tracks (so nothing stale is reasoned on), then back
        frames = d.counters["frames"]
        d.camera.frozen = True
        t_deg = wait_for(lambda: d.health.state("camera") is Health.DEGRADED, 2.0)
        assert t_deg is not None
        f0 = d.counters["frames"]
        time.sleep(0.4)
        assert d.counters["frames"] == f0 and f0 >= frames
        assert wait_for(lambda: d._mode is Mode.STOP, 2.0) is not None  # the track went stale
        d.camera.frozen = False
        t_cam = wait_for(lambda: d.health.state("camera") is Health.OK and d.counters["frames"] > f0, 3.0)
        assert t_cam is not None
        # teleop: clamped, applied, expires; garbage is counted and changes nothing
        twist.put(wire.TwistCmd(vx=5.0, ttl_s=0.3, robot_id=d.robot_id))
        assert wait_for(lambda: d._mode is Mode.TELEOP, 1.0) is not None
        assert abs(d._twist.vx) <= d.limits.max_linear + 1e-9
        assert wait_for(lambda: d._mode is not Mode.TELEOP, 1.0) is not None
        twist.put_raw(b'{"schema": "intentbot/twist_cmd", "vx": NaN}')
        twist.put_raw(b"\x00garbage")
        def rejected():
            c = d.health.snapshot().get("commands")
            return 0 if c is None else sum(v for k, v in c.counters.items() if k.startswith("rejected"))

        assert wait_for(lambda: rejected() >= 2, 2.0) is not None
        # deactivate / activate over zenoh
        lc.put(wire.LifecycleCmd("deactivate", robot_id=d.robot_id))
        assert wait_for(lambda: d.lifecycle.state is State.CONFIGURED and not d.motors.armed, 3.0) is not None
        lc.put(wire.LifecycleCmd("activate", robot_id=d.robot_id))
        assert wait_for(lambda: d.lifecycle.state is State.ACTIVE and d.motors.armed, 3.0) is not None
        stop_inference.set()
        th.join()
        print(f"\ninference stop -> base stop {t_stop:.3f} s, resume {t_resume:.3f} s; "
              f"camera freeze -> degraded {t_deg:.3f} s, recovered {t_cam:.3f} s")


@pytest.mark.timeout(60)
def test_sigterm_exits_cleanly_and_the_recording_replays_exactly(tmp_path, can_channel):
    rec = tmp_path / "run.mcap"
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "intentbot.cli", "run", "--sim", "--record", str(rec),
                             "--listen", endpoint(port), "--can-channel", can_channel],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        started = json.loads(proc.stdout.readline())
        assert started["event"] == "started" and started["state"] == "active"
        # run until the daemon has published enough to replay, a named intention among it
        got = []
        with zenoh_net.open_session(connect=[endpoint(port)]) as tool, \
                zenoh_net.Subscriber(tool, zenoh_net.key(started["robot_id"], "inference/intention"), got.append):
            named = lambda: sum(1 for r in got if any(o.intention for o in r.message.observed))
            assert wait_for(lambda: len(got) >= 40 and named() >= 3, 30.0), (len(got), named())
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=10)
        exit_s = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == 0
    stopped = json.loads(proc.stdout.readline())
    assert stopped["event"] == "stopped" and stopped["counters"]["frames"] > 20
    print(f"\nSIGTERM -> exit {exit_s:.3f} s (daemon's own stop {stopped.get('stop_s')} s)")
    from intentbot.recorder import has_footer, read_recording

    assert has_footer(rec)
    keys = {m.key.split("/", 2)[2] for m in read_recording(rec)}
    assert {"perception/tracks", "inference/intention", "health", "base/state", "lifecycle"} <= keys
    out = subprocess.run([sys.executable, "-m", "intentbot.cli", "replay", str(rec), "--json"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    report = json.loads(out.stdout)
    assert out.returncode == 0, report
    assert report["compared"] > 20 and report["differ"] == 0 and report["matching"] == report["compared"]
    # The comparison must cover real answers, not only "unknown": the performer shoots, so the
    # recorded intentions name a module on some frames.
    assert report["with_intention"] > 0, report


@pytest.mark.timeout(40)
def test_external_inference_process_dies_base_stops_and_resumes_when_it_returns(make_daemon):
    """`intentbot infer` as its own process: while it runs the observer watches the performer; it
    is SIGKILLed: the base stops (inference stale) and health says so; a new one: watching again."""
    d = make_daemon(inference="external")
    argv = [sys.executable, "-m", "intentbot.cli", "infer", "--connect", d.opt.listen[0]]

    def start_node():
        p = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        assert json.loads(p.stdout.readline())["event"] == "started"
        return p

    node = start_node()
    try:
        assert wait_for(lambda: d._mode is Mode.WATCH, 8.0) is not None, f"never watched: {d.counters}"
        n0 = d.counters["intentions"]
        assert wait_for(lambda: d.counters["intentions"] > n0 + 10, 3.0) is not None
        node.kill()
        node.wait(5)
        t_stop = wait_for(lambda: d._mode is Mode.STOP, 2.0)
        assert t_stop is not None and d.arbiter.decide().reason == "inference stale"
        assert wait_for(lambda: d.health.state("inference") is Health.DEGRADED, 2.0) is not None
        assert commanded_zero(d) or wait_for(lambda: commanded_zero(d), 0.5) is not None
        node = start_node()
        t_back = wait_for(lambda: d._mode is Mode.WATCH and d.health.state("inference") is Health.OK, 8.0)
        assert t_back is not None, f"did not resume: {d.arbiter.decide()}"
        print(f"\nexternal inference killed -> base stop {t_stop:.3f} s; new node -> watching {t_back:.3f} s")
    finally:
        node.kill()
        node.wait(5)


@pytest.mark.timeout(20)
def test_lifecycle_state_is_published_every_second(make_daemon):
    d = make_daemon()
    got = []
    with zenoh_net.open_session(connect=[d.opt.listen[0]]) as tool, \
            zenoh_net.Subscriber(tool, zenoh_net.key(d.robot_id, "lifecycle"), got.append):
        assert wait_for(lambda: len(got) >= 2, 3.5) is not None, "no periodic lifecycle message"
    assert all(r.message.state.value == "active" for r in got)
    assert got[1].received - got[0].received > 0.5  # periodic, not a burst


@pytest.mark.timeout(40)
def test_the_watching_controller_drives_the_watch_and_a_hung_inference_thread_stops_the_base(make_daemon):
    """With the inference in process, the observer's watching controller (inference/watching.py)
    runs on the node's thread and its command is what the arbiter watches with. If that thread
    hangs (here: inside the watcher's hook), neither intentions nor watch commands come, and the
    base stops within the stale limit; it watches again when the thread is back."""
    d = make_daemon()
    assert d.watcher is not None and d.node.on_step is not None
    t = wait_for(lambda: d.arbiter.decide().reason.startswith("watching: "), 8.0)
    assert t is not None, f"the watcher never drove the watch: {d.arbiter.decide()} {d.arbiter.counters}"
    assert d.arbiter.counters.get("watch_commands", 0) > 0
    hook, release, entered = d.node.on_step, threading.Event(), threading.Event()

    def hung(*args):
        entered.set()
        release.wait(10.0)
        hook(*args)

    d.node.on_step = hung
    assert entered.wait(3.0), "the node never stepped again"
    t_stop = wait_for(lambda: d._mode is Mode.STOP and commanded_zero(d), 3.0)
    assert t_stop is not None and t_stop < 2.0, f"still {d._mode} after the inference thread hung"
    assert d.arbiter.decide().reason == "inference stale"
    d.node.on_step = hook
    release.set()
    assert wait_for(lambda: d.arbiter.decide().reason.startswith("watching: "), 5.0) is not None
    assert d.node.on_step_errors == 0
    print(f"\ninference thread hung -> base stop {t_stop:.3f} s")
