"""What the observer remembers of objects it no longer sees, in its OWN frame, moved by its own
odometry.

Frame: the observer's body frame at the current instant, metres, +x forward, +y left (the robot
frame of :mod:`robot.kinematics`), angles counter-clockwise. A point the observer saw stays where
it was in the world; when the observer moves, the point moves the other way in its frame. The
only input for that is the observer's own motion (its commanded or measured body twist: an
:class:`EgoMotion` per step), never a world model or a field position.

Every remembered object has an ``age`` (s since it was last seen) and a 1-sigma position
uncertainty ``sigma`` (m) that grows with the age at a rate per object (a goal or a teammate
stands still: only the odometry drifts; a ball may roll). An entry older than ``memory_s`` is
forgotten.

Pure functions (:func:`displacement`, :func:`move_point`, :func:`compose`) do the geometry; the
:class:`ObjectMemory` keeps the entries.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple


@dataclass(frozen=True)
class EgoMotion:
    """The observer's own body twist over the last step (robot frame): ``vx``, ``vy`` m/s,
    ``wz`` rad/s. Commanded or measured (odometry); anything with these three attributes
    (:class:`robot.kinematics.Twist`) is accepted where an EgoMotion is."""

    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0


@dataclass(frozen=True)
class Displacement:
    """A rigid motion of the observer over one step, expressed in the frame it started in:
    translation ``dx``, ``dy`` (m) then rotation ``dth`` (rad, counter-clockwise)."""

    dx: float = 0.0
    dy: float = 0.0
    dth: float = 0.0


ZERO = Displacement()


def displacement(motion, dt: float) -> Displacement:
    """The observer's displacement after holding the body twist ``motion`` for ``dt`` s (exact
    for a constant twist: an arc). ``motion`` None, a non-finite twist or ``dt <= 0`` give no
    displacement (the observer is taken to stand still: there is nothing else to go on)."""
    if motion is None or not (isinstance(dt, (int, float)) and math.isfinite(dt)) or dt <= 0.0:
        return ZERO
    try:
        vx, vy, wz = float(motion.vx), float(motion.vy), float(motion.wz)
    except (AttributeError, TypeError, ValueError):
        return ZERO
    if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(wz)):
        return ZERO
    th = wz * dt
    if abs(th) < 1e-9:
        return Displacement(vx * dt, vy * dt, th)
    # Integrate the body-frame velocity rotating at wz: int_0^dt R(wz t) v dt.
    s, c = math.sin(th), math.cos(th)
    a, b = s / wz, (1.0 - c) / wz
    return Displacement(a * vx - b * vy, b * vx + a * vy, th)


def move_point(p: tuple[float, float], d: Displacement) -> tuple[float, float]:
    """A point fixed in the world, given in the observer's frame before the displacement ``d``,
    in the observer's frame after it (m)."""
    x, y = p[0] - d.dx, p[1] - d.dy
    c, s = math.cos(d.dth), math.sin(d.dth)
    return c * x + s * y, -s * x + c * y


def compose(a: Displacement, b: Displacement) -> Displacement:
    """``a`` then ``b`` (``b`` expressed in the frame ``a`` ended in) as one displacement."""
    c, s = math.cos(a.dth), math.sin(a.dth)
    return Displacement(a.dx + c * b.dx - s * b.dy, a.dy + s * b.dx + c * b.dy, a.dth + b.dth)


def inverse(d: Displacement) -> Displacement:
    """The displacement that undoes ``d``."""
    c, s = math.cos(d.dth), math.sin(d.dth)
    return Displacement(-(c * d.dx + s * d.dy), -(-s * d.dx + c * d.dy), -d.dth)


class Remembered(NamedTuple):
    """One object in the observer's frame: ``x``, ``y`` (m), ``age`` (s since last seen, 0 while
    seen), ``sigma`` (m, 1-sigma position uncertainty), ``seen`` (seen this step). Immutable (a
    named tuple: made for every entry every frame)."""

    x: float
    y: float
    age: float = 0.0
    sigma: float = 0.0
    seen: bool = True

    @property
    def bearing(self) -> float:
        """Bearing from the observer's forward axis (rad, + left)."""
        return math.atan2(self.y, self.x)

    @property
    def distance(self) -> float:
        return math.hypot(self.x, self.y)


class ObjectMemory:
    """Objects by name in the observer's frame (see the module docstring).

    ``memory_s``: an entry unseen this long is forgotten (s); ``lifetimes``: another time for
    some names (s; the landmarks, which stand still); ``sigma0``: the uncertainty of a fresh
    sighting (m); ``growth``: m/s of uncertainty per unseen second, per object name (a name not
    listed grows at ``default_growth``)."""

    def __init__(self, memory_s: float = 10.0, sigma0: float = 0.1, growth: dict[str, float] | None = None,
                 default_growth: float = 0.3, lifetimes: dict[str, float] | None = None):
        if not (math.isfinite(memory_s) and memory_s >= 0.0):
            raise ValueError(f"memory_s must be finite and >= 0, got {memory_s!r}")
        for name, life in (lifetimes or {}).items():
            if not (isinstance(life, (int, float)) and math.isfinite(life) and life >= 0.0):
                raise ValueError(f"lifetime of {name!r} must be finite and >= 0, got {life!r}")
        self.memory_s = float(memory_s)
        self.lifetimes = {n: float(v) for n, v in (lifetimes or {}).items()}
        self.sigma0 = float(sigma0)
        self.growth = dict(growth or {})
        self.default_growth = float(default_growth)
        self.entries: dict[str, Remembered] = {}

    def advance(self, d: Displacement, dt: float) -> None:
        """The observer moved by ``d`` over ``dt`` s: every entry moves, ages and grows uncertain;
        entries older than ``memory_s`` (or their name's lifetime) are forgotten."""
        dt = dt if (math.isfinite(dt) and dt > 0.0) else 0.0
        out = {}
        lifetimes, memory_s = self.lifetimes, self.memory_s
        for name, e in self.entries.items():
            age = e.age + dt
            if age > lifetimes.get(name, memory_s):
                continue
            x, y = move_point((e.x, e.y), d) if d is not ZERO else (e.x, e.y)
            out[name] = Remembered(x, y, age, e.sigma + self.growth.get(name, self.default_growth) * dt, False)
        self.entries = out

    def observe(self, name: str, x: float, y: float) -> None:
        """``name`` seen now at (x, y) m in the observer's frame."""
        self.entries[name] = Remembered(float(x), float(y), 0.0, self.sigma0, True)

    def carry(self, name: str, x: float, y: float, sigma: float) -> None:
        """``name``, unseen, is known to be at (x, y) m in the observer's frame with uncertainty
        ``sigma`` (m; never more than it had): an object hidden behind the body that moves it.
        Its age runs on (it is not seen)."""
        e = self.entries.get(name)
        if e is not None:
            self.entries[name] = Remembered(float(x), float(y), e.age, min(e.sigma, float(sigma)), False)

    def get(self, name: str) -> Remembered | None:
        return self.entries.get(name)

    def forget(self, name: str) -> None:
        self.entries.pop(name, None)

    def reset(self) -> None:
        self.entries = {}
