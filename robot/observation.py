"""What a camera tells about the field's objects: the detection record shared by the colour
detector (:mod:`perception.detection`) and the simulation's fast geometric path
(:mod:`sim_backend.geometric_camera`), so the two are interchangeable.

Image coordinates: pixels, (u, v) = (column, row), (0, 0) the centre of the top-left pixel.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass


class Visibility(str, enum.Enum):
    FULL = "full"  # wholly inside the image
    PARTIAL = "partial"  # cut by the image border (or occluded in part)
    OUT = "out"  # not in view


@dataclass(frozen=True)
class Detection:
    """One object seen in one image.

    ``name``: the object class (:data:`robot.field.OBJECT_NAMES`); ``u``, ``v``: centroid (px);
    ``bottom``: the lowest image row the object covers (px), the paper's "position y on the image";
    ``bbox``: (left, top, width, height) px; ``area``: pixels covered; ``visibility``: full or
    partial (an OUT object has no detection)."""

    name: str
    u: float
    v: float
    bottom: float
    bbox: tuple[int, int, int, int]
    area: float
    visibility: Visibility = Visibility.FULL

    @property
    def left(self) -> int:
        return self.bbox[0]

    @property
    def right(self) -> int:
        return self.bbox[0] + self.bbox[2] - 1


@dataclass(frozen=True)
class DetectionFrame:
    """All detections of one camera frame. ``stamp`` s (camera clock), ``seq`` frame counter."""

    stamp: float
    seq: int
    width: int
    height: int
    detections: tuple[Detection, ...]

    def of(self, name: str) -> list[Detection]:
        return [d for d in self.detections if d.name == name]
