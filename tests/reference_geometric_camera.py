"""REFERENCE ONLY: the geometric camera as it was before the speed work (commit 9641b05), frozen.

``tests/test_geometric_speed.py`` compares :func:`reference_measure` with the fast
:func:`sim_backend.geometric_camera.measure` over hundreds of random layouts, and
``benchmarks/bench_sim.py`` times both side by side. Do not optimise or fix this copy: its
value is that it does not change.

The original module docstring follows.

The fast camera path: what the colour detector would report, computed from known geometry.

Instead of rendering pixels (about 18 ms a frame) and thresholding them, every object's solid is
projected through :mod:`robot.camera_model` with the robot's :class:`CameraMount` and
:class:`Intrinsics`:

- ball: the sphere's outline (the circle where the camera's rays graze it) sampled at 48 points;
- robots and teammates: both rims of the cylinder, 24 points each;
- goals: the 8 corners of the goal box (the box reads as one solid blob: its walls and floor plate
  share its colour, see :mod:`sim_backend.world`).

The image silhouette of a convex solid is the convex hull of its projected samples. The hull is
taken in a vectorised way over every object at once (the extreme sample in each of 48 directions,
in angular order), clipped to the image rectangle (Sutherland-Hodgman, vectorised with degenerate
vertices that add no area), and its area and centroid come from the shoelace formula. A pixel
(u, v) counts as covered when its centre lies inside the silhouette, as a rasteriser decides, so
``bottom`` is the floor of the silhouette's lowest v and the bbox is rounded inward.

Occlusion is rough, as the brief allows: an object whose silhouette lies wholly inside that of a
nearer object is not reported; one whose bbox overlaps a nearer object's is reported PARTIAL with
its unoccluded area and centroid. Walls are ignored (they are lower than everything they could
hide behind them).

Image coordinates: px, (0, 0) the centre of the top-left pixel (:mod:`robot.camera_model`).
"""
from __future__ import annotations

import functools
import math

import numpy as np

from robot.camera_model import CameraMount, Intrinsics, camera_pose_in_field
from robot.field import BALL, BLUE_GOAL, YELLOW_GOAL, FieldSpec
from robot.observation import Detection, DetectionFrame, Visibility
from sim_backend.state import WorldState

__all__ = ["reference_measure"]

#: Samples closer than this in front of the optical centre are cut off (m): the render's near plane.
NEAR_M = 0.02
#: The colour detector's default smallest blob (px), ``robot.config.ColorSection.min_area_px``.
DEFAULT_MIN_AREA_PX = 6

_N = 48  # samples per object
_M = 48  # hull directions
_RIM = _N // 2  # samples per cylinder rim

_ANG = np.linspace(0.0, 2.0 * math.pi, _M, endpoint=False)
_DIRS = np.stack([np.cos(_ANG), np.sin(_ANG)])  # (2, M)
_RIM_ANG = np.linspace(0.0, 2.0 * math.pi, _RIM, endpoint=False)
#: Both rims of a unit cylinder standing on the floor: scaled by (r, r, h), shifted by (x, y, 0).
_CYL_UNIT = np.concatenate([np.stack([np.cos(_RIM_ANG), np.sin(_RIM_ANG), np.zeros(_RIM)], axis=1),
                            np.stack([np.cos(_RIM_ANG), np.sin(_RIM_ANG), np.ones(_RIM)], axis=1)])
_RING_ANG = np.linspace(0.0, 2.0 * math.pi, _N, endpoint=False)
_RING_COS, _RING_SIN = np.cos(_RING_ANG)[:, None], np.sin(_RING_ANG)[:, None]
_NEXT_M = np.roll(np.arange(_M), -1)
# Edges of the sampled solids, used only when a solid straddles the near plane.
_CYL_EDGES = np.array([(i, (i + 1) % _RIM) for i in range(_RIM)] + [(_RIM + i, _RIM + (i + 1) % _RIM) for i in range(_RIM)]
                      + [(i, _RIM + i) for i in range(_RIM)])
_BOX_EDGES = np.array([(0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7)])


