"""Perception = colour detection + tracking, one call per camera frame.

Detections leave in the undistorted pinhole image of the configured intrinsics (width x height,
camera matrix K, no distortion): a lens's distortion and a frame of another resolution with the
same aspect ratio are mapped away here (:mod:`perception.lens`) before the tracker or anything
downstream sees them; a frame of another aspect ratio is refused. A pinhole camera whose frames
have the configured size (the simulation) is passed through untouched."""
from __future__ import annotations

import logging
from typing import Mapping

import numpy as np

from robot.camera_model import Intrinsics
from robot.config import ColorSection
from robot.hal import Frame
from robot.observation import DetectionFrame, TrackFrame

from perception.crowd import RobotSize
from perception.detection import ColorDetector, perturb
from perception.lens import FrameGeometryError, frame_intrinsics, map_detections
from perception.tracking import ObjectTracker, TrackerParams

log = logging.getLogger(__name__)


class Perception:
    """Detector and tracker of one camera.

    ``colors``: object name -> HSV box; ``intr``: the camera's intrinsics, with its lens
    distortion (module docstring: detections come out in ``intr.pinhole()``'s image; a frame of
    another size with the same aspect ratio is read through scaled intrinsics, logged once per
    size; another aspect ratio raises :class:`perception.lens.FrameGeometryError` and sets
    :attr:`geometry_fault`, cleared by the next frame that fits); ``noise_px`` / ``drop_rate``:
    optional degradation of the detections (experiments, see
    :func:`perception.detection.perturb`), drawn from ``rng``. ``min_area_px`` counts pixels of
    the frame as delivered. ``robot_size``: how one robot looks from this camera; with it, a blob
    of a class that may be seen several times (``max_count`` > 1) that is as wide as several
    robots side by side is cut into them (:mod:`perception.crowd`)."""

    def __init__(self, colors: Mapping[str, ColorSection], intr: Intrinsics, *,
                 tracker_params: TrackerParams | None = None, noise_px: float = 0.0, drop_rate: float = 0.0,
                 rng: np.random.Generator | None = None, open_kernel_px: int = 0,
                 robot_size: RobotSize | None = None):
        self.intr = intr
        self.robot_size = robot_size
        self._sizes: dict[tuple[int, int], RobotSize] = {}
        self.detector = ColorDetector(colors, open_kernel_px=open_kernel_px)
        if tracker_params is None and noise_px > 0.0:
            # the tracker should expect the noise it is given
            tracker_params = TrackerParams(meas_sigma_px=max(TrackerParams().meas_sigma_px, noise_px))
        self.tracker = ObjectTracker(tracker_params, {n: c.max_count for n, c in colors.items()})
        self.noise_px, self.drop_rate = float(noise_px), float(drop_rate)
        self._rng = rng if rng is not None else np.random.default_rng()
        self._pinhole = intr.pinhole()
        #: (width, height) of a frame -> the intrinsics it is read through, None when its
        #: detections need no mapping, or the text of the FrameGeometryError it is refused with
        self._by_size: dict[tuple[int, int], Intrinsics | None | str] = {}
        #: why the last frame was refused (another aspect ratio), None when it was accepted
        self.geometry_fault: str | None = None

    @classmethod
    def from_config(cls, cfg, rng: np.random.Generator | None = None) -> "Perception":
        """From a :class:`robot.config.Config` (colours, intrinsics, mount, sim noise settings)."""
        return cls(cfg.perception.colors, cfg.intrinsics(), noise_px=cfg.perception.detection_noise_px,
                   drop_rate=cfg.perception.drop_rate, rng=rng, robot_size=robot_size_of(cfg))

    def process(self, frame: Frame | DetectionFrame) -> tuple[DetectionFrame, TrackFrame]:
        """Detections and tracks of one frame: an image :class:`~robot.hal.Frame`, or a ready
        :class:`DetectionFrame` (the simulation's geometric fast path skips the pixels)."""
        if isinstance(frame, DetectionFrame):
            detections = frame
            source = self._source_intrinsics(detections.width, detections.height)
        elif isinstance(frame, Frame):
            img = frame.image  # the detector refuses an image of the wrong kind, with its own error
            ok = isinstance(img, np.ndarray) and img.ndim == 3 and img.shape[0] > 0 and img.shape[1] > 0
            source = self._source_intrinsics(img.shape[1], img.shape[0]) if ok else None
            detections = self.detector.detect(frame.image, frame.stamp, frame.seq, self._size_in(source))
        else:
            raise TypeError(f"expected a Frame or a DetectionFrame, got {type(frame).__name__}")
        if source is not None:
            detections = map_detections(detections, source, self._pinhole)
        if self.noise_px > 0.0 or self.drop_rate > 0.0:
            detections = perturb(detections, self.noise_px, self.drop_rate, self._rng)
        return detections, self.tracker.update(detections)

    def _size_in(self, source: Intrinsics | None) -> RobotSize | None:
        """How one robot looks in a frame read through ``source`` (None: the configured pinhole
        image). A lens's distortion is left out: near the image centre it moves a robot's
        width by far less than :data:`perception.crowd.SPLIT_RATIO` allows."""
        if self.robot_size is None or source is None:
            return self.robot_size
        key = (source.width, source.height)
        if key not in self._sizes:
            self._sizes[key] = RobotSize(self.robot_size.mount, source.pinhole(), self.robot_size.radius)
        return self._sizes[key]

    def _source_intrinsics(self, width: int, height: int) -> Intrinsics | None:
        """The intrinsics a frame of this size is read through (None: no mapping needed); raises
        :class:`FrameGeometryError` for a size that cannot be related to the configured one."""
        key = (width, height)
        if key not in self._by_size:
            try:
                source = frame_intrinsics(self.intr, width, height)
            except FrameGeometryError as exc:
                log.error("perception: %s", exc)
                source = str(exc)
            else:
                if source is not self.intr:
                    log.warning("frames are %dx%d px, camera.intrinsics are for %dx%d: reading them through intrinsics "
                                "scaled by %.4g x %.4g (detections stay in the %dx%d image)", width, height,
                                self.intr.width, self.intr.height, width / self.intr.width,
                                height / self.intr.height, self.intr.width, self.intr.height)
                elif self.intr.is_pinhole:
                    source = None
            self._by_size[key] = source
        source = self._by_size[key]
        if isinstance(source, str):
            self.geometry_fault = source
            raise FrameGeometryError(source)  # a new one each frame: a re-raised one keeps growing its traceback
        self.geometry_fault = None
        return source


def robot_size_of(cfg) -> RobotSize:
    """How one robot of the field (:class:`robot.field.FieldSpec`'s radius) looks from the
    configured camera (its mount and pinhole intrinsics)."""
    from robot.field import FieldSpec

    return RobotSize(cfg.mount(), cfg.intrinsics().pinhole(), FieldSpec().robot_radius)
