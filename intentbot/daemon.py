"""The on-robot daemon (``intentbot run``): camera -> perception -> tracks over zenoh -> inference
-> base controller, with the life cycle, safety arbiter, health, recording and clean stops.

Threads (each stage measures its own CPU time with ``time.thread_time`` for the benchmark):

* **perception**: :class:`perception.publisher.PerceptionPublisher` on the newest camera frame
  (never older than ``camera.max_age_s``): detects, tracks, publishes ``perception/tracks`` and
  ``perception/detections`` with wall-clock stamps (``time.time()``, the clock of ``sent``). A
  frozen or failing camera makes it publish nothing (health ``camera`` degraded): inference
  pauses instead of reasoning on stale frames, and the arbiter's stale-message rule stops the base.
* **inference** (``options.inference``): ``"internal"`` runs :class:`inference.node.IntentionNode`
  in this process on this zenoh session (tracks in over zenoh, intentions out), ``"external"``
  leaves it to another process (``intentbot infer``, on this machine or another) and only
  consumes its ``inference/intention`` messages. Either way one implementation: the node's
  engine and message code, built from the config by :func:`inference_parameters`, which
  ``intentbot replay`` uses too.
  With the inference in process and no role, the node's thread also runs the observer's
  watching controller (:class:`inference.watching.WatchController`) on the engine after each
  step: keep the performer and its leading candidates' objects in view, turn toward where a
  lost performer was, sweep, keep clear of bodies; its command goes to the arbiter, which uses
  it only while it and the intentions are fresh.
* **control** (50 Hz): the :class:`intentbot.safety.BaseArbiter` decides teleop > watch > stop; the
  twist goes through the kinematics (saturated) to the wheel motors while the life cycle is
  active, refreshed every tick (the driver zeroes a setpoint older than
  ``motors.setpoint_timeout_s``, so a hung loop stops the wheels). Publishes ``base/state``
  (10 Hz), ``health`` (2 Hz).
* **supervisor**: applies the fault policy (:mod:`drivers.odrive.faults`, a table) when the motor
  driver is in safe stop. A recoverable fault (heartbeat lost, CAN send failure or bus-off,
  watchdog expiry) is cleared and re-armed with exponential back-off, at most ``max_rearm_tries``
  tries per fault and ``motors.max_recoveries`` faults per ``motors.recovery_window_s`` (a
  successful re-arm does not give one back). Everything else (motor, encoder, DRV, thermal,
  spin-out, brake, ESTOP_REQUESTED, unknown bits), and a recoverable fault over those bounds,
  latches: wheels zero, the base leaves ACTIVE, health ``base`` FAULT with the reason, and only an
  operator's ``activate`` clears the errors and re-arms. Before clearing anything it asks every
  node for Get_Error, so a latched error hidden behind a lost heartbeat is never cleared. It also
  publishes health when the control loop has stalled.

Commands arrive on ``intentbot/<id>/cmd/**`` and are validated by :mod:`intentbot.safety`: a
command addressed to another robot, stamped too long ago or too far ahead (``[commands]``) or
malformed is refused, counted (health ``commands``, ``rejected_<reason>``) and logged, never
executed.

Start-up security check (:func:`check_exposure`, before any session opens): a daemon whose zenoh
endpoints reach beyond loopback without access control refuses to start, unless
``zenoh.allow_unauthenticated = true`` (a WARNING at every start then).

Recording (``options.record``): one subscriber on ``intentbot/<id>/**`` writes every sample with a
known schema to MCAP as it travelled (the daemon's own messages, an external inference node's
intentions, operators' commands), so a recording holds what the network saw.

The life cycle state is published on every transition and once a second (a monitor that starts
late still learns it).

Stopping (:meth:`Daemon.stop`, on SIGTERM/SIGINT): the wheels are commanded to zero and the axes
to IDLE first, then threads, recording and zenoh sessions are closed.

systemd (:mod:`intentbot.sdnotify`, a no-op without ``$NOTIFY_SOCKET``): ``READY=1`` once
configured, ``STATUS=`` on every life cycle transition, ``WATCHDOG=1`` only while the control
loop's tick counter (``counters["control_ticks"]``) advances, ``STOPPING=1`` on stop.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from robot.health import Health, HealthBoard, worst
from intentbot import sdnotify
from intentbot.lifecycle import Lifecycle, State, Transition, TransitionEvent
from intentbot.safety import (BaseArbiter, CommandError, CommandPolicy, ENVELOPE_REASONS, Limits, LifecycleRequest, Mode,
                              decode_command, validate_lifecycle, validate_twist)

log = logging.getLogger(__name__)

CONTROL_HZ = 50.0
BASE_STATE_HZ = 10.0
HEALTH_HZ = 2.0
LIFECYCLE_HZ = 1.0


class DaemonError(RuntimeError):
    """The daemon could not start (hardware, zenoh, config)."""


class InsecureConfigError(DaemonError):
    """The daemon's zenoh endpoints reach beyond loopback without access control."""


def check_exposure(zenoh_cfg, allow_unauthenticated: bool, *, warn: bool = True) -> None:
    """Refuse (:class:`InsecureConfigError`) a robot's zenoh config whose listen or connect
    endpoints reach beyond loopback (:func:`robot.zenoh_net.endpoint_is_loopback`) without
    access control (``access_control`` enabled, ``default_permission: "deny"``, peers
    authenticated by usrpwd or mTLS), unless ``allow_unauthenticated``; then, and whenever the
    flag is set, a WARNING. Plain-text remote endpoints under access control get a WARNING
    too (a password does not hide the traffic); ``warn=False`` checks without logging. Opens
    nothing."""
    from robot import zenoh_net

    exp = zenoh_net.exposure(zenoh_cfg)
    if exp.open_to_anyone:
        what = ", ".join(exp.remote)
        if not allow_unauthenticated:
            raise InsecureConfigError(
                f"zenoh endpoints {what} reach beyond loopback without access control: anyone on that network "
                "could command the robot. Set [zenoh] config_file to an access-control config "
                "(deploy/zenoh/robot-mtls.json5 or robot-acl.json5, see docs/deploy.md), or listen on "
                "127.0.0.1 only, or set [zenoh] allow_unauthenticated = true to accept the risk")
        if warn:
            log.warning("SECURITY: zenoh.allow_unauthenticated = true: %s reachable WITHOUT access control; "
                        "anyone who can reach it can command this robot", what)
    elif allow_unauthenticated and warn:
        log.warning("SECURITY: zenoh.allow_unauthenticated = true is set (no effect now: %s)",
                    "access control is on" if exp.remote else "every endpoint is loopback")
    if warn and exp.access_control and exp.plaintext:
        log.warning("zenoh endpoints %s are not TLS: commands and telemetry cross the network readable "
                    "(use tls/ endpoints with robot-mtls.json5)", ", ".join(exp.plaintext))


