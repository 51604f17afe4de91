"""Tracks from the simulated camera over real zenoh sessions on loopback.

* In one process: :class:`perception.publisher.PerceptionPublisher` on the geometric and rendered
  cameras publishes detections and tracks with wall-clock stamps; stale frames, repeated frames, a
  camera with no frame and a corrupt frame are counted and skipped, never published, never fatal.
* Across two processes: ``intentbot sim --seconds N`` (rendered camera) publishes tracks; this
  process subscribes and gets >= 95 % of them, in order, at 30 Hz; ``intentbot monitor --json``
  sees the sim robot's tracks and its liveliness token.
"""
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from zenoh_util import endpoint, free_port, session_pair, wait_for  # noqa: E402

from perception.pipeline import Perception
from perception.publisher import ERROR, NO_FRAME, PUBLISHED, SAME_FRAME, STALE, PerceptionPublisher, wall_stamp
from robot import zenoh_net
from robot.config import load_config
from robot.field import Pose2D, WorldLayout
from robot.hal import CameraError, Frame
from robot.health import Health, HealthBoard
from robot.observation import TrackStatus
from sim_backend.clock import ManualClock
from sim_backend.sim_camera import GeometricCamera, RenderedCamera
from sim_backend.world import World

ROOT = Path(__file__).resolve().parent.parent
INTENTBOT = [sys.executable, "-m", "intentbot.cli"]
CFG = load_config()
INTR, MOUNT = CFG.intrinsics(), CFG.mount()
TRACKS = zenoh_net.key("observer", "perception/tracks")
DETECTIONS = zenoh_net.key("observer", "perception/detections")
VIEW = WorldLayout(observer=Pose2D(-2.0, 0.0, 0.0), performer=Pose2D(-0.5, 0.3, 0.0), ball=(-1.0, -0.2),
                   teammate1=(2.5, 1.7), teammate2=(2.5, -1.7))


def test_wall_stamp_subtracts_the_frame_age():
    assert wall_stamp(10.0, 10.25, 1000.0) == pytest.approx(999.75)
    assert wall_stamp(10.0, 10.0, 1000.0) == 1000.0
    assert wall_stamp(10.5, 10.0, 1000.0) == 1000.0  # a clock read before the stamp: age 0, not the future


def _collect(session, key):
    got = []
    sub = zenoh_net.Subscriber(session, key, got.append)
    return got, sub


@pytest.mark.timeout(30)
def test_geometric_camera_frames_published_with_wall_stamps():
    with World(layout=VIEW) as world, session_pair() as (robot, tool, _ep):
        camera = GeometricCamera(world, "observer", INTR, MOUNT)
        tracks, tsub = _collect(tool, TRACKS)
        dets, dsub = _collect(tool, DETECTIONS)
        pub = PerceptionPublisher(robot, "observer", camera, Perception.from_config(CFG), 30.0, max_age=0.2,
                                  freeze_heap=False)
        # every frame must arrive: wait until both subscriptions have reached the robot's session
        # (a fixed sleep was not always enough on a loaded machine)
        assert wait_for(lambda: pub._tracks.matched and pub._detections.matched)
        outcomes = []
        for i in range(10):
            world.step(8)
            outcomes.append(pub.step())
            # at the camera's pace, not in a burst: the publishers drop what their queue cannot
            # take (congestion control DROP, by design), and a starved sender on a loaded
            # machine could not drain ten frames sent back to back
            assert wait_for(lambda: len(tracks) > i and len(dets) > i), (i, len(tracks), len(dets))
        assert outcomes == [PUBLISHED] * 10
        assert pub.step() == SAME_FRAME  # no new frame: nothing published twice
        assert wait_for(lambda: len(tracks) == 10 and len(dets) == 10)
        assert [r.message.frame.seq for r in tracks] == list(range(10))
        last = tracks[-1].message.frame
        confirmed = {t.name for t in last.tracks if t.status is TrackStatus.CONFIRMED}
        assert {"ball", "performer"} <= confirmed, last.tracks
        for r in tracks + dets:
            # the frame's sim stamp is < 1 s; on the wire it is wall time, just before sent
            assert 0.0 <= r.message.sent - r.message.stamp < 0.5, r
            assert abs(r.received - r.message.stamp) < 1.0
        assert pub.counters["published"] == 10 and pub.counters["same_frame"] == 1 and pub.counters["errors"] == 0
        assert pub.health().state is Health.OK
        pub.close()
        tsub.close(), dsub.close()