@functools.lru_cache(maxsize=16)
def _goal_samples(f: FieldSpec) -> tuple[np.ndarray, np.ndarray]:
    """(2, N, 3) corners of the yellow and the blue goal box (each 8 corners repeated; repeats do
    not change a hull), and their centres (2, 3). Field frame, m."""
    boxes, centres = [], []
    for sx in (1.0, -1.0):
        x0, x1 = sx * f.length / 2.0, sx * (f.length / 2.0 + f.goal_depth)
        hw = f.goal_width / 2.0
        corners = np.array([(x, y, z) for x in (x0, x1) for y in (-hw, hw) for z in (0.0, f.goal_height)])
        boxes.append(corners[np.arange(_N) % 8])
        centres.append(corners.mean(axis=0))
    out = np.stack(boxes), np.stack(centres)
    for a in out:
        a.flags.writeable = False
    return out


def _ball_outline(bx: float, by: float, bz: float, radius: float, eye: np.ndarray) -> np.ndarray | None:
    """(N, 3) points of the circle where the rays from ``eye`` graze the sphere (its silhouette's
    rim); None if the eye is inside the sphere. Scalar maths: numpy's small-array calls cost more."""
    dx, dy, dz = float(eye[0]) - bx, float(eye[1]) - by, float(eye[2]) - bz
    dist2 = dx * dx + dy * dy + dz * dz
    if not dist2 > radius * radius * 1.0001:
        return None
    k = radius * radius / dist2
    rho = radius * math.sqrt(1.0 - k)
    inv = 1.0 / math.sqrt(dist2)
    ax, ay, az = dx * inv, dy * inv, dz * inv
    h = math.hypot(ax, ay)
    if h > 1e-6:  # e1 = axis x z, normalised; e2 = axis x e1
        e1 = (ay / h, -ax / h, 0.0)
    else:
        e1 = (1.0, 0.0, 0.0)
    e2 = (ay * e1[2] - az * e1[1], az * e1[0] - ax * e1[2], ax * e1[1] - ay * e1[0])
    centre = np.array([bx + dx * k, by + dy * k, bz + dz * k])
    return centre + _RING_COS * (rho * np.array(e1)) + _RING_SIN * (rho * np.array(e2))


def _clip_half(u: np.ndarray, v: np.ndarray, axis: int, bound: float, keep_below: bool) -> tuple[np.ndarray, np.ndarray]:
    """Clip closed convex polygons (vertex coordinates u, v: (O, K)) to ``u <= bound`` (axis 0) or
    ``v <= bound`` (axis 1), or ``>=`` if not ``keep_below``.

    Returns (O, 2K) coordinates: per edge P->Q the vertex P (or, if P is outside, the polygon's
    first crossing point), then the crossing point if the edge crosses, else that vertex again. A
    convex polygon crosses the line at most twice, so every replacement lies on the boundary
    between the two crossings: the repeated points add no area, no moment and no extent."""
    c = u if axis == 0 else v
    sign = 1.0 if keep_below else -1.0
    nxt = np.roll(np.arange(u.shape[1]), -1)
    dp = sign * (c - bound)
    dq = dp[:, nxt]
    out_p = dp > 0
    crossing = out_p != (dq > 0)
    t = np.where(crossing, dp / np.where(crossing, dp - dq, 1.0), 0.0)
    iu = u + t * (u[:, nxt] - u)
    iv = v + t * (v[:, nxt] - v)
    first = np.argmax(crossing, axis=1)[:, None]
    rows = np.arange(u.shape[0])[:, None]
    s1u = np.where(out_p, iu[rows, first], u)
    s1v = np.where(out_p, iv[rows, first], v)
    ou = np.empty((u.shape[0], 2 * u.shape[1]))
    ov = np.empty_like(ou)
    ou[:, 0::2], ov[:, 0::2] = s1u, s1v
    ou[:, 1::2] = np.where(crossing, iu, s1u)
    ov[:, 1::2] = np.where(crossing, iv, s1v)
    return ou, ov


