"""The pinhole camera model: pure functions from field geometry to image pixels and back.

Frames:
- field: see :mod:`robot.field` (m, +z up).
- robot: origin on the floor under the robot's centre, +x forward, +y left, +z up (m).
- camera (OpenCV convention): origin at the optical centre, +z along the optical axis, +x to the
  right of the image, +y down the image (m).
- image: pixel indices, (u, v) = (column, row), (0, 0) the *centre* of the top-left pixel, v grows
  downward. A pixel (u, v) covers [u - 0.5, u + 0.5] x [v - 0.5, v + 0.5].

The simulation renders with a projection matrix built from the same :class:`Intrinsics`, and the
fast geometric measurement path projects object geometry through these functions, so the two agree
to the pixel.

Lens distortion. A real lens bends the pinhole picture; :attr:`Intrinsics.distortion` carries
OpenCV's five coefficients (k1, k2, p1, p2, k3) from a chessboard calibration. Every function here
is the pinhole model: perception maps each detection of a distorted image into the undistorted
pinhole image of the same camera matrix K first (:mod:`perception.lens`), so everything downstream
(tracks on the wire, inference, the base) sees a pinhole camera.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


#: No lens distortion: (k1, k2, p1, p2, k3) all zero.
NO_DISTORTION: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Intrinsics:
    """Camera intrinsics in pixels: size, focal lengths fx, fy and principal point cx, cy (image
    frame, px), and the lens's ``distortion`` = (k1, k2, p1, p2, k3) in OpenCV's model
    (dimensionless, on normalised image coordinates; all zero for a pinhole camera such as the
    simulation's). The projection functions of this module ignore ``distortion``: they describe
    the undistorted pinhole image that perception maps detections into."""

    width: int = 320
    height: int = 240
    fx: float = 277.128  # (320 / 2) / tan(30 deg): 60 deg horizontal field of view
    fy: float = 277.128
    cx: float = 159.5
    cy: float = 119.5
    distortion: tuple[float, float, float, float, float] = NO_DISTORTION

    def __post_init__(self):
        d = tuple(float(c) for c in self.distortion)
        if len(d) != 5 or not all(math.isfinite(c) for c in d):
            raise ValueError(f"distortion must be 5 finite numbers (k1, k2, p1, p2, k3), got {self.distortion!r}")
        object.__setattr__(self, "distortion", d)

    @staticmethod
    def from_hfov(width: int, height: int, hfov_deg: float) -> "Intrinsics":
        """Square pixels, principal point at the image centre, the given horizontal FOV (deg)."""
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return Intrinsics(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        """The distortion as OpenCV's (5,) float64 array (k1, k2, p1, p2, k3)."""
        return np.array(self.distortion, dtype=np.float64)

    @property
    def is_pinhole(self) -> bool:
        """True when there is no lens distortion."""
        return not any(self.distortion)

    def pinhole(self) -> "Intrinsics":
        """The same camera matrix without distortion: the undistorted image's intrinsics."""
        return replace(self, distortion=NO_DISTORTION)

    def same_aspect(self, width: int, height: int, rel_tol: float = 0.005) -> bool:
        """Does a ``width`` x ``height`` px image have this image's aspect ratio (within
        ``rel_tol``)? A camera mode of another aspect ratio usually crops the sensor, and scaled
        intrinsics would then be wrong."""
        return abs(width * self.height - height * self.width) <= rel_tol * height * self.width

    def scaled(self, width: int, height: int) -> "Intrinsics":
        """The same optics at another resolution (the distortion, on normalised coordinates, stays)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(width, height, self.fx * sx, self.fy * sy,
                          (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, self.distortion)


@dataclass(frozen=True)
class CameraMount:
    """Where the camera sits on the robot (robot frame): forward offset and height in m,
    pitch in rad (positive looks down)."""

    forward: float = 0.0
    height: float = 0.35
    pitch: float = math.radians(20.0)


def camera_rotation_from_robot(pitch: float) -> np.ndarray:
    """3x3 rotation taking robot-frame vectors into the camera frame for a camera looking along
    robot +x, pitched down by ``pitch`` rad."""
    c, s = math.cos(pitch), math.sin(pitch)
    x_cam = (0.0, -1.0, 0.0)  # image right = robot right
    z_cam = (c, 0.0, -s)  # optical axis: forward and down
    y_cam = (-s, 0.0, -c)  # image down = z x x
    return np.array([x_cam, y_cam, z_cam])


def camera_pose_in_field(x: float, y: float, heading: float, mount: CameraMount) -> tuple[np.ndarray, np.ndarray]:
    """Optical centre (3,) in the field frame and the 3x3 rotation field -> camera, for a robot at
    (x, y) m with ``heading`` rad."""
    ch, sh = math.cos(heading), math.sin(heading)
    centre = np.array([x + ch * mount.forward, y + sh * mount.forward, mount.height])
    r_robot_from_field = np.array([[ch, sh, 0.0], [-sh, ch, 0.0], [0.0, 0.0, 1.0]])
    return centre, camera_rotation_from_robot(mount.pitch) @ r_robot_from_field


def field_to_camera(points: np.ndarray, centre: np.ndarray, r_cam_from_field: np.ndarray) -> np.ndarray:
    """(N, 3) field points -> (N, 3) camera-frame points (m)."""
    return (np.asarray(points, dtype=float) - centre) @ r_cam_from_field.T


def project_camera_points(p_cam: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) camera-frame points -> ((N, 2) pixel (u, v), (N,) depth z in m).

    Points at or behind the optical centre (z <= 1 mm) get NaN pixels."""
    p_cam = np.asarray(p_cam, dtype=float)
    z = p_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intr.fx * p_cam[:, 0] / z + intr.cx
        v = intr.fy * p_cam[:, 1] / z + intr.cy
    bad = z <= 1e-3
    u[bad] = np.nan
    v[bad] = np.nan
    return np.stack([u, v], axis=1), z


def project_field_points(points: np.ndarray, robot_x: float, robot_y: float, robot_heading: float,
                         mount: CameraMount, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Field points seen by a robot's camera: ((N, 2) pixels, (N,) depth in m)."""
    centre, rot = camera_pose_in_field(robot_x, robot_y, robot_heading, mount)
    return project_camera_points(field_to_camera(points, centre, rot), intr)


def pixel_to_floor(u: float, v: float, mount: CameraMount, intr: Intrinsics) -> tuple[float, float] | None:
    """The floor point (z = 0) seen at pixel (u, v), in the robot frame (x forward, y left, m).

    None when the pixel looks at or above the horizon. Used by the floor-plane tracker, the
    coordinate-transformation baseline, and (through :func:`floor_centre_of`) to size robots seen
    side by side or partly hidden, whose widths do not range them."""
    # The pixel's ray in the robot frame: camera_rotation_from_robot(pitch).T applied to
    # ((u - cx) / fx, (v - cy) / fy, 1), written out (called per blob and per sighting).
    c, s = math.cos(mount.pitch), math.sin(mount.pitch)
    right, down = (u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy
    rx, ry, rz = c - down * s, -right, -down * c - s
    if rz >= -1e-9:
        return None
    t = mount.height / -rz
    return (mount.forward + t * rx, t * ry)


def floor_centre_of(u: float, bottom: float, radius: float, mount: CameraMount,
                    intr: Intrinsics) -> tuple[float, float] | None:
    """The floor point (robot frame, x forward, y left, m) under the centre of an upright body
    of horizontal radius ``radius`` m (a cylinder; for a ball see :func:`sphere_centre_beyond`)
    whose lowest image row is ``bottom`` at column ``u`` (px): that row's ray meets the floor at
    the body's near contact point, and the centre lies ``radius`` further along the ray. None at
    or above the horizon."""
    floor = pixel_to_floor(u, bottom, mount, intr)
    if floor is None:
        return None
    x, y = floor
    dx = x - mount.forward  # along the ray's floor projection, from below the camera
    d = math.hypot(dx, y)
    if d < 1e-6:
        return None
    return x + radius * dx / d, y + radius * y / d


def sphere_centre_beyond(floor_distance: float, radius: float, height: float) -> float:
    """How far (m) beyond the floor point of a resting sphere's lowest image row its centre lies,
    along that row's ray (``floor_distance``: that floor point's horizontal distance from below
    the camera, m; ``radius`` m; ``height``: the camera's, m). The lowest row's ray grazes the
    sphere below its centre and meets the floor just short of the point below it:
    ``radius (sqrt(height^2 + d^2) - d) / height``: 0.027 m for a 0.11 m ball whose centre is
    0.7 m from below a camera 0.35 m high, not the ``radius`` by which an upright cylinder's near
    contact point lies short of its centre (:func:`floor_centre_of`)."""
    d = max(floor_distance, 0.0)
    return radius * (math.hypot(height, d) - d) / height


def width_on_floor(x: float, y: float, radius: float, mount: CameraMount, intr: Intrinsics) -> float | None:
    """Image width (px) of an upright cylinder of ``radius`` m centred on the floor point
    (``x``, ``y``) (robot frame, m): ``2 radius fx / Z``, Z its centre's depth along the optical
    axis at the camera's height. None behind the camera."""
    # the optical axis in the robot frame is (cos pitch, 0, -sin pitch): the third row of
    # camera_rotation_from_robot, written out (called per blob and per cut candidate)
    z = math.cos(mount.pitch) * (x - mount.forward) + math.sin(mount.pitch) * mount.height
    if z <= 1e-3:
        return None
    return 2.0 * radius * intr.fx / z


def floor_row(distance: float, mount: CameraMount, intr: Intrinsics) -> float:
    """Image row v (px) of a floor point straight ahead at ``distance`` m from the robot's centre.

    The paper's "position y on the image" of an object on the floor is this row at the object's
    near contact point; it falls monotonically with distance."""
    d = distance - mount.forward
    below = math.atan2(mount.height, d) - mount.pitch
    return intr.cy + intr.fy * math.tan(below)
