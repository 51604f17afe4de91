"""``intentbot sim``: the PyBullet world with simulated ODrive nodes on the configured CAN bus.

The robot named by ``--robot`` (default: the config's robot id) is moved only by its simulated
ODrive 0.6 nodes, which answer on the bus exactly as real ones would, so any host (``intentbot
base drive``, the daemon, another process, another machine on a real CAN bus) drives it through
CAN frames. Runs for ``--seconds`` (0: until SIGINT/SIGTERM), then prints one JSON object: the
robot's start and final pose (field frame), simulated time, counters.

Cross-process on a machine without kernel CAN: python-can ``udp_multicast`` inside a private
network namespace whose only interface is lo (``unshare -n``; see tests/netns.py).
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import threading
from dataclasses import dataclass, field
from typing import Callable

log = logging.getLogger(__name__)

#: ``f(robot_name, frame)`` called for every simulated camera frame (runner thread). Perception
#: publishing over zenoh plugs in here (see :func:`frame_consumers`).
FrameCallback = Callable[[str, object], None]


def frame_consumers(cfg, args) -> list[FrameCallback]:
    """The per-frame consumers of the simulated camera. None yet: the zenoh perception publisher
    will be returned from here. With none, no frame is captured (rendering costs ~18 ms)."""
    return []


@dataclass
class SimSession:
    """Everything ``intentbot sim`` runs: world, node bus, sim robot, runner, optional camera."""

    world: object
    bus: object
    node_bus: object
    sim_robot: object
    runner: object
    camera: object | None = None
    frame_callbacks: list[FrameCallback] = field(default_factory=list)
    _next_frame_t: float = 0.0

    def on_step(self, world) -> None:
        """Runner-thread hook: capture a camera frame at the camera rate and hand it on."""
        if self.camera is None or not self.frame_callbacks or world.time + 1e-9 < self._next_frame_t:
            return
        self._next_frame_t = world.time + self.camera.period
        frame = self.camera.capture()
        for cb in self.frame_callbacks:
            cb(self.sim_robot.robot_name, frame)

    def close(self) -> None:
        self.runner.stop()
        self.node_bus.stop()
        if self.camera is not None:
            self.camera.close()
        self.bus.shutdown()
        self.world.close()


def build_session(cfg, *, robot: str, realtime_factor: float = 1.0, watchdog_timeout_s: float = 0.2,
                  frame_callbacks: list[FrameCallback] | None = None) -> SimSession:
    """Open the configured CAN bus, build the world, nodes, sim robot and runner (not started)."""
    from drivers.can_bus import open_bus
    from robot.field import OBJECT_RGB, WorldLayout
    from sim_backend.sim_robot import SimRunner, make_sim_base
    from sim_backend.world import World

    names = ("performer", "observer")
    if robot not in names:
        if robot not in OBJECT_RGB:
            raise ValueError(f"robot {robot!r} has no colour in the field; use one of {', '.join(names)}")
        names = names + (robot,)
    world = World(layout=WorldLayout(), robots=names)
    bus = None
    try:
        bus = open_bus(cfg.can.interface, cfg.can.channel, cfg.can.bitrate, record=cfg.can.record or None)
        node_bus, sim_robot = make_sim_base(world, robot, cfg, bus, watchdog_timeout_s=watchdog_timeout_s)
        runner = SimRunner(world, [sim_robot], [node_bus], realtime_factor=realtime_factor)
        session = SimSession(world, bus, node_bus, sim_robot, runner, frame_callbacks=list(frame_callbacks or []))
        if session.frame_callbacks:
            from sim_backend.sim_camera import GeometricCamera, RenderedCamera

            cam_cls = RenderedCamera if cfg.camera.render == "rendered" else GeometricCamera
            session.camera = cam_cls(world, robot, cfg.intrinsics(), cfg.mount(), fps=cfg.camera.fps)
        runner.on_step.append(session.on_step)
        return session
    except BaseException:
        if bus is not None:
            bus.shutdown()
        world.close()
        raise


def cmd_sim(args) -> int:
    import dataclasses

    from robot.config import load_config

    cfg = load_config(args.config)
    can_cfg = cfg.can
    if args.can_interface:
        can_cfg = dataclasses.replace(can_cfg, interface=args.can_interface)
    if args.can_channel:
        can_cfg = dataclasses.replace(can_cfg, channel=args.can_channel)
    cfg = dataclasses.replace(cfg, can=can_cfg)
    if not (args.seconds >= 0 and math.isfinite(args.seconds)):
        raise SystemExit("intentbot sim: --seconds must be >= 0")
    robot = args.robot or cfg.robot.id
    session = build_session(cfg, robot=robot, realtime_factor=args.realtime_factor,
                            watchdog_timeout_s=args.watchdog, frame_callbacks=frame_consumers(cfg, args))
    stop = threading.Event()
    previous = {}

    def on_signal(signum, _frame):
        log.info("signal %d: stopping", signum)
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, on_signal)
    start = session.world.robot_pose(robot)
    try:
        session.node_bus.start()
        session.runner.start()
        log.info("simulating %s on %s:%s, nodes %s", robot, cfg.can.interface, cfg.can.channel, cfg.motors.node_ids)
        if not args.json:
            print(f"intentbot sim: {robot} on {cfg.can.interface}:{cfg.can.channel}, ODrive nodes {cfg.motors.node_ids}"
                  f" ({'until Ctrl-C' if args.seconds == 0 else f'{args.seconds:g} s'})", flush=True)
        wall_limit = None if args.seconds == 0 else args.seconds
        waited = 0.0
        while not stop.is_set() and (wall_limit is None or waited < wall_limit):
            stop.wait(0.05)
            waited += 0.05
            if session.runner.error is not None:
                raise RuntimeError(f"the simulation stopped: {session.runner.error}")
        final = session.world.robot_pose(robot)
        nodes = {str(n): {"axis_state": node.axis_state, "velocity": node.velocity, "position": node.position}
                 for n, node in session.node_bus.nodes.items()}
        out = {"robot": robot, "interface": cfg.can.interface, "channel": cfg.can.channel,
               "sim_time_s": round(session.world.time, 4),
               "start_pose": {"x": start.x, "y": start.y, "heading": start.heading},
               "final_pose": {"x": final.x, "y": final.y, "heading": final.heading},
               "moved_m": math.hypot(final.x - start.x, final.y - start.y),
               "nodes": nodes, "node_counters": dict(session.node_bus.counters),
               "runner_counters": dict(session.runner.counters)}
        print(json.dumps(out) if args.json else json.dumps(out, indent=2), flush=True)
        return 0
    finally:
        session.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def register(subparsers) -> None:
    p = subparsers.add_parser("sim", help="run the PyBullet world with simulated ODrive nodes on a CAN bus",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", metavar="FILE", help="robot TOML config (default: the embedded simulation config)")
    p.add_argument("--can-interface", metavar="NAME", help="python-can interface (socketcan, virtual, udp_multicast)")
    p.add_argument("--can-channel", metavar="CH", help="channel: vcan0, can0, a multicast group such as 239.74.163.2")
    p.add_argument("--robot", metavar="NAME", help="which robot the nodes drive (default: the config's robot.id)")
    p.add_argument("--seconds", type=float, default=0.0, help="wall seconds to run (default 0: until SIGINT/SIGTERM)")
    p.add_argument("--realtime-factor", type=float, default=1.0,
                   help="simulated seconds per wall second (default 1; 0 = as fast as possible)")
    p.add_argument("--watchdog", type=float, default=0.2, help="the nodes' axis watchdog timeout (s, default 0.2)")
    p.add_argument("--json", action="store_true", help="print the final JSON on one line, no banner")
    p.set_defaults(func=cmd_sim)
