"""Smooth continuous controllers: a second, different manner of doing the modules' tasks
(section 4.2: the observer's learned motion is zippy, the demonstrator's smooth).

These use the world's ground-truth poses (privileged: a :class:`~sim_backend.state.WorldState`),
because they exist to make a performer move in a way the observer never learned, not to be
another perception-driven behaviour. The motion: always face the ball (or the goal), translate
along a curved path (a detour round the ball's side when coming from in front of it) to a point
behind the ball on the line to the target, then push through the ball toward the target; every
command is acceleration-limited so velocity changes are continuous.

API for the scenario runner: ``SmoothController(task).command(world_state, robot_name) -> Twist``
(robot frame); ``speed_scale`` multiplies the speeds. The learned counterpart is
:class:`inference.policies.LearnedController`, re-exported here.
"""
from __future__ import annotations

import math

from inference.policies import LearnedController  # noqa: F401  (re-export: one import for both)
from robot.field import BLUE_GOAL, TEAMMATE1, TEAMMATE2, YELLOW_GOAL
from robot.kinematics import Twist

TASK_TARGETS = {"GoToBall": None, "GoToYellow": YELLOW_GOAL, "GoToBlue": BLUE_GOAL,
                "ShootYellow": YELLOW_GOAL, "ShootBlue": BLUE_GOAL,
                "PassToTeammate1": TEAMMATE1, "PassToTeammate2": TEAMMATE2}

MAX_SPEED = 0.45  # m/s
MAX_TURN = 2.0  # rad/s
MAX_ACCEL = 1.2  # m/s^2
MAX_ANG_ACCEL = 6.0  # rad/s^2
PUSH_SPEED = 0.45  # m/s through the ball
BEHIND = 0.42  # m: approach point behind the ball centre (robot radius + ball radius + margin)


#: Offsets (rad) tried, in this order, when the straight line's approach point is unreachable.
_DETOURS = (0.35, 0.7, 1.05, 1.4, 1.75, 2.1)
WALL_MARGIN = 0.22  # m: a robot centre closer than this to a wall is pressing into it


def reachable(field, x: float, y: float, margin: float = WALL_MARGIN) -> bool:
    """Whether a robot centre can stand at field point (x, y) m (clear of the walls)."""
    return abs(x) <= field.length / 2.0 - margin and abs(y) <= field.width / 2.0 - margin


def push_direction(field, ball: tuple[float, float], target: tuple[float, float]) -> tuple[float, float]:
    """Unit field-frame direction (x, y) to push the ball in: toward ``target``, or, when the
    approach point :data:`BEHIND` m behind the ball on that line is inside a wall, the line
    turned the least (toward the field centre first) whose approach point is reachable."""
    bx, by = ball
    ux, uy = target[0] - bx, target[1] - by
    n = math.hypot(ux, uy)
    ux, uy = ux / max(n, 1e-9), uy / max(n, 1e-9)
    if reachable(field, bx - BEHIND * ux, by - BEHIND * uy):
        return ux, uy
    toward_centre = 1.0 if ux * (-by) - uy * (-bx) >= 0 else -1.0  # sign of u x (centre - ball)
    for a in _DETOURS:
        for sgn in (toward_centre, -toward_centre):
            c, s = math.cos(sgn * a), math.sin(sgn * a)
            vx, vy = c * ux - s * uy, s * ux + c * uy
            if reachable(field, bx - BEHIND * vx, by - BEHIND * vy):
                return vx, vy
    return ux, uy


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _clamp(x: float, lim: float) -> float:
    return max(-lim, min(lim, x))


