"""The learning environment: one robot in the real PyBullet :class:`~sim_backend.world.World`,
seeing through the fast geometric camera, acting with the discrete action set of
``inference/modules.toml``.

One decision = hold an action's twist for ``decision_period_s`` (48 physics steps of 1/240 s),
then measure. Rewards are events in the world's ground truth (the simulation knows where the ball
is; the learner never sees it, only the reward): reached the ball, at the goal, ball in the goal,
ball at the teammate. Episodes start from random restarts over the field (seeded numpy Generator:
same seed, same experience, bit for bit, because PyBullet DIRECT is deterministic).
"""
from __future__ import annotations

import logging
import math

import numpy as np

from inference.modules import ActionSet, ModuleSpec
from inference.view import SelfView, view_from_detections
from robot.camera_model import CameraMount, Intrinsics
from robot.field import BALL, BLUE_GOAL, TEAMMATE1, TEAMMATE2, YELLOW_GOAL, FieldSpec, Pose2D, WorldLayout
from robot.kinematics import Twist

log = logging.getLogger(__name__)

ROBOT = "performer"

#: Reward-event geometry (m, rad): what "reached", "at" and "reaches" mean in the field frame.
REACH_GAP = 0.06  # robot rim to ball surface
REACH_BEARING = 0.45  # the ball in front of the robot (|bearing| below this)
AT_GOAL_DISTANCE = 0.9  # robot centre to the goal mouth's centre
AT_GOAL_BEARING = 0.5  # facing the goal
TEAMMATE_GAP = 0.08  # ball surface to teammate rim


def bearing(pose: Pose2D, x: float, y: float) -> float:
    """Bearing (rad, + left) of field point (x, y) from a robot at ``pose``."""
    a = math.atan2(y - pose.y, x - pose.x) - pose.heading
    return (a + math.pi) % (2 * math.pi) - math.pi


def task_outcome(spec: ModuleSpec, state, robot: str = ROBOT) -> str | None:
    """"success", "failure" or None for a :class:`~sim_backend.state.WorldState` under a module's
    reward event (ground truth; used for rewards and for judging trials)."""
    f = state.field
    pose = state.robots[robot]
    bx, by = state.ball
    event, target = spec.reward["event"], spec.reward.get("target", "")
    if event == "ball_reached":
        gap = math.hypot(bx - pose.x, by - pose.y) - f.robot_radius - f.ball_radius
        return "success" if gap < REACH_GAP and abs(bearing(pose, bx, by)) < REACH_BEARING else None
    if event == "at_goal":
        gx, gy = f.goal_of(target)
        near = math.hypot(gx - pose.x, gy - pose.y) < AT_GOAL_DISTANCE
        return "success" if near and abs(bearing(pose, gx, gy)) < AT_GOAL_BEARING else None
    in_goal = f.ball_in_goal(bx, by)
    if event == "ball_in_goal":
        if in_goal == target:
            return "success"
        return "failure" if in_goal is not None else None
    if event == "ball_at_teammate":
        tx, ty = state.teammates[target]
        if math.hypot(bx - tx, by - ty) - f.ball_radius - f.teammate_radius < TEAMMATE_GAP:
            return "success"
        return "failure" if in_goal is not None else None
    raise ValueError(f"unknown reward event {event!r}")


def random_layout(spec: ModuleSpec, rng: np.random.Generator, field: FieldSpec = FieldSpec(),
                  robot: str = ROBOT, lined_up: bool = True) -> WorldLayout:
    """A random start: robot pose and ball anywhere on the field (clear of each other and of the
    teammates), teammates at their default places. For the shoot and pass tasks half of the starts
    put the ball within 1.6 m of the target and about a third start lined up behind the ball
    (:func:`_lined_up_start`), so the goal states get visited often."""
    hl, hw = field.length / 2.0, field.width / 2.0
    mates = {TEAMMATE1: WorldLayout().teammate1, TEAMMATE2: WorldLayout().teammate2}
    target = spec.reward.get("target", "")
    event = spec.reward["event"]
    kick = event in ("ball_in_goal", "ball_at_teammate")
    if kick and lined_up and rng.random() < 0.35:
        lined = _lined_up_start(target, rng, field, mates, robot)
        if lined is not None:
            return lined
    for _ in range(1000):
        if kick and lined_up and rng.random() < 0.5:
            tx, ty = field.goal_of(target) if event == "ball_in_goal" else mates[target]
            r, a = rng.uniform(0.4, 1.6), rng.uniform(-math.pi, math.pi)
            bx, by = tx + r * math.cos(a), ty + r * math.sin(a)
        else:
            bx, by = rng.uniform(-hl + 0.3, hl - 0.3), rng.uniform(-hw + 0.3, hw - 0.3)
        if not (-hl + 0.3 <= bx <= hl - 0.3 and -hw + 0.3 <= by <= hw - 0.3):
            continue
        if rng.random() < 0.5:  # near the ball: where the interesting decisions are
            r, a = rng.uniform(0.4, 1.5), rng.uniform(-math.pi, math.pi)
            rx, ry = bx + r * math.cos(a), by + r * math.sin(a)
        else:
            rx, ry = rng.uniform(-hl + 0.3, hl - 0.3), rng.uniform(-hw + 0.3, hw - 0.3)
        heading = rng.uniform(-math.pi, math.pi)
        if not (-hl + 0.25 <= rx <= hl - 0.25 and -hw + 0.25 <= ry <= hw - 0.25):
            continue
        if math.hypot(rx - bx, ry - by) < field.robot_radius + field.ball_radius + 0.05:
            continue
        if any(math.hypot(rx - mx, ry - my) < 0.45 or math.hypot(bx - mx, by - my) < 0.35 for mx, my in mates.values()):
            continue
        layout = WorldLayout(ball=(bx, by), teammate1=mates[TEAMMATE1], teammate2=mates[TEAMMATE2])
        far = Pose2D(-hl - 5.0, hw + 5.0, 0.0)  # any other robot parks far outside the field
        layout.performer, layout.observer = far, Pose2D(hl + 5.0, hw + 5.0, 0.0)
        setattr(layout, robot, Pose2D(rx, ry, heading))
        return layout
    raise RuntimeError("could not place a random start")  # pragma: no cover - geometry allows it


