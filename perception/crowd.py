"""Robots of one colour that stand side by side make one blob: cut it by their known size.

Several performers wear one colour, and two of them next to each other in the image are one
connected blob: one detection, one track, a range from its width half the true one, and the
other robot gone. A robot's size is known (a cylinder of ``radius`` m on the floor) and so is
the camera's mount, so a blob's lowest row says how wide one robot standing there looks: the
ray through that row meets the floor at the robot's near contact point, its centre lies
``radius`` further along the ray, and a cylinder at camera depth Z spans ``2 radius fx / Z`` px
(:meth:`RobotSize.expected_width_px`). A blob at least :data:`SPLIT_RATIO` times that wide is
``round(width / expected)`` robots (at most what the class allows), cut where each side best
looks like one robot at its own lowest row (:func:`cut_columns`).

The other way round, a nearer object in front of a robot's middle (a ball before its feet)
cuts its colour into two pieces, one each side: two pieces of one class whose gap a nearer
object covers and whose union is narrower than :data:`SPLIT_RATIO` robots are one robot
(:func:`split_by_nearer`, :func:`one_robot_wide`).

What it cannot do: see a robot mostly hidden behind a nearer one (the blob is not much wider
than the nearer one; nor does an eye see it), or cut three or more exactly (equal columns).
The detector never cuts a blob that touches the image border: it may continue outside. Rows and
columns are px of the image the intrinsics describe; lengths are m.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.camera_model import CameraMount, Intrinsics, floor_centre_of, width_on_floor

#: A blob this many times one robot's expected width (or more) holds several robots. One robot
#: alone measured at most 1.12 of its expectation in the rendered camera from 0.7 m to 6 m, on
#: and off the optical axis (``tests/test_crowd.py``), 1.34 at the edge of the view 5 m away
#: and 2.5 m aside; less when partly hidden. Two side by side measure about 2.
SPLIT_RATIO = 1.6


@dataclass(frozen=True)
class RobotSize:
    """How a robot of ``radius`` m looks to a camera on ``mount`` with pinhole ``intr``."""

    mount: CameraMount
    intr: Intrinsics
    radius: float

    def expected_width_px(self, u: float, bottom: float) -> float | None:
        """The image width (px) of one robot whose lowest row is ``bottom`` at column ``u``;
        None when that row looks at or above the horizon (no floor point: no size)."""
        c = floor_centre_of(u, bottom, self.radius, self.mount, self.intr)
        return None if c is None else width_on_floor(c[0], c[1], self.radius, self.mount, self.intr)


def robots_wide(size: RobotSize, left: int, top: int, width: int, height: int) -> float | None:
    """How many robots standing on its lowest row a bounding box (px) is wide; None when that
    row looks at or above the horizon."""
    expected = size.expected_width_px(left + (width - 1) / 2.0, float(top + height - 1))
    return None if expected is None else width / expected


def wide_enough_for_several(size: RobotSize, left: int, top: int, width: int, height: int) -> bool:
    """Whether a blob of this bounding box (px) is at least :data:`SPLIT_RATIO` robots wide at
    its lowest row: the cheap test before :func:`cut_columns` looks at its pixels."""
    n = robots_wide(size, left, top, width, height)
    return n is not None and n >= SPLIT_RATIO


def one_robot_wide(size: RobotSize, left: int, top: int, width: int, height: int) -> bool:
    """Whether a box (px) is narrower than :data:`SPLIT_RATIO` robots at its lowest row: what
    the detector keeps as one robot (the complement of :func:`wide_enough_for_several`)."""
    n = robots_wide(size, left, top, width, height)
    return n is not None and n < SPLIT_RATIO


def split_by_nearer(a, b, nearer, edge_px: int = 2) -> bool:
    """Whether two boxes ``a`` left of ``b`` (objects with ``left``, ``top``, ``width``,
    ``height``, px) may be the two sides of ONE body that ``nearer`` stands in front of: the
    gap between them lies within ``nearer``'s columns (``edge_px`` either side), the two share
    rows, and ``nearer`` reaches lower in the image than both (it stands nearer on the floor).
    A ball in front of a robot's middle leaves two coloured pieces, one each side of it."""
    a_right = a.left + a.width - 1
    if b.left <= a_right or b.top > a.top + a.height - 1 or a.top > b.top + b.height - 1:
        return False
    n_right = nearer.left + nearer.width - 1
    low = max(a.top + a.height, b.top + b.height) - 1
    return (nearer.left <= a_right + 1 + edge_px and n_right >= b.left - 1 - edge_px
            and nearer.top + nearer.height - 1 > low)


def cost_of_pieces(widths, expected) -> float:
    """How badly pieces of these widths (px) fit one robot each (their expected widths, px)."""
    return sum(((w - e) / e) ** 2 for w, e in zip(widths, expected))


def cut_columns(component: np.ndarray, left: int, top: int, size: RobotSize, max_pieces: int) -> list[tuple[int, int]]:
    """Where to cut one blob into side-by-side robots: ``[(a, b), ...]`` column ranges of
    ``component`` (a bool (H, W) mask of the blob's own pixels, its top-left pixel at image
    column ``left``, row ``top``), left to right; one range (the whole) when it is one robot.

    A blob is several robots when it is at least :data:`SPLIT_RATIO` times as wide as one robot
    standing on its lowest row. Two: the cut is the column that best makes each side one robot
    at its own lowest row (a nearer robot's side reaches lower than a farther one's). More than
    two (rare): equal columns."""
    h, w = component.shape
    whole = [(0, w)]
    if max_pieces < 2 or w < 4:
        return whole
    has = component.any(axis=0)
    if not has.all():
        return whole  # a gap: not one component (a caller's mistake); leave it
    lowest = (h - 1 - np.argmax(component[::-1], axis=0)).astype(float)  # per column, in the blob
    expected = size.expected_width_px(left + (w - 1) / 2.0, top + float(lowest.max()))
    if expected is None or w < SPLIT_RATIO * expected:
        return whole
    n = max(1, min(max_pieces, int(round(w / expected))))
    if n < 2:
        return whole
    if n > 2:
        edges = [round(i * w / n) for i in range(n + 1)]
        return [(edges[i], edges[i + 1]) for i in range(n)]
    prefix = np.maximum.accumulate(lowest)  # lowest row of columns [0, c]
    suffix = np.maximum.accumulate(lowest[::-1])[::-1]  # lowest row of columns [c, w)
    best, best_cost = w // 2, math.inf
    for c in range(max(1, w // 4), min(w - 1, (3 * w) // 4) + 1):
        e_left = size.expected_width_px(left + (c - 1) / 2.0, top + float(prefix[c - 1]))
        e_right = size.expected_width_px(left + (c + w - 1) / 2.0, top + float(suffix[c]))
        if e_left is None or e_right is None or e_left <= 0 or e_right <= 0:
            continue
        cost = cost_of_pieces((c, w - c), (e_left, e_right))
        if cost < best_cost:
            best, best_cost = c, cost
    return [(0, best), (best, w)]