class SmoothController:
    """A smooth controller for one task (a module name of :data:`TASK_TARGETS`)."""

    def __init__(self, task: str, speed_scale: float = 1.0):
        if task not in TASK_TARGETS:
            raise ValueError(f"no smooth controller for {task!r} (have {', '.join(TASK_TARGETS)})")
        if not (math.isfinite(speed_scale) and speed_scale > 0):
            raise ValueError(f"speed_scale must be a positive number, got {speed_scale}")
        self.task, self.speed_scale = task, speed_scale
        self.reset()

    def reset(self) -> None:
        self._last: tuple[float, float, float] = (0.0, 0.0, 0.0)  # field-frame vx, vy, wz
        self._time: float | None = None
        self.pushing = False

    def _target(self, ws) -> tuple[float, float]:
        name = TASK_TARGETS[self.task]
        if name in (YELLOW_GOAL, BLUE_GOAL):
            return ws.field.goal_of(name)
        return ws.teammates[name]

    def _desired(self, ws, pose) -> tuple[float, float, float]:
        """Field-frame (vx, vy) m/s and the wanted heading (rad)."""
        bx, by = ws.ball
        vmax = MAX_SPEED * self.speed_scale
        if self.task == "GoToBall":
            dx, dy = bx - pose.x, by - pose.y
            d = math.hypot(dx, dy)
            gap = d - ws.field.robot_radius - ws.field.ball_radius
            v = min(vmax, 1.2 * max(gap, 0.0)) if gap > 0.02 else 0.0
            return v * dx / max(d, 1e-9), v * dy / max(d, 1e-9), math.atan2(dy, dx)
        tx, ty = self._target(ws)
        if self.task in ("GoToYellow", "GoToBlue"):
            sx = 1.0 if tx > 0 else -1.0
            px, py = tx - sx * 0.6, ty  # 0.6 m in front of the mouth
            dx, dy = px - pose.x, py - pose.y
            d = math.hypot(dx, dy)
            v = min(vmax, 1.0 * d)
            return v * dx / max(d, 1e-9), v * dy / max(d, 1e-9), math.atan2(ty - pose.y, tx - pose.x)
        # Shoot / pass: the line from the ball to the target, turned off it when the point behind
        # the ball would be inside a wall (ball near a wall on the far side): then the ball is
        # first pushed out along the nearest line whose approach point the robot can reach.
        ux, uy = push_direction(ws.field, (bx, by), (tx, ty))
        nx, ny = -uy, ux
        rx, ry = pose.x - bx, pose.y - by
        along, lateral = rx * ux + ry * uy, rx * nx + ry * ny
        face_ball = math.atan2(by - pose.y, bx - pose.x)
        if self.pushing:
            if along > -0.15 or abs(lateral) > 0.18:
                self.pushing = False  # lost the ball off the line: go round again
        elif along < -(BEHIND - 0.08) and abs(lateral) < 0.06 and abs(_wrap(pose.heading - math.atan2(uy, ux))) < 0.25:
            self.pushing = True
        if self.pushing:
            v = PUSH_SPEED * self.speed_scale
            corr = -2.0 * lateral  # slide back onto the line while pushing
            return v * ux + corr * nx, v * uy + corr * ny, face_ball
        # Approach point behind the ball; from in front, a detour point beside the ball first.
        if along > -0.25:
            side = 1.0 if lateral >= 0 else -1.0
            wx, wy = bx - 0.3 * ux + side * 0.5 * nx, by - 0.3 * uy + side * 0.5 * ny
        else:
            wx, wy = bx - BEHIND * ux, by - BEHIND * uy
        hl, hw = ws.field.length / 2.0 - WALL_MARGIN, ws.field.width / 2.0 - WALL_MARGIN
        wx, wy = _clamp(wx, hl), _clamp(wy, hw)  # never aim into a wall
        dx, dy = wx - pose.x, wy - pose.y
        d = math.hypot(dx, dy)
        v = min(vmax, 1.5 * d + 0.05)
        return v * dx / max(d, 1e-9), v * dy / max(d, 1e-9), face_ball

    def command(self, world_state, robot_name: str) -> Twist:
        """The robot-frame twist for ``robot_name`` now (acceleration-limited since the last call,
        using ``world_state.time`` s)."""
        pose = world_state.robots[robot_name]
        vx, vy, heading = self._desired(world_state, pose)
        wz = _clamp(3.0 * _wrap(heading - pose.heading), MAX_TURN * self.speed_scale)
        dt = 0.0 if self._time is None else max(0.0, world_state.time - self._time)
        if self._time is None or world_state.time < self._time:
            dt = 1.0 / 30.0  # first call (or a new trial): start from rest, one frame's worth
            self._last = (0.0, 0.0, 0.0)
        lvx, lvy, lwz = self._last
        dv = MAX_ACCEL * dt
        ex, ey = vx - lvx, vy - lvy
        e = math.hypot(ex, ey)
        if e > dv:
            ex, ey = ex * dv / e, ey * dv / e
        vx, vy = lvx + ex, lvy + ey
        wz = lwz + _clamp(wz - lwz, MAX_ANG_ACCEL * dt)
        self._last, self._time = (vx, vy, wz), world_state.time
        c, s = math.cos(pose.heading), math.sin(pose.heading)
        return Twist(c * vx + s * vy, -s * vx + c * vy, wz)
