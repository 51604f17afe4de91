"""Perception = colour detection + tracking, one call per camera frame."""
from __future__ import annotations

import logging
from typing import Mapping

import numpy as np

from robot.camera_model import Intrinsics
from robot.config import ColorSection
from robot.hal import Frame
from robot.observation import DetectionFrame, TrackFrame

from perception.detection import ColorDetector, perturb
from perception.tracking import ObjectTracker, TrackerParams

log = logging.getLogger(__name__)


class Perception:
    """Detector and tracker of one camera.

    ``colors``: object name -> HSV box; ``intr``: the camera's intrinsics (images of another size
    are processed but logged once, since pixel positions then mean something else to inference);
    ``noise_px`` / ``drop_rate``: optional degradation of the detections (experiments, see
    :func:`perception.detection.perturb`), drawn from ``rng``."""

    def __init__(self, colors: Mapping[str, ColorSection], intr: Intrinsics, *,
                 tracker_params: TrackerParams | None = None, noise_px: float = 0.0, drop_rate: float = 0.0,
                 rng: np.random.Generator | None = None, open_kernel_px: int = 0):
        self.intr = intr
        self.detector = ColorDetector(colors, open_kernel_px=open_kernel_px)
        if tracker_params is None and noise_px > 0.0:
            # the tracker should expect the noise it is given
            tracker_params = TrackerParams(meas_sigma_px=max(TrackerParams().meas_sigma_px, noise_px))
        self.tracker = ObjectTracker(tracker_params, {n: c.max_count for n, c in colors.items()})
        self.noise_px, self.drop_rate = float(noise_px), float(drop_rate)
        self._rng = rng if rng is not None else np.random.default_rng()
        self._size_warned = False

    @classmethod
    def from_config(cls, cfg, rng: np.random.Generator | None = None) -> "Perception":
        """From a :class:`robot.config.Config` (colours, intrinsics, sim noise settings)."""
        return cls(cfg.perception.colors, cfg.intrinsics(), noise_px=cfg.perception.detection_noise_px,
                   drop_rate=cfg.perception.drop_rate, rng=rng)

    def process(self, frame: Frame | DetectionFrame) -> tuple[DetectionFrame, TrackFrame]:
        """Detections and tracks of one frame: an image :class:`~robot.hal.Frame`, or a ready
        :class:`DetectionFrame` (the simulation's geometric fast path skips the pixels)."""
        if isinstance(frame, DetectionFrame):
            detections = frame
        elif isinstance(frame, Frame):
            detections = self.detector.detect(frame.image, frame.stamp, frame.seq)
        else:
            raise TypeError(f"expected a Frame or a DetectionFrame, got {type(frame).__name__}")
        if (detections.width, detections.height) != (self.intr.width, self.intr.height) and not self._size_warned:
            self._size_warned = True
            log.warning("frames are %dx%d px but the intrinsics are for %dx%d", detections.width,
                        detections.height, self.intr.width, self.intr.height)
        if self.noise_px > 0.0 or self.drop_rate > 0.0:
            detections = perturb(detections, self.noise_px, self.drop_rate, self._rng)
        return detections, self.tracker.update(detections)
