"""What a robot sees of the field's objects from its own camera, reduced to the quantities the
behaviour modules' state variables are made of.

A :class:`SelfView` is the contract between seeing and valuing: the robot's own detections give
one (:func:`view_from_detections`, used when a module learns and when it acts), and the observer's
*estimate* of what the performer sees gives another (:mod:`inference.estimation`), and every
module's value function is looked up through the same :func:`inference.modules.value_state` in
both cases. That is the paper's idea: the observer evaluates the performer's state with its own
value functions.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

from robot.camera_model import Intrinsics
from robot.observation import DetectionFrame, Visibility


class ObjectView(NamedTuple):
    """One object as seen from a robot's own camera (immutable; a named tuple, made per object
    per module view per frame).

    ``y``: the lowest image row of the object (px; larger = nearer), the paper's "position y on
    the image"; ``azimuth``: bearing of the object's centroid from the optical axis (rad, positive
    to the left, i.e. counter-clockwise); ``visibility``: full / partial / out. ``y`` and
    ``azimuth`` are None when the object is out of view. ``side``: for an object out of view, the
    side it was last seen on (+1 left, -1 right, 0 unknown)."""

    y: float | None = None
    azimuth: float | None = None
    visibility: Visibility = Visibility.OUT
    side: int = 0

    @property
    def in_view(self) -> bool:
        return self.visibility != Visibility.OUT and self.y is not None


#: What :meth:`SelfView.get` gives for an object not listed (one shared instance: it is frozen).
_NOT_SEEN = ObjectView()


@dataclass(frozen=True)
class SelfView:
    """Every object's :class:`ObjectView` from one robot's camera at one instant (``stamp`` s).
    Objects not listed are out of view."""

    objects: dict[str, ObjectView] = field(default_factory=dict)
    stamp: float = 0.0
    image_height: int = 240
    hfov: float = math.radians(60.0)

    def get(self, name: str) -> ObjectView:
        return self.objects.get(name, _NOT_SEEN)


def azimuth_of_column(u: float, intr: Intrinsics) -> float:
    """Bearing (rad, + left) of image column ``u`` (px) from the optical axis."""
    return math.atan2(-(u - intr.cx), intr.fx)


def view_from_detections(frame: DetectionFrame, intr: Intrinsics, previous: SelfView | None = None) -> SelfView:
    """The robot's own view from its detections. Of several blobs of one class the largest is
    taken. An object that vanished keeps the side it was last seen on (from ``previous``)."""
    objects: dict[str, ObjectView] = {}
    best: dict[str, object] = {}
    for d in frame.detections:
        if d.name not in best or d.area > best[d.name].area:
            best[d.name] = d
    for name, d in best.items():
        objects[name] = ObjectView(y=float(d.bottom), azimuth=azimuth_of_column(d.u, intr),
                                   visibility=d.visibility, side=0)
    if previous is not None:
        for name, ov in previous.objects.items():
            if name in objects:
                continue
            if type(ov) is ObjectView and ov.visibility is Visibility.OUT and ov.y is None and ov.azimuth is None:
                objects[name] = ov  # already what it would become: ObjectView(side=ov.side) (frozen)
                continue
            if ov.in_view and ov.azimuth is not None:
                side = 1 if ov.azimuth > 0 else -1
            else:
                side = ov.side
            objects[name] = ObjectView(side=side)
    hfov = 2.0 * math.atan2(intr.width / 2.0, intr.fx)
    return SelfView(objects, frame.stamp, intr.height, hfov)
