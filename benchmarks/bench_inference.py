"""Cost of one inference step per frame (the proposed method, :class:`inference.intention.IntentionEngine`).

Frames: the observer's tracks of a smooth ShootBlue demonstration (the geometric camera path of
the simulation through the real tracker), replayed into the engine. Module counts above 7 repeat
the shipped modules under new names (same tables, so the cost per module is the real one); several
observed robots are copies of the performer's track under other track ids, shifted in the image.

Target: <= 0.2 ms per frame for 7 modules x 1 robot (each module read under its own heading,
the default); the cost should grow linearly in modules x robots. Also: that default against the
one view by travel (``heading_mode="travel"``), side by side in one run. Prints a table (median and p99, ms) and writes out/bench/inference.json.
"""
from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from _util import stats, table, write  # noqa: E402


class RepeatedModules:
    """The shipped modules repeated ``k`` times under new names (a stand-in for a bigger module
    library: only the count changes, every table is a real learned one)."""

    def __init__(self, modules, k: int):
        self.specs, self._tables = [], {}
        for i in range(k):
            for s in modules.specs:
                name = s.name if i == 0 else f"{s.name}#{i}"
                self.specs.append(dataclasses.replace(s, name=name))
                self._tables[name] = modules.value_table(s.name)
        self.names = [s.name for s in self.specs]
        self.actions = modules.actions

    def value_table(self, name):
        return self._tables[name]


def demo_frames(n_frames: int = 300):
    """TrackFrames of one demonstration (geometric camera, real tracker)."""
    from perception.pipeline import Perception
    from robot.config import load_config
    from sim_backend.geometric_camera import measure
    from intentbot.experiments.scenario import SCENARIO_DIR, load_scenario, observer_twist
    from sim_backend.world import World
    from intentbot.experiments.smooth import SmoothController
    import random

    cfg = load_config()
    intr, mount = cfg.intrinsics(), cfg.mount()
    sc = load_scenario(SCENARIO_DIR / "shoot_blue_goal2.toml")
    world = World(layout=sc.sample_layout(random.Random(0)))
    ctrl = SmoothController("ShootBlue")
    perc = Perception(cfg.perception.colors, intr)
    frames = []
    for i in range(n_frames):
        st = world.snapshot()
        world.set_robot_twist("performer", ctrl.command(st, "performer"))
        _, tf = perc.process(measure(st, "observer", mount, intr, stamp=world.time, seq=i))
        frames.append(tf)
        world.set_robot_twist("observer", observer_twist(tf, intr))
        world.step(8)
    world.close()
    return frames


def with_robots(frame, n: int):
    """The frame with ``n`` performer tracks (copies of the first under new ids, shifted)."""
    perf = [t for t in frame.tracks if t.name == "performer"]
    if not perf or n <= 1:
        return frame
    extra = tuple(dataclasses.replace(perf[0], track_id=1000 + k, u=perf[0].u + 12.0 * k) for k in range(1, n))
    return dataclasses.replace(frame, tracks=frame.tracks + extra)


def measure_cost(modules, frames, robots: int, repeats: int = 3, heading_mode: str = "module") -> list[float]:
    from inference.intention import IntentionEngine

    samples = []
    fr = [with_robots(f, robots) for f in frames]
    for _ in range(repeats):
        eng = IntentionEngine(modules, heading_mode=heading_mode)
        for f in fr:
            t0 = time.perf_counter()
            eng.step(f)
            samples.append((time.perf_counter() - t0) * 1e3)
    return samples


def main() -> int:
    from inference.artifact import load_artifact

    base = load_artifact(sys.argv[1] if len(sys.argv) > 1 else None)
    frames = demo_frames()
    rows, figures = [], {}
    for k, robots in ((1, 1), (4, 1), (1, 4), (4, 4), (16, 4)):
        mods = RepeatedModules(base, k)
        s = stats(measure_cost(mods, frames, robots))
        n = len(mods.names)
        key = f"{n}_modules_x_{robots}_robots"
        figures[key] = {**s, "modules": n, "robots": robots, "per_module_robot_us": 1e3 * s["median"] / (n * robots)}
        rows.append((n, robots, f"{s['median']:.3f}", f"{s['p99']:.3f}", f"{figures[key]['per_module_robot_us']:.2f}"))
    print(table(rows, ("modules", "robots", "median ms", "p99 ms", "us per module-robot")))
    # Each module read under its own heading (the default) against one view by travel, side by
    # side: interleaved runs of the same frames, 7 modules x 1 robot.
    side = {"module": [], "travel": []}
    for _ in range(3):
        for mode in side:
            side[mode] += measure_cost(base, frames, 1, repeats=1, heading_mode=mode)
    by_mode = {m: stats(v) for m, v in side.items()}
    ratio = by_mode["module"]["median"] / by_mode["travel"]["median"]
    for m, st in by_mode.items():
        print(f"heading {m:6s}: median {st['median']:.3f} ms, p99 {st['p99']:.3f} ms (7 x 1)")
    print(f"module / travel: {ratio:.2f}")
    figures["heading_side_by_side_7x1"] = {**by_mode, "ratio_module_to_travel": ratio}
    ok = figures["7_modules_x_1_robots"]["median"] <= 0.2
    print(f"target 7 modules x 1 robot <= 0.2 ms: {'met' if ok else 'NOT met'}")
    print("wrote", write("inference", {"frames": len(frames), "cases": figures, "target_ms_7x1": 0.2, "target_met": ok}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
