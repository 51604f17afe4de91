"""Clocks for the simulation (:class:`robot.hal.Clock`).

:class:`SimClock` reads the World's simulated time, so everything stamped by it (camera frames,
the simulated ODrive nodes' heartbeats and watchdog) runs at the physics' pace, whether the runner
steps in real time, faster, or one step at a time in a test.
"""
from __future__ import annotations


class SimClock:
    """Simulated seconds of a :class:`sim_backend.world.World` (its ``time``), plus ``offset`` s
    so a clock can keep counting across World resets."""

    def __init__(self, world, offset: float = 0.0):
        self._world = world
        self.offset = float(offset)

    def now(self) -> float:
        return self.offset + self._world.time


class ManualClock:
    """A clock a test advances by hand (s)."""

    def __init__(self, start: float = 0.0):
        self.t = float(start)

    def now(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        if dt < 0:
            raise ValueError("a clock never goes back")
        self.t += dt