def _shoelace(u: np.ndarray, v: np.ndarray, nxt: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area (O,) px^2 and centroid (u, v) (O,) px of closed polygons (O, K) of either orientation."""
    if nxt is None:
        nxt = np.roll(np.arange(u.shape[1]), -1)
    un, vn = u[:, nxt], v[:, nxt]
    cross = u * vn - un * v
    a2 = cross.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cu = ((u + un) * cross).sum(axis=1) / (3.0 * a2)
        cv = ((v + vn) * cross).sum(axis=1) / (3.0 * a2)
    return np.abs(a2) * 0.5, cu, cv


def _inside_convex(hu: np.ndarray, hv: np.ndarray, pu: np.ndarray, pv: np.ndarray) -> bool:
    """Whether every point (pu, pv) lies in the convex polygon (hu, hv) (either orientation,
    repeated vertices allowed: a zero-length edge admits every point)."""
    eu, ev = np.roll(hu, -1) - hu, np.roll(hv, -1) - hv
    area2 = float(np.sum(hu * np.roll(hv, -1) - np.roll(hu, -1) * hv))
    if area2 == 0.0:
        return False
    cross = eu[None, :] * (pv[:, None] - hv[None, :]) - ev[None, :] * (pu[:, None] - hu[None, :])
    return bool(np.all(cross * math.copysign(1.0, area2) >= -1e-6))


def _near_cut(cam_pts: np.ndarray, edges: np.ndarray | None) -> np.ndarray | None:
    """Camera-frame samples (N, 3) of a solid that straddles the near plane, cut there: the
    samples in front plus where the solid's edges cross the plane. None for the ball (cut only
    when it touches the lens)."""
    if edges is None:
        return None
    z = cam_pts[:, 2]
    front = cam_pts[z >= NEAR_M]
    a, b = cam_pts[edges[:, 0]], cam_pts[edges[:, 1]]
    za, zb = a[:, 2] - NEAR_M, b[:, 2] - NEAR_M
    cross = (za > 0) != (zb > 0)
    if np.any(cross):
        t = (za[cross] / (za[cross] - zb[cross]))[:, None]
        front = np.concatenate([front, a[cross] + t * (b[cross] - a[cross])])
    if not len(front):
        return None
    return front[np.arange(_N) % len(front)]  # repeats do not change a hull


def _isfinite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def reference_measure(state: WorldState, robot: str, mount: CameraMount, intr: Intrinsics, *,
            stamp: float | None = None, seq: int = 0, min_area_px: float = DEFAULT_MIN_AREA_PX) -> DetectionFrame:
    """What ``robot``'s camera sees in ``state``: one :class:`Detection` per object in view.

    ``robot`` must be in ``state.robots``; its own body is not seen. ``stamp`` defaults to
    ``state.time`` (s). Objects behind the camera, out of the image, smaller than
    ``min_area_px`` px or wholly hidden behind a nearer object are not reported; an object at a
    non-finite position is not reported either."""
    f = state.field
    pose = state.robots[robot]
    stamp = state.time if stamp is None else stamp
    if not _isfinite(pose.x, pose.y, pose.heading):
        return DetectionFrame(float(stamp), int(seq), intr.width, intr.height, ())
    eye, rot = camera_pose_in_field(pose.x, pose.y, pose.heading, mount)
    # --- every object's samples (O, N, 3), field frame
    names: list[str] = []
    blocks: list[np.ndarray] = []
    edges: list[np.ndarray | None] = []
    refs: list[tuple[float, float, float]] = []
    bx, by = state.ball
    if _isfinite(bx, by, state.ball_z):
        ring = _ball_outline(bx, by, state.ball_z, f.ball_radius, eye)
        if ring is not None:
            names.append(BALL), blocks.append(ring[None]), edges.append(None), refs.append((bx, by, state.ball_z))
    goals, goal_centres = _goal_samples(f)
    names += [YELLOW_GOAL, BLUE_GOAL]
    blocks.append(goals), edges.extend((_BOX_EDGES, _BOX_EDGES)), refs.extend(map(tuple, goal_centres))
    cyl = [(n, x, y, f.teammate_radius, f.teammate_height) for n, (x, y) in state.teammates.items() if _isfinite(x, y)]
    cyl += [(n, q.x, q.y, f.robot_radius, f.robot_height) for n, q in state.robots.items()
            if n != robot and _isfinite(q.x, q.y)]
    if cyl:
        par = np.array([c[1:] for c in cyl])  # (C, 4): x, y, r, h
        scale = np.stack([par[:, 2], par[:, 2], par[:, 3]], axis=1)[:, None, :]
        shift = np.stack([par[:, 0], par[:, 1], np.zeros(len(cyl))], axis=1)[:, None, :]
        blocks.append(_CYL_UNIT[None] * scale + shift)
        for n, x, y, _r, h in cyl:
            names.append(n), edges.append(_CYL_EDGES), refs.append((x, y, h / 2.0))
    pts = np.concatenate(blocks) if len(blocks) > 1 else blocks[0]
    # --- camera frame, near-plane cut, projection
    cam = (pts - eye) @ rot.T
    zmin = cam[..., 2].min(axis=1)
    usable = zmin >= NEAR_M
    cut = np.zeros(len(names), dtype=bool)
    for i in np.flatnonzero(~usable & (cam[..., 2].max(axis=1) >= NEAR_M)):
        fixed = _near_cut(cam[i], edges[i])
        if fixed is not None:
            cam[i], cut[i], usable[i] = fixed, True, True
    inv_z = 1.0 / np.where(usable[:, None], cam[..., 2], 1.0)
    uv = cam[..., :2] * inv_z[..., None]
    uv *= (intr.fx, intr.fy)
    uv += (intr.cx, intr.cy)
    # --- convex hull: the extreme sample in each direction, in angular order
    idx = np.argmax(uv @ _DIRS, axis=1)  # (O, M)
    rows = np.arange(len(names))[:, None]
    hu, hv = uv[rows, idx, 0], uv[rows, idx, 1]
    umin, umax, vmin, vmax = hu.min(axis=1), hu.max(axis=1), hv.min(axis=1), hv.max(axis=1)
    lo_u, hi_u, lo_v, hi_v = -0.5, intr.width - 0.5, -0.5, intr.height - 0.5
    inside = (umin >= lo_u) & (umax <= hi_u) & (vmin >= lo_v) & (vmax <= hi_v)
    area, cu, cv = _shoelace(hu, hv, _NEXT_M)
    polys = {}
    border = np.flatnonzero(~inside & usable & (umax > lo_u) & (umin < hi_u) & (vmax > lo_v) & (vmin < hi_v))
    if border.size:  # only silhouettes cut by the border need clipping, only at the sides they cross
        pu, pv = hu[border], hv[border]
        for axis, bound, below in ((0, lo_u, False), (0, hi_u, True), (1, lo_v, False), (1, hi_v, True)):
            c = pu if axis == 0 else pv
            if np.any(c > bound) if below else np.any(c < bound):
                pu, pv = _clip_half(pu, pv, axis, bound, below)
        area[border], cu[border], cv[border] = _shoelace(pu, pv)
        umin[border], umax[border], vmin[border], vmax[border] = pu.min(axis=1), pu.max(axis=1), pv.min(axis=1), pv.max(axis=1)
        for k, i in enumerate(border):
            polys[int(i)] = (pu[k], pv[k])
    in_view = inside.copy()
    in_view[border] = True
    seen = usable & in_view & (area >= min_area_px)
    left, right, top, bottom = np.ceil(umin), np.floor(umax), np.ceil(vmin), np.floor(vmax)
    seen &= (right >= left) & (bottom >= top) & np.isfinite(area)
    # --- occlusion, nearest first
    ex, ey, ez = (float(c) for c in eye)
    order = sorted(range(len(names)), key=lambda i: (refs[i][0] - ex) ** 2 + (refs[i][1] - ey) ** 2 + (refs[i][2] - ez) ** 2)
    seen_l, inside_l, cut_l = seen.tolist(), inside.tolist(), cut.tolist()
    box = np.stack([umin, umax, vmin, vmax, left, right, top, bottom, area, cu, cv], axis=1).tolist()
    kept: list[int] = []
    out: list[tuple[int, Detection]] = []
    for i in order:
        if not seen_l[i]:
            continue
        vis = Visibility.FULL if (inside_l[i] and not cut_l[i]) else Visibility.PARTIAL
        hidden = False
        bi = box[i]
        for j in kept:
            bj = box[j]
            if bi[1] < bj[0] or bi[0] > bj[1] or bi[3] < bj[2] or bi[2] > bj[3]:
                continue  # bboxes apart
            vis = Visibility.PARTIAL
            if bi[0] >= bj[0] and bi[1] <= bj[1] and bi[2] >= bj[2] and bi[3] <= bj[3]:
                pu, pv = polys.get(i, (hu[i], hv[i]))
                if _inside_convex(hu[j], hv[j], pu, pv):
                    hidden = True
                    break
        if hidden:
            continue
        kept.append(i)
        l, r, t, b = int(bi[4]), int(bi[5]), int(bi[6]), int(bi[7])
        out.append((i, Detection(names[i], bi[9], bi[10], float(b), (l, t, r - l + 1, b - t + 1), bi[8], vis)))
    out.sort(key=lambda d: d[0])  # stable order: ball, goals, teammates, robots
    return DetectionFrame(float(stamp), int(seq), intr.width, intr.height, tuple(d for _, d in out))