@dataclass
class DaemonOptions:
    """How to run: ``sim`` embeds the PyBullet world and simulated nodes; ``listen``/``connect``
    zenoh endpoints; ``record`` where to record MCAP (``DIR/``, a ``strftime`` template or
    a file; a new file per start, never overwritten: :func:`intentbot.recorder.new_recording`);
    ``activate`` arm at start; ``inference``
    "internal" (the intention node in this process), "external" (another process publishes
    intentions: ``intentbot infer``); ``inference_methods`` the node's methods ("value", and
    "transition" for the baseline); ``bus_wrapper`` wraps the motor bus (fault injection in
    tests); ``performer`` how the simulated performer moves (``smooth:TASK``, ``circle``,
    ``still``: :func:`intentbot.commands.sim.parse_performer`)."""

    sim: bool = True
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = field(default_factory=list)
    zenoh_config: str | None = None
    record: str | None = None
    activate: bool = True
    inference: str = "internal"
    inference_methods: tuple[str, ...] = ("value",)
    bus_wrapper: Callable[[Any], Any] | None = None
    watchdog_timeout_s: float = 0.2
    max_rearm_tries: int = 8
    rearm_backoff_s: tuple[float, float] = (0.1, 2.0)
    performer: str | None = "smooth:ShootBlue"
    realtime_factor: float = 1.0
    #: the robot's role (None: the config's ``robot.role``); ``defender`` runs
    #: :class:`intentbot.roles.defender.DefenderRole` (strategy ``role_strategy``, the true
    #: intention ``role_oracle`` for the ``oracle`` strategy, ``role_engaged`` False: it only
    #: watches until ``daemon.role.engage()``)
    role: str | None = None
    role_strategy: str | None = None
    role_oracle: str | None = None
    role_engaged: bool = True
    #: sim only: where everything starts (None: the default layout) and extra callables
    #: ``f(world)`` the runner calls after every physics step (experiments); ``performer=None``
    #: leaves the performer to them
    layout: Any = None
    world_hooks: tuple = ()


class _CallableClock:
    """A :class:`robot.hal.Clock` over a function returning seconds."""

    def __init__(self, fn: Callable[[], float]):
        self._fn = fn

    def now(self) -> float:
        return self._fn()


class LatestFrame:
    """A :class:`robot.hal.Camera` fed by the simulation's runner thread (PyBullet is not
    thread-safe, so frames are rendered where the physics steps and handed over here). Ages are
    measured on ``clock`` (the world's time, s). ``frozen`` / ``failing`` inject camera faults."""

    def __init__(self, width: int, height: int, clock: Callable[[], float]):
        self.width, self.height = width, height
        self._clock = clock
        self.clock = _CallableClock(clock)  # what PerceptionPublisher reads frame ages on
        self._frame = None
        self._lock = threading.Lock()
        self.frozen = False
        self.failing = False

    def push(self, _robot: str, frame) -> None:
        if self.frozen:
            return
        with self._lock:
            self._frame = frame

    def read_latest(self, max_age: float | None = None):
        from robot.hal import CameraError, StaleFrameError

        if self.failing:
            raise CameraError("camera read failed (injected)")
        with self._lock:
            frame = self._frame
        if frame is None:
            raise CameraError("no frame yet")
        age = self._clock() - frame.stamp
        if max_age is not None and age > max_age:
            raise StaleFrameError(f"newest frame is {age:.3f} s old (max_age {max_age:.3f} s)")
        return frame

    def close(self) -> None:
        pass


def inference_parameters(cfg) -> dict:
    """The keyword arguments of the intention engine for a config: the learned modules (the
    config's artifact, or the shipped one), beta and the observer's own camera. The daemon's
    in-process node, ``intentbot infer`` and ``intentbot replay`` all build from this, so a
    replay steps exactly the engine that ran."""
    from inference.artifact import load_artifact

    return {"modules": load_artifact(cfg.inference.artifact or None), "beta": cfg.inference.beta,
            "mount": cfg.mount(), "intr": cfg.intrinsics(), "memory_s": cfg.inference.memory_s,
            "landmark_memory_s": cfg.inference.landmark_memory_s,
            "stall_s": cfg.inference.stall_s, "heading_mode": cfg.inference.heading}


def make_engine(cfg):
    """The proposed method's engine (:class:`inference.intention.IntentionEngine`) for ``cfg``."""
    from inference.intention import IntentionEngine

    return IntentionEngine(**inference_parameters(cfg))


def make_node(session, cfg, methods=("value",)):
    """The intention node (:class:`inference.node.IntentionNode`) for ``cfg`` on ``session``:
    subscribes ``intentbot/<id>/perception/tracks``, publishes ``.../inference/intention``."""
    from inference.node import IntentionNode

    return IntentionNode(session, cfg.robot.id, methods=tuple(methods), **inference_parameters(cfg))


class StageClock:
    """CPU seconds a thread spent (``time.thread_time``), read by the benchmark."""

    def __init__(self):
        self.cpu_s = 0.0
        self.wall_start = time.monotonic()
        self._t0 = None

    def begin(self):
        self._t0 = time.thread_time()

    def end(self):
        if self._t0 is not None:
            self.cpu_s += time.thread_time() - self._t0
            self._t0 = None


