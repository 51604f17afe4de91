"""Hardware abstraction layer: the small protocols the rest of the stack needs from hardware.

Real drivers (:mod:`drivers`) and the PyBullet backend (:mod:`sim_backend`) implement these; the
controllers, perception and the daemon never know which one they got. Conformance checks that run
against every implementation live in :mod:`robot.conformance`.

Life cycle of the wheel motors, in the ros2_control manner: a freshly constructed backend is
*configured* (it reads state but commands nothing); :meth:`WheelMotors.arm` makes it *active*
(commands flow, the setpoint is zeroed first so a stale command never makes the robot jump);
:meth:`WheelMotors.disarm` brings it back to configured (axes idle).
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol, Sequence, runtime_checkable

import numpy as np


class HardwareError(RuntimeError):
    """Base of every typed error a HAL implementation raises."""


class ArmError(HardwareError):
    """A motor node did not confirm closed-loop control in time."""


class NotArmedError(HardwareError):
    """A setpoint was given while the motors are not armed."""


class SetpointError(HardwareError, ValueError):
    """A setpoint is not finite, has the wrong number of wheels, or exceeds the wheel limit."""


class MotorHealth(enum.Enum):
    """What a motor node's heartbeat says about it."""

    OK = "ok"  # heartbeats arrive, no active error
    ERROR = "error"  # heartbeats arrive with an axis error
    MISSING = "missing"  # no heartbeat for the configured number of periods
    UNKNOWN = "unknown"  # nothing heard yet


@dataclass
class MotorState:
    """The last known state of one wheel motor.

    ``position`` in rev, ``velocity`` in rev/s (wheel shaft, positive = the wheel's drive direction
    as defined by the kinematics), ``stamp`` in s on the backend's clock (NaN if never heard)."""

    node_id: int
    position: float = float("nan")
    velocity: float = float("nan")
    stamp: float = float("nan")
    axis_state: int = 0
    axis_error: int = 0
    active_errors: int = 0
    disarm_reason: int = 0
    health: MotorHealth = MotorHealth.UNKNOWN
    heartbeat_stamp: float = float("nan")
    commanded_velocity: float = 0.0


@runtime_checkable
class Clock(Protocol):
    """Time source in seconds. Monotonic; the simulation's advances with the physics."""

    def now(self) -> float: ...


class MonotonicClock:
    """Wall clock for real hardware (``time.monotonic``)."""

    def now(self) -> float:
        import time

        return time.monotonic()


@runtime_checkable
class WheelMotors(Protocol):
    """The wheel motors of the base, one per wheel, in kinematics order."""

    @property
    def wheel_count(self) -> int: ...

    def arm(self, timeout: float = 2.0) -> None:
        """Zero the setpoints, enter velocity control and closed loop on every wheel; raise
        :class:`ArmError` if a node does not confirm within ``timeout`` s."""

    def disarm(self) -> None:
        """Zero the setpoints and put every axis to idle. Safe to call at any time, repeatedly."""

    @property
    def armed(self) -> bool: ...

    def set_wheel_velocities(self, velocities: Sequence[float]) -> None:
        """Command every wheel's velocity (rev/s). Raises :class:`SetpointError` for non-finite
        values or a wrong count, :class:`NotArmedError` when not armed. Takes effect on the next
        control tick."""

    def states(self) -> list[MotorState]:
        """The latest state of every wheel (copies)."""

    def estop(self) -> None:
        """Emergency stop every node (the firmware disarms and latches an error)."""

    def clear_errors(self) -> None:
        """Clear latched errors on every node."""


@dataclass
class Frame:
    """One camera image: BGR uint8 (H, W, 3), ``stamp`` the capture time (s, the camera's clock),
    ``seq`` a counter that increases by one per captured frame."""

    image: np.ndarray
    stamp: float
    seq: int
    meta: dict = field(default_factory=dict)


class CameraError(HardwareError):
    """The camera could not be opened or gives no frames."""


class StaleFrameError(CameraError):
    """The newest frame is older than the caller's ``max_age``."""


@runtime_checkable
class Camera(Protocol):
    """A camera that keeps its newest frame; reading never waits for the next exposure."""

    @property
    def width(self) -> int: ...

    @property
    def height(self) -> int: ...

    def read_latest(self, max_age: float | None = None) -> Frame:
        """The newest frame. Raises :class:`StaleFrameError` if it is older than ``max_age`` s
        (its age measured on the camera's clock), :class:`CameraError` if there is none."""

    def close(self) -> None: ...