def _lined_up_start(target: str, rng: np.random.Generator, field: FieldSpec, mates: dict, robot: str) -> WorldLayout | None:
    """A start with the robot roughly behind the ball on the line to the target (so that pushing
    scores now and then even under random actions): ball 0.5-2.5 m from the target, robot
    0.35-0.9 m behind it, line and heading perturbed by up to 0.5 rad."""
    hl, hw = field.length / 2.0, field.width / 2.0
    tx, ty = field.goal_of(target) if target in (YELLOW_GOAL, BLUE_GOAL) else mates[target]
    for _ in range(200):
        r, a = rng.uniform(0.5, 2.5), rng.uniform(-math.pi, math.pi)
        bx, by = tx + r * math.cos(a), ty + r * math.sin(a)
        if not (-hl + 0.3 <= bx <= hl - 0.3 and -hw + 0.3 <= by <= hw - 0.3):
            continue
        line = math.atan2(ty - by, tx - bx) + rng.uniform(-0.5, 0.5)
        d = rng.uniform(0.35, 0.9)
        rx, ry = bx - d * math.cos(line), by - d * math.sin(line)
        if not (-hl + 0.25 <= rx <= hl - 0.25 and -hw + 0.25 <= ry <= hw - 0.25):
            continue
        if any(math.hypot(rx - mx, ry - my) < 0.45 or math.hypot(bx - mx, by - my) < 0.35 for mx, my in mates.values()):
            continue
        layout = WorldLayout(ball=(bx, by), teammate1=mates[TEAMMATE1], teammate2=mates[TEAMMATE2])
        layout.performer, layout.observer = Pose2D(-hl - 5.0, hw + 5.0, 0.0), Pose2D(hl + 5.0, hw + 5.0, 0.0)
        setattr(layout, robot, Pose2D(rx, ry, line + rng.uniform(-0.5, 0.5)))
        return layout
    return None


class LearningEnv:
    """One module's task in a World of its own with one robot (``robot``).

    ``reset()`` -> the first :class:`SelfView`; ``step(action)`` -> (view, reward, outcome) where
    outcome is "success", "failure" or None. ``decisions`` counts steps taken (experience)."""

    def __init__(self, spec: ModuleSpec, actions: ActionSet, rng: np.random.Generator, *,
                 field: FieldSpec = FieldSpec(), mount: CameraMount = CameraMount(),
                 intr: Intrinsics = Intrinsics(), time_step: float = 1.0 / 240.0, robot: str = ROBOT):
        from sim_backend.geometric_camera import measure  # noqa: F401 (fail early if missing)
        from sim_backend.world import World

        self.spec, self.actions, self.rng = spec, actions, rng
        self.field, self.mount, self.intr, self.robot = field, mount, intr, robot
        self.world = World(field, robots=(robot,), time_step=time_step)
        self.substeps = max(1, int(round(actions.decision_period_s / time_step)))
        self._twists = [Twist(*t) for t in actions.twists]
        self.view: SelfView | None = None
        self.decisions = 0
        self._seq = 0

    def close(self) -> None:
        self.world.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def observe(self, previous: SelfView | None = None) -> SelfView:
        from sim_backend.geometric_camera import measure

        state = self.world.snapshot()
        frame = measure(state, self.robot, self.mount, self.intr)
        self._seq += 1
        return view_from_detections(frame, self.intr, previous)

    def reset(self, layout: WorldLayout | None = None) -> SelfView:
        layout = layout or random_layout(self.spec, self.rng, self.field, self.robot)
        self.world.reset(layout)
        self.view = self.observe(None)
        return self.view

    def step(self, action: int) -> tuple[SelfView, float, str | None]:
        self.world.set_robot_twist(self.robot, self._twists[action])
        self.world.step(self.substeps)
        self.decisions += 1
        self.view = self.observe(self.view)
        outcome = task_outcome(self.spec, self.world.snapshot(), self.robot)
        reward = self.spec.reward["value"] if outcome == "success" else 0.0
        return self.view, reward, outcome
