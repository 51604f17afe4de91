"""The defender's experiment: one trial = the whole daemon stack on the embedded simulation.

Each trial starts a :class:`intentbot.daemon.Daemon` (``DaemonOptions(sim=True)``, role
``defender``) with its own virtual CAN channel and zenoh port: the defender's camera (rendered or
geometric) -> perception -> tracks over zenoh -> the in-process intention node -> intentions over
zenoh -> the role -> arbiter -> kinematics -> ODrive driver -> CAN frames -> simulated ODrive
nodes -> PyBullet. The layout comes from a scenario file (``scenarios/defend/*.toml``, the
scenario format of :mod:`intentbot.experiments.scenario`, sampled with the trial's seed, so every
strategy sees the same starts). The simulation runs in real time (``realtime_factor`` 1): the
daemon's perception and control loops are paced on the wall clock, so a faster simulation would
starve them of frames.

Before the play starts the defender watches the standing performer until it has seen the
performer and the ball, has finished turning to face them, and the intention node has answered a
few frames (the scenario places it so that it sees the performer's target before the play: in
view on a shot row; on a pass row it first faces the receiver and turns to find the performer,
and the intention remembers what it saw); then the trial starts (t = 0): the performer's controller (smooth, fed the world's
ground truth WITHOUT the defender in it: it is unaware of the defender) runs at 30 Hz on the
runner thread, and :class:`TrialProbe` watches the ground truth every physics step.

Outcome: **blocked** when the ball touches the defender (centres closer than robot + ball radius
+ :data:`TOUCH_MARGIN_M`) before it reaches its target: the goal (wholly in it) or the teammate
(centre within :data:`intentbot.experiments.scenario.PASS_REACH_M`); a blocked trial goes on for
:data:`AFTER_BLOCK_S`, counting touches only (the performer walks on after its ball, and a
defender that stood its ground for the ball must still get out of its way); ``start_s`` the time from
t = 0 until the defender's body speed first exceeds :data:`MOVING_M_S`; ``collisions`` the
number of times the defender touched the performer or a teammate (centres closer than the radii
+ :data:`TOUCH_MARGIN_M`); ``touches`` one record per such touch: the ``body`` touched, ``t_s``,
the defender's ground speed toward it (``defender_toward_m_s``, field frame, from its positions
over the last :data:`VELOCITY_WINDOW_S`), the body's speed toward the defender
(``body_toward_m_s``; teammates stand still) and ``defender_moving_toward`` (the defender's
speed toward the body above :data:`MOVING_M_S`: False means the body came to a defender that was
standing or moving away, e.g. the performer, which does not know the defender is there).

When the performer's own motion tells the row apart (:func:`reveal_times`, from the ground truth,
the same for every strategy up to the first contact): ``reveal_s``, the first moment the
performer is within :data:`REVEAL_NEAR_M` of the ball with its push direction (performer -> ball)
within :data:`REVEAL_WITHIN_DEG` of the direction from the ball to the row's target and at least
:data:`REVEAL_MARGIN_DEG` nearer to it than to any other goal or teammate; ``ball_moves_s``, when
the ball has first moved :data:`BALL_MOVED_M` from where it lay. An intention named before the
reveal is read from the approach; the lead a defender gets is what is left before the ball moves.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import random
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from intentbot.experiments.scenario import MOVING_M_S, speed_toward
from robot.field import FieldSpec

log = logging.getLogger(__name__)

DEFEND_DIR = Path(__file__).resolve().parents[2] / "scenarios" / "defend"
#: (row name, scenario file stem), in table order: the rows a run has by default.
ROWS = (("ShootBlue", "shoot_blue"), ("ShootYellow", "shoot_yellow"),
        ("PassToTeammate1", "pass_teammate1"), ("PassToTeammate2", "pass_teammate2"))
#: Rows run only when named (``--rows``): the passes laid out as the shots are, the performer
#: starting on the receiver's side and walking round the ball. Its walk passes the approach point
#: of a shot at the nearer goal, so its motion tells the pass apart only once the push has begun
#: (about 3.6 s): later than any defender that holds on unknown can act on (the measured limit,
#: docs/results.md).
EXTRA_ROWS = (("PassToTeammate1-round", "pass_teammate1_round"), ("PassToTeammate2-round", "pass_teammate2_round"))
#: Every row ``--rows`` may name, in table order.
ALL_ROWS = ROWS + EXTRA_ROWS
TOUCH_MARGIN_M = 0.02
#: A trial goes on this long (s, simulated) after its block, watching for touches only: the
#: performer does not know the defender is there and walks on after its ball.
AFTER_BLOCK_S = 2.0
PERFORMER_HZ = 30.0
TRAJ_HZ = 10.0
#: Longest wait (wall s) for the defender to see the performer and the ball before the play.
READY_TIMEOUT_S = 15.0
#: Window (s, simulated) over which the probe measures the defender's and performer's velocities.
VELOCITY_WINDOW_S = 0.1
#: :func:`reveal_times`: the performer this near the ball (centres, m), its push direction this
#: near the target's (deg) and this much nearer to it than to any other target (deg); the ball
#: has moved once this far from where it lay (m).
REVEAL_NEAR_M = 0.6
REVEAL_WITHIN_DEG = 20.0
REVEAL_MARGIN_DEG = 15.0
BALL_MOVED_M = 0.03


@dataclass
class TrialOutcome:
    """One trial of one strategy (see the module docstring); ``traj``: field-frame positions
    (m) at 10 Hz from t = 0: t, performer, ball, defender (lists of [x, y])."""

    row: str
    strategy: str
    seed: int
    blocked: bool
    reached: bool
    start_s: float | None
    collisions: int
    duration_s: float
    ready: bool = True
    traj: dict = field(default_factory=dict)
    counters: dict = field(default_factory=dict)
    touches: list = field(default_factory=list)
    reveal_s: float | None = None
    ball_moves_s: float | None = None


def reveal_times(traj: dict, truth: str, targets: dict) -> tuple[float | None, float | None]:
    """(``reveal_s``, ``ball_moves_s``) of a trial's trajectory (``traj``: t s, performer and ball
    [x, y] m, field frame; see the module docstring); ``targets``: intention -> its target point
    (m, field frame). None: never in the trajectory (``reveal_s`` always when ``truth`` is not
    among the targets)."""
    from inference.estimation import wrap

    reveal = moved = None
    if not traj.get("t"):
        return None, None
    b0 = traj["ball"][0]
    for t, p, b in zip(traj["t"], traj["performer"], traj["ball"]):
        if moved is None and math.dist(b, b0) > BALL_MOVED_M:
            moved = t
        if reveal is None and truth in targets and math.dist(p, b) < REVEAL_NEAR_M:
            push = math.atan2(b[1] - p[1], b[0] - p[0])
            off = {k: abs(math.degrees(wrap(math.atan2(d[1] - b[1], d[0] - b[0]) - push))) for k, d in targets.items()}
            others = [v for k, v in off.items() if k != truth]
            if off[truth] <= REVEAL_WITHIN_DEG and all(v - off[truth] >= REVEAL_MARGIN_DEG for v in others):
                reveal = t
        if reveal is not None and moved is not None:
            break
    return reveal, moved


def until(traj: dict, t_s: float | None) -> dict:
    """``traj`` (a :class:`TrialOutcome` trajectory) up to and including ``t_s`` (s; None: all)."""
    if t_s is None:
        return traj
    n = sum(1 for t in traj["t"] if t <= t_s + 1e-9)
    return {k: v[:n] for k, v in traj.items()}


def row_targets(layout, field: FieldSpec | None = None) -> dict:
    """Each row's intention (a shot or a pass) -> where it sends the ball (m, field frame) in
    ``layout``: the goal's mouth centre, or the teammate (the targets of
    :data:`intentbot.experiments.smooth.TASK_TARGETS`)."""
    from intentbot.experiments.smooth import TASK_TARGETS
    from robot.field import BLUE_GOAL, YELLOW_GOAL

    f = field or FieldSpec()
    return {truth: f.goal_of(TASK_TARGETS[truth]) if TASK_TARGETS[truth] in (BLUE_GOAL, YELLOW_GOAL)
            else tuple(getattr(layout, TASK_TARGETS[truth])) for truth, _ in ROWS}


class TrialProbe:
    """Runner-thread hook (``f(world)``, every physics step): runs the performer once started
    and watches the ground truth for touches, arrival, collisions and the defender's start."""

    def __init__(self, truth: str, layout, duration_s: float, defender: str = "observer", speed_scale: float = 1.0,
                 at: tuple | None = None):
        from intentbot.experiments.smooth import SmoothController, TASK_TARGETS

        #: (t, f): f() is called once, ``t`` s (simulated) after the performer's start
        self.at = at
        self.truth, self.layout, self.duration_s, self.defender = truth, layout, duration_s, defender
        self.target = TASK_TARGETS[truth]
        self.controller = SmoothController(truth, speed_scale=speed_scale)
        self.spec = FieldSpec()
        self.go = threading.Event()
        self.done = threading.Event()
        self.t0: float | None = None
        self.blocked = self.reached = False
        #: When the ball first touched the defender (s from t = 0; None: never)
        self.blocked_at_s: float | None = None
        self.start_s: float | None = None
        self.collisions = 0
        self.touches: list[dict] = []
        self._touching: set[str] = set()
        self._history: deque = deque()  # (t, defender xy, performer xy), the last VELOCITY_WINDOW_S
        self._next_cmd = self._next_traj = 0.0
        self.traj = {"t": [], "performer": [], "ball": [], "defender": []}

    def __call__(self, world) -> None:
        if not self.go.is_set() or self.done.is_set():
            return
        t = world.time
        if self.t0 is None:
            self.t0 = t
        rel = t - self.t0
        if self.at is not None and rel + 1e-9 >= self.at[0]:
            f, self.at = self.at[1], None
            f()
        if t + 1e-9 >= self._next_cmd:
            self._next_cmd = t + 1.0 / PERFORMER_HZ
            state = world.snapshot()
            unaware = dataclasses.replace(state, robots={"performer": state.robots["performer"]})
            world.set_robot_twist("performer", self.controller.command(unaware, "performer"))
        bx, by = world.ball_position()
        me = world.robot_pose(self.defender)
        perf = world.robot_pose("performer")
        s = self.spec
        if t + 1e-9 >= self._next_traj:
            self._next_traj = t + 1.0 / TRAJ_HZ
            self.traj["t"].append(round(rel, 3))
            self.traj["performer"].append([round(perf.x, 3), round(perf.y, 3)])
            self.traj["ball"].append([round(bx, 3), round(by, 3)])
            self.traj["defender"].append([round(me.x, 3), round(me.y, 3)])
        tw = world.robot_twist(self.defender)
        if self.start_s is None and math.hypot(tw.vx, tw.vy) > MOVING_M_S:
            self.start_s = rel
        self._history.append((t, (me.x, me.y), (perf.x, perf.y)))
        while len(self._history) > 2 and t - self._history[1][0] >= VELOCITY_WINDOW_S:
            self._history.popleft()
        others = {"performer": ((perf.x, perf.y), s.robot_radius)}
        for name, xy in (("teammate1", self.layout.teammate1), ("teammate2", self.layout.teammate2)):
            others[name] = (xy, s.teammate_radius)
        for name, (xy, r) in others.items():
            touching = math.hypot(me.x - xy[0], me.y - xy[1]) < s.robot_radius + r + TOUCH_MARGIN_M
            if touching and name not in self._touching:
                self.collisions += 1
                self.touches.append(self._touch(name, (me.x, me.y), xy, rel))
            (self._touching.add if touching else self._touching.discard)(name)
        if self.blocked:
            if rel >= self.blocked_at_s + AFTER_BLOCK_S:
                self.done.set()
            return
        if math.hypot(bx - me.x, by - me.y) < s.robot_radius + s.ball_radius + TOUCH_MARGIN_M:
            self.blocked, self.blocked_at_s = True, rel
            return
        if self._arrived(world, bx, by):
            self.reached = True
            self.done.set()
            return
        if rel >= self.duration_s:
            self.done.set()

    def _touch(self, body: str, me: tuple, xy: tuple, rel: float) -> dict:
        """The record of a touch of ``body`` (at ``xy``) by the defender (at ``me``), field frame."""
        t_old, me_old, perf_old = self._history[0]
        t_new, _, perf_new = self._history[-1]
        dt = t_new - t_old
        toward = speed_toward(me_old, me, dt, xy)
        body_toward = speed_toward(perf_old, perf_new, dt, me) if body == "performer" else 0.0
        return {"body": body, "t_s": round(rel, 3), "defender_toward_m_s": round(toward, 3),
                "body_toward_m_s": round(body_toward, 3), "defender_moving_toward": toward > MOVING_M_S}

    def _arrived(self, world, bx: float, by: float) -> bool:
        from intentbot.experiments.scenario import PASS_REACH_M

        if self.truth in ("ShootBlue", "ShootYellow"):
            return world.ball_in_goal() == self.target
        mate = getattr(self.layout, self.target)
        return math.hypot(bx - mate[0], by - mate[1]) < PASS_REACH_M


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def trial_config(camera: str, channel: str, base_cfg=None):
    """The embedded simulation config with the trial's camera path and CAN channel."""
    from robot.config import SIM_DEFAULT, load_config

    cfg = base_cfg or load_config(SIM_DEFAULT)
    cfg = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, role="defender"),
                              can=dataclasses.replace(cfg.can, channel=channel),
                              camera=dataclasses.replace(cfg.camera, render=camera))
    return cfg


