"""``intentbot demo``: the whole stack in the simulation, on the embedded defaults.

The performer shoots the ball at the blue goal (the smooth ShootBlue controller, a manner the
observer never learned). The observer watches through its own rendered camera (PyBullet pixels ->
colour detection -> Kalman tracks), its detections and tracks travel over zenoh, the intention
node infers the performer's intention from them live (over zenoh, in a thread or with
``--inference process`` in a process of its own), and the observer turns to keep the performer
in view through its base driver (ODrive CAN frames -> simulated nodes -> PyBullet; paper section
4.1). This is ``intentbot run --sim`` (the daemon) with a console on top.

A line is printed whenever the inferred intention changes (time since the start, the intention,
g of the top modules). The demo ends when the ball is in a goal or after ``--seconds``; it then
writes the V/g picture (like the paper's Figs. 16 and 19 (b), (c)) to ``--out`` and prints a
summary: the final intention, the time to the first correct one, and whether it matched the truth.
``intentbot monitor`` run beside it (zenoh on ``tcp/127.0.0.1:7447``) shows the intention too.

``intentbot demo --square`` is the first demo: the robot drives a 1 m square through ODrive CAN
frames and compares its odometry with PyBullet's ground truth (a table and ``square.png``).
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import threading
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
                motors.set_wheel_velocities(list(speeds))  # refreshed: the driver zeroes a stale setpoint
                sample()
            sample()
            leg.odometry = run.odometry_path[-1]
            leg.truth = run.truth_path[-1]
        t_end = world.time + 0.3
        while world.time < t_end:  # stopping: zero is refreshed too, as any setpoint must be
            motors.set_wheel_velocities([0.0] * geom.wheel_count)
            time.sleep(0.01 / max(realtime_factor, 1.0))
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


TRUTH = "ShootBlue"


class DemoError(RuntimeError):
    """The intention demo could not run to its end (the simulation or the inference node stopped)."""


@dataclass
class IntentionDemo:
    """What :func:`run_intention_demo` saw. ``series``: per intention message the time since the
    performer started (s, simulated: the world's clock, real time at the default real-time factor
    1), V and g per module and the intention (None: unknown); ``changes``: (t, intention, top g)
    at every change; ``goal``: the goal the ball entered (None) and ``goal_t`` when (s)."""

    modules: tuple[str, ...] = ()
    series: dict = field(default_factory=lambda: {"t": [], "V": {}, "g": {}, "intention": []})
    changes: list = field(default_factory=list)
    goal: str | None = None
    goal_t: float | None = None
    wall_s: float = 0.0
    counters: dict = field(default_factory=dict)
    health: dict = field(default_factory=dict)

    @property
    def final(self) -> str | None:
        return self.series["intention"][-1] if self.series["intention"] else None

    def first_correct_s(self, truth: str = TRUTH) -> float | None:
        """Seconds from the start to the first message naming ``truth`` (None: never)."""
        for t, a in zip(self.series["t"], self.series["intention"]):
            if a == truth:
                return t
        return None


def _top_g(modules, k: int = 3) -> list[tuple[str, float]]:
    return sorted(((m.module, m.reliability) for m in modules), key=lambda x: -x[1])[:k]


def run_intention_demo(cfg, *, seconds: float = 15.0, listen=("tcp/127.0.0.1:7447",), inference: str = "thread",
                       performer: str = "smooth:ShootBlue", on_change=None, settle_s: float = 0.5) -> IntentionDemo:
    """Run the daemon on ``cfg`` (a simulation config) with the intention node (``inference``
    "thread": in this process; "process": ``intentbot infer`` as a child process), collect every
    intention message, call ``on_change(t, intention, top_g)`` when the intention changes, and end
    ``settle_s`` s after the ball entered a goal or after ``seconds`` (wall s)."""
    import subprocess

    from robot import zenoh_net
    from intentbot.daemon import Daemon, DaemonOptions

    demo = IntentionDemo()
    lock = threading.Lock()
    external = inference == "process"
    daemon = Daemon(cfg, DaemonOptions(sim=True, listen=list(listen), inference="external" if external else "internal",
                                       performer=performer))
    child = None
    t0 = time.monotonic()
    try:
        daemon.start()
        world, driver = daemon.sim.world, daemon.performer

        def watch_goal(w) -> None:  # runner thread: before the performer's next episode resets the ball
            if demo.goal is None:
                goal = w.ball_in_goal()
                if goal is not None or (driver is not None and driver.episodes > 1):
                    demo.goal, demo.goal_t = goal or "none (episode timed out)", w.time

        daemon.sim.runner.on_step.insert(0, watch_goal)

        def on_intention(rec) -> None:
            msg = rec.message
            if msg.method != "value":
                return
            t = world.time  # when the performer started, the world's clock was 0
            obs = msg.observed[0] if msg.observed else None
            if obs is None and demo.modules:
                # No performer in view (it drove behind the goal, out of the image): that is no
                # answer about it, not an answer "unknown"; its last answer stands.
                return
            with lock:
                if not demo.modules and obs is not None:
                    demo.modules = tuple(m.module for m in obs.modules)
                    for n in demo.modules:
                        demo.series["V"][n], demo.series["g"][n] = [], []
                if not demo.modules:
                    return
                by = {m.module: m for m in obs.modules} if obs is not None else {}
                s = demo.series
                s["t"].append(t)
                for n in demo.modules:
                    m = by.get(n)
                    s["V"][n].append(None if m is None else m.value)
                    s["g"][n].append(None if m is None else m.reliability)
                intention = obs.intention if obs is not None else None
                previous = s["intention"][-1] if s["intention"] else "<start>"
                s["intention"].append(intention)
                if intention != previous:
                    top = _top_g(obs.modules) if obs is not None else []
                    demo.changes.append((t, intention, top))
                    if on_change is not None:
                        on_change(t, intention, top)

        sub = zenoh_net.Subscriber(daemon.session, zenoh_net.key(daemon.robot_id, "inference/intention"), on_intention)
        if external:
            import sys

            # its errors go to this terminal (stderr inherited): a node that cannot start says why
            child = subprocess.Popen([sys.executable, "-m", "intentbot.cli", "infer", "--connect", listen[0]],
                                     stdout=subprocess.DEVNULL)
        deadline = t0 + seconds
        while time.monotonic() < deadline:
            if demo.goal_t is not None and world.time > demo.goal_t + settle_s:
                break
            if daemon.sim.runner.error is not None:
                raise DemoError(f"the simulation stopped: {daemon.sim.runner.error}")
            if child is not None and child.poll() is not None:
                raise DemoError(f"the inference process (intentbot infer) exited with status {child.returncode}")
            time.sleep(0.05)
        if demo.goal_t is not None:  # the answer at the goal, not after the performer starts over
            with lock:
                keep = sum(1 for t in demo.series["t"] if t <= demo.goal_t + settle_s)
                for key in ("t", "intention"):
                    del demo.series[key][keep:]
                for part in ("V", "g"):
                    for vs in demo.series[part].values():
                        del vs[keep:]
        sub.close()
        demo.counters = dict(daemon.counters)
        demo.health = {n: c.state.value for n, c in daemon.health.snapshot().items()}
    finally:
        if child is not None:
            child.terminate()
            try:
                child.wait(5)
            except subprocess.TimeoutExpired:
                child.kill()
        daemon.stop("demo over")
    demo.wall_s = time.monotonic() - t0
    return demo


def write_intention_plot(demo: IntentionDemo, path: Path, truth: str = TRUTH) -> Path:
    """V_i(t) and g_i(t) of every module and the inferred intention over time (matplotlib Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    s = demo.series
    t = s["t"]
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True, gridspec_kw={"height_ratios": [3, 3, 1.4]})
    for name in demo.modules:
        lw = 2.2 if name == truth else 1.0
        axes[0].plot(t, [math.nan if v is None else v for v in s["V"][name]], label=name, lw=lw)
        axes[1].plot(t, [math.nan if g is None else g for g in s["g"][name]], label=name, lw=lw)
    axes[0].set_ylabel("(b) state value V_i")
    axes[0].legend(fontsize=7, ncol=2, loc="upper left")
    axes[1].set_ylabel("(c) reliability g_i")
    axes[1].set_ylim(-0.05, 1.05)
    names = list(demo.modules)
    axes[2].scatter(t, [names.index(a) if a in names else -1 for a in s["intention"]], s=5)
    axes[2].set_yticks(range(-1, len(names)), ["unknown"] + names, fontsize=6)
    axes[2].set_xlabel("time since the start (s)")
    first = demo.first_correct_s(truth)
    for ax in axes:
        if first is not None:
            ax.axvline(first, color="g", ls=":", lw=1)
        if demo.goal_t is not None:
            ax.axvline(demo.goal_t, color="k", ls="--", lw=1)
    fig.suptitle(f"intentbot demo: the performer shoots at the blue goal; inferred at the end: {demo.final}")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def cmd_intention_demo(args) -> int:
    import dataclasses

    from robot.config import SIM_DEFAULT, load_config
    from robot.hal import HardwareError
    from intentbot.daemon import DaemonError

    cfg = load_config(args.config or SIM_DEFAULT)
    if cfg.camera.backend != "sim":
        raise SystemExit("intentbot demo: needs a simulation config ([camera] backend = \"sim\")")
    if args.camera:
        cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, render=args.camera))
    # a bus of its own: a second demo or a test in this process never shares its frames
    cfg = dataclasses.replace(cfg, can=dataclasses.replace(cfg.can, channel=f"{cfg.can.channel}-demo-{uuid.uuid4().hex[:6]}"))
    listen = [e for e in (args.listen or list(cfg.zenoh.listen)) if e.lower() != "none"]
    if not listen:
        raise SystemExit("intentbot demo: needs a zenoh --listen endpoint (the intention node and monitor connect there)")
    print(f"intentbot demo: the performer shoots at the blue goal; the observer watches through its {cfg.camera.render} "
          f"camera, turns to keep it in view over CAN; inference {args.inference}; zenoh on {', '.join(listen)} "
          f"(try `intentbot monitor` beside it); up to {args.seconds:g} s", flush=True)
    print(f"{'t (s)':>6}  {'inferred intention':<18} reliability g of the top modules", flush=True)

    def on_change(t, intention, top):
        print(f"{t:6.2f}  {intention or 'unknown':<18} " + ", ".join(f"{n} {g:.1f}" for n, g in top), flush=True)

    try:
        demo = run_intention_demo(cfg, seconds=args.seconds, listen=listen, inference=args.inference, on_change=on_change)
    except (DaemonError, DemoError, HardwareError) as exc:
        print(f"intentbot demo: {exc}", file=sys.stderr)
        return 1
    if not demo.series["t"]:
        print("intentbot demo: no intention message arrived (is the camera seeing the performer?)", file=sys.stderr)
        return 1
    png = write_intention_plot(demo, Path(args.out) / "intention.png")
    first = demo.first_correct_s()
    summary = {"final_intention": demo.final, "truth": TRUTH, "matched": demo.final == TRUTH,
               "first_correct_s": None if first is None else round(first, 2),
               "goal": demo.goal, "goal_s": None if demo.goal_t is None else round(demo.goal_t, 2),
               "intention_messages": len(demo.series["t"]), "changes": len(demo.changes),
               "camera_frames": demo.counters.get("frames", 0), "wall_s": round(demo.wall_s, 1), "plot": str(png)}
    print(f"\nfinal intention: {demo.final or 'unknown'} (truth {TRUTH}: {'matched' if summary['matched'] else 'NOT matched'}); "
          f"first correct after {'never' if first is None else f'{first:.2f} s'}; ball in goal: {demo.goal or 'not yet'}"
          + ("" if demo.goal_t is None else f" at {demo.goal_t:.1f} s"))
    print(f"V/g picture: {png}")
    if args.json:
        print(json.dumps(summary))
    return 0


