"""Latency from a simulated camera frame to its tracks arriving in ANOTHER process over zenoh
(tcp/127.0.0.1), with the real pipeline: ``intentbot sim`` (PyBullet rendered camera -> colour
detection -> Kalman tracking -> robot.wire -> zenoh) at 30 Hz for ~20 s, this process subscribing.

Measured per tracks message, both on time.time() of the same machine:

* capture -> arrival = received - stamp. The stamp is the frame's capture time converted to the
  wall clock (perception.publisher.wall_stamp): the moment the frame exists, i.e. after PyBullet
  has drawn it (its ~18 ms of drawing is the simulator's cost, not the robot's). It includes
  detection, tracking, encoding both messages, the wire and decoding.
* publish -> arrival = received - sent: the wire and decoding alone.
* stamp -> publish = sent - stamp: the pipeline's own processing in the sim process.

Targets (issue 3): capture -> arrival p50 <= 1.5 ms, p99 <= 5 ms.

    .venv/bin/python benchmarks/bench_sim_perception.py [--seconds 20] [--camera rendered|geometric]
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import threading
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _util import stats, table, write  # noqa: E402
from robot import zenoh_net  # noqa: E402

P50_MS, P99_MS = 1.5, 5.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="how long the sim publishes (wall s, default 20)")
    ap.add_argument("--camera", choices=("rendered", "geometric"), default="rendered")
    a = ap.parse_args()
    ep = f"tcp/127.0.0.1:{free_port()}"
    load_before = os.getloadavg()[0]
    capture_ms, wire_ms, process_ms, seqs = [], [], [], []
    lock = threading.Lock()

    def on_tracks(rec):
        m = rec.message
        with lock:
            capture_ms.append((rec.received - m.stamp) * 1e3)
            wire_ms.append((rec.received - m.sent) * 1e3)
            process_ms.append((m.sent - m.stamp) * 1e3)
            seqs.append(m.frame.seq)

    # This process listens and subscribes first, so the sim's first frame already has a subscriber.
    with zenoh_net.open_session(listen=[ep]) as tool:
        sub = zenoh_net.Subscriber(tool, zenoh_net.key("observer", "perception/tracks"), on_tracks)
        cmd = [sys.executable, "-m", "robot.cli", "sim", "--camera", a.camera, "--listen", "none", "--connect", ep,
               "--seconds", str(a.seconds), "--json", "--can-channel", f"bench-{uuid.uuid4().hex[:8]}"]
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=a.seconds + 60)
        sub.close()
        drops = sub.drops()
    if proc.returncode != 0:
        print(proc.stderr[-3000:], file=sys.stderr)
        return 1
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    published = report["perception"]["published"]
    cs, ws, ps = stats(capture_ms), stats(wire_ms), stats(process_ms)
    met = cs["median"] <= P50_MS and cs["p99"] <= P99_MS
    rows = [("capture -> arrival (ms)", f"{cs['median']:.3f}", f"{cs['p99']:.3f}", f"{cs['max']:.3f}",
             f"p50 <= {P50_MS}, p99 <= {P99_MS}", "yes" if met else "NO"),
            ("publish -> arrival, wire (ms)", f"{ws['median']:.3f}", f"{ws['p99']:.3f}", f"{ws['max']:.3f}", "-", "-"),
            ("capture -> publish, pipeline (ms)", f"{ps['median']:.3f}", f"{ps['p99']:.3f}", f"{ps['max']:.3f}", "-", "-")]
    rtf = report["sim_time_s"] / report["wall_s"]
    in_order = seqs == sorted(seqs)
    print(f"intentbot sim ({a.camera} camera, {report['sim_time_s'] and published / report['sim_time_s']:.1f} Hz on the "
          f"sim clock, real-time factor {rtf:.2f}) -> zenoh tcp/127.0.0.1 -> this process, {a.seconds:g} s, "
          f"load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after on {os.cpu_count()} cores")
    print(table(rows, ("measure", "p50", "p99", "max", "target", "met")))
    print(f"received {len(seqs)} of {published} ({100.0 * len(seqs) / max(published, 1):.1f} %), in order: {in_order}, "
          f"drops: {drops or 'none'}")
    path = write(f"sim_perception_{a.camera}", {
        "camera": a.camera, "seconds": a.seconds, "published": published, "received": len(seqs),
        "in_order": in_order, "sim_time_s": report["sim_time_s"], "wall_s": report["wall_s"], "realtime_factor": rtf,
        "load_average": [load_before, os.getloadavg()[0]], "cores": os.cpu_count(),
        "drops": {f"{k}:{r}": c for (k, r), c in drops.items()},
        "capture_to_arrival_ms": cs, "publish_to_arrival_ms": ws, "capture_to_publish_ms": ps,
        "targets": {"capture_to_arrival_p50_ms": P50_MS, "capture_to_arrival_p99_ms": P99_MS}, "met": met})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
