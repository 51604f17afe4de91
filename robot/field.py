"""The playing field and its objects, in the field frame.

Field frame: metres, origin at the centre of the field, +x toward the yellow goal, +y to the left
when looking toward the yellow goal, +z up. Headings are radians counter-clockwise from +x.

These are the facts both the simulation and the geometric camera path use, so the rendered world
and the fast measurement path can never disagree about where things are or how big they are.
"""
from __future__ import annotations

import math

from dataclasses import dataclass, field

#: Names of the objects the camera looks for. Detection, tracking, the wire schema and the
#: behaviour modules all use these names.
BALL = "ball"
YELLOW_GOAL = "yellow_goal"
BLUE_GOAL = "blue_goal"
TEAMMATE1 = "teammate1"
TEAMMATE2 = "teammate2"
PERFORMER = "performer"
OBSERVER = "observer"

OBJECT_NAMES = (BALL, YELLOW_GOAL, BLUE_GOAL, TEAMMATE1, TEAMMATE2, PERFORMER, OBSERVER)


@dataclass(frozen=True)
class FieldSpec:
    """Dimensions of the field and its fixed objects (metres).

    The goals stand outside the field lines: the mouth (``goal_width`` wide, ``goal_height`` high)
    lies on the line x = +-``length``/2, the goal box reaches ``goal_depth`` behind it.
    """

    length: float = 6.0  # along x
    width: float = 4.0  # along y
    goal_width: float = 1.2
    goal_height: float = 0.4
    goal_depth: float = 0.3
    wall_height: float = 0.1
    ball_radius: float = 0.11
    ball_mass: float = 0.45  # kg
    robot_radius: float = 0.2
    robot_height: float = 0.12  # the coloured body; the camera sits on a thin mast above it
    robot_mass: float = 6.0  # kg
    teammate_radius: float = 0.2
    teammate_height: float = 0.3

    @property
    def yellow_goal_x(self) -> float:
        """x of the yellow goal's mouth (m)."""
        return self.length / 2.0

    @property
    def blue_goal_x(self) -> float:
        """x of the blue goal's mouth (m)."""
        return -self.length / 2.0

    def goal_of(self, name: str) -> tuple[float, float]:
        """Centre of a goal's mouth on the floor, (x, y) in m."""
        if name == YELLOW_GOAL:
            return (self.yellow_goal_x, 0.0)
        if name == BLUE_GOAL:
            return (self.blue_goal_x, 0.0)
        raise KeyError(f"{name!r} is not a goal")

    def ball_in_goal(self, x: float, y: float) -> str | None:
        """Which goal a ball centred at (x, y) m has wholly crossed into, or None."""
        half_mouth = self.goal_width / 2.0
        if abs(y) < half_mouth:
            if x > self.yellow_goal_x + self.ball_radius:
                return YELLOW_GOAL
            if x < self.blue_goal_x - self.ball_radius:
                return BLUE_GOAL
        return None


#: Colours of the world's objects as RGB in [0, 1] (the simulation paints them; detection looks
#: for them through HSV thresholds in the perception config).
OBJECT_RGB: dict[str, tuple[float, float, float]] = {
    BALL: (1.0, 0.45, 0.0),
    YELLOW_GOAL: (1.0, 0.9, 0.0),
    BLUE_GOAL: (0.0, 0.2, 1.0),
    TEAMMATE1: (1.0, 0.0, 1.0),
    TEAMMATE2: (0.0, 1.0, 1.0),
    PERFORMER: (0.0, 0.8, 0.0),
    OBSERVER: (0.85, 0.0, 0.0),
}

#: Carpet and walls: low-saturation colours that no detector threshold admits.
FLOOR_RGB = (0.35, 0.35, 0.35)
WALL_RGB = (0.9, 0.9, 0.9)


@dataclass(frozen=True)
class Pose2D:
    """A planar pose in the field frame: x, y in m, heading in rad (counter-clockwise from +x)."""

    x: float
    y: float
    heading: float = 0.0


@dataclass
class WorldLayout:
    """Where everything starts. Defaults are the embedded simulation's."""

    performer: Pose2D = field(default_factory=lambda: Pose2D(1.2, -0.6, 2.6))
    observer: Pose2D = field(default_factory=lambda: Pose2D(1.5, 1.8, -2.1))
    ball: tuple[float, float] = (0.0, 0.0)
    teammate1: tuple[float, float] = (-1.0, 1.4)
    teammate2: tuple[float, float] = (-1.0, -1.4)


def segment_distance(c: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    """Distance (m) from point ``c`` to the segment ``a`` - ``b`` (any one planar frame)."""
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    n2 = dx * dx + dy * dy
    t = 0.0 if n2 < 1e-12 else max(0.0, min(1.0, ((c[0] - ax) * dx + (c[1] - ay) * dy) / n2))
    return math.hypot(c[0] - ax - t * dx, c[1] - ay - t * dy)