@pytest.mark.rendered
@pytest.mark.timeout(30)
def test_rendered_camera_driven_by_on_frame_and_a_polling_thread():
    with World(layout=VIEW) as world, session_pair() as (robot, tool, _ep):
        camera = RenderedCamera(world, "observer", INTR, MOUNT)
        tracks, tsub = _collect(tool, TRACKS)
        pub = PerceptionPublisher(robot, "observer", camera, Perception.from_config(CFG), 30.0, freeze_heap=False)
        assert wait_for(lambda: pub._tracks.matched)  # every frame from here on reaches the subscriber
        for _ in range(3):  # a producer pushes frames (intentbot sim's per-frame hook)
            world.step(8)
            pub.on_frame("observer", camera.capture())
        assert wait_for(lambda: len(tracks) == 3)
        # the polling thread: the world stepped elsewhere, the camera captures on demand
        pub.start()
        for _ in range(6):
            world.step(8)
            time.sleep(0.05)
        pub.stop()
        assert wait_for(lambda: len(tracks) >= 7)
        seqs = [r.message.frame.seq for r in tracks]
        assert seqs == sorted(set(seqs)), seqs
        assert any(t.name == "ball" for t in tracks[-1].message.frame.tracks)
        pub.close()
        tsub.close()


class _ScriptedCamera:
    """A Camera-protocol source serving given frames or errors in turn, because a corrupt frame
    (a 2-D float image) or a camera that has none yet cannot be produced on demand by the real
    cameras. The frames themselves are real arrays through the real detector."""

    def __init__(self, items, clock):
        self.items, self.clock, self.width, self.height = list(items), clock, INTR.width, INTR.height

    def read_latest(self, max_age=None):
        item = self.items.pop(0)
        if isinstance(item, Exception):
            raise item
        if max_age is not None and self.clock.now() - item.stamp > max_age:
            from robot.hal import StaleFrameError

            raise StaleFrameError("old")
        return item

    def close(self):
        pass


@pytest.mark.timeout(30)
def test_stale_missing_and_corrupt_frames_are_counted_never_published():
    clock = ManualClock(100.0)
    grey = np.full((INTR.height, INTR.width, 3), 90, np.uint8)
    items = [CameraError("no frame captured yet"),
             Frame(grey, 99.0, 0),  # 1 s old: stale at max_age 0.2
             Frame(np.zeros((INTR.height, INTR.width), np.float32), 100.0, 1),  # corrupt
             Frame(grey, 100.0, 2),
             Frame(grey, 100.0, 2)]  # the same frame again
    with session_pair() as (robot, tool, _ep):
        tracks, tsub = _collect(tool, TRACKS)
        pub = PerceptionPublisher(robot, "observer", _ScriptedCamera(items, clock), Perception.from_config(CFG),
                                  30.0, max_age=0.2, clock=clock, freeze_heap=False)
        assert wait_for(lambda: pub._tracks.matched)
        board = HealthBoard()
        assert pub.step() == NO_FRAME and pub.health().state is Health.DEGRADED
        assert pub.step() == STALE
        pub.report(board)
        assert board.state("perception") is Health.DEGRADED
        assert pub.step() == ERROR and "DetectionInputError" in pub.last_error
        assert pub.step() == PUBLISHED and pub.health().state is Health.OK
        assert pub.step() == SAME_FRAME
        pub.report(board)
        assert board.state("perception") is Health.OK
        assert board.snapshot()["perception"].counters["stale"] == 1
        assert pub.counters == {"frames": 2, "published": 1, "same_frame": 1, "stale": 1, "no_frame": 1, "errors": 1}
        assert pub._tracks.sent == 1  # one message ever went on the wire ...
        assert wait_for(lambda: len(tracks) == 1)  # ... and it arrived:
        assert [r.message.frame.seq for r in tracks] == [2]  # only the good frame crossed
        pub.close()
        tsub.close()


