"""Plain data of where everything in the simulated field is: what the geometric camera needs.

Kept free of PyBullet so the fast measurement path (and any planar stand-in for the physics) can
build and read it without a physics client.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from robot.field import FieldSpec, Pose2D


@dataclass(frozen=True)
class WorldState:
    """Every object's pose at one instant, field frame (m, rad).

    ``robots``: name -> pose of each omni robot (its body centre on the floor); ``ball``: (x, y)
    of the ball centre, ``ball_z`` its height (m, the radius when it rests on the floor);
    ``teammates``: name -> (x, y) of each static receiver; ``time``: simulated s since reset."""

    robots: dict[str, Pose2D]
    ball: tuple[float, float]
    teammates: dict[str, tuple[float, float]]
    ball_z: float = 0.11
    time: float = 0.0
    field: FieldSpec = field(default_factory=FieldSpec)
