"""HSV colour-blob detection of the field's objects.

One BGR->HSV conversion per frame; then, so that the cost follows the coloured part of the image
and not its size, a single "saturated anywhere" mask (the loosest S and V bounds over all classes)
is pooled into coarse cells, the cells' connected components give disjoint regions of interest,
and only inside those is anything else done. In a region, the hue histogram of its loosely
admitted pixels names the classes whose hue box is present; each of those gets its
``cv2.inRange``, and its components are labelled (``connectedComponentsWithStats``, the BBDT
algorithm) inside the bounding box of its own pixels only. Every pixel a class admits is also
admitted by the loose mask and has a hue in the class's box, and a connected blob covers
8-connected coarse cells, so neither the regions nor the hue test ever lose or cut a blob: the
result is that of running every class over the whole image (tested: stored golden detections,
and a grey margin that moves every region boundary only shifts the blobs).

Image coordinates follow :mod:`robot.camera_model`: (u, v) = (column, row), (0, 0) the centre of
the top-left pixel, v grows downward, all in px.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from typing import Mapping

import cv2
import numpy as np

from perception.crowd import RobotSize, cut_columns, one_robot_wide, split_by_nearer, wide_enough_for_several
from robot.config import ColorSection
from robot.observation import Detection, DetectionFrame, Visibility

log = logging.getLogger(__name__)

#: Side of the coarse cells the loose mask is pooled into (px). 8 keeps the pooled image tiny
#: (40x30 at 320x240) while regions stay tight around small objects.
CELL_PX = 8

#: The labelling algorithm: the block-based one (Grana's BBDT) labels a 320x240 mask in about a
#: third of the time of OpenCV's default choice here, with the same components (any algorithm
#: gives the same partition of the pixels; only label numbers could differ, and blobs are
#: ordered by area and position, not by label).
CCL_ALGORITHM = cv2.CCL_BBDT


class DetectionInputError(ValueError):
    """The image is not a non-empty BGR uint8 array of shape (H, W, 3)."""


@dataclass(frozen=True)
class Blob:
    """One connected component of a class mask, in full-image pixels."""

    left: int
    top: int
    width: int
    height: int
    area: int
    u: float
    v: float


def hsv_ranges(color: ColorSection) -> list[tuple[tuple[int, int, int], tuple[int, int, int]]]:
    """The ``cv2.inRange`` (lower, upper) HSV bounds of a colour box; two ranges when the hue box
    wraps through red (``h_min > h_max``): [h_min, 179] and [0, h_max]."""
    lo_sv = (color.s_min, color.v_min)
    hi_sv = (color.s_max, color.v_max)
    if color.h_min <= color.h_max:
        return [((color.h_min, *lo_sv), (color.h_max, *hi_sv))]
    return [((color.h_min, *lo_sv), (179, *hi_sv)), ((0, *lo_sv), (color.h_max, *hi_sv))]


def class_mask(hsv: np.ndarray, color: ColorSection) -> np.ndarray:
    """uint8 mask (255 = admitted) of the pixels of ``hsv`` (OpenCV HSV, H 0..179) inside the box."""
    ranges = hsv_ranges(color)
    mask = cv2.inRange(hsv, np.array(ranges[0][0], np.uint8), np.array(ranges[0][1], np.uint8))
    for lo, hi in ranges[1:]:
        mask |= cv2.inRange(hsv, np.array(lo, np.uint8), np.array(hi, np.uint8))
    return mask


def blobs_of_mask(mask: np.ndarray, offset: tuple[int, int] = (0, 0), min_area: int = 1,
                  size: RobotSize | None = None, max_pieces: int = 1, image_shape: tuple[int, int] | None = None) -> list[Blob]:
    """8-connected components of a uint8 mask with at least ``min_area`` px, shifted by
    ``offset`` = (column, row) of the mask's top-left pixel in the full image.

    With ``size`` (how one robot looks in this image) and ``max_pieces`` > 1, a component as wide
    as several robots side by side is returned as one blob per robot
    (:func:`perception.crowd.cut_columns`), unless it touches the border of the image of
    ``image_shape`` = (rows, columns)."""
    n, labels, stats, centroids = cv2.connectedComponentsWithStatsWithAlgorithm(mask, 8, cv2.CV_32S, CCL_ALGORITHM)
    ox, oy = offset
    keep = np.flatnonzero(stats[1:n, cv2.CC_STAT_AREA] >= min_area) + 1  # speckle never reaches Python
    out = []
    for k, (left, top, w, h, area), (cu, cv) in zip(keep.tolist(), stats[keep].tolist(), centroids[keep].tolist()):
        blob = Blob(left + ox, top + oy, w, h, area, cu + ox, cv + oy)
        if size is not None and max_pieces > 1 and image_shape is not None \
                and visibility_of_bbox(blob.left, blob.top, w, h, image_shape[1], image_shape[0]) is Visibility.FULL \
                and wide_enough_for_several(size, blob.left, blob.top, w, h):
            component = labels[top:top + h, left:left + w] == k
            cuts = cut_columns(component, blob.left, blob.top, size, max_pieces)
            if len(cuts) > 1:
                out.extend(_piece(component[:, a:b], blob.left + a, blob.top) for a, b in cuts)
                continue
        out.append(blob)
    return out


def _piece(component: np.ndarray, left: int, top: int) -> Blob:
    """The blob of the pixels of a bool mask whose top-left pixel is at (``left``, ``top``)."""
    rows, cols = np.nonzero(component)
    r0, r1, c0, c1 = int(rows.min()), int(rows.max()), int(cols.min()), int(cols.max())
    return Blob(left + c0, top + r0, c1 - c0 + 1, r1 - r0 + 1, int(rows.size),
                left + float(cols.mean()), top + float(rows.mean()))


def join_across_nearer(blobs: list[Blob], nearer: list[Blob], size: RobotSize) -> list[Blob]:
    """``blobs`` (one class's) with every two that are the sides of one robot behind one of
    ``nearer`` (the other classes' blobs) joined into one (:func:`perception.crowd.split_by_nearer`,
    their union :func:`perception.crowd.one_robot_wide`): its box the union, its centroid the
    area-weighted one. Left to right, each blob joined at most once."""
    out = sorted(blobs, key=lambda b: (b.left, b.top))
    i = 0
    while i + 1 < len(out):
        a, b = out[i], out[i + 1]
        left, top = min(a.left, b.left), min(a.top, b.top)
        width = max(a.left + a.width, b.left + b.width) - left
        height = max(a.top + a.height, b.top + b.height) - top
        if any(split_by_nearer(a, b, o) for o in nearer) and one_robot_wide(size, left, top, width, height):
            area = a.area + b.area
            out[i:i + 2] = [Blob(left, top, width, height, area, (a.u * a.area + b.u * b.area) / area,
                                 (a.v * a.area + b.v * b.area) / area)]
        i += 1
    return out


def _blob_order(b: Blob) -> tuple[int, int, int]:
    """Largest first; ties by top row, then left column (px), so the order is the same whatever
    region or labelling found the blob."""
    return (-b.area, b.top, b.left)


def visibility_of_bbox(left: int, top: int, width: int, height: int, image_w: int, image_h: int) -> Visibility:
    """PARTIAL when the box touches the image border (the object may continue outside), else FULL."""
    if left <= 0 or top <= 0 or left + width >= image_w or top + height >= image_h:
        return Visibility.PARTIAL
    return Visibility.FULL


def detection_of_blob(name: str, blob: Blob, image_w: int, image_h: int) -> Detection:
    """A :class:`Detection` from a blob; ``bottom`` is the index of the lowest row covered (px)."""
    return Detection(name=name, u=blob.u, v=blob.v, bottom=float(blob.top + blob.height - 1),
                     bbox=(blob.left, blob.top, blob.width, blob.height), area=float(blob.area),
                     visibility=visibility_of_bbox(blob.left, blob.top, blob.width, blob.height, image_w, image_h))


def loose_bounds(colors: Mapping[str, ColorSection]) -> tuple[np.ndarray, np.ndarray]:
    """HSV bounds admitting every pixel any class admits (hue ignored)."""
    lo = (0, min(c.s_min for c in colors.values()), min(c.v_min for c in colors.values()))
    hi = (179, max(c.s_max for c in colors.values()), max(c.v_max for c in colors.values()))
    return np.array(lo, np.uint8), np.array(hi, np.uint8)


def regions_of_interest(loose: np.ndarray, cell: int = CELL_PX) -> list[tuple[int, int, int, int]]:
    """Disjoint (x, y, w, h) px boxes that together hold every connected blob of ``loose``.

    The mask is pooled into ``cell`` x ``cell`` cells (any set pixel sets the cell); each
    8-connected group of cells gives a box; overlapping boxes are merged until none overlap."""
    h, w = loose.shape
    ph, pw = -(-h // cell) * cell, -(-w // cell) * cell
    if (ph, pw) != (h, w):
        loose = cv2.copyMakeBorder(loose, 0, ph - h, 0, pw - w, cv2.BORDER_CONSTANT, value=0)
    # INTER_AREA at an integer factor is the exact cell mean: one set pixel gives >= 255/64 > 0.
    pooled = cv2.resize(loose, (pw // cell, ph // cell), interpolation=cv2.INTER_AREA)
    n, _, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(pooled, 8, cv2.CV_32S, CCL_ALGORITHM)
    boxes = [[int(s[0]), int(s[1]), int(s[0] + s[2]), int(s[1] + s[3])] for s in stats[1:n]]
    merged = True
    while merged and len(boxes) > 1:
        merged = False
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                a, b = boxes[i], boxes[j]
                if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                    boxes[i] = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
                    del boxes[j]
                    merged = True
                    break
            if merged:
                break
    out = []
    for x0, y0, x1, y1 in boxes:
        x0, y0 = x0 * cell, y0 * cell
        x1, y1 = min(x1 * cell, w), min(y1 * cell, h)
        out.append((x0, y0, x1 - x0, y1 - y0))
    return out


class ColorDetector:
    """Detects every configured colour class in BGR images.

    ``colors``: object name -> HSV box (:class:`robot.config.ColorSection`); ``open_kernel_px``:
    side of a square morphological opening applied to each class mask, 0 = none. It is off by
    default because a 3x3 opening eats the one-pixel tips of a rasterised disc and so moves a
    ball's ``bottom`` up by a pixel; isolated speckle is removed by ``min_area_px`` instead."""

    def __init__(self, colors: Mapping[str, ColorSection], open_kernel_px: int = 0):
        if not colors:
            raise ValueError("at least one colour class is needed")
        self.colors = dict(colors)
        self._loose_lo, self._loose_hi = loose_bounds(self.colors)
        self._ranges = {name: [(np.array(lo, np.uint8), np.array(hi, np.uint8)) for lo, hi in hsv_ranges(c)]
                        for name, c in self.colors.items()}
        self._names = tuple(self.colors)
        self._range_list = tuple(self._ranges[n] for n in self._names)
        # class k x hue bin (0..179): 1 where the class's hue box admits the hue
        self._hue_members = np.zeros((len(self._names), 180), np.float32)
        for k, ranges in enumerate(self._range_list):
            for lo, hi in ranges:
                self._hue_members[k, int(lo[0]):int(hi[0]) + 1] = 1.0
        self._kernel = (cv2.getStructuringElement(cv2.MORPH_RECT, (open_kernel_px, open_kernel_px))
                        if open_kernel_px > 1 else None)

    def detect(self, image_bgr: np.ndarray, stamp: float, seq: int, robot_size: RobotSize | None = None) -> DetectionFrame:
        """All detections in one BGR uint8 (H, W, 3) image taken at ``stamp`` s, frame ``seq``.

        Per class at most ``max_count`` blobs (the largest) with at least ``min_area_px`` px, in
        decreasing area. Raises :class:`DetectionInputError` for an image of the wrong kind.
        ``robot_size``: how one robot looks in this image; with it, a blob of a class that may be
        seen more than once (``max_count`` > 1) as wide as several robots side by side becomes
        one blob per robot, and two blobs of such a class that are the sides of one robot behind
        a nearer object become one (:mod:`perception.crowd`).

        Inside each region of interest the hue histogram of the loosely admitted pixels names the
        classes that can be there (a class's pixels have a hue in its box and pass the loose
        bounds), so a region holding one goal runs one ``inRange``, not one per class; each
        class's components are then labelled only inside the bounding box of its own pixels."""
        if not isinstance(image_bgr, np.ndarray) or image_bgr.dtype != np.uint8 or image_bgr.ndim != 3 \
                or image_bgr.shape[2] != 3 or image_bgr.shape[0] == 0 or image_bgr.shape[1] == 0:
            raise DetectionInputError(
                f"expected a BGR uint8 (H, W, 3) image, got {getattr(image_bgr, 'dtype', type(image_bgr))} "
                f"{getattr(image_bgr, 'shape', '')}")
        h, w = image_bgr.shape[:2]
        hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV)
        loose = cv2.inRange(hsv, self._loose_lo, self._loose_hi)
        found: dict[str, list[Blob]] = {}
        for x, y, rw, rh in regions_of_interest(loose):
            roi = hsv[y:y + rh, x:x + rw]
            hue_hist = cv2.calcHist([roi], [0], loose[y:y + rh, x:x + rw], [180], [0, 180])
            for k in np.flatnonzero(self._hue_members @ hue_hist.reshape(-1)):
                name, ranges = self._names[k], self._range_list[k]
                mask = cv2.inRange(roi, *ranges[0])
                for lo, hi in ranges[1:]:
                    mask |= cv2.inRange(roi, lo, hi)
                if self._kernel is not None:
                    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._kernel)
                bx, by, bw, bh = cv2.boundingRect(mask)
                if bw == 0:  # hue matched, saturation or value did not
                    continue
                colour = self.colors[name]
                blobs = blobs_of_mask(mask[by:by + bh, bx:bx + bw], (x + bx, y + by), colour.min_area_px,
                                      robot_size, colour.max_count, (h, w))
                if blobs:
                    found.setdefault(name, []).extend(blobs)
        if robot_size is not None:
            for name, blobs in found.items():
                if self.colors[name].max_count > 1 and len(blobs) > 1:
                    others = [o for n, bs in found.items() if n != name for o in bs]
                    found[name] = join_across_nearer(blobs, others, robot_size)
        detections = []
        for name in self._names:  # configuration order
            blobs = found.get(name)
            if not blobs:
                continue
            blobs.sort(key=_blob_order)
            for blob in blobs[: self.colors[name].max_count]:
                detections.append(detection_of_blob(name, blob, w, h))
        return DetectionFrame(stamp=float(stamp), seq=int(seq), width=w, height=h, detections=tuple(detections))


