"""Smooth continuous controllers: a second, different manner of doing the modules' tasks
(section 4.2: the observer's learned motion is zippy, the demonstrator's smooth).

These use the world's ground-truth poses (privileged: a :class:`~sim_backend.state.WorldState`),
because they exist to make a performer move in a way the observer never learned, not to be
another perception-driven behaviour. The motion (shoot and pass): pick a straight push line for
the ball that the robot can stand behind and that no teammate blocks (else an intermediate place in
the open field first: a ball near a wall is rolled off it, a teammate in the way is passed round),
go round the ball on a spiral to behind it on that line (the way round that is clear of walls and
teammates), then push, re-aiming from wherever the ball is every frame; back off and plan again
when the ball is stuck. Every command is acceleration-limited in the field frame, so the velocity
is continuous: no stop-and-turn primitives (the learned policies switch bang-bang twists).

API for the scenario runner: ``SmoothController(task).command(world_state, robot_name) -> Twist``
(robot frame); ``speed_scale`` multiplies the speeds. The learned counterpart is
:class:`inference.policies.LearnedController`.
"""
from __future__ import annotations

import logging
import math

from robot.field import BLUE_GOAL, TEAMMATE1, TEAMMATE2, YELLOW_GOAL, segment_distance
from robot.kinematics import Twist

log = logging.getLogger(__name__)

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