class Daemon:
    """One robot's daemon. ``start()`` configures (and activates), ``stop()`` ends it; both are
    idempotent. ``wait(seconds)`` blocks until stopped or the time is up."""

    def __init__(self, cfg, options: DaemonOptions | None = None):
        self.cfg = cfg
        self.opt = options or DaemonOptions()
        self.robot_id = cfg.robot.id
        self.health = HealthBoard()
        self.limits = Limits.from_config(cfg)
        self.arbiter = BaseArbiter(self.limits)
        self.command_policy = CommandPolicy.from_config(cfg)
        #: (wall-clock arrival time s, reason) of the last estop executed, for tests and benchmarks
        self.last_estop: tuple[float, str] | None = None
        self._refusal_logged: dict[str, float] = {}
        self.lifecycle = Lifecycle()
        self.lifecycle.on(Transition.CONFIGURE, self._on_configure)
        self.lifecycle.on(Transition.ACTIVATE, self._on_activate)
        self.lifecycle.on(Transition.DEACTIVATE, self._on_deactivate)
        self.lifecycle.on(Transition.SHUTDOWN, self._on_shutdown)
        self.lifecycle.add_listener(self._publish_lifecycle)
        self.sd = sdnotify.Notifier.from_env()
        self.lifecycle.add_listener(self.sd.on_transition)
        # fed only while the control loop ticks: a hung loop gets the daemon restarted (configured)
        self.sd_watchdog = sdnotify.Watchdog.from_env(self.sd, lambda: self.counters["control_ticks"])
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.stage_cpu = {"perception": StageClock(), "inference": StageClock(), "control": StageClock()}
        self.counters: dict[str, int] = {"frames": 0, "stale_frames": 0, "intentions": 0, "control_ticks": 0,
                                         "rearm_tries": 0, "rearms": 0, "setpoint_errors": 0, "recorded": 0,
                                         "recoveries": 0, "latched": 0}
        self.session = None
        self.recorder = None
        self.sim = None
        self.camera = None
        self.motors = None
        self.bus = None
        self._pubs: dict[str, Any] = {}
        self.perception = None  # the PerceptionPublisher
        self.node = None  # the in-process IntentionNode (inference "internal")
        self.watcher = None  # its WatchController (internal inference, no role)
        self.performer = None  # the simulation's PerformerDriver
        self.role = None  # the DefenderRole when robot.role is "defender"
        self.odometry = None
        self._next_decision = 0.0
        self._last_intention = None  # time.monotonic() of the last "value" intention message
        self._record_sub = None
        self._subs: list[Any] = []
        self._pub_lock = threading.Lock()
        self._mode = Mode.STOP
        self._twist = None
        self._rearm_failures = 0
        self._next_rearm = 0.0
        from drivers.odrive.faults import RecoveryPolicy

        self._policy = RecoveryPolicy(cfg.motors.max_recoveries, cfg.motors.recovery_window_s)
        self._last_control = time.monotonic()  # when the control loop last ran a tick
        self._next_stall_health = 0.0
        self._seen_expired = 0
        #: why the base is in safe stop (None when it is not); cleared only by a successful re-arm,
        #: while the driver's own ``fault`` is reset at every arming attempt
        self.base_fault: str | None = None
        #: why the base is latched (None when it is not): cleared only by an activation
        self.base_latched: str | None = None
        self._stopped = False

    # --- publishing ------------------------------------------------------------------------------

    def publish(self, topic: str, msg) -> None:
        """Publish ``msg`` on ``intentbot/<id>/<topic>`` and record it. Never raises: a failed
        publish is counted in the zenoh component's health."""
        pub = self._pubs.get(topic)
        if pub is None:
            return
        try:
            with self._pub_lock:
                pub.put(msg)  # recorded by the tap on intentbot/<id>/** (see _record_sample)
        except Exception as exc:  # a wire/zenoh error on one message must not stop a stage
            self.health.error("zenoh", f"publish {topic}: {exc}")

    def _publish_lifecycle(self, event: TransitionEvent) -> None:
        from robot import wire

        self.publish("lifecycle", wire.LifecycleMessage(
            wire.LifecycleState(event.state.value), wire.LifecycleState(event.previous.value),
            wire.LifecycleTransition(event.transition.value), event.reason, robot_id=self.robot_id))

    def _publish_lifecycle_state(self) -> None:
        """The current state again (1 Hz): the last transition that led to it."""
        history = self.lifecycle.history
        if history:
            self._publish_lifecycle(history[-1])

    def _record_sample(self, sample) -> None:
        """The recording tap: every sample on ``intentbot/<id>/**`` with a known schema, as sent."""
        from robot import zenoh_net

        key = str(sample.key_expr)
        schema = zenoh_net.schema_for_key(key)
        if schema is None or self.recorder is None:
            return
        try:
            self.recorder.record(key, schema, sample.payload.to_bytes())
            self.counters["recorded"] += 1
        except Exception as exc:  # a full disk must not stop the robot: counted in health
            self.health.error("recorder", str(exc))

    # --- life cycle hooks ------------------------------------------------------------------------

    def _on_configure(self, _event) -> None:
        from robot import zenoh_net

        if self.opt.record:
            from intentbot.recorder import new_recording

            self.recorder = new_recording(self.opt.record, self.robot_id)
        if self.opt.inference not in ("internal", "external"):
            raise DaemonError(f"inference must be 'internal' or 'external', got {self.opt.inference!r}")
        cfg_z = self.zenoh_config()
        check_exposure(cfg_z, self.cfg.zenoh.allow_unauthenticated, warn=False)  # start() warned already
        self.session = zenoh_net.open_session(cfg_z)
        self._alive = zenoh_net.declare_alive(self.session, self.robot_id)
        if self.recorder is not None:
            self._record_sub = self.session.declare_subscriber(f"{zenoh_net.ROOT}/{self.robot_id}/**",
                                                               self._record_sample)
        for topic in ("health", "base/state", "lifecycle"):
            self._pubs[topic] = zenoh_net.Publisher(self.session, self.robot_id, topic)
        self._open_hardware()
        from perception.pipeline import Perception
        from perception.publisher import PerceptionPublisher

        self.perception = PerceptionPublisher(self.session, self.robot_id, self.camera, Perception.from_config(self.cfg),
                                              self.cfg.camera.fps, max_age=self.cfg.camera.max_age_s,
                                              ego_motion=self.measured_twist)
        self._subs.append(zenoh_net.Subscriber(self.session, zenoh_net.key(self.robot_id, "inference/intention"),
                                               self._on_intention, on_drop=self._on_drop))
        self._subs.append(zenoh_net.Subscriber(self.session, zenoh_net.key(self.robot_id, "perception/tracks"),
                                               self._on_tracks_for_base, on_drop=self._on_drop))
        self._cmd_sub = self.session.declare_subscriber(f"{zenoh_net.ROOT}/{self.robot_id}/cmd/**", self._on_command)
        self._configure_role()
        if self.opt.inference == "internal":
            self.node = make_node(self.session, self.cfg, self.opt.inference_methods)
            self._time_node(self.node)
            if self.role is None:
                self._install_watcher(self.node)
            self.health.set("inference", Health.OK, "in-process node")
        else:
            self.health.set("inference", Health.DEGRADED, "waiting for an external node's intentions")
        self._spawn("perception", self._perception_loop)
        self._spawn("control", self._control_loop)
        self._spawn("supervisor", self._supervisor_loop)

    def _open_hardware(self) -> None:
        import dataclasses

        from drivers.can_bus import open_bus
        from drivers.odrive.driver import ODriveWheelMotors
        from robot.kinematics import OmniGeometry

        cfg = self.cfg
        self.geometry = OmniGeometry.from_config(cfg.base)
        if self.opt.sim:
            from intentbot.commands.sim import build_session
            from robot.kinematics import Twist

            self.sim = build_session(cfg, robot=self.robot_id, realtime_factor=self.opt.realtime_factor,
                                     watchdog_timeout_s=self.opt.watchdog_timeout_s)
            world = self.sim.world
            if self.opt.layout is not None:
                world.reset(self.opt.layout)
            self.sim.runner.on_step.extend(self.opt.world_hooks)
            intr = cfg.intrinsics()
            self.camera = LatestFrame(intr.width, intr.height, clock=lambda: world.time)
            from sim_backend.sim_camera import GeometricCamera, RenderedCamera

            cam_cls = RenderedCamera if cfg.camera.render == "rendered" else GeometricCamera
            self.sim.camera = cam_cls(world, self.robot_id, intr, cfg.mount(), fps=cfg.camera.fps)
            self.sim.frame_callbacks.append(self.camera.push)
            from intentbot.commands.sim import PerformerDriver, parse_performer

            kind, task = parse_performer(self.opt.performer or "still")
            if self.opt.performer is not None and "performer" in world.robot_names and self.robot_id != "performer":
                # the performer does a task by itself (intentbot sim's driver), on the runner thread
                self.performer = PerformerDriver(world, kind, task, rate_hz=cfg.camera.fps)
                self.sim.runner.on_step.append(self.performer)
            self.sim.node_bus.start()
            self.sim.runner.start()
        else:
            from drivers.camera_opencv import OpenCVCamera

            # a camera missing at boot is retried with back-off (health "camera" fault with the
            # reason, perception paused), not the end of the daemon
            self.camera = OpenCVCamera.from_config(cfg.camera, require_open=False)
        bus = open_bus(cfg.can.interface, cfg.can.channel, cfg.can.bitrate)
        self.bus = bus
        if self.opt.bus_wrapper is not None:
            bus = self.opt.bus_wrapper(bus)
        self.motor_bus = bus
        from intentbot.motor_settings import check_motor_settings

        self.motor_settings = check_motor_settings(cfg, bus, self.health)  # before the driver reads the bus
        # In the simulation the driver keeps the simulated firmware's time (the world's clock): a
        # simulation that falls behind real time (a loaded machine) is slower firmware, not nodes
        # gone missing. A driver hang still stops the wheels: the world's clock runs on without it.
        clock = self.sim.runner.clock if self.opt.sim else None
        self.motors = ODriveWheelMotors.from_config(cfg, bus, on_fault=self._on_motor_fault, clock=clock)

    def _configure_role(self) -> None:
        """The role hook: ``defender`` gets a :class:`intentbot.roles.defender.DefenderRole` fed by
        the tracks, intentions and wheel odometry, and a ``behaviour/decision`` publisher."""
        from robot import zenoh_net

        role = self.opt.role or self.cfg.robot.role
        if role != "defender":
            return
        from intentbot.roles.defender import DefenderParams, DefenderRole
        from robot.kinematics import Odometry

        d = self.cfg.defender
        params = DefenderParams(**{**d.params(), "max_speed": min(d.max_speed, self.limits.max_linear),
                                   "max_turn": min(d.max_turn, self.limits.max_angular)})
        self.role = DefenderRole(self.cfg.mount(), self.cfg.intrinsics(), params,
                                 strategy=self.opt.role_strategy or d.strategy, oracle=self.opt.role_oracle,
                                 engaged=self.opt.role_engaged)
        self.odometry = Odometry(self.geometry)
        self._pubs["behaviour/decision"] = zenoh_net.Publisher(self.session, self.robot_id, "behaviour/decision")

    def _role_twist(self, decision):
        """The twist of this tick when a role runs: odometry, the role's tick, the arbiter's word
        (:func:`intentbot.roles.defender.base_twist`), the limits; the decision published at
        ``BASE_STATE_HZ``."""
        from intentbot.roles.defender import base_twist, to_robot_frame
        from intentbot.safety import clamp_twist
        from robot import wire

        pose = self.odometry.update([s.position for s in self.motors.states()])
        self.role.set_pose(pose)
        role_twist, dec = self.role.tick(time.time())
        twist, who = base_twist(decision.mode.value, decision.reason, decision.twist, role_twist)
        twist, _ = clamp_twist(twist, self.limits)
        now = time.monotonic()
        if now >= self._next_decision:
            self._next_decision = now + 1.0 / BASE_STATE_HZ
            target = None if dec.target_xy is None else to_robot_frame(pose, dec.target_xy)
            role = self.role
            acted = role.oracle if role.strategy == "oracle" else (role.intention if role.strategy == "intention" else None)
            self.publish("behaviour/decision", wire.DecisionMessage(
                "defender", role.strategy, dec.reason, acted,
                target[0] if target else None, target[1] if target else None,
                dec.target_xy[0] if dec.target_xy else None, dec.target_xy[1] if dec.target_xy else None,
                None, None, dec.heading, who, twist.vx, twist.vy, twist.wz, robot_id=self.robot_id))
        return twist

    def _on_activate(self, _event) -> None:
        self.motor_settings.require()  # unsafe ODrive settings (read at configure): refuse to arm
        # a stale command must never make the robot jump: forget every command, zero, then arm
        self.arbiter.reset()
        if self.watcher is not None:
            self.watcher.reset()  # the leash's origin: where the robot stands when activated
        self._rearm_failures = 0
        self.motors.clear_errors()  # an operator's activation is what clears latched errors
        self.motors.arm()
        self.base_fault = None
        self.base_latched = None
        self._policy.reset()
        self.health.set("base", Health.OK, "armed")

    def _on_deactivate(self, _event) -> None:
        self.motors.disarm()
        self.arbiter.reset()

    def _on_shutdown(self, _event) -> None:
        if self.motors is not None:
            self.motors.disarm()

    def _on_motor_fault(self, node_id, reason: str) -> None:
        # the supervisor decides what to do (it reads the driver's fault events); this reports it at once
        self.health.error("base", f"node {node_id}: {reason}" if node_id is not None else reason, Health.FAULT)

    # --- subscriptions ---------------------------------------------------------------------------

    def _on_drop(self, key: str, reason: str, _detail: str) -> None:
        self.health.count("zenoh", f"dropped_{reason}")

    def _on_intention(self, rec) -> None:
        if rec.message.method != "value":
            return  # the baseline's messages are for comparison, not evidence the chain is alive
        self.counters["intentions"] += 1
        self._last_intention = time.monotonic()
        self.arbiter.on_intention()
        if self.role is not None:
            from robot.field import PERFORMER

            performers = [o for o in rec.message.observed if o.name == PERFORMER]
            if performers:  # the longest-lived track of the performer (perception may split it)
                self.role.on_intention(min(performers, key=lambda o: o.track_id).intention)

    def _install_watcher(self, node) -> None:
        """The observer's watching controller on the in-process node's engine (see the module
        docstring); its twist reaches the base only through the arbiter."""
        import math

        from inference.watching import WatchController
        from robot.kinematics import Twist

        intr = self.cfg.intrinsics()
        self.watcher = WatchController(2.0 * math.atan2(intr.width / 2.0, intr.fx),
                                       max_turn=min(1.2, self.limits.watch_max_angular),
                                       max_speed=min(0.25, self.limits.watch_max_linear),
                                       escape_speed=self.limits.watch_max_linear)
        self._watch_stamp = None

        def on_step(engine, estimates, frame):
            stamp = float(frame.stamp)
            prev, self._watch_stamp = self._watch_stamp, stamp
            dt = 0.0 if prev is None else min(max(stamp - prev, 0.0), 0.5)
            twist = self.watcher.step(engine, estimates, dt, ego=getattr(frame, "ego", None))
            self.arbiter.on_watch_command(Twist(twist.vx, twist.vy, twist.wz), self.watcher.last.mode)

        node.on_step = on_step

    def _time_node(self, node) -> None:
        """Count the in-process node's CPU time in the ``inference`` stage (its own thread)."""
        step, clock = node.step, self.stage_cpu["inference"]

        def timed(frame):
            clock.begin()
            try:
                step(frame)
            finally:
                clock.end()

        node.step = timed

    def _on_tracks_for_base(self, rec) -> None:
        from inference.view import azimuth_of_column
        from robot.field import PERFORMER

        frame = rec.message.frame
        if self.role is not None:
            self.role.on_tracks(frame, frame.stamp)
        perf = [t for t in frame.tracks if t.name == PERFORMER and t.status.value in ("confirmed", "coasting")]
        if perf:
            best = min(perf, key=lambda t: t.since_seen_s)
            self.arbiter.on_performer_bearing(azimuth_of_column(best.u, self.cfg.intrinsics()))
        else:
            self.arbiter.on_performer_bearing(None)

    def measured_twist(self):
        """The base's body twist now (robot frame, m/s and rad/s) from the wheels' encoder
        velocities through the forward kinematics; None while any wheel's velocity is unknown.
        What the observer knows of its own motion: it travels with every tracks frame."""
        from robot.kinematics import twist_from_wheel_speeds

        motors = getattr(self, "motors", None)
        if motors is None:
            return None
        try:
            speeds = [s.velocity for s in motors.states()]
            if not speeds or not all(math.isfinite(v) for v in speeds):
                return None
            return twist_from_wheel_speeds(self.geometry, speeds)
        except Exception:  # a driver mid-restart: unknown, never a lost frame
            return None

    def _on_command(self, sample) -> None:
        """Every ``cmd/**`` sample: schema, envelope (addressee, stamp age) and body validated
        (:func:`intentbot.safety.decode_command`), then applied by the arbiter or the life cycle.
        A refused command is counted (health ``commands``: ``rejected_<reason>``)
        and logged (at most once a second per reason). Nothing a command says can raise out of
        this callback."""
        arrived = time.time()
        key = str(sample.key_expr)
        topic = key.split("/", 2)[-1]
        try:
            msg = decode_command(topic, sample.payload.to_bytes(), self.command_policy, arrived)
            if topic == "cmd/twist":
                self.arbiter.on_teleop(validate_twist(msg, self.limits))
            elif topic == "cmd/estop":
                self.last_estop = (arrived, msg.reason)
                self.estop(f"operator estop: {msg.reason}" if msg.reason else "operator estop")
            elif topic == "cmd/lifecycle":
                req = validate_lifecycle(msg)
                # transitions arm motors (blocking up to the arm timeout): not on zenoh's thread
                threading.Thread(target=self._request, args=(req,), name="lifecycle-cmd", daemon=True).start()
            self.health.count("commands", topic.split("/", 1)[1])
        except CommandError as exc:
            if topic == "cmd/estop" and exc.reason in ENVELOPE_REASONS:
                # Stopping is never the unsafe direction: an estop whose envelope is stale, ahead of
                # our clock or addressed to another robot still stops this one (a skewed operator
                # clock must not disable the estop). It is counted, so the skew gets seen.
                self.health.count("commands", f"estop_despite_{exc.reason}")
                self.last_estop = (arrived, f"despite {exc.reason}")
                self.estop(f"operator estop (envelope {exc.reason}: {exc})")
                return
            self._refuse(topic, exc)
        except Exception as exc:  # a bug here must not reach zenoh's thread, nor move the robot
            log.exception("command on %s failed", key)
            self._refuse(topic, CommandError("internal_error", str(exc)[:80]))

    def _refuse(self, topic: str, exc: CommandError) -> None:
        self.health.count("commands", f"rejected_{exc.reason}")
        now = time.monotonic()
        if now - self._refusal_logged.get(exc.reason, -math.inf) >= 1.0:
            self._refusal_logged[exc.reason] = now
            log.warning("refused a command on %s: %s", topic, exc)

    def _request(self, req: LifecycleRequest) -> None:
        from intentbot.lifecycle import LifecycleError

        try:
            if req is LifecycleRequest.ACTIVATE and self.lifecycle.state is State.CONFIGURED:
                self.lifecycle.activate("operator")
            elif req is LifecycleRequest.DEACTIVATE and self.lifecycle.state is State.ACTIVE:
                self.lifecycle.deactivate("operator")
        except LifecycleError as exc:
            self.health.error("lifecycle", str(exc))

    def estop(self, reason: str) -> None:
        """Latch a stop, zero every wheel and Estop the nodes, and leave the active state. The
        latch holds until the next activation (the deactivation's own arbiter reset does not
        clear it)."""
        self.arbiter.estop()
        if self.motors is not None:
            self.motors.disarm()  # zero setpoints and IDLE on the bus first: nothing else comes before them
            self.motors.estop()  # then the ODrive Estop, which latches ESTOP_REQUESTED on each node
        if self.lifecycle.state is State.ACTIVE:
            try:
                self.lifecycle.trigger(Transition.DEACTIVATE, reason)
            except Exception as exc:
                log.warning("deactivate after estop: %s", exc)
            self.arbiter.estop()  # deactivating reset the arbiter: latch again
        else:
            self._publish_lifecycle_state()  # no transition to announce: say the state now, for the operator
        log.warning("ESTOP: %s", reason)

    # --- stages ----------------------------------------------------------------------------------

    def _spawn(self, name: str, target) -> None:
        t = threading.Thread(target=self._guard, args=(name, target), name=f"intentbot-{name}", daemon=True)
        self._threads.append(t)
        t.start()

    def _guard(self, name: str, target) -> None:
        try:
            target()
        except Exception as exc:  # a stage's bug: report it as a fault, the base stops by the arbiter's rules
            log.exception("stage %s crashed", name)
            self.health.error(name, f"crashed: {exc}", Health.FAULT)

    def _perception_loop(self) -> None:
        from perception.publisher import ERROR, PUBLISHED, STALE

        pub = self.perception
        period = 1.0 / self.cfg.camera.fps
        clock = self.stage_cpu["perception"]
        next_t = time.monotonic()
        next_gauge = 0.0
        reports = callable(getattr(self.camera, "health", None))  # the OpenCV driver reports its own state
        if not reports:
            self.health.set("camera", Health.OK)
        last_verdict = None
        while not self._stop.is_set():
            next_t += period / 2  # poll at twice the frame rate: a new frame waits at most half a period
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()
            clock.begin()
            try:
                outcome = pub.step()
            finally:
                clock.end()
            report = self.camera.health() if reports else None
            if outcome == PUBLISHED:
                self.counters["frames"] += 1
                self.health.count("perception", "frames")
            elif outcome == STALE:
                self.counters["stale_frames"] += 1
            elif outcome == ERROR and not getattr(pub.perception, "geometry_fault", None):
                self.health.error("perception", pub.last_error or "error")
            verdict = self._camera_verdict(outcome, report)
            if verdict is not None:
                state, why = verdict
                if state is Health.OK:
                    if self.health.state("camera") is not Health.OK:
                        self.health.set("camera", Health.OK, "frames again" if last_verdict else why)
                elif verdict != last_verdict or outcome == STALE:
                    if worst([self.health.state("camera"), state]) is not state:
                        self.health.set("camera", state, why)  # an improvement (fault -> degraded)
                    self.health.error("camera", why, state)  # the reason, and the state when it is worse
                last_verdict = verdict
            if report is not None and time.monotonic() >= next_gauge:
                next_gauge = time.monotonic() + 1.0 / HEALTH_HZ
                for name in ("frames", "dropped", "stale", "read_failures", "open_failures", "reconnects"):
                    self.health.gauge("camera", name, getattr(report.counters, name))
                self.health.gauge("camera", "controls_refused", len(report.warnings))

    def _camera_verdict(self, outcome: str, report) -> tuple[Health, str] | None:
        """The camera's health after one perception step, (state, reason), or None to leave it:
        a frame of unusable geometry (another aspect ratio than the intrinsics) and a camera that
        is not connected (missing at boot, or gone too long) are faults; stale frames, no frame
        and controls the device refused (exposure, white balance not locked) degrade it."""
        from perception.publisher import NO_FRAME, PUBLISHED, STALE

        geometry = getattr(self.perception.perception, "geometry_fault", None)
        if geometry:
            return Health.FAULT, geometry
        if report is not None and report.status == "fault":
            return Health.FAULT, (f"camera {self.cfg.camera.device!r} not connected: {report.last_error or 'no answer'} "
                                  f"(retrying with back-off up to {self.cfg.camera.backoff_max_s:g} s)")
        if outcome == PUBLISHED:
            if report is not None and report.warnings:
                return Health.DEGRADED, "controls not in effect: " + "; ".join(report.warnings)
            return Health.OK, "frames"
        detail = f": {report.last_error}" if report is not None and report.last_error else ""
        if outcome == STALE:
            return Health.DEGRADED, f"stale frame{detail}"
        if outcome == NO_FRAME:
            return Health.DEGRADED, f"no frame{detail}"
        return None

    def _control_loop(self) -> None:
        from robot import wire
        from robot.hal import HardwareError
        from robot.kinematics import saturate

        period = 1.0 / CONTROL_HZ
        t0 = time.monotonic()
        self._last_control = t0  # configuring took its time: that is no stall
        k = 0
        clock = self.stage_cpu["control"]
        next_state = next_health = next_lifecycle = 0.0
        while not self._stop.is_set():
            k += 1
            delay = t0 + k * period - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            clock.begin()
            try:
                self.counters["control_ticks"] += 1
                self._last_control = time.monotonic()
                decision = self.arbiter.decide()
                self._mode = decision.mode
                wanted = decision.twist if self.role is None else self._role_twist(decision)
                twist, speeds, _ = saturate(self.geometry, wanted)
                self._twist = twist
                if self.lifecycle.state is State.ACTIVE and self.motors.armed and self.motors.fault is None:
                    try:  # every tick, even unchanged: the driver zeroes a setpoint that is not refreshed
                        self.motors.set_wheel_velocities(list(speeds))
                    except HardwareError as exc:
                        self.counters["setpoint_errors"] += 1
                        self.health.error("base", str(exc))
                now = time.monotonic()
                if now >= next_state:
                    next_state = now + 1.0 / BASE_STATE_HZ
                    states = self.motors.states()
                    wheels = tuple(wire.WheelState(
                        s.node_id, float(s.commanded_velocity),
                        s.position if math.isfinite(s.position) else None,
                        s.velocity if math.isfinite(s.velocity) else None,
                        int(s.axis_state), int(s.axis_error), int(s.active_errors), int(s.disarm_reason),
                        s.health.value == "ok") for s in states)
                    self.publish("base/state", wire.BaseStateMessage(
                        wheels, twist.vx, twist.vy, twist.wz, armed=self.motors.armed, mode=decision.mode.value,
                        robot_id=self.robot_id))
                    mc = self.motors.counters
                    self.health.gauge("base", "send_failures", mc.get("send_failures", 0))
                    self.health.gauge("base", "setpoints_expired", mc.get("setpoints_expired", 0))
                    if self.health.state("control") is not Health.OK:
                        self.health.set("control", Health.OK, "control loop running")
                    self.health.gauge("arbiter", "mode_" + decision.mode.value, 1)
                if now >= next_health:
                    next_health = now + 1.0 / HEALTH_HZ
                    self._inference_health(now)
                    self.publish("health", self.health.message(self.robot_id))
                if now >= next_lifecycle:
                    next_lifecycle = now + 1.0 / LIFECYCLE_HZ
                    self._publish_lifecycle_state()
            finally:
                clock.end()

    def _inference_health(self, now: float) -> None:
        """OK while intentions arrive; degraded when they stop (the arbiter stops the base then)."""
        if self._last_intention is None:
            return
        age = now - self._last_intention
        state = self.health.state("inference")
        if age > self.limits.stale_after_s:
            if state is Health.OK:
                self.health.error("inference", f"no intention messages for {age:.1f} s")
        elif state is not Health.OK:
            self.health.set("inference", Health.OK, "intentions again")

    def _supervisor_loop(self) -> None:
        """Apply the fault policy every 20 ms (see the module docstring)."""
        while not self._stop.wait(0.02):
            now = time.monotonic()
            self._watch_control(now)
            if self.lifecycle.state is State.ACTIVE:
                self._supervise(now)

    def _watch_control(self, now: float) -> None:
        """Report expired setpoints and a stalled control loop; publish health while it is stalled
        (the control loop publishes it otherwise)."""
        if self.motors is None:
            return
        expired = self.motors.counters.get("setpoints_expired", 0)
        if expired != self._seen_expired:
            self._seen_expired = expired
            self.health.gauge("base", "setpoints_expired", expired)
        stalled = now - self._last_control
        if stalled > 5.0 / CONTROL_HZ and now >= self._next_stall_health:
            self._next_stall_health = now + 1.0 / HEALTH_HZ
            self.health.error("control", f"control loop stalled for {stalled:.2f} s: wheels zeroed by setpoint expiry")
            self.publish("health", self.health.message(self.robot_id))

    def _supervise(self, now: float) -> None:
        """One supervision step while ACTIVE: classify a new fault, latch or re-arm."""
        from drivers.odrive import faults
        from robot.hal import ArmError, HardwareError

        if self.base_fault is None:
            fault = self.motors.fault
            if fault is None:
                return
            self.base_fault = fault
            self._rearm_failures = 0
            self._next_rearm = now
            verdict = self._policy.on_fault(self.motors.fault_events, now)
            if verdict.reaction is faults.Reaction.LATCH:
                self._latch(verdict.reason)
                return
            self.counters["recoveries"] += 1
            b = self._policy.budget
            log.warning("recoverable motor fault (%s): clearing and re-arming, %d of %d in %g s", verdict.reason,
                        b.used(now), b.max_recoveries, b.window_s)
        if now < self._next_rearm:
            return
        events = self.motors.fault_events  # more may have come since (a node back with an error)
        if faults.reaction_for_events(events) is faults.Reaction.LATCH:
            self._latch("; ".join(e.describe() for e in events if e.reaction is faults.Reaction.LATCH))
            return
        self.counters["rearm_tries"] += 1
        try:
            # never clear what the policy latches: ask every node first (a node whose heartbeat was
            # lost may come back with an over-current)
            errors = self.motors.request_errors(timeout=0.2)
            verdict = self._policy.on_node_errors({n: e["active_errors"] | e["disarm_reason"] for n, e in errors.items()})
            if verdict is not None:
                self._latch(verdict.reason)
                return
            silent = [n for n in self.motors.node_ids if n not in errors]
            if silent:
                raise ArmError(f"node(s) {silent} did not answer Get_Error")
            if not self._may_rearm():
                return  # an estop or a deactivation while we asked: theirs is the last word
            self.motors.clear_errors()
            self.motors.arm(timeout=0.5)
            if not self._may_rearm():
                self.motors.disarm()  # an estop came while arming: nothing stays armed behind it
                return
            self._rearm_failures = 0
            self.base_fault = None
            self.counters["rearms"] += 1
            self.arbiter.reset()  # zero commands on every (re-)activation
            self.health.set("base", Health.OK, "re-armed")
            log.info("motors re-armed after a fault")
        except HardwareError as exc:
            self._rearm_failures += 1
            self.health.error("base", f"re-arm {self._rearm_failures}/{self.opt.max_rearm_tries}: {exc}",
                              Health.FAULT)
            if self._rearm_failures >= self.opt.max_rearm_tries:
                self._latch(f"{self.base_fault}: re-arm failed {self._rearm_failures} times")
                return
            lo, hi = self.opt.rearm_backoff_s
            self._next_rearm = time.monotonic() + min(hi, lo * 2 ** (self._rearm_failures - 1))

    def _may_rearm(self) -> bool:
        """Still active, not e-stopped, not stopping (checked around the blocking re-arm steps)."""
        return self.lifecycle.state is State.ACTIVE and not self.arbiter.estopped and not self._stop.is_set()

    def _latch(self, reason: str) -> None:
        """Wheels zero, leave ACTIVE, health FAULT with the reason; the nodes' errors are left as
        they are. Only an activation (an operator's ``cmd/lifecycle activate``) clears them."""
        self.base_latched = reason
        self.base_fault = reason
        self.counters["latched"] += 1
        log.error("motor fault latched until an operator activates: %s", reason)
        self.health.error("base", f"latched until an operator activates: {reason}", Health.FAULT)
        try:
            self.lifecycle.deactivate(f"latched: {reason}")  # its hook zeroes the wheels and idles the axes
        except Exception as exc:
            log.warning("deactivate after a latched fault: %s", exc)
            self.motors.disarm()

    # --- public ----------------------------------------------------------------------------------

    def zenoh_config(self):
        """The daemon's :class:`zenoh.Config`: the options' endpoints over ``[zenoh]`` and its
        config file (``options.zenoh_config`` wins over ``zenoh.config_file``)."""
        from robot import zenoh_net

        return zenoh_net.make_config(self.cfg.zenoh.mode, self.opt.listen, self.opt.connect,
                                     self.opt.zenoh_config or self.cfg.zenoh.config_file or None)

    def start(self) -> "Daemon":
        """Configure and (unless ``options.activate`` is False) activate. Refuses
        (:class:`InsecureConfigError`) before opening anything when the zenoh endpoints reach
        beyond loopback without access control (:func:`check_exposure`)."""
        from robot.zenoh_net import ZenohConfigError

        try:
            check_exposure(self.zenoh_config(), self.cfg.zenoh.allow_unauthenticated)
        except ZenohConfigError as exc:
            self._stopped = True
            raise DaemonError(f"zenoh config: {exc}") from exc
        except InsecureConfigError:
            self._stopped = True  # nothing was opened: stop() has nothing to undo
            raise
        try:
            self.lifecycle.configure("start")
        except Exception as exc:
            self.stop()
            raise DaemonError(f"cannot configure: {exc.__cause__ or exc}") from exc
        self.sd.ready("configured: waiting for an operator's activate" if not self.opt.activate else "configured")
        self.sd_watchdog.start()
        if self.opt.activate:
            try:
                self.lifecycle.activate("start")
            except Exception as exc:  # stay configured; the supervisor does not arm a never-active base
                self.health.error("base", f"activate failed: {exc.__cause__ or exc}", Health.FAULT)
                log.error("could not activate: %s", exc.__cause__ or exc)
        return self

    def stop(self, reason: str = "stop") -> None:
        """Wheels to zero and axes IDLE first, then everything else. Idempotent."""
        if self._stopped:
            return
        self._stopped = True
        t0 = time.monotonic()
        if self.motors is not None:
            self.motors.disarm()  # the first thing: zero setpoints and IDLE on the bus
        self.sd.stopping(f"stopping ({reason})")
        self.sd_watchdog.stop()
        self._stop.set()
        try:
            self.lifecycle.shutdown(reason)
        except Exception as exc:
            log.warning("shutdown transition: %s", exc)
        for t in self._threads:
            t.join(timeout=0.5)
        if self.motors is not None:
            self.motors.close()
        for part in (self.node, self.perception, self.camera):  # the camera's grab thread is joined
            if part is not None:
                try:
                    part.close()
                except Exception as exc:
                    log.warning("closing %s: %s", type(part).__name__, exc)
        for s in self._subs:
            s.close()
        if self._record_sub is not None:
            try:
                self._record_sub.undeclare()
            except Exception:  # gone with the session
                pass
        if self.recorder is not None:
            self.recorder.close()
        if self.session is not None:
            try:
                self.session.close()
            except Exception as exc:
                log.warning("zenoh close: %s", exc)
        if self.sim is not None:
            self.sim.close()
        if self.bus is not None:
            self.bus.shutdown()
        self.sd.close()
        log.info("daemon stopped in %.3f s", time.monotonic() - t0)

    def wait(self, seconds: float | None = None) -> None:
        self._stop.wait(seconds)
