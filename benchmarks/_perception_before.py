"""The colour detector as it was before the lean hot path (session 1), kept only so that
``bench_perception.py`` can print a side-by-side "before" figure measured in the same run: every
class's ``inRange`` in every region of interest and OpenCV's default labelling algorithm. Not used
by the robot."""
from __future__ import annotations

import cv2
import numpy as np

from perception.detection import Blob, ColorDetector, detection_of_blob, regions_of_interest
from robot.observation import DetectionFrame


def _blobs_default_ccl(mask: np.ndarray, offset: tuple[int, int], min_area: int) -> list[Blob]:
    n, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    ox, oy = offset
    out = []
    for i in range(1, n):
        left, top, w, h, area = (int(x) for x in stats[i])
        if area >= min_area:
            out.append(Blob(left + ox, top + oy, w, h, area, float(centroids[i, 0]) + ox, float(centroids[i, 1]) + oy))
    return out


class PerClassRegionsDetector(ColorDetector):
    """Session 1's :meth:`ColorDetector.detect`: one ``inRange`` per class per region."""

    def detect(self, image_bgr: np.ndarray, stamp: float, seq: int) -> DetectionFrame:
        h, w = image_bgr.shape[:2]
        hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV)
        loose = cv2.inRange(hsv, self._loose_lo, self._loose_hi)
        found: dict[str, list[Blob]] = {name: [] for name in self.colors}
        for x, y, rw, rh in regions_of_interest(loose):
            roi = hsv[y:y + rh, x:x + rw]
            for name, ranges in self._ranges.items():
                mask = cv2.inRange(roi, *ranges[0])
                for lo, hi in ranges[1:]:
                    mask |= cv2.inRange(roi, lo, hi)
                if not cv2.countNonZero(mask):
                    continue
                found[name].extend(_blobs_default_ccl(mask, (x, y), self.colors[name].min_area_px))
        detections = []
        for name, blobs in found.items():
            blobs.sort(key=lambda b: (-b.area, b.top, b.left))
            for blob in blobs[: self.colors[name].max_count]:
                detections.append(detection_of_blob(name, blob, w, h))
        return DetectionFrame(stamp=float(stamp), seq=int(seq), width=w, height=h, detections=tuple(detections))
