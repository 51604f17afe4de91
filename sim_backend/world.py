"""The PyBullet world: the field of :mod:`robot.field` with goals, ball, teammates and omni robots.

Always PyBullet DIRECT mode on a physics client of the World's own, so several Worlds coexist in
one process (tests, parallel learning); every call passes ``physicsClientId``. All PyBullet calls
go through one lock because a client is not safe to use from two threads at once (the runner
steps while a camera renders and the test reads poses).

Robots are dynamic cylinders that push the ball through real contacts, but they are driven, not
simulated as wheels: every step their base velocity is set from the commanded body twist and
their height, roll and pitch are put back, so they stay upright and planar. Their collision with
the floor is disabled (the twist, not friction, moves them); they still collide with the ball,
the walls, the goals, the teammates and each other.
"""
from __future__ import annotations

import logging
import math
import threading

import pybullet as p

from robot.field import (BLUE_GOAL, FLOOR_RGB, OBJECT_RGB, TEAMMATE1, TEAMMATE2, WALL_RGB, YELLOW_GOAL,
                         FieldSpec, Pose2D, WorldLayout)
from robot.kinematics import Twist
from sim_backend.state import WorldState

__all__ = ["World", "WorldState", "GOAL_FLOOR_THICKNESS"]

log = logging.getLogger(__name__)

#: The goal boxes have a floor plate of their own colour, so that from the field the whole goal
#: box reads as one coloured blob (the box's silhouette), not walls around a grey hole: the
#: geometric camera projects the box as a solid.
GOAL_FLOOR_THICKNESS = 0.004
_WALL_THICKNESS = 0.05
_GOAL_WALL_THICKNESS = 0.02
_FLOOR_MARGIN = 1.5  # grey floor beyond the walls, so the camera sees carpet, not the void


