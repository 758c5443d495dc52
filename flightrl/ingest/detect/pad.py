"""Landing-pad detector: a white H on a dark (or coloured) disc or square, OpenCV only, no weights.

How it works, per frame:

1. **Coarse search** on a copy reduced to about ``work_width`` pixels wide (integer factor,
   area-averaged, lightly blurred): pixels ``contrast`` grey levels above their neighbourhood
   mean (adaptive threshold) form bright blobs; their outlines (every one, nested ones too: the
   H sits inside a white rim) are filtered by size, elongation and fill ratio, cheap tests that
   end almost all of them.
2. **H test** (``h_score``) on the rest: about 12 corners, exactly two deep notches facing
   away from each other, of similar depth, reaching ~0.38 across, solidity ~0.58: rotation-
   and scale-invariant, tolerant of perspective. A blob that fails is opened (3×3) and tried
   again, since at low resolution an H often touches the white ring around it.
3. **Refinement** at full resolution in a window around the H: the largest roughly convex
   outline (a disc or square, possibly as the hole of a white surface), centred on the H and
   1.2–``max_pad_to_h`` times its size, is the pad; its bounds are the box. Without one (an H
   on a plain dark disc on grass) the box is the H's own moment ellipse scaled by ``pad_to_h``
   (pad diameter / H width), which is rotation-invariant and follows the perspective.
4. **Confidence** = 0.6 × H score, + 0.4 when a pad outline was found. Boxes below ``conf``
   are dropped; overlapping ones merged (the most confident kept). Class ``landing_pad``.

Limits, as measured on flightrl's drawn pads (tests/test_detect_pad.py) and the sample flight:

* **Scale**: the H must be ≳ 10 pixels across in the reduced image, ≳ 2 % of the frame width at
  the default ``work_width=480`` (a pad of ≳ 45 px in a 960-px frame); raise ``work_width`` for
  smaller pads (slower). A pad may fill at most about half the frame height.
* **Perspective**: views down to about 45° off the pad's normal (the H foreshortened to ~0.7)
  and mild keystone. Grazing views squash the notches until the H no longer passes.
* **Lighting**: the H must be clearly brighter than the disc around it (≥ ``contrast`` levels,
  default 40 of 255). Hard shadows across the H, glare or an over-exposed pad break it up. A
  dark H on a light pad is not looked for.
* **Clutter**: white letters, road markings, foam or roof fittings that happen to be H-shaped
  can pass; without an enclosing outline their confidence stays ≤ 0.6. Only H pads are found:
  plain circles or squares, "X" or numbered pads are not.
* **Motion blur** wider than about a third of the H's bar merges the notches: missed frames.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from flightrl.ingest.detect.yolo import cpu_threads
from flightrl.ingest.records import Box

PAD_CLASS = "landing_pad"


def h_template(size: int = 64) -> np.ndarray:
    """Outline of the ideal block H (12 vertices): posts 0.22 of its width, bar 0.24 of its
    height. The reference the constants below and the tests are measured on."""
    w = h = size
    post, bar = 0.22 * w, 0.24 * h
    top, bottom = (h - bar) / 2, (h + bar) / 2
    points = [
        (0, 0), (post, 0), (post, top), (w - post, top), (w - post, 0), (w, 0),
        (w, h), (w - post, h), (w - post, bottom), (post, bottom), (post, h), (0, h),
    ]  # fmt: skip
    return np.array(points, np.float32).reshape(-1, 1, 2)


H_NOTCH_DEPTH = 0.38  # (1 − bar) / 2: how far each notch reaches across the H
H_SOLIDITY = 0.58  # area / convex hull area of the template
_KERNEL_3X3 = np.ones((3, 3), np.uint8)


@dataclass
class PadDetectorConfig:
    conf: float = 0.25
    """Minimum confidence of a reported pad."""
    work_width: int = 480
    """Width (about) of the reduced image of the coarse search; integer reduction factors only."""
    contrast: float = 40.0
    """Grey levels the H must stand above its neighbourhood."""
    min_blob_px: int = 30
    """Smallest H area in the reduced image (pixels)."""
    pad_to_h: float = 2.0
    """Pad diameter / H width assumed when no pad outline encloses the H."""
    max_pad_to_h: float = 3.5
    """Largest pad outline / H size accepted as the pad around an H."""
    max_pads: int = 4
    """Most pads reported per frame (most confident first)."""
    threads: int | None = None
    """Frames detected in parallel by ``detect``; None = the cores this process may use."""


class PadDetector:
    """Finds H landing pads; ``detect(frames) -> boxes per frame`` (pixels, class landing_pad)."""

    name = "pad"

    def __init__(self, conf: float = 0.25, **options):
        self.config = PadDetectorConfig(conf=conf, **options)
        self.settings = asdict(self.config)
        self._pool: ThreadPoolExecutor | None = None

    def detect(self, images: list[np.ndarray]) -> list[list[Box]]:
        threads = self.config.threads or cpu_threads()
        if threads == 1 or len(images) < 2:
            return [self.detect_one(image) for image in images]
        # Frames are independent and OpenCV releases the GIL: one frame per core at a time.
        if self._pool is None:
            self._pool = ThreadPoolExecutor(threads, thread_name_prefix="pad-detector")
        return list(self._pool.map(self.detect_one, images))

    def detect_one(self, image: np.ndarray) -> list[Box]:
        cfg = self.config
        factor = max(1, round(image.shape[1] / cfg.work_width))
        small = image
        if factor > 1:  # reduce first: the grey conversion then costs a factor² less
            small = cv2.resize(image, None, fx=1 / factor, fy=1 / factor, interpolation=cv2.INTER_AREA)
        found = []
        for h in self._h_candidates(_gray(small)):
            box = self._pad_around(image, h.scaled(factor))
            if box.confidence >= cfg.conf:
                found.append(box)
        return _suppress_overlaps(found, cfg.max_pads)

    # --- 1 + 2: coarse search for H-shaped bright blobs ---------------------------------------------

    def _h_candidates(self, small: np.ndarray) -> list[_H]:
        cfg = self.config
        block = _odd(max(15, small.shape[1] // 16))  # neighbourhood ≈ a pad's size at the largest
        # A light blur first: sensor noise, JPEG ringing and glints would otherwise each make
        # a blob, and the contour search costs per blob.
        smooth = cv2.GaussianBlur(small, (3, 3), 0)
        bright = cv2.adaptiveThreshold(
            smooth, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, block, -cfg.contrast
        )
        # RETR_LIST, not EXTERNAL: the H lies inside a white rim, i.e. inside another blob.
        contours, _ = cv2.findContours(bright, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
        max_side = small.shape[0] // 2
        candidates = []
        for contour in contours:
            if len(contour) < 6:  # specks and straight-edged slivers: most contours end here
                continue
            x, y, w, h = cv2.boundingRect(contour)
            if min(w, h) < 5 or max(w, h) > max_side or max(w, h) > 2.5 * min(w, h):
                continue
            area = cv2.contourArea(contour)
            if area < cfg.min_blob_px or not 0.12 < area / (w * h) < 0.8:
                continue
            score = h_score(contour)
            if score > 0:
                candidates.append(_H.of(contour, score))
            elif min(w, h) >= 12:
                candidates.extend(self._h_in_opened(bright, (x, y, w, h)))
        return _distinct(candidates)

    def _h_in_opened(self, bright: np.ndarray, rect: tuple[int, int, int, int]) -> list[_H]:
        """The H inside a blob that is not one itself (an empty list if none).

        Pads often put the H close to a white ring; at low resolution the two touch and form one
        blob. A morphological opening cuts such thin bridges (and the ring, thinner than the
        H's strokes), so the blob is tried again once opened.
        """
        x, y, w, h = rect
        window = cv2.morphologyEx(bright[y : y + h, x : x + w], cv2.MORPH_OPEN, _KERNEL_3X3)
        contours, _ = cv2.findContours(window, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE, offset=(x, y))
        scored = [(h_score(c), c) for c in contours if cv2.contourArea(c) >= self.config.min_blob_px]
        scored = [(score, c) for score, c in scored if score > 0]
        if not scored:
            return []
        score, contour = max(scored, key=lambda sc: sc[0])
        return [_H.of(contour, score)]

    # --- 3: the pad around the H, at full resolution ------------------------------------------------

    def _pad_around(self, image: np.ndarray, h: _H) -> Box:
        cfg = self.config
        half = h.size * cfg.max_pad_to_h / 2 + 4
        x0, y0 = max(int(h.cx - half), 0), max(int(h.cy - half), 0)
        x1, y1 = min(int(h.cx + half) + 1, image.shape[1]), min(int(h.cy + half) + 1, image.shape[0])
        window = cv2.GaussianBlur(_gray(image[y0:y1, x0:x1]), (3, 3), 0)
        bright = cv2.adaptiveThreshold(
            window,
            255,
            cv2.ADAPTIVE_THRESH_MEAN_C,
            cv2.THRESH_BINARY,
            _odd(max(15, h.size)),
            -cfg.contrast,
        )
        # Every outline, inner ones (holes) included: a dark disc on a white surface shows up as
        # the hole of the surface, a white-rimmed pad as the rim's outer edge.
        contours, _ = cv2.findContours(bright, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
        centre = (h.cx - x0, h.cy - y0)
        pad, pad_side = None, 0
        for contour in contours:
            if len(contour) < 6:
                continue
            bx, by, bw, bh = cv2.boundingRect(contour)
            side = max(bw, bh)
            if not 1.2 * h.size <= side <= cfg.max_pad_to_h * h.size or side <= pad_side:
                continue
            if bx <= 0 or by <= 0 or bx + bw >= window.shape[1] or by + bh >= window.shape[0]:
                continue  # cut by the window: something larger than a pad
            if math.hypot(bx + bw / 2 - centre[0], by + bh / 2 - centre[1]) > 0.2 * side:
                continue  # not centred on the H
            if cv2.contourArea(contour) < 0.85 * cv2.contourArea(cv2.convexHull(contour)):
                continue  # a pad's outline is convex (a disc or a square, seen in perspective)
            pad, pad_side = (bx, by, bw, bh), side
        if pad is not None:
            bx, by, bw, bh = pad
            return Box(
                x0 + bx + bw / 2, y0 + by + bh / 2, float(bw), float(bh), 0.6 * h.score + 0.4, PAD_CLASS
            )
        # No outline: a disc pad_to_h times the H's width. The H's hull has the second moments
        # of a w × h rectangle (std w/√12 along its width); a disc of diameter D seen through
        # the same perspective spans ±D/2 = ±pad_to_h · √3 · std on each image axis.
        half_w, half_h = cfg.pad_to_h * math.sqrt(3) * h.std_x, cfg.pad_to_h * math.sqrt(3) * h.std_y
        return Box(h.cx, h.cy, 2 * half_w, 2 * half_h, 0.6 * h.score, PAD_CLASS)


@dataclass(frozen=True)
class _H:
    """An H found in an image: centre (continuous pixels: the image spans 0…W), size and spread
    of its convex hull (pixels), score."""

    cx: float
    cy: float
    size: float
    """Longest side of its bounding box."""
    std_x: float
    std_y: float
    """Standard deviation of the hull's area along x and y."""
    score: float

    @classmethod
    def of(cls, contour: np.ndarray, score: float) -> _H:
        m = cv2.moments(cv2.convexHull(contour))
        _, _, w, h = cv2.boundingRect(contour)
        return cls(
            m["m10"] / m["m00"] + 0.5, m["m01"] / m["m00"] + 0.5, float(max(w, h)),  # index → continuous
            math.sqrt(m["mu20"] / m["m00"]), math.sqrt(m["mu02"] / m["m00"]), score,
        )  # fmt: skip

    def scaled(self, factor: int) -> _H:
        """The same H in an image ``factor`` times larger."""
        f = factor
        return _H(self.cx * f, self.cy * f, self.size * f, self.std_x * f, self.std_y * f, self.score)


def _gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image


def _odd(n: int) -> int:
    return int(n) | 1


def h_score(contour: np.ndarray) -> float:
    """How much an outline looks like an H: 1 for a perfect block H, 0 for anything else.

    An H is its convex hull (a quadrilateral) minus two rectangular notches, the gaps between
    the posts above and below the bar. So: a polygon of about 12 corners, exactly two deep
    convexity defects, on opposite
    sides of the centroid, of similar depth (the bar near the middle), each reaching ~0.38 of
    the way across (to the bar), and a solidity near 0.58 (posts ~0.22 of the width). Each of
    the last three, scored in [0, 1], multiplies the result. Rotation and scale do not matter;
    perspective moves the bar off-centre and costs some score.
    """
    if len(contour) < 8:
        return 0.0
    area = cv2.contourArea(contour)
    hull_area = cv2.contourArea(cv2.convexHull(contour))
    if area <= 0 or hull_area <= 0:
        return 0.0
    solidity = area / hull_area
    if not 0.35 <= solidity <= 0.85:
        return 0.0
    # 12 corners (8 at the least once pixelated): this rejects hourglass and bow-tie shapes,
    # whose two triangular notches would pass every test below.
    if len(cv2.approxPolyDP(contour, 0.02 * cv2.arcLength(contour, True), True)) < 8:
        return 0.0
    try:
        defects = cv2.convexityDefects(contour, cv2.convexHull(contour, returnPoints=False))
    except cv2.error:  # self-intersecting outline of a noisy blob
        return 0.0
    if defects is None:
        return 0.0
    depth = defects[:, 0, 3] / 256.0  # fixed point, 8 fractional bits
    deep = defects[depth > 0.15 * math.sqrt(hull_area), 0]
    if len(deep) != 2:
        return 0.0
    points = contour.reshape(-1, 2).astype(np.float64)
    m = cv2.moments(contour)
    centroid = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
    mouths = [(points[s] + points[e]) / 2 for s, e, _, _ in deep]  # middle of each hull edge
    to_a, to_b = mouths[0] - centroid, mouths[1] - centroid
    cosine = float(np.dot(to_a, to_b)) / max(math.hypot(*to_a) * math.hypot(*to_b), 1e-9)
    if cosine > -0.8:  # the two notches must face away from each other
        return 0.0
    height = math.hypot(*(mouths[0] - mouths[1]))  # across the bar
    d = deep[:, 3] / 256.0
    symmetry = float(d.min() / d.max())
    depth_term = max(0.0, 1.0 - abs(d.mean() / max(height, 1e-9) - H_NOTCH_DEPTH) / 0.2)
    solidity_term = max(0.0, 1.0 - abs(solidity - H_SOLIDITY) / 0.3)
    return symmetry * depth_term * solidity_term


def _distinct(candidates: list[_H]) -> list[_H]:
    """One candidate per H: the same H is often found both alone and inside its opened rim."""
    kept: list[_H] = []
    for h in sorted(candidates, key=lambda c: -c.score):
        if all(math.hypot(h.cx - k.cx, h.cy - k.cy) > 0.3 * max(h.size, k.size) for k in kept):
            kept.append(h)
    return kept


def _suppress_overlaps(boxes: list[Box], limit: int) -> list[Box]:
    boxes = sorted(boxes, key=lambda b: -b.confidence)
    kept: list[Box] = []
    for box in boxes:
        if all(_overlap(box, k) < 0.3 for k in kept):
            kept.append(box)
    return kept[:limit]


def _overlap(a: Box, b: Box) -> float:
    ix = max(0.0, min(a.cx + a.w / 2, b.cx + b.w / 2) - max(a.cx - a.w / 2, b.cx - b.w / 2))
    iy = max(0.0, min(a.cy + a.h / 2, b.cy + b.h / 2) - max(a.cy - a.h / 2, b.cy - b.h / 2))
    inter = ix * iy
    return inter / (a.w * a.h + b.w * b.h - inter)
