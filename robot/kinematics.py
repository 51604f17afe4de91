"""Omni-wheel kinematics for N wheels: pure functions.

Robot frame: +x forward, +y left, +z up; the body twist is (vx, vy) in m/s and wz in rad/s.
Wheel i sits at angle ``a_i`` (rad, counter-clockwise from +x) at ``base_radius`` R from the
centre; its rollers let it slide along the radius, and it drives tangentially, counter-clockwise
positive. Its rim speed is therefore ``-sin(a_i) vx + cos(a_i) vy + R wz`` (m/s), and its shaft
speed that divided by ``2 pi r`` (rev/s) for wheel radius r.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np


@dataclass(frozen=True)
class Twist:
    """Body velocity in the robot frame: vx, vy in m/s, wz in rad/s."""

    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0

    def as_array(self) -> np.ndarray:
        return np.array([self.vx, self.vy, self.wz], dtype=float)

    def scaled(self, k: float) -> "Twist":
        return Twist(self.vx * k, self.vy * k, self.wz * k)

    def is_finite(self) -> bool:
        return all(math.isfinite(c) for c in (self.vx, self.vy, self.wz))


@dataclass(frozen=True)
class OmniGeometry:
    """Wheel layout: mounting angles (rad), base radius (m), wheel radius (m), wheel limit (rev/s)."""

    wheel_angles: tuple[float, ...]
    base_radius: float
    wheel_radius: float
    max_wheel_speed: float = float("inf")

    def __post_init__(self):
        if len(self.wheel_angles) < 3:
            raise ValueError("an omni base needs at least 3 wheels")
        if not (self.base_radius > 0 and self.wheel_radius > 0 and self.max_wheel_speed > 0):
            raise ValueError("radii and the wheel limit must be positive")
        if np.linalg.matrix_rank(self.jacobian) < 3:
            raise ValueError("these wheel angles cannot produce every body twist")

    @staticmethod
    def from_degrees(angles_deg: Sequence[float], base_radius: float, wheel_radius: float,
                     max_wheel_speed: float = float("inf")) -> "OmniGeometry":
        return OmniGeometry(tuple(math.radians(a) for a in angles_deg), base_radius, wheel_radius, max_wheel_speed)

    @staticmethod
    def from_config(base) -> "OmniGeometry":
        """From a :class:`robot.config.BaseSection`."""
        return OmniGeometry.from_degrees(base.wheel_angles_deg, base.base_radius, base.wheel_radius, base.max_wheel_speed)

    @property
    def wheel_count(self) -> int:
        return len(self.wheel_angles)

    @property
    def jacobian(self) -> np.ndarray:
        """(N, 3) matrix J with wheel_speeds [rev/s] = J @ [vx, vy, wz]."""
        a = np.asarray(self.wheel_angles, dtype=float)
        rows = np.stack([-np.sin(a), np.cos(a), np.full_like(a, self.base_radius)], axis=1)
        return rows / (2.0 * math.pi * self.wheel_radius)

    @property
    def jacobian_pinv(self) -> np.ndarray:
        """(3, N) least-squares inverse: twist from wheel speeds."""
        return np.linalg.pinv(self.jacobian)


def wheel_speeds_from_twist(geom: OmniGeometry, twist: Twist) -> np.ndarray:
    """Wheel shaft speeds (rev/s, shape (N,)) that realise ``twist``. No saturation."""
    return geom.jacobian @ twist.as_array()


def twist_from_wheel_speeds(geom: OmniGeometry, speeds: Sequence[float]) -> Twist:
    """The body twist (least squares for N > 3) from wheel shaft speeds in rev/s."""
    s = np.asarray(speeds, dtype=float)
    if s.shape != (geom.wheel_count,):
        raise ValueError(f"expected {geom.wheel_count} wheel speeds, got shape {s.shape}")
    vx, vy, wz = geom.jacobian_pinv @ s
    return Twist(float(vx), float(vy), float(wz))


def saturate(geom: OmniGeometry, twist: Twist) -> tuple[Twist, np.ndarray, float]:
    """Scale the whole twist so no wheel exceeds ``max_wheel_speed``.

    Returns (the scaled twist, its wheel speeds in rev/s, the scale in (0, 1]). The direction of
    motion and the ratio of turning to driving are kept; only the magnitude shrinks."""
    if not twist.is_finite():
        raise ValueError(f"twist must be finite, got {twist}")
    speeds = wheel_speeds_from_twist(geom, twist)
    peak = float(np.max(np.abs(speeds))) if speeds.size else 0.0
    k = 1.0 if peak <= geom.max_wheel_speed else geom.max_wheel_speed / peak
    return twist.scaled(k), speeds * k, k


def body_to_field(x: float, y: float, heading: float, twist: Twist, dt: float) -> tuple[float, float, float]:
    """Integrate a constant body twist for ``dt`` s from pose (x, y m, heading rad), exactly
    (the arc, not the Euler step). Returns the new (x, y, heading)."""
    vx, vy, wz = twist.vx, twist.vy, twist.wz
    dth = wz * dt
    if abs(dth) < 1e-9:
        dx_b, dy_b = vx * dt, vy * dt
    else:
        s, c = math.sin(dth), math.cos(dth)
        dx_b = (vx * s - vy * (1 - c)) / wz
        dy_b = (vx * (1 - c) + vy * s) / wz
    ch, sh = math.cos(heading), math.sin(heading)
    return x + ch * dx_b - sh * dy_b, y + sh * dx_b + ch * dy_b, _wrap(heading + dth)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class Odometry:
    """Dead reckoning from wheel encoder positions (rev).

    Feed each new set of encoder positions with :meth:`update`; the change since the previous set
    gives the body displacement through the least-squares inverse kinematics, integrated as an arc.
    Pose in the odometry frame (the pose at :meth:`reset`): x, y m, heading rad."""

    def __init__(self, geom: OmniGeometry, x: float = 0.0, y: float = 0.0, heading: float = 0.0):
        self.geom = geom
        self.reset(x, y, heading)

    def reset(self, x: float = 0.0, y: float = 0.0, heading: float = 0.0) -> None:
        self.x, self.y, self.heading = x, y, heading
        self._last: np.ndarray | None = None

    def update(self, positions_rev: Sequence[float]) -> tuple[float, float, float]:
        p = np.asarray(positions_rev, dtype=float)
        if p.shape != (self.geom.wheel_count,) or not np.all(np.isfinite(p)):
            return self.x, self.y, self.heading  # an incomplete reading moves nothing
        if self._last is not None:
            d = twist_from_wheel_speeds(self.geom, p - self._last)  # displacement over "1 s"
            self.x, self.y, self.heading = body_to_field(self.x, self.y, self.heading, d, 1.0)
        self._last = p
        return self.x, self.y, self.heading
