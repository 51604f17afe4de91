"""Simulation speed: simulated seconds per wall second with the rendered 320x240 camera at 30 Hz
(target >= 1.5) and with the geometric path (target >= 50), and the cost of one geometric
measurement (median, p99; target well under 0.2 ms).

Run: .venv/bin/python benchmarks/bench_sim.py   (writes out/bench/sim.json)"""
from __future__ import annotations

import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from benchmarks._util import stats, table, write  # noqa: E402
from robot.config import load_config  # noqa: E402
from robot.field import Pose2D, WorldLayout  # noqa: E402
from robot.kinematics import Twist  # noqa: E402
from sim_backend.geometric_camera import measure  # noqa: E402
from sim_backend.sim_camera import RenderedCamera  # noqa: E402
from sim_backend.world import World  # noqa: E402


def sim_rate(render: bool, sim_seconds: float, cfg) -> float:
    """Simulated s per wall s: physics at 240 Hz, both robots driving, a 30 Hz camera frame."""
    intr, mount = cfg.intrinsics(), cfg.mount()
    with World(layout=WorldLayout(observer=Pose2D(-2.0, 0.0, 0.0), performer=Pose2D(0.5, 0.5, math.pi))) as w:
        w.set_robot_twist("observer", Twist(0.3, 0.0, 0.2))
        w.set_robot_twist("performer", Twist(0.2, 0.1, -0.3))
        cam = RenderedCamera(w, "observer", intr, mount) if render else None
        steps_per_frame = 8  # 240 Hz / 30 Hz
        frames = int(sim_seconds * 30)
        t0 = time.perf_counter()
        for _ in range(frames):
            w.step(steps_per_frame)
            if cam is not None:
                cam.capture()
            else:
                measure(w.snapshot(), "observer", mount, intr)
        wall = time.perf_counter() - t0
        return w.time / wall


def measure_cost(n: int, cfg) -> dict:
    intr, mount = cfg.intrinsics(), cfg.mount()
    rng = np.random.default_rng(1)
    states = []
    with World() as w:
        for _ in range(50):
            w.reset(WorldLayout(observer=Pose2D(rng.uniform(-2.5, 2.5), rng.uniform(-1.7, 1.7), rng.uniform(-math.pi, math.pi)),
                                performer=Pose2D(rng.uniform(-2.5, 2.5), rng.uniform(-1.7, 1.7), 0.0),
                                ball=(rng.uniform(-2.5, 2.5), rng.uniform(-1.7, 1.7))))
            states.append(w.snapshot())
    samples, seen = [], 0
    for i in range(n):
        s = states[i % len(states)]
        t0 = time.perf_counter()
        f = measure(s, "observer", mount, intr)
        samples.append((time.perf_counter() - t0) * 1e3)
        seen += len(f.detections)
    out = stats(samples)
    out["detections_per_call"] = seen / n
    return out


def main() -> int:
    cfg = load_config()
    rendered = [sim_rate(True, 4.0, cfg) for _ in range(3)]
    geometric = [sim_rate(False, 30.0, cfg) for _ in range(3)]
    cost = measure_cost(20000, cfg)
    rows = [
        ("rendered 320x240 @ 30 Hz", "sim s / wall s", f"{np.median(rendered):.2f}", f"{min(rendered):.2f}", ">= 1.5"),
        ("geometric @ 30 Hz", "sim s / wall s", f"{np.median(geometric):.1f}", f"{min(geometric):.1f}", ">= 50"),
        ("geometric measure()", "ms / call", f"{cost['median']:.3f}", f"p99 {cost['p99']:.3f}", "< 0.2"),
    ]
    print(table(rows, ("what", "unit", "median", "worst / p99", "target")))
    path = write("sim", {"rendered_sim_per_wall": {"runs": rendered, "median": float(np.median(rendered)), "target": 1.5},
                         "geometric_sim_per_wall": {"runs": geometric, "median": float(np.median(geometric)), "target": 50},
                         "geometric_measure_ms": {**cost, "target_ms": 0.2},
                         "load_average": os.getloadavg()})
    print(f"wrote {path}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
