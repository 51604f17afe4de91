"""Conformance checks for HAL implementations, in the manner of Gymnasium's ``check_env``.

:func:`check_wheels` and :func:`check_camera` exercise one implementation of
:class:`robot.hal.WheelMotors` / :class:`robot.hal.Camera` through the protocol only and raise
:class:`ConformanceError` naming the first rule it breaks. The test suite runs them over every
implementation there is (simulated and real drivers), so a new backend is checked by one line.
Each returns the names of the checks it passed.
"""
from __future__ import annotations

import copy
import math
import time

import numpy as np

from robot.hal import (Camera, CameraError, Frame, MotorState, NotArmedError, SetpointError, StaleFrameError,
                       WheelMotors)


class ConformanceError(AssertionError):
    """An implementation breaks a rule of its HAL protocol."""


def _require(cond: bool, rule: str) -> None:
    if not cond:
        raise ConformanceError(rule)


def _wait(predicate, timeout: float, step: float = 0.005) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step)
    return bool(predicate())


def check_wheels(motors, *, arm_timeout: float = 2.0, settle_s: float = 0.3) -> list[str]:
    """Check a configured (not yet armed) :class:`WheelMotors`. Arms it, commands small wheel
    speeds (0.5 rev/s), and leaves it disarmed. ``settle_s``: how long a setpoint may take to show
    in :meth:`states` (one control tick or so)."""
    passed = []
    _require(isinstance(motors, WheelMotors), "implements robot.hal.WheelMotors (arm, disarm, armed, "
                                             "set_wheel_velocities, states, estop, clear_errors, wheel_count)")
    n = motors.wheel_count
    _require(isinstance(n, int) and n >= 1, f"wheel_count is a positive int, got {n!r}")
    passed.append("protocol")
    _require(motors.armed is False, "a fresh backend is configured, not armed")
    states = motors.states()
    _require(isinstance(states, list) and len(states) == n and all(isinstance(s, MotorState) for s in states),
             "states() is a list of one MotorState per wheel")
    passed.append("configured at start")
    try:
        motors.set_wheel_velocities([0.1] * n)
    except NotArmedError:
        pass
    else:
        raise ConformanceError("a setpoint while not armed raises NotArmedError")
    passed.append("refuses setpoints when not armed")
    motors.disarm()
    motors.disarm()
    _require(motors.armed is False, "disarm() when not armed is harmless and leaves it disarmed")
    passed.append("disarm idempotent")
    motors.arm(arm_timeout)
    try:
        _require(motors.armed is True, "armed after arm()")
        _require(all(s.commanded_velocity == 0.0 for s in motors.states()), "the setpoint is zero on activation")
        passed.append("zero on activation")
        target = [0.5 * (1 if i % 2 == 0 else -1) for i in range(n)]
        motors.set_wheel_velocities(target)
        _require(_wait(lambda: [s.commanded_velocity for s in motors.states()] == target, settle_s),
                 "states() reports the commanded wheel velocities")
        for bad in ([float("nan")] * n, [float("inf")] + [0.0] * (n - 1), [0.0] * (n + 1), [0.0] * max(n - 1, 0)):
            try:
                motors.set_wheel_velocities(bad)
            except SetpointError:
                pass
            else:
                raise ConformanceError(f"set_wheel_velocities({bad}) raises SetpointError")
        _require([s.commanded_velocity for s in motors.states()] == target,
                 "a refused setpoint leaves the previous one in force")
        passed.append("NaN, inf and wrong counts refused")
        s1 = motors.states()
        s1[0].commanded_velocity = 99.0
        s1[0].position = -1e9
        s2 = motors.states()
        _require(s2[0].commanded_velocity != 99.0 and s2[0].position != -1e9, "states() returns copies")
        _require(s2[0] is not s1[0], "states() returns new objects")
        passed.append("states are copies")
        _require(_wait(lambda: all(math.isfinite(s.position) and math.isfinite(s.stamp) for s in motors.states()), 1.0),
                 "an armed backend reports finite positions and stamps")
        passed.append("telemetry")
    finally:
        motors.disarm()
    motors.disarm()
    _require(motors.armed is False, "disarmed after disarm()")
    _require(all(s.commanded_velocity == 0.0 for s in motors.states()), "disarm zeroes the setpoints")
    motors.arm(arm_timeout)
    try:
        _require(all(s.commanded_velocity == 0.0 for s in motors.states()), "a stale setpoint never survives re-arming")
    finally:
        motors.disarm()
    passed.append("re-arm starts from zero")
    return passed


def _check_frame(frame, cam) -> None:
    _require(isinstance(frame, Frame), f"read_latest() returns a robot.hal.Frame, got {type(frame).__name__}")
    img = frame.image
    _require(isinstance(img, np.ndarray) and img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3,
             f"a frame's image is BGR uint8 (H, W, 3), got {getattr(img, 'dtype', None)} {getattr(img, 'shape', None)}")
    _require(img.shape[:2] == (cam.height, cam.width), f"a frame is height x width = {cam.height} x {cam.width}, got {img.shape[:2]}")
    _require(isinstance(frame.stamp, float) and math.isfinite(frame.stamp), f"a frame's stamp is a finite float, got {frame.stamp!r}")
    _require(isinstance(frame.seq, int) and frame.seq >= 0, f"a frame's seq is a non-negative int, got {frame.seq!r}")


def check_camera(cam, *, first_frame_timeout: float = 3.0, reads: int = 5, close: bool = True) -> list[str]:
    """Check an open :class:`Camera`: frames well formed, stamps and seq never go back, max_age
    honoured, and (``close``) close() idempotent and final."""
    passed = []
    _require(isinstance(cam, Camera), "implements robot.hal.Camera (width, height, read_latest, close)")
    _require(isinstance(cam.width, int) and cam.width > 0 and isinstance(cam.height, int) and cam.height > 0,
             "width and height are positive ints")
    passed.append("protocol")

    def got_one():
        try:
            cam.read_latest()
            return True
        except StaleFrameError:
            return True
        except CameraError:
            return False

    _require(_wait(got_one, first_frame_timeout), f"a frame within {first_frame_timeout} s")
    frame = cam.read_latest()
    _check_frame(frame, cam)
    passed.append("frames well formed")
    last = frame
    for _ in range(reads):
        time.sleep(0.01)
        f = cam.read_latest()
        _check_frame(f, cam)
        _require(f.seq >= last.seq and f.stamp >= last.stamp, "seq and stamp never go back")
        _require(f.seq != last.seq or f.stamp == last.stamp, "one seq, one stamp")
        last = f
    passed.append("monotonic seq and stamps")
    snapshot = copy.deepcopy(last.image)
    try:
        cam.read_latest(max_age=-1.0)
    except StaleFrameError:
        pass
    else:
        raise ConformanceError("read_latest(max_age) raises StaleFrameError for a frame older than max_age")
    f = cam.read_latest(max_age=1e6)
    _require(f.seq >= last.seq, "a generous max_age returns the newest frame")
    if f.seq == last.seq:
        _require(np.array_equal(f.image, snapshot), "a frame's pixels do not change after it was returned")
    passed.append("max_age honoured")
    if close:
        cam.close()
        cam.close()
        # After close a read may raise CameraError or hand back the last frame (the protocol
        # does not say which); it must neither hang nor raise anything else.
        t0 = time.monotonic()
        try:
            f = cam.read_latest()
            _check_frame(f, cam)
        except CameraError:
            pass
        _require(time.monotonic() - t0 < 1.0, "read_latest() after close() returns at once")
        passed.append("close idempotent and final")
    return passed
