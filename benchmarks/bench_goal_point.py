"""Where the defender's memory puts a goal: the goal point against the goal's mouth centre.

The defender places the field's walls from its two goal points (``intentbot.roles.defender.
field_walls``), each the floor under the goal box's lowest image row at its column
(:meth:`ObjectMemory.floor_point`, radius 0). From a grid of poses over the field (x -2.5 .. 2.5,
y -1.6 .. 1.6 m), facing each goal and turned 20 deg either way, one frame of the geometric and
of the rendered camera (colour detection on PyBullet's picture), in the simulated world's default
layout (the ball on the centre spot, both teammates: a goal whose lower edge a teammate hides is
placed too far, as the memory places it); boxes cut by an image side are left out, as the memory
leaves them once a goal was seen whole. Prints, per camera, how far the
point lies in front of the mouth line (m, + toward the field; - behind it, in the box) and to
the side of the mouth's centre, for every sighting and for goals farther than 2.5 m, and how far
the two goals' points seen from one pose (facing each) are apart against the field's length
(and from how many poses by more than the defender's ``GOAL_PAIR_TOLERANCE``: no walls there);
writes the figures to out/bench/goal_point.json.

    .venv/bin/python benchmarks/bench_goal_point.py
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _util import table, write  # noqa: E402


def main() -> int:
    from inference.estimation import cut_by_side
    from intentbot.roles.defender import GOAL_PAIR_TOLERANCE, ObjectMemory
    from perception.detection import ColorDetector
    from robot.config import load_config
    from robot.field import BLUE_GOAL, TEAMMATE1, TEAMMATE2, YELLOW_GOAL, FieldSpec, Pose2D, WorldLayout
    from robot.observation import Track, TrackStatus
    from sim_backend.geometric_camera import measure
    from sim_backend.sim_camera import RenderedCamera
    from sim_backend.state import WorldState
    from sim_backend.world import World

    cfg = load_config(None)
    mount, intr = cfg.mount(), cfg.intrinsics()
    f = FieldSpec()
    memory = ObjectMemory(mount, intr)
    layout = WorldLayout()
    world = World(f, layout, robots=("observer",))
    mates = {TEAMMATE1: layout.teammate1, TEAMMATE2: layout.teammate2}
    camera = RenderedCamera(world, "observer", intr, mount)
    detector = ColorDetector(cfg.perception.colors)
    sightings = {"geometric": [], "rendered": []}  # (goal, pose, turn deg, range m, in front m, aside m)
    pairs = {"geometric": [], "rendered": []}  # separation - length (m)
    for x in (-2.5, -1.5, -0.5, 0.5, 1.5, 2.5):
        for y in (-1.6, -0.8, 0.0, 0.8, 1.6):
            facing = {}
            for goal in (BLUE_GOAL, YELLOW_GOAL):
                gx, gy = f.goal_of(goal)
                for turn in (-20, 0, 20):
                    h = math.atan2(gy - y, gx - x) + math.radians(turn)
                    pose = Pose2D(x, y, h)
                    world.set_robot_pose("observer", pose)
                    frames = {"geometric": measure(WorldState({"observer": pose}, layout.ball, mates), "observer", mount, intr),
                              "rendered": detector.detect(camera.render(), 0.0, 0)}
                    for kind, frame in frames.items():
                        for d in frame.detections:
                            if d.name != goal:
                                continue
                            _, _, w, hh = d.bbox
                            t = Track(1, d.name, TrackStatus.CONFIRMED, d.u, d.v, d.bottom, w, hh)
                            p = None if cut_by_side(t, intr) else memory.floor_point(t)
                            if p is None:
                                continue
                            c, s = math.cos(h), math.sin(h)
                            q = (x + c * p[0] - s * p[1], y + s * p[0] + c * p[1])
                            front = -(q[0] - gx) * math.copysign(1.0, gx)
                            sightings[kind].append((goal, (x, y), turn, math.hypot(gx - x, gy - y), front, q[1] - gy))
                            if turn == 0:
                                facing[(kind, goal)] = q
            for kind in pairs:
                if (kind, BLUE_GOAL) in facing and (kind, YELLOW_GOAL) in facing:
                    pairs[kind].append(math.dist(facing[(kind, BLUE_GOAL)], facing[(kind, YELLOW_GOAL)]) - f.length)
    rows, figures = [], {}
    for kind, s in sightings.items():
        for what, part in (("all", s), ("> 2.5 m", [r for r in s if r[3] > 2.5])):
            front = sorted(r[4] for r in part)
            aside = sorted(abs(r[5]) for r in part)
            rows.append((kind, what, len(part), f"{front[0]:+.2f}", f"{front[len(front) // 2]:+.2f}", f"{front[-1]:+.2f}",
                         f"{aside[len(aside) // 2]:.2f}", f"{aside[-1]:.2f}"))
            figures[f"{kind} {what}"] = {"n": len(part), "front_min": front[0], "front_median": front[len(front) // 2],
                                         "front_max": front[-1], "aside_median": aside[len(aside) // 2], "aside_max": aside[-1]}
        sep = sorted(pairs[kind])
        figures[f"{kind} pair"] = {"n": len(sep), "min": sep[0], "median": sep[len(sep) // 2], "max": sep[-1],
                                   "beyond_tolerance": sum(abs(e) > GOAL_PAIR_TOLERANCE for e in sep)}
    print(table(rows, ("camera", "goals", "n", "front min", "median", "max", "aside median", "max")))
    print()
    print(table([(k, len(v), f"{min(v):+.2f}", f"{sorted(v)[len(v) // 2]:+.2f}", f"{max(v):+.2f}",
                  sum(abs(e) > GOAL_PAIR_TOLERANCE for e in v)) for k, v in pairs.items()],
                ("camera", "poses", "apart - length min", "median", "max", f"beyond {GOAL_PAIR_TOLERANCE} m")))
    print(f"figures: {write('goal_point', figures)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
