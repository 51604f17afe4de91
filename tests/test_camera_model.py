"""The pinhole camera model: projection and back-projection agree; floor rows fall with distance."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from robot.camera_model import CameraMount, Intrinsics, floor_row, pixel_to_floor, project_field_points

INTR = Intrinsics.from_hfov(320, 240, 60.0)
MOUNT = CameraMount()


def test_point_on_the_optical_axis_hits_the_principal_point():
    # A point along the optical axis: forward and down by the pitch.
    d = 2.0
    p = np.array([[d * math.cos(MOUNT.pitch), 0.0, MOUNT.height - d * math.sin(MOUNT.pitch)]])
    uv, z = project_field_points(p, 0.0, 0.0, 0.0, MOUNT, INTR)
    assert uv[0] == pytest.approx([INTR.cx, INTR.cy], abs=1e-9)
    assert z[0] == pytest.approx(d)


def test_left_is_smaller_u_and_heading_rotates_the_view():
    uv, _ = project_field_points(np.array([[2.0, 0.5, 0.0]]), 0.0, 0.0, 0.0, MOUNT, INTR)
    assert uv[0, 0] < INTR.cx
    # The same point seen by a robot turned 90 deg left lies straight ahead of one at the origin
    # looking along +y when the point is at (0, 2).
    uv2, _ = project_field_points(np.array([[0.0, 2.0, 0.0]]), 0.0, 0.0, math.pi / 2, MOUNT, INTR)
    uv1, _ = project_field_points(np.array([[2.0, 0.0, 0.0]]), 0.0, 0.0, 0.0, MOUNT, INTR)
    assert uv2[0] == pytest.approx(uv1[0], abs=1e-9)


def test_points_behind_the_camera_do_not_project():
    uv, _ = project_field_points(np.array([[-1.0, 0.0, 0.0]]), 0.0, 0.0, 0.0, MOUNT, INTR)
    assert np.isnan(uv).all()


@given(x=st.floats(0.5, 6.0), y=st.floats(-2.0, 2.0))
@settings(max_examples=200, deadline=None)
def test_floor_back_projection_inverts_projection(x, y):
    uv, _ = project_field_points(np.array([[x, y, 0.0]]), 0.0, 0.0, 0.0, MOUNT, INTR)
    back = pixel_to_floor(uv[0, 0], uv[0, 1], MOUNT, INTR)
    assert back is not None
    assert back == pytest.approx((x, y), rel=1e-6, abs=1e-6)


def test_floor_row_falls_with_distance_and_matches_projection():
    rows = [floor_row(d, MOUNT, INTR) for d in np.linspace(0.4, 6.0, 50)]
    assert all(a > b for a, b in zip(rows, rows[1:]))
    uv, _ = project_field_points(np.array([[1.5, 0.0, 0.0]]), 0.0, 0.0, 0.0, MOUNT, INTR)
    assert floor_row(1.5, MOUNT, INTR) == pytest.approx(uv[0, 1])


def test_pixels_above_the_horizon_see_no_floor():
    assert pixel_to_floor(160, 0, CameraMount(pitch=0.0), INTR) is None


def test_scaled_intrinsics_keep_the_field_of_view():
    big = INTR.scaled(640, 480)
    assert 2 * math.degrees(math.atan2(320, big.fx)) == pytest.approx(60.0)
    assert (big.cx, big.cy) == (319.5, 239.5)


@given(x=st.floats(0.8, 6.0), y=st.floats(-1.5, 1.5), forward=st.floats(-0.1, 0.2), height=st.floats(0.15, 0.8),
       pitch=st.floats(0.05, 0.6))
@settings(max_examples=200, deadline=None)
def test_floor_back_projection_inverts_projection_on_any_mount(x, y, forward, height, pitch):
    mount = CameraMount(forward=forward, height=height, pitch=pitch)
    uv, _ = project_field_points(np.array([[x, y, 0.0]]), 0.0, 0.0, 0.0, mount, INTR)
    if not np.isfinite(uv).all():
        return  # behind the camera
    back = pixel_to_floor(uv[0, 0], uv[0, 1], mount, INTR)
    assert back is not None and back == pytest.approx((x, y), rel=1e-6, abs=1e-6)