def perturb(frame: DetectionFrame, noise_px: float, drop_rate: float, rng: np.random.Generator) -> DetectionFrame:
    """A copy of ``frame`` as a worse camera would give it, for experiments.

    With probability ``drop_rate`` the whole frame's detections are dropped (a lost frame: the
    stamp and seq stay). Otherwise every detection's centroid (u, v) and ``bottom`` get independent
    zero-mean Gaussian noise of ``noise_px`` px standard deviation, and its bbox is shifted by the
    rounded (u, v) noise. Pure: the only state is ``rng``."""
    if not 0.0 <= drop_rate <= 1.0 or not math.isfinite(noise_px) or noise_px < 0.0:
        raise ValueError(f"need 0 <= drop_rate <= 1 and noise_px >= 0, got {drop_rate}, {noise_px}")
    if drop_rate > 0.0 and rng.random() < drop_rate:
        return replace(frame, detections=())
    if noise_px == 0.0 or not frame.detections:
        return frame
    noise = rng.normal(0.0, noise_px, size=(len(frame.detections), 3))
    out = []
    for d, (du, dv, db) in zip(frame.detections, noise):
        left, top, bw, bh = d.bbox
        out.append(replace(d, u=d.u + du, v=d.v + dv, bottom=d.bottom + db,
                           bbox=(left + int(round(du)), top + int(round(dv)), bw, bh)))
    return replace(frame, detections=tuple(out))