@pytest.mark.timeout(20)
def test_first_frame_freezes_the_heap_once_per_process(monkeypatch):
    """gc.collect/gc.freeze are replaced by recorders here (a mock, because freezing the test
    process's heap would reach into every later test); the publisher's first step calls them,
    once for the process however many publishers step, and never with freeze_heap=False."""
    from perception import publisher as publisher_module

    calls = []
    monkeypatch.setattr(publisher_module, "_heap_frozen", False)
    monkeypatch.setattr(publisher_module.gc, "collect", lambda *a: calls.append("collect") or 0)
    monkeypatch.setattr(publisher_module.gc, "freeze", lambda: calls.append("freeze"))
    clock = ManualClock(100.0)
    grey = np.full((INTR.height, INTR.width, 3), 90, np.uint8)
    with session_pair() as (robot, _tool, _ep):
        off = PerceptionPublisher(robot, "observer", _ScriptedCamera([Frame(grey, 100.0, 0)], clock),
                                  Perception.from_config(CFG), 30.0, clock=clock, freeze_heap=False)
        assert off.step() == PUBLISHED and calls == []
        pubs = [PerceptionPublisher(robot, "observer", _ScriptedCamera([Frame(grey, 100.0, i)], clock),
                                    Perception.from_config(CFG), 30.0, clock=clock) for i in range(2)]
        assert calls == []  # not at construction: the set-up may not be over
        assert [p.step() for p in pubs] == [PUBLISHED, PUBLISHED]
        assert calls == ["collect", "freeze"]
        for p in [off, *pubs]:
            p.close()


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError):
        PerceptionPublisher(None, "observer", None, None, 0.0)
    with pytest.raises(zenoh_net.ZenohConfigError):
        PerceptionPublisher(None, "a/b", None, None, 30.0)


# --- across processes ------------------------------------------------------------------------------

def _sim(*args) -> subprocess.Popen:
    return subprocess.Popen([*INTENTBOT, "sim", "--camera", "rendered", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


@pytest.mark.rendered
@pytest.mark.timeout(60)
def test_sim_process_tracks_arrive_complete_in_order_at_30_hz(can_channel):
    """The test listens, ``intentbot sim`` connects: the subscription exists before the sim's
    first frame, so every published frame (seq 0 on) counts."""
    seconds, hz = 6.0, CFG.camera.fps
    ep = endpoint(free_port())
    alive_events = []
    with zenoh_net.open_session(listen=[ep]) as tool:
        got = []
        lock = threading.Lock()

        def on_tracks(rec):
            with lock:
                got.append((rec.message.frame.seq, rec.received, rec.latency_s, rec.message))

        sub = zenoh_net.Subscriber(tool, TRACKS, on_tracks)
        watch = zenoh_net.watch_alive(tool, lambda rid, alive: alive_events.append((rid, alive)))
        proc = _sim("--listen", "none", "--connect", ep, "--seconds", str(seconds), "--json",
                    "--can-channel", can_channel)
        try:
            out, err = proc.communicate(timeout=45)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 0, err[-3000:]  # it exited by itself: its zenoh session was closed
        # its liveliness token went with it (and every sample it sent came before that)
        assert wait_for(lambda: ("observer", False) in alive_events, timeout=5)
        sub.close()
        watch.undeclare()
        drops = sub.drops()
    report = json.loads(out.strip().splitlines()[-1])
    published = report["perception"]["published"]
    assert report["camera"] == "rendered" and report["perception"]["errors"] == 0
    # the camera rate on the simulation's clock
    assert published / report["sim_time_s"] == pytest.approx(hz, rel=0.05), report
    seqs = [g[0] for g in got]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs), "out of order or duplicated"
    assert len(seqs) >= 0.95 * published, (len(seqs), published)
    assert seqs[0] <= 2 and seqs[-1] >= published - 3
    assert not drops, drops
    # the wall rate follows the camera rate times how fast the sim kept up with the wall clock
    arrivals = [g[1] for g in got]
    wall_rate = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0])
    rtf = report["sim_time_s"] / report["wall_s"]
    assert rtf > 0.5, f"the machine is too loaded to judge: the sim ran at {rtf:.2f} x real time"
    assert wall_rate == pytest.approx(hz * min(rtf, 1.0), rel=0.12), (wall_rate, rtf)
    print(f"\nreceived {len(seqs)}/{published} tracks, wall rate {wall_rate:.1f} Hz, sim real-time factor {rtf:.2f}, "
          f"latency p50 {1e3 * float(np.median([g[2] for g in got])):.2f} ms (sent -> received)")
    # interesting tracks: the ball in front of the observer is a confirmed track most of the time
    with_ball = sum(any(t.name == "ball" and t.status is TrackStatus.CONFIRMED for t in g[3].frame.tracks) for g in got)
    assert with_ball >= 0.8 * len(got)
    assert ("observer", True) in alive_events and ("observer", False) in alive_events, alive_events


