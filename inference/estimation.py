"""The PROPOSED state estimation (paper section 3.1, Figs. 14 and 15): what does the performer see?

From nothing but the observer's own image tracks (:class:`robot.observation.TrackFrame`) this
estimates the :class:`inference.view.SelfView` the performer has, so the observer can evaluate the
performer's state with its own value functions. No floor homography, no world model, no field
positions:

- **Rough distance performer -> object** (Fig. 14): the difference of the two objects' rough
  floor points in the observer's own frame, each ranged by its apparent size (see Ranging below).
  It distorts (a far goal seen obliquely is ranged short) but it keeps the order of distances:
  moving toward an object shrinks its estimated distance.
- **Image row y in the performer's camera**: the estimated distance through the OBSERVER'S OWN
  camera model (:func:`robot.camera_model.floor_row`): the observer assumes the performer sees
  like itself. A row below the image means the object is at the performer's feet: clipped to the
  last row and marked PARTIAL.
- **Angle between objects around the performer** (Fig. 15): the directions performer -> object in
  the same local frame; their difference is the module's theta, independent of any heading.
- **In view or not**: needs a rough heading of the performer, which cannot be seen (it is
  round). The rule presumes nothing about what the performer does: its heading is the direction
  it TRAVELS over the ground, its floor point low-passed over ``motion_tau_s`` and differenced,
  the velocity smoothed over ``heading_tau_s``, with the observer's own motion taken out (every
  kept quantity is moved by the observer's displacement, :meth:`PerformerViewEstimator.advance`,
  from the observer's odometry); held while the performer is (nearly) still; UNKNOWN until it
  has moved, and then the estimate gives no evidence at all. An object is in view when its
  azimuth is within half the (observer's own) horizontal field of view; out of view it keeps
  the side it is on, as in Fig. 13. Every assumption is listed in ``docs/method.md``.

Ranging: every object is ranged by its own apparent size (:func:`apparent_range`), the way the
performer is: a body of known diameter D that appears w px wide is about ``fx * D / w`` away
(the ball: its larger image extent, a sphere's visible diameter; a goal: its known mouth height
through its image height, or its width), along the bearing of its image column
(:func:`observer_point`: a floor point in the observer's own frame, which is also what the
observer's memory keeps, :mod:`inference.memory`). Performer -> object is the difference of those
two rough points, low-passed over ``offset_tau_s``. No floor model and no calibration: the same
pinhole rule for every object, the observer's own focal length, the objects' known sizes. (The
one-scale rule at the performer, :func:`local_scale` / :func:`offset_from_performer`, is not used
by the estimate.)

Every quantity is rough; what matters is that it moves the right way when the performer approaches
or turns to an object, which is what V's temporal difference needs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from inference.view import ObjectView, SelfView, azimuth_of_column
from robot.camera_model import CameraMount, Intrinsics, floor_centre_of, floor_row, width_on_floor
from robot.field import BALL, BLUE_GOAL, PERFORMER, TEAMMATE1, TEAMMATE2, YELLOW_GOAL, FieldSpec
from robot.observation import Track, TrackFrame, TrackStatus, Visibility

#: The objects whose view from the performer is estimated.
SEEN_OBJECTS = (BALL, YELLOW_GOAL, BLUE_GOAL, TEAMMATE1, TEAMMATE2)
#: Objects that stand still: their offsets from the performer give its motion.
LANDMARKS = (YELLOW_GOAL, BLUE_GOAL, TEAMMATE1, TEAMMATE2)
_USABLE = (TrackStatus.CONFIRMED, TrackStatus.COASTING)
#: A box this close (px) to a side of the image may be cut by it.
_EDGE_PX = 1.5
#: The most a goal's width-based range may exceed its height-based one (ratio). Measured ratio
#: unhidden: ~1.07 (the box's top and side add height); more means a narrowed (hidden) mouth.
_GOAL_WIDTH_TRUST = 1.15


def wrap(a: float) -> float:
    """Angle wrapped into (-pi, pi] (rad); an angle already there is returned as it is."""
    if -math.pi < a <= math.pi:
        return a
    return math.atan2(math.sin(a), math.cos(a))


@dataclass(frozen=True)
class LocalScale:
    """The local image-to-metre scale at the performer: ``m_per_col`` (m/px across the image),
    ``m_per_row`` (m/px along the floor away from the observer), ``distance`` (m, observer to
    performer, from its apparent size)."""

    m_per_col: float
    m_per_row: float
    distance: float


def local_scale(performer_width_px: float, body_diameter: float, mount: CameraMount, intr: Intrinsics) -> LocalScale:
    """The rough scale at the performer from its apparent width (px) and known diameter (m)."""
    w = max(performer_width_px, 2.0)
    d = max(intr.fx * body_diameter / w, 0.05)
    s = body_diameter / w
    h = max(mount.height, 1e-3)
    k = (d * d + h * h) / (h * d)
    return LocalScale(s, s * k, d)


def offset_from_performer(perf: Track, obj: Track, scale: LocalScale, body_radius: float,
                          object_radius: float = 0.0) -> tuple[float, float]:
    """Rough floor offset performer centre -> object centre in the LOCAL frame (m): (lateral,
    +right in the observer's image; depth, + away from the observer).

    A lowest image row is a body's near contact point as the observer sees it; the centre lies
    one radius further away (the performer's body radius, the object's ``object_radius``: 0 for a
    goal, whose mouth is what faces the field)."""
    lateral = (obj.u - perf.u) * scale.m_per_col
    depth = (perf.bottom - obj.bottom) * scale.m_per_row - body_radius + object_radius
    return lateral, depth


def apparent_range(t: Track, name: str, field: FieldSpec, intr: Intrinsics, hidden: bool = False) -> float:
    """Rough distance (m) observer camera -> object centre from the object's apparent size:
    ``fx * D / w`` for a body of known diameter D (the ball: its larger image extent, since a
    sphere partly hidden behind something keeps its diameter in the other direction; a robot or
    a teammate: its width). A goal is ranged by the larger of ``fy * H / h`` (its known mouth
    height H) and ``fx * W / w`` (its known mouth width W): seen obliquely the box's top and side
    add image height (measured: a goal 5.8 m away ranged at 0.87 of it by height, 0.93 by width,
    the performer's own width-ranging 0.95; ``benchmarks/bench_estimation.py``) while foreshortening
    only narrows the mouth, so the larger range is the nearer to the truth. A goal cut off by a
    side of the image has lost width but not height: height only. A goal partly hidden behind
    the performer may have lost width too, so the width's range is trusted only up to
    ``_GOAL_WIDTH_TRUST`` times the height's. A goal whose lower edge a nearer body hides
    (``hidden``, :func:`bottom_hidden`) has lost height, so its height's range is too far; its
    width's range is too far as well when a side of the image (or the body) cut it, and too near
    when it is seen obliquely (the box's side adds width): both bound it from above, and the
    nearer of the two is taken (measured, rendered, a goal 3.2 m away behind a teammate and cut
    by the image side: 4.4 m by its height, 2.8-13 m by its width as it came into view)."""
    if name in (YELLOW_GOAL, BLUE_GOAL):
        by_height = intr.fy * field.goal_height / max(t.height, 2.0)
        by_width = intr.fx * field.goal_width / max(t.width, 2.0)
        if hidden:
            return min(by_width, by_height)
        if cut_by_side(t, intr):
            return by_height
        return max(by_height, min(by_width, _GOAL_WIDTH_TRUST * by_height))
    if name == BALL:
        return intr.fx * 2.0 * field.ball_radius / max(t.width, t.height, 2.0)
    radius = field.teammate_radius if name in (TEAMMATE1, TEAMMATE2) else field.robot_radius
    return intr.fx * 2.0 * radius / max(t.width, 2.0)


def _sides_reached(t: Track, intr: Intrinsics) -> tuple[bool, bool]:
    """Whether ``t``'s image box reaches the left and the right side of the image (within
    ``_EDGE_PX``)."""
    return t.u - t.width / 2.0 <= _EDGE_PX, t.u + t.width / 2.0 >= intr.width - 1 - _EDGE_PX


def cut_by_side(t: Track, intr: Intrinsics) -> bool:
    """Whether ``t``'s image box reaches a left or right side of the image (it may be cut)."""
    return any(_sides_reached(t, intr))


def bottom_hidden(t: Track, others, edge_px: float = 2.0) -> bool:
    """Whether a NEARER body hides the whole lower edge of ``t``'s image box (a goal behind a
    teammate that stands between it and the observer): one of ``others`` (the frame's tracks,
    :data:`OCCLUDERS`, as fresh as ``t``) spans every column of ``t``'s box (within ``edge_px``),
    its top row is at or above ``t``'s lowest row (within ``edge_px``) and its own lowest row is
    below it (it stands nearer on the floor). Only then is no column of ``t`` showing its true
    lowest row; a body in front of part of the box leaves the rest to bound it."""
    left, right = t.u - t.width / 2.0, t.u + t.width / 2.0
    for o in others:
        if (o is t or o.name not in OCCLUDERS or o.status not in _USABLE
                or o.since_seen_s > t.since_seen_s + 1e-9):
            continue
        ol, orr = o.u - o.width / 2.0, o.u + o.width / 2.0
        if ol <= left + edge_px and orr >= right - edge_px and o.bottom - o.height <= t.bottom + edge_px \
                and o.bottom > t.bottom + edge_px:
            return True
    return False


def _unhidden_column(goal: Track, perf: Track) -> float:
    """The image column (px) of a goal's mouth centre when the performer may hide part of it: a
    goal box that overlaps the performer's columns has lost the part behind the performer, and
    its visible centre is thrown away from the performer (measured: a goal just behind a
    shooting performer read as out of the performer's view, the shot's V falling to its floor
    in the last frames). The mouth is then taken to span the union of both boxes' columns."""
    gl, gr = goal.u - goal.width / 2.0, goal.u + goal.width / 2.0
    pl, pr = perf.u - perf.width / 2.0, perf.u + perf.width / 2.0
    if gr < pl or gl > pr:
        return goal.u
    return (min(gl, pl) + max(gr, pr)) / 2.0


def sized_offset(perf: Track, obj: Track, name: str, field: FieldSpec, intr: Intrinsics) -> tuple[float, float]:
    """Rough floor offset performer centre -> object centre (m; lateral + right in the
    observer's image, depth + away from the observer), each ranged by its apparent size
    (:func:`apparent_range`) along the bearing of its image column."""
    def point(t: Track, n: str) -> tuple[float, float]:
        d = apparent_range(t, n, field, intr)
        b = azimuth_of_column(_unhidden_column(t, perf) if n in (YELLOW_GOAL, BLUE_GOAL) else t.u, intr)
        return -d * math.sin(b), d * math.cos(b)

    px, pz = point(perf, PERFORMER)
    ox, oz = point(obj, name)
    return ox - px, oz - pz


def direction(lateral: float, depth: float) -> float:
    """Direction of a local offset, rad counter-clockwise (+left) from 'away from the observer'."""
    return math.atan2(-lateral, depth)


def _best(tracks: list[Track]) -> Track | None:
    usable = [t for t in tracks if t.status in _USABLE]
    if not usable:
        return None
    # Most recently seen first, then the biggest: a coasting duplicate loses to a fresh track.
    return min(usable, key=lambda t: (t.since_seen_s, -t.width * t.height))


def observer_point(t: Track, name: str, field: FieldSpec, intr: Intrinsics, mount: CameraMount,
                   performer: Track | None = None, others=()) -> tuple[float, float]:
    """Rough floor position (m) of an object's centre in the OBSERVER's body frame (+x forward,
    +y left) from its track: ranged by its apparent size (:func:`apparent_range`; a goal whose
    lower edge one of ``others``, the frame's tracks, hides: :func:`bottom_hidden`) along the
    bearing of its image column (a goal partly hidden behind ``performer``: the column of the
    union of both boxes, :func:`_unhidden_column`), the camera ``mount.forward`` ahead of the
    centre. A teammate whose width a side of the image or a nearer body cut is ranged by its
    lowest row instead (:func:`hidden_body_point`)."""
    # The pinhole makes fx * D / w the depth along the optical axis, and an object off the image
    # centre is then thrown inward by cos(bearing) when read as a range along its bearing; the
    # depth reading was measured worse on the geometric Table 2 (seeds 0-19: 85/95/95/100 % vs
    # 95/95/100/100 % for the range along the bearing), so the range is kept along the bearing.
    if name in (TEAMMATE1, TEAMMATE2) and t.bottom < intr.height - 1 - _EDGE_PX:
        # A teammate cut by a side of the image, or partly behind a nearer body, has lost width:
        # by its width a sliver 10 px wide of one 3 m away read 11 m (rendered), and the memory
        # kept that point while it was out of view. Its lowest row still stands on the floor.
        side = side_cut(t, intr) or hidden_side(t, others)
        if side:
            q = hidden_body_point(t, side, field.teammate_radius, intr, mount)
            if q is not None:
                return q
    hidden = name in (YELLOW_GOAL, BLUE_GOAL) and bottom_hidden(t, others)
    z = apparent_range(t, name, field, intr, hidden)
    u = _unhidden_column(t, performer) if (performer is not None and name in (YELLOW_GOAL, BLUE_GOAL)) else t.u
    b = azimuth_of_column(u, intr)
    return mount.forward + z * math.cos(b), z * math.sin(b)


#: Objects that may stand in front of a performer and hide part of it (not the goals: a
#: performer stands in front of a goal, not behind one).
OCCLUDERS = (BALL, TEAMMATE1, TEAMMATE2, PERFORMER)


#: A performer's box narrower than this share of a whole body's width on its lowest row was cut
#: by what hides it. A whole robot measures 1.03-1.12 of that width in the rendered camera
#: (``tests/test_crowd.py``); the geometric camera keeps a hidden body's whole box.
CUT_WIDTH = 0.9
#: A performer's box narrower than this share of a whole body on its lowest row is a sliver of
#: it, whether or not the observer tracks what hides it (a frame may have lost the occluder's
#: box, or the occluder is not tracked): ranged by its row too. Ranged by its width, a sliver
#: 4 px wide of a robot 2.3 m away behind a teammate read 30 m. Whole robots measure 0.72 of the
#: width and more in the rendered camera (``tests/test_crowd.py``); with no occluder in sight
#: the row is trusted only for a box far too narrow to be a body (a camera pitch off by a few
#: degrees moves the row's range, never the width's).
SLIVER_WIDTH = 0.3


def hidden_side(body: Track, others) -> int:
    """Which side of ``body``'s image box (a performer's, a teammate's) a NEARER object hides (its
    box meets the body's, within 2 px, on overlapping rows, and its lowest row is at least as
    low: it stands nearer on the floor): +1 the right, -1 the left, 0 none. ``others``: the
    frame's other tracks; one counts when its box is as fresh as the body's (seen since; in a
    dropped frame every track coasts, and the boxes still say who hides whom)."""
    left, right = body.u - body.width / 2.0, body.u + body.width / 2.0
    top, bottom = body.bottom - body.height, body.bottom
    for o in others:
        if (o is body or o.name not in OCCLUDERS or o.status not in _USABLE
                or o.since_seen_s > body.since_seen_s + 1e-9):
            continue
        ol, orr = o.u - o.width / 2.0, o.u + o.width / 2.0
        if ol > right + 2.0 or orr < left - 2.0 or o.bottom - o.height > bottom or o.bottom < top:
            continue
        if o.bottom + 0.5 < body.bottom:
            continue  # farther: the body hides it, not the other way round
        return 1 if o.u > body.u else -1
    return 0


def hidden_body_point(t: Track, side: int, radius: float, intr: Intrinsics, mount: CameraMount,
                      cut: float = CUT_WIDTH) -> tuple[float, float] | None:
    """Floor position (m, observer frame) of an upright cylinder of ``radius`` m (a performer, a
    teammate) whose image box lost width on ``side`` (+1 right, -1 left of its box; 0 not known):
    a nearer object hides it there, or a side of the image cuts it. Only when the box is
    narrower than ``cut`` (:data:`CUT_WIDTH`) of a whole body standing on its lowest row: it is
    then ranged by that row on the floor (the camera's mount; the radius behind the near
    contact), and its column is that of a whole body's width from its edge that is not hidden
    (side 0: its box's centre). None when the width is not cut (a box that still spans the body:
    its width ranges it better) or the row is at or above the horizon."""
    c = floor_centre_of(t.u, t.bottom, radius, mount, intr)
    if c is None:
        return None
    w = width_on_floor(c[0], c[1], radius, mount, intr)
    if w is None or t.width >= cut * w:
        return None
    if side == 0:
        u = t.u
    else:
        u = (t.u - t.width / 2.0 + w / 2.0) if side > 0 else (t.u + t.width / 2.0 - w / 2.0)
    r = math.hypot(c[0] - mount.forward, c[1])
    b = azimuth_of_column(u, intr)
    return mount.forward + r * math.cos(b), r * math.sin(b)


def side_cut(t: Track, intr: Intrinsics) -> int:
    """Which side of the image cuts ``t``'s box: +1 the right, -1 the left, 0 neither (a box as
    wide as the image counts as neither: no edge of the body is seen)."""
    left, right = _sides_reached(t, intr)
    return 0 if left == right else (1 if right else -1)


def point_direction(dx: float, dy: float) -> float:
    """Direction (rad, counter-clockwise from the observer's forward axis) of an offset in the
    observer's body frame."""
    return math.atan2(dy, dx)


_TWO_PI = 2.0 * math.pi
_GOALS = (YELLOW_GOAL, BLUE_GOAL)


class _Mouth(NamedTuple):
    """A goal's mouth as the performer sees it (:meth:`PerformerViewEstimator._mouth`), in the
    observer's frame: the segment from the performer's offset (``dx``, ``dy``) m to the mouth's
    centre, ``half_width`` m either side along the unit vector (``ux``, ``uy``); of its 9
    points (:meth:`points`), ``mid`` the middle's direction, ``span`` the largest angle of a
    point from it (rad), ``near`` the nearest point's distance (m), ``low`` / ``high`` the
    smallest and largest direction (rad). Made per goal per frame (a named tuple)."""

    dx: float
    dy: float
    ux: float
    uy: float
    half_width: float
    mid: float
    span: float
    near: float
    low: float
    high: float

    def points(self) -> list[tuple[float, float]]:
        """The 9 points (:func:`mouth_point`), k = -4 .. 4."""
        return [mouth_point(self.dx, self.dy, self.ux, self.uy, self.half_width, k) for k in range(-4, 5)]


def mouth_point(dx: float, dy: float, ux: float, uy: float, half_width: float, k: int) -> tuple[float, float]:
    """Point ``k`` (-4 .. 4, 0 the middle) of a goal's mouth whose centre is at (``dx``, ``dy``) m
    from the performer, ``half_width`` m either side along the unit (``ux``, ``uy``): (distance
    m, direction rad) from the performer."""
    s = half_width * k / 4.0
    ox, oy = dx + s * ux, dy + s * uy
    return math.hypot(ox, oy), math.atan2(oy, ox)


#: How the performer's heading is taken (see :class:`PerformerViewEstimator`).
HEADING_MODES = ("module", "travel")
#: Default of PerformerViewEstimator.offset_tau_s (s).
OFFSET_TAU_S = 0.3


class PerformerViewEstimator:
    """Estimates one performer's :class:`SelfView` frame by frame from floor points in the
    observer's own body frame (it keeps the performer's motion and rough heading).

    The heading (see ``docs/method.md``): the direction the performer TRAVELS over the ground,
    its position low-passed over ``motion_tau_s`` and differenced, the velocity smoothed over
    ``heading_tau_s``; the observer's own motion is taken out first (every kept quantity is moved
    by the observer's displacement, :meth:`advance`), so only the performer's own motion is left.
    Below ``min_speed`` (m/s) the heading is held. Before the performer has moved at all the
    heading is unknown and the estimate says so: :attr:`heading` None and an empty
    :attr:`last_observed` (no module gets evidence from it). No rule about what the performer
    does or looks at.

    ``mount``, ``intr``: the OBSERVER's own camera (assumed to be the performer's too)."""

    def __init__(self, mount: CameraMount | None = None, intr: Intrinsics | None = None,
                 field: FieldSpec | None = None, heading_tau_s: float = 0.3, min_speed: float = 0.06,
                 deadband_px: float = 6.0, deadband_rad: float = 0.06, view_margin_rad: float = 0.3,
                 motion_tau_s: float = 0.8, offset_tau_s: float = OFFSET_TAU_S, goal_extent: bool = True,
                 heading_mode: str = "travel"):
        if heading_mode not in HEADING_MODES:
            raise ValueError(f"heading_mode must be one of {HEADING_MODES}, got {heading_mode!r}")
        #: "travel": one view, the performer facing the way it travels; "module": every module
        #: read with the heading that shows it its own objects (:meth:`view_for`).
        self.heading_mode = heading_mode
        #: Build the one view by travel (:attr:`last_view`) in "module" mode too (diagnostics: the
        #: fidelity probe compares it with the performer's true view); "travel" always does.
        self.travel_view = heading_mode == "travel"
        #: Hysteresis on "in the performer's view" (rad): an object that was in view leaves it
        #: only beyond half the field of view plus this margin (and is then held at the border).
        #: The estimated azimuth is rough (the heading is an estimate, a far object's rough range
        #: throws its direction off by tenths of a radian), and a false "out of view" is the
        #: largest single fall a module's V can show (a shot's V drops from ~0.5 to ~0.1).
        self.view_margin_rad = view_margin_rad
        self._in_view: set[str] = set()
        self.deadband_px, self.deadband_rad = deadband_px, deadband_rad
        #: Objects the estimate of the last frame says something about (seen or remembered by
        #: the observer, and the performer's heading known): for the others, unknown.
        self.last_observed: frozenset[str] = frozenset()
        #: The last estimated view (diagnostics read it; None before the first estimate).
        self.last_view: SelfView | None = None
        self._held: dict[str, tuple[float, float]] = {}
        self.mount = mount or CameraMount()
        self.intr = intr or Intrinsics()
        self.field = field or FieldSpec()
        f = self.field
        # Known sizes of the objects (the observer's own world knowledge, no positions).
        self.object_radius = {BALL: f.ball_radius, TEAMMATE1: f.teammate_radius, TEAMMATE2: f.teammate_radius,
                              YELLOW_GOAL: 0.0, BLUE_GOAL: 0.0}
        self.hfov = 2.0 * math.atan2(self.intr.width / 2.0, self.intr.fx)
        #: A goal's mouth is seen as a segment (:meth:`_goal_in_view`); False: as its centre point.
        self.goal_extent = bool(goal_extent)
        self.heading_tau_s = heading_tau_s
        self.min_speed = min_speed
        #: Low-pass (s) on the performer's position BEFORE its motion is taken from its change:
        #: the position carries the range noise of the performer's apparent width (centimetres a
        #: frame, as much as a push moves in a frame).
        self.motion_tau_s = motion_tau_s
        #: Low-pass (s) on every offset performer -> object: the difference of two rough points
        #: (a ball at the performer's feet is a few cm from it, its direction swings by tenths
        #: of a radian from frame to frame). 0 = raw offsets.
        self.offset_tau_s = offset_tau_s
        #: Rough heading, rad counter-clockwise from the observer's forward axis; None = unknown.
        self.heading: float | None = None
        self.reset()

    def reset(self) -> None:
        self.heading = None
        self._vel = (0.0, 0.0)
        self._pos: tuple[float, float] | None = None
        self._stamp: float | None = None
        self._prev_side: dict[str, int] = {}
        self._in_view = set()
        self._held = {}
        self._off: dict[str, tuple[float, float]] = {}
        self._dt: float | None = None
        self._points: dict[str, tuple[float, float]] = {}
        self._p: tuple[float, float] = (0.0, 0.0)
        self._stamp_view = 0.0
        self._module_views: dict[tuple[str, ...], SelfView] = {}
        self._mouths: dict[str, tuple] = {}
        self._geo: dict[str, tuple] = {}
        self.last_observed = frozenset()

    @property
    def position(self) -> tuple[float, float] | None:
        """The performer's low-passed floor position (m, observer frame); None before the first
        estimate."""
        return self._pos

    @property
    def velocity(self) -> tuple[float, float] | None:
        """The performer's velocity over the ground (m/s, observer frame; the observer's own
        motion taken out), smoothed as the heading is, as of its last estimate; None before its
        second estimate."""
        return self._vel if self._stamp is not None and self._dt is not None else None

    def advance(self, d) -> None:
        """The observer moved by ``d`` (:class:`inference.memory.Displacement`) since the last
        call: the kept position, velocity and heading are re-expressed in its new frame."""
        from inference.memory import ZERO, move_point

        if d is ZERO:
            return
        c, s = math.cos(d.dth), math.sin(d.dth)
        if self._pos is not None:
            self._pos = move_point(self._pos, d)
        vx, vy = self._vel
        self._vel = (c * vx + s * vy, -s * vx + c * vy)
        if self.heading is not None:
            self.heading = wrap(self.heading - d.dth)
        self._off = {n: (c * x + s * y, -s * x + c * y) for n, (x, y) in self._off.items()}

    def points_from_frame(self, frame: TrackFrame, performer: Track) -> dict[str, tuple[float, float]]:
        """Floor points (observer frame, m) of every object the observer tracks in ``frame`` (no
        memory): what :meth:`estimate` uses when it is given no points."""
        out = {}
        for name in SEEN_OBJECTS:
            t = _best(frame.of(name))
            if t is not None:
                out[name] = observer_point(t, name, self.field, self.intr, self.mount, performer, frame.tracks)
        return out

    def estimate(self, frame: TrackFrame, performer: Track,
                 points: dict[str, tuple[float, float]] | None = None,
                 performer_point: tuple[float, float] | None = None) -> SelfView:
        """The performer's estimated view at ``frame.stamp``. ``points``: the objects' floor
        points in the observer's frame (m; seen or remembered), default those of ``frame``'s
        tracks; ``performer_point``: the performer's own (default: from its track)."""
        if points is None:
            points = self.points_from_frame(frame, performer)
        p = performer_point or observer_point(performer, PERFORMER, self.field, self.intr, self.mount)
        self._update_motion(frame.stamp, p)
        heading = self.heading
        half = self.hfov / 2.0
        objects: dict[str, ObjectView] = {}
        dt = self._dt
        for name in list(self._off):
            if name not in points:
                del self._off[name]
        for name, (ox, oy) in points.items():
            dx, dy = ox - p[0], oy - p[1]
            prev = self._off.get(name)
            if prev is not None and self.offset_tau_s > 0.0 and dt is not None and 0.0 < dt < 0.5:
                a = min(1.0, dt / self.offset_tau_s)
                dx, dy = prev[0] + a * (dx - prev[0]), prev[1] + a * (dy - prev[1])
            self._off[name] = (dx, dy)
        self._points, self._p, self._stamp_view = points, p, frame.stamp
        self._module_views = {}
        self._geo = {}
        if self.heading_mode == "module":
            self.last_observed = frozenset(points)
        if heading is None:
            if self.heading_mode != "module":
                self.last_observed = frozenset()
            self.last_view = SelfView({}, frame.stamp, self.intr.height, self.hfov)
            return self.last_view
        if self.heading_mode == "module" and not self.travel_view:
            # Nothing reads the one view by travel: every module has its own (view_for).
            self.last_view = None
            return SelfView({}, frame.stamp, self.intr.height, self.hfov)
        if self.heading_mode != "module":
            self.last_observed = frozenset(points)
        for name in list(self._held):
            if name not in points:
                del self._held[name]
        for name in points:
            dx, dy = self._off[name]
            limit = half + (self.view_margin_rad if name in self._in_view else 0.0)
            if name in (YELLOW_GOAL, BLUE_GOAL) and self.goal_extent:
                dist, az = self._goal_in_view(name, dx, dy, points, p, heading, limit)
            else:
                # The performer sees the object's near side: centre distance less its radius.
                dist = math.hypot(dx, dy) - self.object_radius.get(name, 0.0)
                az = wrap(point_direction(dx, dy) - heading)
            if abs(az) > limit:
                side = 1 if az > 0 else -1
                self._prev_side[name] = side
                self._in_view.discard(name)
                objects[name] = ObjectView(side=side)
                continue
            self._in_view.add(name)
            az = max(-half, min(half, az))
            y = floor_row(max(dist, 1e-3), self.mount, self.intr)
            vis = Visibility.FULL
            if not math.isfinite(y) or y > self.intr.height - 1:
                y, vis = float(self.intr.height - 1), Visibility.PARTIAL
            self._prev_side[name] = 1 if az > 0 else -1
            y, az = self._deadband(name, float(y), az)
            objects[name] = ObjectView(y=y, azimuth=az, visibility=vis, side=0)
        self._in_view &= set(points)
        for name, side in self._prev_side.items():
            # An object the observer neither sees nor remembers: the performer's view of it is
            # unknown; keep the side it was last on (out of view for the modules).
            objects.setdefault(name, ObjectView(side=side))
        self.last_view = SelfView(objects, frame.stamp, self.intr.height, self.hfov)
        return self.last_view

    def view_from_offsets(self, objects: tuple[str, ...], offsets: dict[str, tuple[float, float]],
                          points: dict[str, tuple[float, float]], p: tuple[float, float], stamp: float = 0.0) -> SelfView:
        """:meth:`view_for` at given geometry: ``offsets`` performer -> object (m), ``points``
        the objects and ``p`` the performer in the same frame (any frame: only differences and
        angles between them count). For a scratch estimator (it replaces the last estimate's
        geometry)."""
        self._off, self._points, self._p, self._stamp_view = offsets, points, p, stamp
        self._module_views, self._geo = {}, {}
        return self.view_for(objects)

    def view_for(self, objects: tuple[str, ...]) -> SelfView:
        """The performer's view as a module looking at ``objects`` would have it (heading mode
        "module"): the heading that puts the module's objects in view, from the offsets of the
        last :meth:`estimate`. One object: facing it. Two: facing between them when both fit in
        the field of view, else turned toward the second as far as the first (the one the
        modules' servoed actions keep in front) stays in view: the first at the edge, the second
        in view if some of it reaches in (a goal's mouth is wide), else out on its side. The heading comes from the
        module, never from what the performer does: every module is read under its own
        hypothesis (see ``docs/method.md``). Objects the observer neither sees nor remembers are
        out of view."""
        cached = self._module_views.get(objects)
        if cached is not None:
            return cached
        half = self.hfov / 2.0
        lim = half + 1e-6
        geo, off, row_of = self._geo, self._off, self._row
        out: dict[str, ObjectView] = {}
        known = [n for n in objects if n in off]
        for name in known:
            if name not in geo:
                dx, dy = off[name]
                row = None
                if name not in _GOALS or not self.goal_extent:
                    row = row_of(math.hypot(dx, dy) - self.object_radius.get(name, 0.0))
                geo[name] = (math.atan2(dy, dx), row)
        if known:
            heading = geo[known[0]][0]
            if len(known) > 1:
                # Turned toward the second as far as the first stays in view: between them when
                # both fit, else the first at the edge (a goal's mouth may still reach in).
                gap = wrap(geo[known[1]][0] - heading)
                turn = gap / 2.0
                edge = half - 1e-3
                heading = wrap(heading + (edge if turn > edge else -edge if turn < -edge else turn))
            for name in known:
                direction, row = geo[name]
                if row is None:
                    dx, dy = off[name]
                    dist, az = self._goal_in_view(name, dx, dy, self._points, self._p, heading, lim)
                    row = row_of(dist)
                else:
                    az = wrap(direction - heading)
                if az > lim or az < -lim:
                    out[name] = ObjectView(side=1 if az > 0 else -1)
                    continue
                out[name] = ObjectView(row[0], half if az > half else -half if az < -half else az, row[1], 0)
        view = SelfView(out, self._stamp_view, self.intr.height, self.hfov)
        self._module_views[objects] = view
        return view

    def _row(self, dist: float) -> tuple[float, Visibility]:
        """(image row px, visibility) of a floor point ``dist`` m ahead: below the image it is
        at the performer's feet, clipped to the last row and PARTIAL."""
        y = floor_row(max(dist, 1e-3), self.mount, self.intr)
        if not math.isfinite(y) or y > self.intr.height - 1:
            return float(self.intr.height - 1), Visibility.PARTIAL
        return float(y), Visibility.FULL

    def _mouth(self, name: str, dx: float, dy: float, points: dict, p: tuple[float, float]):
        """A goal's mouth (:class:`_Mouth`: 9 points, distance m and direction rad in the
        observer's frame) seen from the performer, at offset (dx, dy): across the line between
        the two goals when the observer knows both, else across the performer's line of sight.
        Cached for the frame. None: no direction to lay it across."""
        key = (name, dx, dy)
        hit = self._mouths.get(name)
        if hit is not None and hit[0] == key:
            return hit[1]
        other = BLUE_GOAL if name == YELLOW_GOAL else YELLOW_GOAL
        cx, cy = p[0] + dx, p[1] + dy
        if other in points:
            ax, ay = points[other][0] - cx, points[other][1] - cy
        else:
            ax, ay = -dx, -dy
        n = math.hypot(ax, ay)
        mouth = None
        if n >= 1e-6:
            mx, my = -ay / n, ax / n  # along the mouth
            half_w = self.field.goal_width / 2.0
            # Of the 9 points (mouth_point), only the ends, the middle and the two around the
            # foot of the perpendicular from the performer are needed here.
            a_first = mouth_point(dx, dy, mx, my, half_w, -4)[1]
            a_last = mouth_point(dx, dy, mx, my, half_w, 4)[1]
            mid = mouth_point(dx, dy, mx, my, half_w, 0)[1]
            if abs(a_last - a_first) < math.pi:
                # No direction wrapped: along a straight segment the direction turns one way, so
                # the ends are the extremes; its distance is convex along it, so the nearest of
                # the 9 points is one of the two around the perpendicular's foot.
                low, high = (a_first, a_last) if a_first < a_last else (a_last, a_first)
                span = max(high - mid, mid - low)
                k = max(-4, min(3, math.floor(-(dx * mx + dy * my) / half_w * 4.0)))
                near = min(mouth_point(dx, dy, mx, my, half_w, k)[0], mouth_point(dx, dy, mx, my, half_w, k + 1)[0])
            else:
                pts = _Mouth(dx, dy, mx, my, half_w, mid, 0.0, 0.0, 0.0, 0.0).points()
                dirs = [a for _, a in pts]
                low, high = min(dirs), max(dirs)
                span = max(abs(wrap(a - mid)) for a in dirs)
                near = min(d for d, _ in pts)
            mouth = _Mouth(dx, dy, mx, my, half_w, mid, span, near, low, high)
        self._mouths[name] = (key, mouth)
        return mouth

    def _goal_in_view(self, name: str, dx: float, dy: float, points: dict, p: tuple[float, float],
                      heading: float, limit: float) -> tuple[float, float]:
        """(distance m, azimuth rad) of a goal's mouth as the performer sees it: the mouth is a
        segment ``goal_width`` wide, not a point (:meth:`_mouth`), so a performer near a goal and
        off its centre still sees the part in front of it. Of the mouth, the part within
        ``limit`` of the heading: its nearest point's distance and its middle's azimuth; none of
        it: the centre's azimuth (out of view)."""
        mouth = self._mouth(name, dx, dy, points, p)
        if mouth is None:
            return math.hypot(dx, dy), wrap(point_direction(dx, dy) - heading)
        # Two shortcuts that give what the loop below gives (it is the costly part of a frame):
        # the whole mouth farther off the heading than ``limit`` (its middle's offset less the
        # mouth's angular half-span), or the whole mouth within it with no direction wrapped.
        c = mouth.mid - heading
        if c > math.pi:
            c -= _TWO_PI
        elif c <= -math.pi:
            c += _TWO_PI
        if abs(c) > limit + mouth.span + 1e-6 and mouth.span < math.pi - limit - 1e-6:
            return math.hypot(dx, dy), wrap(point_direction(dx, dy) - heading)
        lo, hi = mouth.low - heading, mouth.high - heading
        if -limit <= lo and hi <= limit:
            return mouth.near, (lo + hi) / 2.0
        near, lo, hi = math.inf, math.inf, -math.inf
        for d, a in mouth.points():
            az = a - heading
            if az > math.pi:
                az -= _TWO_PI
            elif az <= -math.pi:
                az += _TWO_PI
            if -limit <= az <= limit:
                near = d if d < near else near
                lo = az if az < lo else lo
                hi = az if az > hi else hi
        if near == math.inf:
            return math.hypot(dx, dy), wrap(point_direction(dx, dy) - heading)
        return near, (lo + hi) / 2.0

    def _deadband(self, name: str, y: float, az: float) -> tuple[float, float]:
        """Backlash on the estimated row (px) and azimuth (rad): a change smaller than the
        deadband keeps the held value. This is the hysteresis at bin edges: estimation jitter
        near an edge no longer flips the value state back and forth, at the price of a lag of
        one deadband."""
        held = self._held.get(name)
        if held is not None:
            hy, ha = held
            y = hy if abs(y - hy) < self.deadband_px else y
            az = ha if abs(wrap(az - ha)) < self.deadband_rad else az
        self._held[name] = (y, az)
        return y, az

    def _update_motion(self, stamp: float, p: tuple[float, float]) -> None:
        """The performer's low-passed position, its velocity over the ground and the heading
        (see the class docstring). A gap of 0.5 s or more restarts the position filter."""
        dt = None if self._stamp is None else stamp - self._stamp
        self._dt = dt
        self._stamp = stamp
        if self._pos is None or dt is None or not (0.0 <= dt < 0.5):
            self._pos = p
            return
        if dt == 0.0:
            return  # a repeated frame: no motion from it
        a = min(1.0, dt / self.motion_tau_s) if self.motion_tau_s > 0.0 else 1.0
        prev = self._pos
        self._pos = (prev[0] + a * (p[0] - prev[0]), prev[1] + a * (p[1] - prev[1]))
        vx, vy = (self._pos[0] - prev[0]) / dt, (self._pos[1] - prev[1]) / dt
        b = min(1.0, dt / self.heading_tau_s)
        self._vel = (self._vel[0] + b * (vx - self._vel[0]), self._vel[1] + b * (vy - self._vel[1]))
        if math.hypot(*self._vel) >= self.min_speed:
            self.heading = point_direction(*self._vel)