def check_oracle_after(oracle_after_s: float) -> float:
    """``oracle_after_s`` (s) when it is a finite number >= 0; else ValueError naming it."""
    if not (0.0 <= oracle_after_s < math.inf):
        raise ValueError(f"oracle_after_s must be a number of seconds >= 0, got {oracle_after_s!r}")
    return oracle_after_s


def run_defend_trial(scenario, row: str, strategy: str, seed: int, *, camera: str = "geometric",
                     config=None, oracle_after_s: float = 0.0, record: str | None = None) -> TrialOutcome:
    """One trial of ``scenario`` (layout drawn with ``random.Random(seed)``) defended by
    ``strategy`` through the whole daemon stack (see the module docstring); the ``oracle`` is
    told the truth ``oracle_after_s`` s (simulated) after the performer's start (the trial's clock:
    the rendered trials run slower than the wall clock); ``record``: an MCAP file for the daemon's
    recording (None: none)."""
    from intentbot.daemon import Daemon, DaemonOptions
    from intentbot.roles.defender import STRATEGIES

    if strategy not in STRATEGIES:
        raise ValueError(f"unknown strategy {strategy!r} (expected one of {', '.join(STRATEGIES)})")
    check_oracle_after(oracle_after_s)
    layout = scenario.sample_layout(random.Random(seed))
    holder: dict = {}
    told_late = strategy == "oracle" and oracle_after_s > 0.0
    tell = (oracle_after_s, lambda: holder["daemon"].role.tell(scenario.truth)) if told_late else None
    probe = TrialProbe(scenario.truth, layout, scenario.duration_s, speed_scale=scenario.speed_scale, at=tell)
    channel = f"defend-{row}-{strategy}-{seed}-{random.Random().getrandbits(32):08x}"
    cfg = trial_config(camera, channel, config)
    opts = DaemonOptions(sim=True, listen=[f"tcp/127.0.0.1:{_free_port()}"], activate=True, performer=None,
                         role="defender", role_strategy=strategy,
                         role_oracle=scenario.truth if strategy == "oracle" and not told_late else None,
                         role_engaged=False, record=record,
                         layout=layout, world_hooks=(probe,))
    daemon = holder["daemon"] = Daemon(cfg, opts)
    ready = False
    try:
        daemon.start()
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            if daemon.role is not None and daemon.role.ready() and daemon.counters["intentions"] > 20:
                ready = True
                break
            if daemon.sim.runner.error is not None:
                raise RuntimeError(f"the simulation stopped: {daemon.sim.runner.error}")
            daemon.wait(0.05)
        if not ready:
            log.warning("%s %s seed %d: the defender never got ready (%s); playing anyway", row, strategy, seed,
                        daemon.role.last.reason if daemon.role else "no role")
        daemon.role.engage()
        probe.go.set()
        if not probe.done.wait(scenario.duration_s * 3 + 10.0):
            log.warning("%s %s seed %d: the trial did not finish in time", row, strategy, seed)
        world_t = daemon.sim.world.time
        counters = dict(daemon.counters)
    finally:
        daemon.stop("trial over")
    reveal, moved = reveal_times(until(probe.traj, probe.blocked_at_s), scenario.truth, row_targets(layout))
    return TrialOutcome(row, strategy, seed, probe.blocked and not probe.reached, probe.reached, probe.start_s,
                        probe.collisions, round(world_t - (probe.t0 or world_t), 3), ready, probe.traj, counters,
                        probe.touches, reveal, moved)
