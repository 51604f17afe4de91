"""Omni-wheel kinematics: round trips, saturation keeps direction, odometry integrates arcs."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from robot.kinematics import (OmniGeometry, Odometry, Twist, body_to_field, saturate,
                              twist_from_wheel_speeds, wheel_speeds_from_twist)

THREE = OmniGeometry.from_degrees([60, 180, 300], 0.17, 0.03, 12.0)
FOUR = OmniGeometry.from_degrees([45, 135, 225, 315], 0.2, 0.04, 10.0)
speed = st.floats(-3, 3, allow_nan=False)
turn = st.floats(-8, 8, allow_nan=False)


def test_pure_rotation_spins_every_wheel_equally():
    s = wheel_speeds_from_twist(THREE, Twist(0, 0, 1.0))
    assert np.allclose(s, 0.17 / (2 * math.pi * 0.03))


def test_forward_motion_on_three_wheels_by_hand():
    # wheel at 60 deg: rim speed -sin(60) vx; at 180: -sin(180) vx = 0; at 300: +sin(60) vx
    s = wheel_speeds_from_twist(THREE, Twist(1.0, 0, 0))
    k = 1 / (2 * math.pi * 0.03)
    assert s == pytest.approx([-math.sin(math.radians(60)) * k, 0.0, math.sin(math.radians(60)) * k], abs=1e-12)


@pytest.mark.parametrize("geom", [THREE, FOUR], ids=["3 wheels", "4 wheels"])
@given(vx=speed, vy=speed, wz=turn)
@settings(max_examples=200, deadline=None)
def test_twist_round_trip(geom, vx, vy, wz):
    t = twist_from_wheel_speeds(geom, wheel_speeds_from_twist(geom, Twist(vx, vy, wz)))
    assert (t.vx, t.vy, t.wz) == pytest.approx((vx, vy, wz), abs=1e-9)


@pytest.mark.parametrize("geom", [THREE, FOUR], ids=["3 wheels", "4 wheels"])
@given(vx=st.floats(-20, 20), vy=st.floats(-20, 20), wz=st.floats(-50, 50))
@settings(max_examples=200, deadline=None)
def test_saturation_keeps_direction_and_limit(geom, vx, vy, wz):
    scaled, speeds, k = saturate(geom, Twist(vx, vy, wz))
    assert 0 < k <= 1
    assert np.max(np.abs(speeds)) <= geom.max_wheel_speed * (1 + 1e-9)
    assert (scaled.vx, scaled.vy, scaled.wz) == pytest.approx((vx * k, vy * k, wz * k))
    if k < 1:  # saturated: some wheel sits exactly at the limit
        assert np.max(np.abs(speeds)) == pytest.approx(geom.max_wheel_speed)


def test_saturation_refuses_nan():
    with pytest.raises(ValueError):
        saturate(THREE, Twist(float("nan"), 0, 0))


def test_bad_geometry_is_refused():
    with pytest.raises(ValueError):
        OmniGeometry.from_degrees([0, 180], 0.2, 0.03)
    with pytest.raises(ValueError):
        OmniGeometry.from_degrees([0, 0, 0], 0.2, 0.03)  # all wheels parallel: cannot strafe


def test_body_to_field_arc_matches_fine_euler():
    x, y, h = 0.3, -0.2, 0.7
    t = Twist(0.5, 0.2, 1.3)
    exact = body_to_field(x, y, h, t, 1.0)
    ex, ey, eh = x, y, h
    for _ in range(20000):
        ex, ey, eh = body_to_field(ex, ey, eh, Twist(t.vx, t.vy, 0.0), 1 / 20000)
        eh += t.wz / 20000
    assert exact[0] == pytest.approx(ex, abs=1e-4) and exact[1] == pytest.approx(ey, abs=1e-4)


@pytest.mark.parametrize("geom", [THREE, FOUR], ids=["3 wheels", "4 wheels"])
def test_odometry_follows_a_circle(geom):
    """Encoders integrated from a constant twist close a full circle back at the start."""
    odo = Odometry(geom)
    t = Twist(0.4, 0.0, 0.8)  # radius 0.5 m, period 2 pi / 0.8 s
    speeds = wheel_speeds_from_twist(geom, t)
    period = 2 * math.pi / 0.8
    pos = np.zeros(geom.wheel_count)
    n = 2000
    for _ in range(n + 1):
        odo.update(pos)
        pos = pos + speeds * period / n
    assert math.hypot(odo.x, odo.y) < 1e-6
    assert abs(odo.heading) < 1e-6


def test_odometry_ignores_incomplete_readings():
    odo = Odometry(THREE)
    odo.update([0.0, 0.0, 0.0])
    assert odo.update([float("nan"), 1.0, 1.0]) == (0.0, 0.0, 0.0)
    assert odo.update([1.0, 1.0]) == (0.0, 0.0, 0.0)