def _unit(x: float, y: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    return (x / n, y / n) if n > 1e-9 else (1.0, 0.0)


CONTACT = 0.32  # m: robot centre to ball centre while pushing (robot + ball radius + 1 cm)
EDGE_MARGIN = 0.205  # m: a robot centre may come this close to a wall (its radius + 5 mm) while pushing
ROBOT_CLEAR = 0.45  # m: robot centre to a teammate's (or another robot's) centre, kept while driving
BALL_CLEAR = 0.36  # m: ball centre to a teammate's centre along the ball's path (radii + 5 cm)
AT_TEAMMATE = 0.39  # m: ball centre to the receiving teammate's centre at which a pass has arrived
STUCK_NEAR = CONTACT + 0.08  # m: robot centre within this of the ball's is touching it ...
STUCK_TIME = 3.0  # s: ... and this long working on it without the ball moving STUCK_MOVE is stuck
STUCK_MOVE = 0.15  # m
ORBIT = 0.55  # m: radius of the circle round the ball on the way behind it
BACKOFF_TIME = 1.2  # s: how long a stuck robot backs away before it plans a new line
#: Intermediate ball places tried when no straight push to the target is possible (field frame m):
#: the open field away from the walls.
_WAYPOINTS = tuple((x * 0.3, y * 0.3) for x in range(-8, 9) for y in range(-5, 6))


def _orbit_radius(behind: float, dphi: float) -> float:
    """Radius (m) of the path round the ball with ``dphi`` rad still to go to the point
    ``behind`` m behind it: :data:`ORBIT` far round, spiralling in to ``behind`` (so that a point
    moved in by a wall is reached without pressing into the wall)."""
    return behind + (ORBIT - behind) * min(1.0, abs(dphi) / 1.2)


class SmoothController:
    """A smooth controller for one task (a module name of :data:`TASK_TARGETS`).

    Shoot and pass: the ball is pushed along a straight line to an aim point: the target itself
    (a point inside the goal mouth, or the teammate) when that line is *feasible* (the robot's
    pushing place behind the ball is clear of the walls and of teammates, and neither the ball's nor
    the robot's path crosses a teammate), otherwise an intermediate place in the open field from
    which the target is feasible (a ball near a wall is first rolled off it, a teammate in the way
    is passed round). The robot drives round the ball and teammates (tangent detour points) to a
    point behind the ball on that line, then pushes, steering back onto the line continuously. If
    the ball does not move for :data:`STUCK_TIME` s while the robot works on it, the robot backs
    off and plans another line (the last one is not used again for a while)."""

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
        self.mode = "approach"  # "approach" | "push" | "backoff"
        self._waypoint: tuple[float, float] | None = None
        self._banned: list[tuple[tuple[float, float] | None, float]] = []  # (aim or None = direct, until s)
        self._replan_at = -1.0
        self._ref_ball: tuple[float, float] | None = None
        self._near_time = 0.0
        self._backoff_until = -1.0
        self._orbit: float | None = None
        self._orbit_since = 0.0
        self._orbit_flips = 0
        self._orbit_goal = 0.0
        self._robot_ref: tuple[float, float, float] | None = None

    # --- the task's geometry -------------------------------------------------------------
    def _target(self, ws) -> tuple[float, float]:
        name = TASK_TARGETS[self.task]
        if name in (YELLOW_GOAL, BLUE_GOAL):
            return ws.field.goal_of(name)
        return ws.teammates[name]

    def _obstacles(self, ws, robot_name: str) -> list[tuple[float, float]]:
        """Centres (m) of everything round the robot must not drive through: teammates (the pass
        receiver too) and the other robots on the field."""
        hl, hw = ws.field.length / 2.0, ws.field.width / 2.0
        obs = list(ws.teammates.values())
        obs += [(p.x, p.y) for n, p in ws.robots.items() if n != robot_name and abs(p.x) < hl + 0.3 and abs(p.y) < hw + 0.3]
        return obs

    def _finals(self, ws) -> list[tuple[tuple[float, float], tuple[float, float]]]:
        """(aim point, end of the ball's path) pairs for the task, preferred first."""
        tx, ty = self._target(ws)
        name = TASK_TARGETS[self.task]
        if name in (YELLOW_GOAL, BLUE_GOAL):
            sx = 1.0 if tx > 0 else -1.0
            return [((tx + sx * 0.2, y), (tx + sx * 0.2, y)) for y in (0.0, 0.3, -0.3)]
        return [((tx, ty), (tx, ty))]

    def _feasible(self, ws, ball, aim, obstacles, receiver) -> bool:
        """Whether the ball at ``ball`` can be pushed straight at ``aim`` (see the class doc)."""
        ux, uy = _unit(aim[0] - ball[0], aim[1] - ball[1])
        contact = (ball[0] - CONTACT * ux, ball[1] - CONTACT * uy)
        if not reachable(ws.field, contact[0], contact[1], EDGE_MARGIN):
            return False
        end = aim
        if receiver is not None and aim == receiver:  # the pass ends when the ball arrives
            d = math.hypot(aim[0] - ball[0], aim[1] - ball[1])
            end = (ball[0] + max(0.0, d - AT_TEAMMATE) * ux, ball[1] + max(0.0, d - AT_TEAMMATE) * uy)
        robot_end = (end[0] - CONTACT * ux, end[1] - CONTACT * uy)
        for c in obstacles:
            if receiver is None or c != receiver:
                if segment_distance(c, ball, end) < BALL_CLEAR:
                    return False
            if segment_distance(c, contact, robot_end) < ROBOT_CLEAR - 0.03:
                return False
        return True

    def _banned_now(self, aim, now: float) -> bool:
        return any(a == aim and until > now for a, until in self._banned)

    def _aim(self, ws, ball, obstacles, receiver) -> tuple[float, float]:
        """Where to push the ball now (field m): a feasible final aim, else an intermediate place."""
        now = ws.time
        if not self._banned_now(None, now):
            for aim, _ in self._finals(ws):
                if self._feasible(ws, ball, aim, obstacles, receiver):
                    self._waypoint = None
                    return aim
        w = self._waypoint
        if w is not None and math.hypot(w[0] - ball[0], w[1] - ball[1]) > 0.3 and now < self._replan_at + 4.0 \
                and self._feasible(ws, ball, w, obstacles, None) and not self._banned_now(w, now):
            return w
        if now >= self._replan_at + 0.5 or w is None:
            self._replan_at = now
            self._waypoint = self._plan_waypoint(ws, ball, obstacles, receiver, now)
        if self._waypoint is not None:
            return self._waypoint
        tx, ty = self._target(ws)
        ux, uy = push_direction(ws.field, ball, (tx, ty))  # nothing feasible: least-turned reachable line
        return ball[0] + ux, ball[1] + uy

    def _plan_waypoint(self, ws, ball, obstacles, receiver, now):
        finals = self._finals(ws)
        best, best_cost = None, math.inf
        for w in _WAYPOINTS:
            d1 = math.hypot(w[0] - ball[0], w[1] - ball[1])
            if d1 < 0.5 or self._banned_now(w, now):
                continue
            if any(math.hypot(w[0] - c[0], w[1] - c[1]) < ROBOT_CLEAR + CONTACT for c in obstacles):
                continue
            for aim, _ in finals:
                d2 = math.hypot(aim[0] - w[0], aim[1] - w[1])
                turn = abs(_wrap(math.atan2(aim[1] - w[1], aim[0] - w[0]) - math.atan2(w[1] - ball[1], w[0] - ball[0])))
                cost = d1 + d2 + 0.8 * turn  # the robot walks round the ball at the turn
                if cost < best_cost and self._feasible(ws, w, aim, obstacles, receiver) \
                        and self._feasible(ws, ball, w, obstacles, None):
                    best, best_cost = w, cost
                    break
        return best

    # --- the robot's path ----------------------------------------------------------------------
    def _desired(self, ws, pose, robot_name: str = "") -> tuple[float, float, float]:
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
        return self._shoot(ws, pose, robot_name, vmax)

    def _shoot(self, ws, pose, robot_name, vmax):
        ball = ws.ball
        bx, by = ball
        now = ws.time
        obstacles = self._obstacles(ws, robot_name)
        name = TASK_TARGETS[self.task]
        receiver = ws.teammates[name] if name in ws.teammates else None
        face_ball = math.atan2(by - pose.y, bx - pose.x)
        dist = math.hypot(bx - pose.x, by - pose.y)
        # Stuck watch: time in touch with the ball (or pushing it) since it last moved STUCK_MOVE.
        if self._ref_ball is None or math.hypot(bx - self._ref_ball[0], by - self._ref_ball[1]) > STUCK_MOVE:
            self._ref_ball, self._near_time = ball, 0.0
        elif (dist < STUCK_NEAR or self.pushing) and self._time is not None:
            self._near_time += max(0.0, now - self._time)
        if self.mode != "backoff" and self._near_time > STUCK_TIME:
            log.debug("%s: ball stuck at (%.2f, %.2f) for %.1f s: backing off", self.task, bx, by, self._near_time)
            # Not that line again for a while: an intermediate place for 15 s, the target for 5 s.
            self._banned.append((self._waypoint, now + (15.0 if self._waypoint is not None else 5.0)))
            self._waypoint, self.mode, self.pushing = None, "backoff", False
            self._backoff_until, self._near_time = now + BACKOFF_TIME, 0.0
        if self.mode == "backoff":
            if now < self._backoff_until:
                ax, ay = _unit(pose.x - bx, pose.y - by)
                cx, cy = _unit(-pose.x, -pose.y)
                vx, vy = _unit(ax + 0.6 * cx, ay + 0.6 * cy)
                return 0.6 * vmax * vx, 0.6 * vmax * vy, face_ball
            self.mode = "approach"
        aim = self._last_aim = self._aim(ws, ball, obstacles, receiver)
        ux, uy = _unit(aim[0] - bx, aim[1] - by)
        nx, ny = -uy, ux
        rx, ry = pose.x - bx, pose.y - by
        along, lateral = rx * ux + ry * uy, rx * nx + ry * ny
        if self.pushing and (along > -0.15 or abs(lateral) > 0.18 or dist > 0.9):
            self.pushing = False  # lost the ball off the line: go round again
        elif not self.pushing and -0.5 < along < -(CONTACT - 0.01) and abs(lateral) < 0.06 \
                and abs(_wrap(pose.heading - math.atan2(uy, ux))) < 0.25:
            self.pushing = True
        self.mode = "push" if self.pushing else "approach"
        if self.pushing:
            self._orbit = None
        if self.pushing:
            # The line is re-drawn from the ball to the aim every frame, so a ball that drifts is
            # aimed again from where it is. A robot off the line pushes the ball off it (the contact
            # normal), so it eases off forward while it slides back behind the ball.
            v = PUSH_SPEED * self.speed_scale * max(0.3, 1.0 - abs(lateral) / 0.12)
            corr = -3.0 * lateral
            return v * ux + corr * nx, v * uy + corr * ny, face_ball
        # Approach: round the ball on a circle (the side whose arc is clear of walls and teammates)
        # to the point behind it on the line, sliding round teammates: a curved path that never
        # runs through the ball first.
        gx, gy = bx - BEHIND * ux, by - BEHIND * uy
        k = BEHIND
        while not reachable(ws.field, gx, gy, EDGE_MARGIN) and k > CONTACT + 0.02:
            k -= 0.02  # a wall behind the ball: stand in closer
            gx, gy = bx - k * ux, by - k * uy
        phi = math.atan2(ry, rx)
        dphi = _wrap(math.atan2(-uy, -ux) - phi)
        if abs(dphi) < 0.45 or dist < CONTACT - 0.02:
            dx, dy = gx - pose.x, gy - pose.y  # inside the sector behind the ball: straight in
            d = math.hypot(dx, dy)
            v = min(vmax, 1.5 * d + 0.05)
            vx, vy = v * dx / max(d, 1e-9), v * dy / max(d, 1e-9)
        else:
            sgn = self._orbit_side(ws, ball, phi, dphi, obstacles, k)
            if self._stalled(ws, pose):
                # Going round this way gets nowhere (a teammate and the ball close together): the
                # other way, and not through the intermediate place in use for a while.
                self._orbit, self._orbit_since, self._orbit_flips = -sgn, ws.time, 2
                if self._waypoint is not None:
                    self._banned.append((self._waypoint, ws.time + 10.0))
                sgn = -sgn
            tx_, ty_ = -sgn * math.sin(phi), sgn * math.cos(phi)
            radial = 3.0 * (_orbit_radius(k, dphi) - dist)
            ex, ey = _unit(tx_ + radial * math.cos(phi), ty_ + radial * math.sin(phi))
            vx, vy = vmax * ex, vmax * ey
        vx, vy = self._slide_round(pose, vx, vy, obstacles)
        return vx, vy, face_ball

    def _stalled(self, ws, pose) -> bool:
        """Whether the robot has moved less than 0.15 m in the last 2.5 s while going round."""
        if self._robot_ref is None or math.hypot(pose.x - self._robot_ref[0], pose.y - self._robot_ref[1]) > 0.15:
            self._robot_ref = (pose.x, pose.y, ws.time)
            return False
        if ws.time - self._robot_ref[2] > 2.5:
            self._robot_ref = (pose.x, pose.y, ws.time)
            return True
        return False

    def _orbit_side(self, ws, ball, phi, dphi, obstacles, k: float) -> float:
        """+1 (counter-clockwise) or -1: the way round the ball to go. The shorter way unless its
        arc runs into a wall or a teammate; kept once chosen unless it becomes blocked."""
        def blocked(sgn: float) -> int:
            span = dphi if sgn * dphi > 0 else dphi - sgn * 2.0 * math.pi
            n = 0
            for i in range(1, 9):
                if abs(span) * (1.0 - i / 8.0) < 0.45:
                    break  # the sector behind the ball is entered straight, not on the circle
                a, r = phi + span * i / 8.0, _orbit_radius(k, span * (1.0 - i / 8.0))
                px, py = ball[0] + r * math.cos(a), ball[1] + r * math.sin(a)
                if not reachable(ws.field, px, py, EDGE_MARGIN) or \
                        any(math.hypot(px - c[0], py - c[1]) < ROBOT_CLEAR for c in obstacles):
                    n += 1
            return n

        short = 1.0 if dphi > 0 else -1.0
        goal_angle = phi + dphi
        if self._orbit is not None and abs(_wrap(goal_angle - self._orbit_goal)) > 0.5:
            self._orbit = None  # the line moved (a new aim): choose the way round afresh
        if self._orbit is None:
            self._orbit_goal = goal_angle
            b_short, b_long = blocked(short), blocked(-short)
            self._orbit = short if b_short <= b_long else -short
            self._orbit_since, self._orbit_flips = ws.time, 0
        elif ws.time - self._orbit_since > 1.5 and self._orbit_flips < 2 \
                and blocked(self._orbit) >= blocked(-self._orbit) + 2:
            self._orbit, self._orbit_since = -self._orbit, ws.time  # this way is walled off: turn round
            self._orbit_flips += 1
        return self._orbit

    @staticmethod
    def _slide_round(pose, vx, vy, obstacles) -> tuple[float, float]:
        """The velocity with its part toward a close teammate (or robot) taken out and turned
        along it, so the robot slides round instead of pressing into it."""
        for cx, cy in obstacles:
            ox, oy = cx - pose.x, cy - pose.y
            d = math.hypot(ox, oy)
            if d > ROBOT_CLEAR + 0.1 or d < 1e-6:
                continue
            ox, oy = ox / d, oy / d
            toward = vx * ox + vy * oy
            if toward > 0:
                speed = math.hypot(vx, vy)
                tx_, ty_ = vx - toward * ox, vy - toward * oy  # the tangential part
                tn = math.hypot(tx_, ty_)
                if tn < 1e-6:
                    tx_, ty_, tn = -oy, ox, 1.0
                vx, vy = speed * tx_ / tn, speed * ty_ / tn
        return vx, vy

    def command(self, world_state, robot_name: str) -> Twist:
        """The robot-frame twist for ``robot_name`` now (acceleration-limited since the last call,
        using ``world_state.time`` s)."""
        pose = world_state.robots[robot_name]
        if self._time is not None and world_state.time < self._time:
            self.reset()  # a new trial: start from rest with a fresh plan
        vx, vy, heading = self._desired(world_state, pose, robot_name)
        wz = _clamp(3.0 * _wrap(heading - pose.heading), MAX_TURN * self.speed_scale)
        dt = 0.0 if self._time is None else max(0.0, world_state.time - self._time)
        if self._time is None:
            dt = 1.0 / 30.0  # first call: start from rest, one frame's worth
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
