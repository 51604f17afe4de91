"""``intentbot demo``: the simulated robot drives a square through ODrive CAN frames.

In one process: the PyBullet world, simulated ODrive nodes on a python-can ``virtual`` bus, and
the real driver (:class:`drivers.odrive.driver.ODriveWheelMotors`) on the same bus. The demo arms
the wheels, drives each leg of the square (forward, then a quarter turn in place), and compares
the odometry from the driver's encoder estimates with PyBullet's ground truth after every leg. It
prints a table and writes a PNG of both paths into ``--out``.
"""
from __future__ import annotations

import argparse
import logging
import math
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)


@dataclass
class Leg:
    """One phase of the square: the commanded twist (robot frame) for ``seconds`` of sim time, and
    at its end the odometry and ground-truth poses (field frame: x, y m, heading rad)."""

    name: str
    vx: float
    vy: float
    wz: float
    seconds: float
    odometry: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    truth: tuple[float, float, float] = (math.nan, math.nan, math.nan)

    @property
    def position_error(self) -> float:
        """|odometry - truth| in m."""
        return math.hypot(self.odometry[0] - self.truth[0], self.odometry[1] - self.truth[1])

    @property
    def heading_error(self) -> float:
        """|odometry - truth| heading, wrapped, in rad."""
        d = self.odometry[2] - self.truth[2]
        return abs((d + math.pi) % (2 * math.pi) - math.pi)


@dataclass
class SquareRun:
    """What :func:`run_square` did: legs, the sampled paths (field frame), the start pose."""

    legs: list[Leg]
    start: tuple[float, float, float]
    odometry_path: list[tuple[float, float, float]] = field(default_factory=list)
    truth_path: list[tuple[float, float, float]] = field(default_factory=list)
    frames_sent: int = 0
    counters: dict = field(default_factory=dict)


def square_legs(side: float = 1.0, speed: float = 0.4, turn_rate: float = 1.2, pause: float = 0.3) -> list[Leg]:
    """A square driven as 4 x (forward ``side`` m at ``speed`` m/s, stop, quarter turn left at
    ``turn_rate`` rad/s, stop)."""
    legs = []
    for k in range(4):
        legs.append(Leg(f"side {k + 1}", speed, 0.0, 0.0, side / speed))
        legs.append(Leg(f"pause {k + 1}a", 0.0, 0.0, 0.0, pause))
        legs.append(Leg(f"turn {k + 1}", 0.0, 0.0, turn_rate, (math.pi / 2) / turn_rate))
        legs.append(Leg(f"pause {k + 1}b", 0.0, 0.0, 0.0, pause))
    return legs


def run_square(cfg=None, *, channel: str | None = None, side: float = 1.0, speed: float = 0.4,
               realtime_factor: float = 1.0, robot: str = "observer", start=(-0.5, -0.5, 0.0),
               legs: list[Leg] | None = None) -> SquareRun:
    """Drive the square through CAN only (python-can ``virtual`` bus named ``channel``) and
    measure odometry against ground truth after every leg. Leg durations are simulated seconds."""
    import can

    from drivers.odrive.driver import ODriveWheelMotors
    from robot.config import load_config
    from robot.field import Pose2D, WorldLayout
    from robot.kinematics import Odometry, OmniGeometry, Twist, saturate
    from sim_backend.sim_robot import SimRunner, make_sim_base
    from sim_backend.world import World

    cfg = cfg or load_config()
    channel = channel or f"intentbot-demo-{uuid.uuid4().hex[:8]}"
    geom = OmniGeometry.from_config(cfg.base)
    legs = legs if legs is not None else square_legs(side, speed)
    layout = WorldLayout(observer=Pose2D(*start), performer=Pose2D(1.8, 1.2, math.pi), ball=(0.0, 0.0)) \
        if robot == "observer" else WorldLayout(performer=Pose2D(*start), observer=Pose2D(1.8, 1.2, math.pi))
    world = World(layout=layout)
    node_side = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    host_side = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    node_bus, sim_robot = make_sim_base(world, robot, cfg, node_side)
    runner = SimRunner(world, [sim_robot], [node_bus], realtime_factor=realtime_factor)
    motors = None
    try:
        node_bus.start()
        runner.start()
        motors = ODriveWheelMotors.from_config(cfg, host_side)
        motors.arm()
        p0 = world.robot_pose(robot)
        odo = Odometry(geom, p0.x, p0.y, p0.heading)
        run = SquareRun(legs, (p0.x, p0.y, p0.heading))

        def sample() -> None:
            odo.update([s.position for s in motors.states()])
            t = world.robot_pose(robot)
            run.odometry_path.append((odo.x, odo.y, odo.heading))
            run.truth_path.append((t.x, t.y, t.heading))

        sample()
        for leg in legs:
            twist, speeds, _k = saturate(geom, Twist(leg.vx, leg.vy, leg.wz))
            motors.set_wheel_velocities(list(speeds))
            t_end = world.time + leg.seconds
            while world.time < t_end:
                if runner.error is not None:
                    raise RuntimeError(f"the simulation stopped: {runner.error}")
                time.sleep(0.01 / max(realtime_factor, 1.0))
                sample()
            sample()
            leg.odometry = run.odometry_path[-1]
            leg.truth = run.truth_path[-1]
        motors.set_wheel_velocities([0.0] * geom.wheel_count)
        t_end = world.time + 0.3
        while world.time < t_end:
            time.sleep(0.01)
        sample()
        run.counters = {"driver": motors.counters, "nodes": dict(node_bus.counters), "runner": dict(runner.counters)}
        return run
    finally:
        if motors is not None:
            motors.close()
        runner.stop()
        node_bus.stop()
        node_side.shutdown()
        host_side.shutdown()
        world.close()