def cmd_demo(args) -> int:
    if not args.square:
        return cmd_intention_demo(args)
    return cmd_square(args)


def cmd_square(args) -> int:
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
    p = subparsers.add_parser("demo", help="the whole stack in the simulation: watch the performer shoot, infer its "
                                           "intention live (--square: drive a square over CAN)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", metavar="FILE", help="robot TOML config (default: the embedded simulation config)")
    p.add_argument("--seconds", type=float, default=15.0,
                   help="intention demo: at most this long (wall s, default 15; it ends earlier when the ball is in a goal)")
    p.add_argument("--camera", choices=("rendered", "geometric"), default=None,
                   help="intention demo: the observer's camera (default: the config's, rendered)")
    p.add_argument("--inference", choices=("thread", "process"), default="thread",
                   help="intention demo: the intention node in a thread of this process (default) or as its own "
                        "process (intentbot infer); both over zenoh")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", default=None,
                   help="intention demo: zenoh endpoint (default: the config's, tcp/127.0.0.1:7447)")
    p.add_argument("--json", action="store_true", help="intention demo: also print the summary as one JSON line")
    p.add_argument("--square", action="store_true", help="the first demo instead: a square through ODrive CAN frames")
    p.add_argument("--side", type=float, default=1.0, help="--square: side of the square (m, default 1)")
    p.add_argument("--speed", type=float, default=0.4, help="forward speed on each side (m/s, default 0.4)")
    p.add_argument("--realtime-factor", type=float, default=2.0,
                   help="simulated seconds per wall second (default 2; the driver keeps its real 100 Hz)")
    p.add_argument("--out", default="out/demo", help="folder for the pictures (default out/demo)")
    p.set_defaults(func=cmd_demo)