def _quat_yaw(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def _yaw_of(q) -> float:
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class World:
    """The simulated field. Units m, s, rad; poses in the field frame of :mod:`robot.field`."""

    def __init__(self, field: FieldSpec = FieldSpec(), layout: WorldLayout | None = None, *,
                 time_step: float = 1.0 / 240.0, robots: tuple[str, ...] = ("performer", "observer"),
                 robot_colors: dict[str, str] | None = None):
        """``robot_colors``: robot name -> the object class whose colour it wears (a key of
        :data:`robot.field.OBJECT_RGB`), for several robots of one colour class, e.g.
        ``robots=("observer", "performer", "performer_b"), robot_colors={"performer_b": "performer"}``;
        a robot not named wears its own name's colour. (The geometric camera names its detections
        by robot name, so a robot with a borrowed colour is best seen by the rendered camera.)"""
        if not time_step > 0:
            raise ValueError(f"time_step must be positive, got {time_step}")
        self.robot_colors = {n: (robot_colors or {}).get(n, n) for n in robots}
        for name, cls in self.robot_colors.items():
            if cls not in OBJECT_RGB:
                raise ValueError(f"robot {name!r} has no colour in robot.field.OBJECT_RGB")
        self.field = field
        self.time_step = float(time_step)
        self.robot_names = tuple(robots)
        self.time = 0.0
        self._lock = threading.RLock()
        self._cid = p.connect(p.DIRECT)
        if self._cid < 0:
            raise RuntimeError("PyBullet could not open a DIRECT client")
        self._closed = False
        self._twist: dict[str, Twist] = {n: Twist() for n in robots}
        self._robot_ids: dict[str, int] = {}
        self._teammate_ids: dict[str, int] = {}
        self._build()
        self.reset(layout)

    # ----------------------------------------------------------------- building
    @property
    def client_id(self) -> int:
        """The PyBullet physics client of this World (for cameras rendering it)."""
        return self._cid

    def _box(self, half, pos, rgba, mass=0.0, yaw=0.0) -> int:
        cid = self._cid
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=cid)
        return p.createMultiBody(mass, col, vis, pos, _quat_yaw(yaw), physicsClientId=cid)

    def _build(self) -> None:
        f, cid = self.field, self._cid
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(self.time_step, physicsClientId=cid)
        grey, white = (*FLOOR_RGB, 1.0), (*WALL_RGB, 1.0)
        hl, hw = f.length / 2.0, f.width / 2.0
        self._floor = self._box([hl + f.goal_depth + _FLOOR_MARGIN, hw + _FLOOR_MARGIN, 0.05], [0, 0, -0.05], grey)
        p.changeDynamics(self._floor, -1, lateralFriction=0.6, restitution=0.3, physicsClientId=cid)
        t, h = _WALL_THICKNESS, f.wall_height
        walls = [self._box([hl + t, t / 2, h / 2], [0, s * (hw + t / 2), h / 2], white) for s in (1, -1)]
        seg = (hw - f.goal_width / 2.0) / 2.0  # the end walls leave the goal mouth open
        for sx in (1, -1):
            for sy in (1, -1):
                walls.append(self._box([t / 2, seg, h / 2], [sx * (hl + t / 2), sy * (f.goal_width / 2 + seg), h / 2], white))
        for w in walls:
            p.changeDynamics(w, -1, restitution=0.5, lateralFriction=0.3, physicsClientId=cid)
        self._goal_ids: dict[str, list[int]] = {}
        for name, sx in ((YELLOW_GOAL, 1), (BLUE_GOAL, -1)):
            rgba = (*OBJECT_RGB[name], 1.0)
            g, gt = f.goal_height, _GOAL_WALL_THICKNESS
            x_mouth = sx * hl
            x_back = sx * (hl + f.goal_depth - gt / 2)
            ids = [self._box([gt / 2, f.goal_width / 2, g / 2], [x_back, 0, g / 2], rgba)]
            for sy in (1, -1):
                ids.append(self._box([f.goal_depth / 2, gt / 2, g / 2],
                                     [x_mouth + sx * f.goal_depth / 2, sy * (f.goal_width / 2 - gt / 2), g / 2], rgba))
            ids.append(self._box([f.goal_depth / 2, f.goal_width / 2, GOAL_FLOOR_THICKNESS / 2],
                                 [x_mouth + sx * f.goal_depth / 2, 0, GOAL_FLOOR_THICKNESS / 2], rgba))
            self._goal_ids[name] = ids
        # The ball: a real dynamic sphere; rolling friction makes it stop on the carpet.
        col = p.createCollisionShape(p.GEOM_SPHERE, radius=f.ball_radius, physicsClientId=cid)
        vis = p.createVisualShape(p.GEOM_SPHERE, radius=f.ball_radius, rgbaColor=(*OBJECT_RGB["ball"], 1.0), physicsClientId=cid)
        self._ball = p.createMultiBody(f.ball_mass, col, vis, [0, 0, f.ball_radius], physicsClientId=cid)
        p.changeDynamics(self._ball, -1, lateralFriction=0.5, rollingFriction=0.004, spinningFriction=0.002,
                         restitution=0.5, linearDamping=0.05, angularDamping=0.05, physicsClientId=cid)
        for name in (TEAMMATE1, TEAMMATE2):
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=f.teammate_radius, height=f.teammate_height, physicsClientId=cid)
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=f.teammate_radius, length=f.teammate_height,
                                      rgbaColor=(*OBJECT_RGB[name], 1.0), physicsClientId=cid)
            self._teammate_ids[name] = p.createMultiBody(0.0, col, vis, [0, 0, f.teammate_height / 2], physicsClientId=cid)
        for name in self.robot_names:
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=f.robot_radius, height=f.robot_height, physicsClientId=cid)
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=f.robot_radius, length=f.robot_height,
                                      rgbaColor=(*OBJECT_RGB[self.robot_colors[name]], 1.0), physicsClientId=cid)
            rid = p.createMultiBody(f.robot_mass, col, vis, [0, 0, self._robot_z], physicsClientId=cid)
            # Driven by its twist: no damping to eat the command, no floor contact to brake it.
            p.changeDynamics(rid, -1, linearDamping=0.0, angularDamping=0.0, lateralFriction=0.3,
                             restitution=0.2, physicsClientId=cid)
            p.setCollisionFilterPair(rid, self._floor, -1, -1, 0, physicsClientId=cid)
            for gid in self._goal_ids[YELLOW_GOAL][-1:] + self._goal_ids[BLUE_GOAL][-1:]:
                p.setCollisionFilterPair(rid, gid, -1, -1, 0, physicsClientId=cid)  # drive over the goal plates
            self._robot_ids[name] = rid

    @property
    def floor_body(self) -> tuple[int, tuple[float, float]]:
        """The grey floor's PyBullet body id and the half extents (x, y) in m of its top face, which
        lies at z = 0 centred on the field origin (for cameras that paint the floor themselves)."""
        f = self.field
        return self._floor, (f.length / 2.0 + f.goal_depth + _FLOOR_MARGIN, f.width / 2.0 + _FLOOR_MARGIN)

    @property
    def _robot_z(self) -> float:
        return self.field.robot_height / 2.0 + 0.001

    # ----------------------------------------------------------------- life cycle
    def reset(self, layout: WorldLayout | None = None) -> None:
        """Teleport everything to ``layout`` (default :class:`WorldLayout`), zero all velocities and
        held twists, and set :attr:`time` to 0."""
        layout = layout or WorldLayout()
        with self._lock:
            self._check_open()
            for name in self.robot_names:
                pose = getattr(layout, name, None)
                if pose is None:
                    pose = Pose2D(0.0, 0.0, 0.0)
                self._twist[name] = Twist()
                self._put_robot(name, pose)
            self.set_ball(*layout.ball)
            for name, rid in self._teammate_ids.items():
                x, y = getattr(layout, name)
                p.resetBasePositionAndOrientation(rid, [x, y, self.field.teammate_height / 2], [0, 0, 0, 1], physicsClientId=self._cid)
            # Teammates are static bodies (mass 0): nothing but a reset moves them, so snapshot()
            # reads them once here, as PyBullet reports them (tests/test_learning_speed_exact.py).
            self._mate_xy = {name: tuple(p.getBasePositionAndOrientation(tid, physicsClientId=self._cid)[0][:2])
                             for name, tid in self._teammate_ids.items()}
            self.time = 0.0

    def close(self) -> None:
        with self._lock:
            if not self._closed:
                self._closed = True
                try:
                    p.disconnect(physicsClientId=self._cid)
                except p.error:  # already gone (e.g. interpreter shutting down)
                    pass

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("this World is closed")

    # ----------------------------------------------------------------- stepping
    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps of :attr:`time_step` s, each robot moving by its held
        twist (robot frame) and staying upright at its fixed height."""
        cid, z, dt = self._cid, self._robot_z, self.time_step
        # Bound once: this loop runs 240 times a simulated second per robot (about 1 us a lookup).
        get_pose, put_pose, put_vel = p.getBasePositionAndOrientation, p.resetBasePositionAndOrientation, p.resetBaseVelocity
        step_sim, atan2, cos, sin = p.stepSimulation, math.atan2, math.cos, math.sin
        with self._lock:
            self._check_open()
            items = [(self._robot_ids[nm], tw.vx, tw.vy, (0.0, 0.0, tw.wz))
                     for nm in self.robot_names for tw in (self._twist[nm],)]
            for _ in range(n):
                for rid, vx, vy, spin in items:
                    # physicsClientId passed by position: PyBullet's keyword matching costs more.
                    (x, y, _), (qx, qy, qz, qw) = get_pose(rid, cid)
                    yaw = atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))  # _yaw_of
                    c, s = cos(yaw), sin(yaw)
                    # Upright and planar: height, roll and pitch put back before every step.
                    put_pose(rid, (x, y, z), (0.0, 0.0, sin(yaw / 2.0), cos(yaw / 2.0)), cid)
                    put_vel(rid, (c * vx - s * vy, s * vx + c * vy, 0.0), spin, cid)
                step_sim(cid)
                self.time += dt

    def set_robot_twist(self, name: str, twist: Twist) -> None:
        """Hold a robot-frame body twist (vx, vy m/s, wz rad/s) until changed. A non-finite twist is
        refused with ValueError and the held one is kept."""
        if name not in self._robot_ids:
            raise KeyError(f"no robot {name!r} in this world (robots: {', '.join(self.robot_names)})")
        if not twist.is_finite():
            raise ValueError(f"twist must be finite, got {twist}")
        self._twist[name] = twist

    def robot_twist(self, name: str) -> Twist:
        """The twist currently held for ``name``."""
        return self._twist[name]

    # ----------------------------------------------------------------- reading and teleporting
    def robot_pose(self, name: str) -> Pose2D:
        """Ground-truth pose of a robot (field frame: x, y m, heading rad)."""
        with self._lock:
            self._check_open()
            (x, y, _), q = p.getBasePositionAndOrientation(self._robot_ids[name], physicsClientId=self._cid)
        return Pose2D(x, y, _yaw_of(q))

    def _put_robot(self, name: str, pose: Pose2D) -> None:
        rid = self._robot_ids[name]
        p.resetBasePositionAndOrientation(rid, [pose.x, pose.y, self._robot_z], _quat_yaw(pose.heading), physicsClientId=self._cid)
        p.resetBaseVelocity(rid, [0, 0, 0], [0, 0, 0], physicsClientId=self._cid)

    def set_robot_pose(self, name: str, pose: Pose2D) -> None:
        """Teleport a robot (velocity zeroed; its held twist stays)."""
        if name not in self._robot_ids:
            raise KeyError(f"no robot {name!r} in this world")
        with self._lock:
            self._check_open()
            self._put_robot(name, pose)

    def robot_and_ball(self, name: str) -> tuple[float, float, float, float, float]:
        """(x, y, heading) of robot ``name`` and (x, y) of the ball centre (field frame; m, rad), read
        at once: what a task's outcome needs at every check (:meth:`robot_pose`, :meth:`ball_position`)."""
        cid = self._cid
        with self._lock:
            self._check_open()
            (x, y, _), q = p.getBasePositionAndOrientation(self._robot_ids[name], cid)
            (bx, by, _), _q = p.getBasePositionAndOrientation(self._ball, cid)
        return x, y, _yaw_of(q), bx, by

    def ball_position(self) -> tuple[float, float]:
        """(x, y) of the ball centre, m."""
        with self._lock:
            self._check_open()
            (x, y, _), _q = p.getBasePositionAndOrientation(self._ball, physicsClientId=self._cid)
        return (x, y)

    def ball_velocity(self) -> tuple[float, float]:
        """(vx, vy) of the ball, m/s, field frame."""
        with self._lock:
            self._check_open()
            (vx, vy, _), _w = p.getBaseVelocity(self._ball, physicsClientId=self._cid)
        return (vx, vy)

    def set_ball(self, x: float, y: float, vx: float = 0.0, vy: float = 0.0) -> None:
        """Put the ball on the floor at (x, y) m with velocity (vx, vy) m/s, rolling (no slip)."""
        r = self.field.ball_radius
        with self._lock:
            self._check_open()
            p.resetBasePositionAndOrientation(self._ball, [x, y, r], [0, 0, 0, 1], physicsClientId=self._cid)
            # Rolling without slip: angular velocity w = z x v / r.
            p.resetBaseVelocity(self._ball, [vx, vy, 0.0], [-vy / r, vx / r, 0.0], physicsClientId=self._cid)

    def teammate_position(self, name: str) -> tuple[float, float]:
        """(x, y) of a static teammate, m."""
        with self._lock:
            self._check_open()
            (x, y, _), _q = p.getBasePositionAndOrientation(self._teammate_ids[name], physicsClientId=self._cid)
        return (x, y)

    def ball_in_goal(self) -> str | None:
        """The goal (:data:`robot.field.YELLOW_GOAL` / :data:`BLUE_GOAL`) the ball has wholly entered, or None."""
        return self.field.ball_in_goal(*self.ball_position())

    def snapshot(self) -> WorldState:
        """Plain data of every pose now (for the geometric camera)."""
        cid = self._cid
        with self._lock:
            self._check_open()
            robots = {}
            for name, rid in self._robot_ids.items():
                (x, y, _), q = p.getBasePositionAndOrientation(rid, cid)
                robots[name] = Pose2D(x, y, _yaw_of(q))
            (bx, by, bz), _q = p.getBasePositionAndOrientation(self._ball, cid)
            return WorldState(robots=robots, ball=(bx, by), teammates=dict(self._mate_xy), ball_z=bz, time=self.time,
                              field=self.field)