@pytest.mark.rendered
@pytest.mark.timeout(60)
def test_monitor_json_sees_the_sim_robots_tracks_and_liveliness(can_channel):
    """Default roles: the sim listens (here on a free port), the monitor connects. The sim runs
    until stopped (no --seconds) and exits cleanly on SIGINT."""
    ep = endpoint(free_port())
    sim = _sim("--listen", ep, "--performer", "circle", "--can-channel", can_channel)
    monitor = None
    try:
        banner = sim.stdout.readline()
        assert banner.startswith("intentbot sim:") and ep in banner, (banner, sim.stderr.read() if sim.poll() else "")
        monitor = subprocess.Popen([*INTENTBOT, "monitor", "--json", "--connect", ep, "--seconds", "3"], cwd=ROOT,
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        mout, merr = monitor.communicate(timeout=30)
        assert sim.poll() is None  # still running
        sim.send_signal(signal.SIGINT)
        sim_out, sim_err = sim.communicate(timeout=20)
    finally:
        for p in (monitor, sim):
            if p is not None and p.poll() is None:
                p.kill()
    assert monitor.returncode == 0, merr[-2000:]
    assert sim.returncode == 0, sim_err[-2000:]
    lines = [json.loads(x) for x in mout.splitlines() if x.strip()]
    assert any(x.get("event") == "alive" and x.get("robot_id") == "observer" for x in lines), lines[:5]
    tracks = [x for x in lines if x.get("key") == TRACKS]
    dets = [x for x in lines if x.get("key") == DETECTIONS]
    assert len(tracks) >= 60 and len(dets) >= 60, (len(tracks), len(dets))  # 3 s at 30 Hz, minus start-up
    assert all(x["schema"] == "TracksMessage" for x in tracks)
    assert any(t["name"] == "performer" for x in tracks for t in x["message"]["frame"]["tracks"])
    summary = lines[-1]
    assert summary["event"] == "summary" and summary["robots"].get("observer") is True
    assert summary["keys"][TRACKS]["rate_hz"] > 20
    assert not summary["dropped"], summary["dropped"]
    final = json.loads(sim_out[sim_out.index("{"):])
    assert final["performer"]["spec"] == "circle" and final["perception"]["published"] > 80


@pytest.mark.timeout(30)
def test_sim_cli_help_and_refusals():
    out = subprocess.run([*INTENTBOT, "sim", "--help"], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert out.returncode == 0
    for word in ("--camera", "--performer", "--listen", "--connect", "perception/tracks", "smooth:ShootBlue"):
        assert word in out.stdout, word
    bad = subprocess.run([*INTENTBOT, "sim", "--performer", "dance", "--seconds", "1"], cwd=ROOT, capture_output=True,
                         text=True, timeout=30)
    assert bad.returncode != 0 and "--performer" in bad.stderr
    port = free_port()
    with zenoh_net.open_session(listen=[endpoint(port)]):  # the port is taken: a clear error, exit 2
        taken = subprocess.run([*INTENTBOT, "sim", "--listen", endpoint(port), "--seconds", "1"], cwd=ROOT,
                               capture_output=True, text=True, timeout=30)
    assert taken.returncode == 2 and "zenoh" in taken.stderr, taken.stderr[-500:]
