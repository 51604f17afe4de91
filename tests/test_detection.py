"""Colour detection on frames drawn with OpenCV in the simulation's colours."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from perception.detection import ColorDetector, DetectionInputError, hsv_ranges, perturb, regions_of_interest
from robot.config import ColorSection, _default_colors
from robot.field import FLOOR_RGB, OBJECT_NAMES, OBJECT_RGB
from robot.observation import Detection, DetectionFrame, Visibility

pytestmark = pytest.mark.timeout(30)

W, H = 320, 240


def bgr_of(name: str) -> tuple[int, int, int]:
    r, g, b = OBJECT_RGB[name]
    return (round(b * 255), round(g * 255), round(r * 255))


def grey(w: int = W, h: int = H) -> np.ndarray:
    return np.full((h, w, 3), [round(c * 255) for c in FLOOR_RGB[::-1]], np.uint8)


def truth_of_mask(mask: np.ndarray) -> tuple[float, float, float, tuple[int, int, int, int], int]:
    """(u, v, bottom, bbox, area) computed with numpy from the pixels drawn."""
    rows, cols = np.nonzero(mask)
    bbox = (int(cols.min()), int(rows.min()), int(cols.max() - cols.min() + 1), int(rows.max() - rows.min() + 1))
    return float(cols.mean()), float(rows.mean()), float(rows.max()), bbox, int(rows.size)


@pytest.fixture(scope="module")
def detector() -> ColorDetector:
    return ColorDetector(_default_colors())


@pytest.mark.parametrize("name", OBJECT_NAMES)
@pytest.mark.parametrize("shape", ["circle", "rect"])
def test_exact_centroid_bottom_bbox(detector, name, shape):
    img, mask = grey(), np.zeros((H, W), np.uint8)
    if shape == "circle":
        for target in (img, mask):
            cv2.circle(target, (131, 97), 13, bgr_of(name) if target is img else 255, -1)
    else:
        for target in (img, mask):
            cv2.rectangle(target, (40, 150), (73, 201), bgr_of(name) if target is img else 255, -1)
    frame = detector.detect(img, stamp=1.25, seq=7)
    assert (frame.stamp, frame.seq, frame.width, frame.height) == (1.25, 7, W, H)
    assert [d.name for d in frame.detections] == [name]
    d = frame.detections[0]
    u, v, bottom, bbox, area = truth_of_mask(mask)
    assert d.u == pytest.approx(u, abs=1e-6) and d.v == pytest.approx(v, abs=1e-6)
    assert d.bottom == bottom and d.bbox == bbox and d.area == area
    assert d.visibility == Visibility.FULL


def test_pixel_convention_single_pixel_square(detector):
    # a 3x3 square whose centre pixel is (10, 20): the centroid is that pixel's centre
    img = grey()
    img[19:22, 9:12] = bgr_of("ball")
    (d,) = detector.detect(img, 0.0, 0).detections
    assert (d.u, d.v, d.bottom, d.bbox) == (10.0, 20.0, 21.0, (9, 19, 3, 3))


@pytest.mark.parametrize("where", ["left", "right", "top", "bottom"])
def test_partial_at_each_border(detector, where):
    img = grey()
    x0, y0 = {"left": (-10, 100), "right": (W - 10, 100), "top": (150, -10), "bottom": (150, H - 10)}[where]
    cv2.rectangle(img, (x0, y0), (x0 + 20, y0 + 20), bgr_of("blue_goal"), -1)
    (d,) = detector.detect(img, 0.0, 0).detections
    assert d.visibility == Visibility.PARTIAL


def test_one_pixel_from_border_is_full(detector):
    img = grey()
    cv2.rectangle(img, (1, 1), (30, 30), bgr_of("teammate1"), -1)
    (d,) = detector.detect(img, 0.0, 0).detections
    assert d.visibility == Visibility.FULL and d.bbox == (1, 1, 30, 30)


def test_no_detection_without_objects(detector):
    assert detector.detect(grey(), 0.0, 0).detections == ()
    white = np.full((H, W, 3), 230, np.uint8)  # the walls
    assert detector.detect(white, 0.0, 0).detections == ()
    # other objects present, the ball absent: no ball
    img = grey()
    for i, name in enumerate(n for n in OBJECT_NAMES if n != "ball"):
        cv2.rectangle(img, (10 + 45 * i, 100), (30 + 45 * i, 130), bgr_of(name), -1)
    frame = detector.detect(img, 0.0, 0)
    assert frame.of("ball") == [] and len(frame.detections) == len(OBJECT_NAMES) - 1


def test_red_hue_wraps(detector):
    assert len(hsv_ranges(_default_colors()["observer"])) == 2
    img = grey()
    # hue 0 (the sim's observer red) on one side, hue 177 (a magenta-ish red) on the other
    cv2.rectangle(img, (20, 50), (60, 90), bgr_of("observer"), -1)
    hsv177 = np.uint8([[[177, 255, 200]]])
    cv2.rectangle(img, (200, 50), (230, 80), tuple(int(c) for c in cv2.cvtColor(hsv177, cv2.COLOR_HSV2BGR)[0, 0]), -1)
    dets = detector.detect(img, 0.0, 0).of("observer")
    assert sorted(d.bbox for d in dets) == [(20, 50, 41, 41), (200, 50, 31, 31)]


def test_two_robots_of_one_class_largest_first(detector):
    img = grey()
    cv2.rectangle(img, (20, 120), (50, 160), bgr_of("performer"), -1)
    cv2.rectangle(img, (200, 100), (260, 170), bgr_of("performer"), -1)
    dets = detector.detect(img, 0.0, 0).of("performer")
    assert [d.bbox for d in dets] == [(200, 100, 61, 71), (20, 120, 31, 41)]


def test_max_count_and_min_area():
    colors = {"ball": ColorSection(h_min=8, h_max=20, s_min=150, v_min=80, max_count=2, min_area_px=10)}
    img = grey()
    cv2.rectangle(img, (10, 10), (19, 19), bgr_of("ball"), -1)  # 100 px
    cv2.rectangle(img, (50, 10), (54, 14), bgr_of("ball"), -1)  # 25 px
    cv2.rectangle(img, (90, 10), (95, 15), bgr_of("ball"), -1)  # 36 px
    img[100:103, 100:103] = bgr_of("ball")  # 9 px: below min_area_px
    dets = ColorDetector(colors).detect(img, 0.0, 0).detections
    assert [d.area for d in dets] == [100.0, 36.0]


@pytest.mark.parametrize("seed", range(6))
def test_regions_give_the_whole_image_result(detector, seed):
    """Random cluttered scenes, blobs touching each other and the borders, odd image sizes."""
    rng = np.random.default_rng(seed)
    w, h = int(rng.integers(50, 400)), int(rng.integers(40, 300))
    img = grey(w, h)
    for _ in range(25):
        name = OBJECT_NAMES[int(rng.integers(len(OBJECT_NAMES)))]
        x, y = int(rng.integers(-10, w)), int(rng.integers(-10, h))
        if rng.random() < 0.5:
            cv2.circle(img, (x, y), int(rng.integers(1, 25)), bgr_of(name), -1)
        else:
            cv2.rectangle(img, (x, y), (x + int(rng.integers(1, 40)), y + int(rng.integers(1, 40))), bgr_of(name), -1)
    noise = rng.integers(-12, 13, size=img.shape)
    img = np.clip(img.astype(int) + noise, 0, 255).astype(np.uint8)
    fast = detector.detect(img, 0.0, 0)
    slow = detector.detect_whole_image(img, 0.0, 0)
    # centroids of a region are summed in another order: equal to rounding
    key = lambda d: (d.name, d.bbox, d.area, d.bottom, d.visibility, round(d.u, 6), round(d.v, 6))
    assert sorted(map(key, fast.detections)) == sorted(map(key, slow.detections))
    assert fast.detections  # the scene is not empty


def test_regions_are_disjoint_and_cover_every_pixel():
    rng = np.random.default_rng(3)
    mask = (rng.random((97, 131)) < 0.02).astype(np.uint8) * 255
    boxes = regions_of_interest(mask)
    covered = np.zeros_like(mask, dtype=int)
    for x, y, w, h in boxes:
        covered[y:y + h, x:x + w] += 1
    assert covered.max() == 1
    assert (covered[mask > 0] == 1).all()


@pytest.mark.parametrize("bad", [np.zeros((H, W), np.uint8), np.zeros((H, W, 3), np.float32),
                                 np.zeros((0, W, 3), np.uint8), np.zeros((H, W, 4), np.uint8), None])
def test_bad_image_is_a_typed_error(detector, bad):
    with pytest.raises(DetectionInputError):
        detector.detect(bad, 0.0, 0)


def _frame(n: int = 3) -> DetectionFrame:
    dets = tuple(Detection("performer", 50.0 + 10 * i, 60.0, 80.0, (45 + 10 * i, 50, 10, 31), 300.0) for i in range(n))
    return DetectionFrame(1.0, 5, W, H, dets)


def test_perturb_drops_and_noise():
    f = _frame()
    assert perturb(f, 0.0, 1.0, np.random.default_rng(0)).detections == ()
    assert perturb(f, 0.0, 0.0, np.random.default_rng(0)) == f
    rng = np.random.default_rng(1)
    du = []
    drops = 0
    for _ in range(2000):
        g = perturb(f, 3.0, 0.1, rng)
        assert (g.stamp, g.seq) == (f.stamp, f.seq)
        if not g.detections:
            drops += 1
            continue
        du += [a.u - b.u for a, b in zip(g.detections, f.detections)]
    assert 150 < drops < 250
    assert np.std(du) == pytest.approx(3.0, rel=0.05) and abs(np.mean(du)) < 0.2
    # pure: same seed, same result
    assert perturb(f, 2.0, 0.5, np.random.default_rng(9)) == perturb(f, 2.0, 0.5, np.random.default_rng(9))
    with pytest.raises(ValueError):
        perturb(f, -1.0, 0.0, rng)
    with pytest.raises(ValueError):
        perturb(f, 1.0, 1.5, rng)