def format_table(run: SquareRun) -> str:
    """One row per leg: commanded twist, odometry, ground truth, error (mm, deg)."""
    head = f"{'leg':<10} {'vx m/s':>7} {'vy m/s':>7} {'wz r/s':>7} {'s':>5} | {'odometry x, y m, th deg':>26} | " \
           f"{'truth x, y m, th deg':>26} | {'err mm':>7} {'err deg':>7}"
    lines = [head, "-" * len(head)]
    for leg in run.legs:
        if leg.name.startswith("pause"):
            continue
        o, t = leg.odometry, leg.truth
        lines.append(f"{leg.name:<10} {leg.vx:7.2f} {leg.vy:7.2f} {leg.wz:7.2f} {leg.seconds:5.2f} | "
                     f"{o[0]:8.3f} {o[1]:8.3f} {math.degrees(o[2]):8.1f} | {t[0]:8.3f} {t[1]:8.3f} {math.degrees(t[2]):8.1f} | "
                     f"{leg.position_error * 1000:7.1f} {math.degrees(leg.heading_error):7.2f}")
    return "\n".join(lines)


def write_plot(run: SquareRun, path: Path) -> Path:
    """A PNG of the odometry and ground-truth paths (field frame)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 5))
    ox, oy = zip(*[(p[0], p[1]) for p in run.odometry_path])
    tx, ty = zip(*[(p[0], p[1]) for p in run.truth_path])
    ax.plot(tx, ty, "-", lw=3, alpha=0.5, label="PyBullet ground truth")
    ax.plot(ox, oy, "--", lw=1.5, label="odometry (driver's encoder estimates)")
    ax.plot([run.start[0]], [run.start[1]], "ko", label="start")
    ax.set_aspect("equal")
    ax.set_xlabel("field x (m)")
    ax.set_ylabel("field y (m)")
    worst = max(leg.position_error for leg in run.legs)
    ax.set_title(f"1 m square through ODrive CAN frames (worst error {worst * 1000:.1f} mm)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def cmd_demo(args) -> int:
    from robot.config import load_config

    cfg = load_config(args.config)
    print(f"Driving a {args.side:g} m square through ODrive CAN frames (python-can virtual bus, simulated "
          f"ODrive 0.6 nodes {cfg.motors.node_ids}, PyBullet at {args.realtime_factor:g} x real time)...", flush=True)
    t0 = time.monotonic()
    run = run_square(cfg, side=args.side, speed=args.speed, realtime_factor=args.realtime_factor)
    print(format_table(run))
    worst_mm = max(leg.position_error for leg in run.legs) * 1000
    worst_deg = max(math.degrees(leg.heading_error) for leg in run.legs)
    drv = run.counters.get("driver", {})
    print(f"\nworst error: {worst_mm:.1f} mm, {worst_deg:.2f} deg; CAN frames sent by the driver: {drv.get('sent', 0)}, "
          f"received: {drv.get('received', 0)}; wall time {time.monotonic() - t0:.1f} s")
    png = write_plot(run, Path(args.out) / "square.png")
    print(f"path plot: {png}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("demo", help="drive the simulated robot along a square through ODrive CAN frames",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", metavar="FILE", help="robot TOML config (default: the embedded simulation config)")
    p.add_argument("--side", type=float, default=1.0, help="side of the square (m, default 1)")
    p.add_argument("--speed", type=float, default=0.4, help="forward speed on each side (m/s, default 0.4)")
    p.add_argument("--realtime-factor", type=float, default=2.0,
                   help="simulated seconds per wall second (default 2; the driver keeps its real 100 Hz)")
    p.add_argument("--out", default="out/demo", help="folder for the path plot (default out/demo)")
    p.set_defaults(func=cmd_demo)
