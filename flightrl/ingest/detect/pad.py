"""Landing-pad detector for the common pad styles, OpenCV only, no weights (``--detector pad``).

A pad is found by its central mark, then measured by its outline:

1. **Coarse search** on a copy reduced to about ``work_width`` pixels wide (integer factor,
   area-averaged, lightly blurred), in both polarities: pixels ``contrast`` grey levels above
   (a white H) or below (a dark or red H, a marker's black border) their neighbourhood mean
   form blobs; cheap tests on each outline's size, elongation and fill end almost all of them.
2. **Marks**. An **H** (``h_score``): about 12 corners, exactly two deep notches facing away
   from each other, of similar depth, reaching ~0.38 across, solidity ~0.58; rotation- and
   scale-invariant, tolerant of perspective. Blobs too small to judge in the reduced copy are
   cut out again at full resolution and judged there (with the smaller outlines around their
   centre when the blob is no H: an H that touched its ring), the most point-symmetric and
   largest first (``_small_rank``), a bounded number per mask; and so is the hole of a small
   pad's blob, as a mark of the other polarity (a dark H on a light square is the hole of the
   square's blob). An H joined to the ring around it is freed by an opening, or by cutting the
   ringed blob's edge away (``_h_in_ring``). Only outlines of the right size reach any test;
   one convexity-defect pass decides whether the H and cross tests run, and solid blobs
   without a hole skip them. The stable regions of step 5 (grey and colour planes) are offered
   as H's too (``region_marks``): a small painted H whose strokes break up in the reduced
   masks, or that touches its ring there, stands whole and alone at one of MSER's thresholds.
   A **fiducial** (``fiducial.py``): a dark quadrilateral decoded as an ArUco or AprilTag
   marker of OpenCV's dictionaries. A **centre mark** (``platform.py``): a cross, an X or a
   ring, for plain platforms.
3. **Outline** (``pad_outline.py``) at full resolution: the uniform region around the mark,
   grown over the pad's colour, convex, centred, 1.3–3.6 times the mark's size, plus a rim of
   the mark's colour (and the pad's colour beyond a ring printed on it). Its bounds are the
   box. Without such an outline (``pad_ring.py``): an H inside a ring of its own colour (a
   painted helipad) gets the ring's disc, through the H's own perspective, or else the ring
   fitted as an ellipse along rays from the H (a thin ring, or an H narrower or wider than
   typical), both looked for in grey and then, for a coloured paint about as bright as its
   ground, in the H's paint (``_paint_plane``); of the marks found at one place, up to
   ``MAX_TRIES`` are measured until one has a pad (``_first_pad``); an H on a plain pad, or a
   platform's mark, gets the pad measured along rays from it; any other H a disc
   ``pad_to_h`` times its height, below ``conf``; a fiducial, the marker plus a one-cell margin.
4. **Whole pads** (``pad_nested.py``), from the same masks and one more at a quarter of the
   reduced size: a convex, compact blob with a centred hole (the pad, and its mark of the
   other polarity, whatever the mark's shape), its colours checked at full resolution (a plain
   pad, a contrasting mark, distinct from the ground). This finds the small and the plain
   pads whose mark is too thin to outline; the blob is the box.
5. **Whole pads from stable regions** (``pad_regions.py``, ``regions``): MSER regions of the
   grey image (at up to ``region_width`` pixels wide) and of the Lab a and b planes (at half
   that): a disc or a square in perspective of one colour with a centred, non-solid mark region
   (an H, a cross, a ring, a code), or a painted ring with an H of its paint on one ground. This
   needs no neighbourhood the size of the pad, and no outline sharp enough to judge the mark.
6. **Confidence**: an H with an outline, a ring or a plain pad around it 0.55 + 0.45 × H
   score, other H's 0.45 × score; a decoded marker 0.95 (0.9 without an outline); a platform
   0.5 + 0.4 × mark score; a whole pad 0.5 + 0.3 × mark contrast. Boxes below ``conf`` are
   dropped; a box centred in a larger kept one (a ring printed on the pad, its H) gives way to
   it; of the others that overlap, the most confident is kept. Class ``landing_pad``.

The measured limits are in the README (recall against size and tilt on the labelled set of
``tools/pad_testset.py``).
"""
from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from flightrl.ingest.detect.pad_nested import NestedPad, nested_pads, pad_box, painted_box
from flightrl.ingest.detect.pad_outline import ellipse_box
from flightrl.ingest.detect.pad_regions import region_pads
from flightrl.ingest.detect.pad_ring import SCALES as RING_SCALES
from flightrl.ingest.detect.pad_ring import plain_around, radial_extent, ring_diameter, ring_ellipse
from flightrl.ingest.detect.platform import cross_score, ring_score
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
    conf: float = 0.5
    """Minimum confidence of a reported pad."""
    work_width: int = 480
    """Width (about) of the reduced image of the coarse search; integer reduction factors only."""
    contrast: float = 22.0
    """Grey levels a mark must stand above (or below) its neighbourhood."""
    min_blob_px: int = 8
    """Smallest mark area in the reduced image (pixels)."""
    pad_to_h: float = 1.9
    """Pad diameter / H height assumed when no pad outline encloses the H."""
    max_pad_to_h: float = 3.6
    """Largest pad outline / mark size accepted as the pad around a mark."""
    max_pads: int = 4
    """Most pads reported per frame (most confident first)."""
    fiducials: bool = True
    """Look for ArUco / AprilTag marked pads."""
    platforms: bool = True
    """Look for plain platforms with a centre cross or ring."""
    regions: bool = True
    """Look for whole pads among the stable regions (``pad_regions.py``) too."""
    region_width: int = 960
    """Width (about) of the image searched for stable regions: small pads' rings and marks are
    thin, and 480 (``--pad-fast``) loses some of them, at about two thirds of the cost (README,
    Detection)."""
    threads: int | None = None
    """Frames detected in parallel by ``detect``; None = the cores this process may use."""


@dataclass(frozen=True)
class Mark:
    """A pad's central mark: its outline in full-resolution pixel indices, kind and score."""

    kind: str
    """``h``, ``fiducial``, ``cross`` or ``ring``."""
    contour: np.ndarray
    """(K, 1, 2) float32."""
    score: float
    axis: tuple[float, float] = (0.0, 1.0)
    """Unit vector along an H's posts (image axes)."""

    @property
    def centre(self) -> tuple[float, float]:
        m = cv2.moments(cv2.convexHull(self.contour))
        return m["m10"] / m["m00"], m["m01"] / m["m00"]

    @property
    def size(self) -> float:
        _, _, w, h = cv2.boundingRect(self.contour)
        return float(max(w, h))


class PadDetector:
    """Finds landing pads; ``detect(frames) -> boxes per frame`` (pixels, class landing_pad)."""

    name = "pad"

    def __init__(self, conf: float = 0.5, **options):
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

    def detect_one(self, image: np.ndarray, frame_width: int | None = None) -> list[Box]:
        """The pads in one RGB frame. ``frame_width``: ``image`` is a window of a frame this wide (at
        the window's scale), searched with the frame's reduction and neighbourhood, so that it finds
        what the whole frame's search would (``pad_follow``)."""
        cfg = self.config
        width = frame_width or image.shape[1]
        factor = max(1, round(width / cfg.work_width))
        small = image
        if factor > 1:  # reduce first: the grey conversion then costs a factor² less
            small = cv2.resize(image, None, fx=1 / factor, fy=1 / factor, interpolation=cv2.INTER_AREA)
        # A light blur first: sensor noise, JPEG ringing and glints would otherwise each make
        # a blob, and the contour search costs per blob.
        smooth = cv2.GaussianBlur(_gray(small), (3, 3), 0)
        block = _odd(max(15, round(width / factor) // 16))  # neighbourhood ≈ a mid-sized pad (the frame's)
        marks: list[Mark] = []
        quads: list[np.ndarray] = []
        nested: list[NestedPad] = []
        # Three levels: the reduced copy, one half its size for marks too wide for the
        # neighbourhood there (the mean inside a wide post is the post's own brightness), and
        # a quarter, where only whole pads are looked for (the largest, as blobs with a hole).
        coarse = cv2.resize(smooth, (smooth.shape[1] // 2, smooth.shape[0] // 2), interpolation=cv2.INTER_AREA)
        coarsest = cv2.resize(coarse, (coarse.shape[1] // 2, coarse.shape[0] // 2), interpolation=cv2.INTER_AREA)
        for level, scale, min_side in ((smooth, factor, 3), (coarse, 2 * factor, 10), (coarsest, 4 * factor, 0)):
            for polarity in (1, -1):
                mask = cv2.adaptiveThreshold(level, 255, cv2.ADAPTIVE_THRESH_MEAN_C,
                                             cv2.THRESH_BINARY if polarity > 0 else cv2.THRESH_BINARY_INV, block,
                                             -polarity * cfg.contrast)
                # Every outline, holes too (CCOMP): the H lies inside a white rim, i.e. in a hole
                # of another blob, and a ring is a blob with one hole.
                contours, tree = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
                nested.extend(nested_pads(contours, tree, mask.shape[0] // 2, scale, polarity))
                if min_side:
                    marks.extend(self._marks(contours, tree, mask, image, scale, polarity,
                                             quads if polarity < 0 else None, min_side))
        if cfg.fiducials and quads:
            from flightrl.ingest.detect.fiducial import fiducial_marks

            marks.extend(fiducial_marks(image, quads))
        if cfg.regions:
            reduction = max(1, round(width / cfg.region_width))
            if reduction == 1:
                work = image
            elif reduction == factor:  # the coarse search's copy
                work = small
            else:
                work = cv2.resize(image, None, fx=1 / reduction, fy=1 / reduction, interpolation=cv2.INTER_AREA)
            h_outlines: list[np.ndarray] = []
            nested += region_pads(work, reduction, h_outlines)
            marks.extend(region_marks(h_outlines))
        found = [self._first_pad(image, same_place) for same_place in _by_pad(marks)]
        found += [_nested_box(image, pad) for pad in nested]
        return _suppress_overlaps([b for b in found if b is not None and b.confidence >= cfg.conf], cfg.max_pads)

    # --- 1 + 2: coarse search for marks ---------------------------------------------------------

    def _marks(self, contours, tree, mask: np.ndarray, image: np.ndarray, factor: int, polarity: int,
               quads: list | None, min_side: int) -> list[Mark]:
        cfg = self.config
        max_side = mask.shape[0] // 2
        holes = _Holes(contours, tree)
        marks, small, inner = [], [], []
        for i, contour in enumerate(contours):
            if len(contour) < 4:  # specks and straight-edged slivers: most contours end here
                continue
            x, y, w, h = cv2.boundingRect(contour)
            if max(w, h) < min_side or min(w, h) < 3 or max(w, h) > max_side or max(w, h) > 3 * min(w, h):
                continue
            area = cv2.contourArea(contour)
            if area < cfg.min_blob_px or not 0.12 < area / (w * h) < 0.9:
                continue
            hull = cv2.convexHull(contour)
            if quads is not None and area / (w * h) > 0.4 and _is_quad(hull):
                quads.append(_to_full(contour, factor))
            # Solid and without a hole: no H (solidity ≤ 0.85), cross (≤ 0.7) or ring (a hole).
            hull_area = cv2.contourArea(hull)
            solid = area > 0.85 * hull_area and i not in holes
            if max(w, h) >= 12 or factor == 1:
                mark = None if solid else self._judge(_to_full(contour, factor), holes.get(i), factor)
                if mark is None and min(w, h) >= 12 and i in holes:  # an H joined to its ring encloses holes
                    mark = self._h_in_opened(mask, (x, y, w, h), factor)
                if mark is None and min(w, h) >= 12 and i in holes and area > 0.9 * hull_area:
                    mark = self._h_in_ring(mask, contour, (x, y, w, h), factor)
                if mark is None and factor > 1 and max(w, h) < 24:
                    small.append((area, contour, (x, y, w, h)))  # thin strokes: look closer
                    if i in holes:  # a small pad whose mark is its hole: a dark H on a light square
                        inner.extend(_inner_mark(holes.get(i), area))
            elif i in holes or area < 0.9 * hull_area:  # notched (an H, a cross) or a hole (a ring)
                small.append((area, contour, (x, y, w, h)))  # too small to judge here
                mark = None
            else:
                mark = None
            if mark is not None:
                marks.append(mark)
        # The small ones are judged again at full resolution, the likeliest marks first, a
        # bounded number per frame.
        largest = sorted(small, key=lambda c: -c[0])[:MAX_RANKED]  # ranking costs: the largest only
        small = sorted((_small_rank(contour, area), rect) for area, contour, rect in largest)[:MAX_SMALL]
        marks.extend(m for _, rect in small if (m := self._at_full(image, rect, factor, polarity)) is not None)
        inner = sorted(inner)[:MAX_INNER]  # the holes nearest a mark's share of its pad first
        marks.extend(m for _, rect in inner if (m := self._at_full(image, rect, factor, -polarity)) is not None)
        return marks

    def _judge(self, contour: np.ndarray, hole: np.ndarray | None, factor: int) -> Mark | None:
        """The outline as an H, or (for platforms) a cross or a ring; None if none of them."""
        h_notches, cross_notches = _notch_counts(contour)
        mark = _h_mark(contour) if h_notches == 2 else None
        if mark is not None or not self.config.platforms:
            return mark
        score = cross_score(contour) if cross_notches == 4 else 0.0
        if score > 0.3:
            return Mark("cross", contour, score)
        if hole is None:
            return None
        score = ring_score(contour, _to_full(hole, factor))
        return Mark("ring", contour, score) if score > 0.3 else None

    def _at_full(self, image: np.ndarray, rect, factor: int, polarity: int) -> Mark | None:
        """A small blob of the reduced image, outlined again at full resolution (Otsu in a window
        around it, twice upsampled when tiny) and judged there."""
        x, y, w, h = (v * factor for v in rect)
        pad = max(w, h) // 2 + 2
        x0, y0 = max(x - pad, 0), max(y - pad, 0)
        window = _gray(image[y0 : y + h + pad, x0 : x + w + pad])
        up = 2 if max(w, h) < 16 else 1
        if up > 1:
            window = cv2.resize(window, None, fx=up, fy=up, interpolation=cv2.INTER_CUBIC)
        kind = cv2.THRESH_BINARY if polarity > 0 else cv2.THRESH_BINARY_INV
        _, binary = cv2.threshold(window, 0, 255, kind | cv2.THRESH_OTSU)
        contours, tree = cv2.findContours(binary, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
        holes = _Holes(contours, tree)
        centre = ((x + w / 2 - x0) * up, (y + h / 2 - y0) * up)
        # The outer outlines around the blob's centre, largest first (a hole around the centre lies
        # inside its blob, which is larger). The blob itself is the largest; when that is no H,
        # the smaller ones are tried too: an H inside a ring it touched in the reduced mask.
        blob_area = w * h * up * up
        around = []
        for k in np.flatnonzero(tree[0][:, 3] < 0).tolist() if tree is not None else ():
            area = cv2.contourArea(contours[k])
            if area >= NESTED_AREA * blob_area and cv2.pointPolygonTest(cv2.convexHull(contours[k]), centre,
                                                                          False) >= 0:
                around.append((area, k))
        around.sort(key=lambda a: -a[0])  # stable: equal areas keep their order
        to_image = np.float32([x0, y0])

        def judged(k: int) -> Mark | None:
            hole = holes.get(k)
            return self._judge((contours[k].astype(np.float32) + 0.5) / up - 0.5 + to_image,
                               None if hole is None else ((hole.astype(np.float32) + 0.5) / up - 0.5 + to_image), 1)

        blob = judged(around[0][1]) if around and around[0][0] >= 0.25 * blob_area else None
        if blob is not None and blob.kind == "h":
            return blob
        for _, k in around[1 if blob is not None or (around and around[0][0] >= 0.25 * blob_area) else 0:][:MAX_NESTED]:
            mark = judged(k)
            if mark is not None and mark.kind == "h":
                return mark
        return blob

    def _h_in_opened(self, mask: np.ndarray, rect: tuple[int, int, int, int], factor: int) -> Mark | None:
        """The H inside a blob that is not one itself (None if none).

        Pads often put the H close to a white ring; at low resolution the two touch and form one
        blob. A morphological opening cuts such thin bridges (and the ring, thinner than the
        H's strokes), so the blob is tried again once opened.
        """
        x, y, w, h = rect
        window = cv2.morphologyEx(mask[y : y + h, x : x + w], cv2.MORPH_OPEN, _KERNEL_3X3)
        contours, _ = cv2.findContours(window, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE, offset=(x, y))
        marks = [_h_mark(_to_full(c, factor)) for c in contours if cv2.contourArea(c) >= self.config.min_blob_px]
        marks = [m for m in marks if m is not None]
        return max(marks, key=lambda m: m.score) if marks else None

    def _h_in_ring(self, mask: np.ndarray, contour: np.ndarray, rect: tuple[int, int, int, int],
                   factor: int) -> Mark | None:
        """The H inside a ring it touches (None if none): a disc-like blob with holes (the gaps
        between the H and the ring), its outline filled, shrunk past the ring's width (a few
        hundredths of its size on printed pads) and cut from the blob, leaves the H alone."""
        x, y, w, h = rect
        window = mask[y : y + h, x : x + w]
        filled = np.zeros_like(window)
        cv2.drawContours(filled, [contour], -1, 255, -1, offset=(-x, -y))
        for share in RING_CUTS:
            r = int(share * max(w, h)) + 1
            inner = cv2.erode(filled, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) & window
            contours, _ = cv2.findContours(inner, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE, offset=(x, y))
            marks = [m for c in contours if cv2.contourArea(c) >= self.config.min_blob_px
                     and (m := _h_mark(_to_full(c, factor))) is not None]
            if marks:
                return max(marks, key=lambda m: m.score)
        return None

    # --- 3 + 4: the pad around the mark, at full resolution --------------------------------------

    def _first_pad(self, image: np.ndarray, same_place: list[Mark]) -> Box | None:
        """The pad around the first of the marks found at one place (best first) that has one: the
        same H outlined by the coarse search and by a stable region may differ enough that only
        one of them finds its ring. At most ``MAX_TRIES`` are measured."""
        box = None
        for mark in same_place[:MAX_TRIES]:
            box = self._pad_box(image, mark)
            if box is not None and box.confidence >= self.config.conf:
                return box
        return box

    def _pad_box(self, image: np.ndarray, mark: Mark) -> Box | None:
        from flightrl.ingest.detect.pad_outline import pad_outline

        platform = mark.kind in ("cross", "ring")
        found = pad_outline(image, mark.contour, min_ratio=1.8 if platform else 1.15,
                            max_ratio=5.5 if platform else self.config.max_pad_to_h)
        if found is not None:
            (x0, y0, x1, y1), _ = found
            h = 0.55 + 0.45 * mark.score if mark.score >= MIN_H_SCORE else FALLBACK_CONFIDENCE * mark.score
            confidence = {"h": h, "fiducial": 0.95}.get(mark.kind, 0.5 + 0.4 * mark.score)
            return _pad(x0, y0, x1, y1, confidence)
        if mark.kind == "fiducial":
            return _fiducial_box(mark)
        if mark.kind != "h":
            return _platform_along_rays(image, mark)
        return self._h_fallback(image, mark)

    def _h_fallback(self, image: np.ndarray, mark: Mark) -> Box:
        """No outline: a disc through the H's perspective, as wide as a ring of the H's colour
        around it (``pad_ring.py``; a painted helipad), or that ring's own ellipse where the
        H's perspective does not fit it (``ring_ellipse``), or else ``pad_to_h`` times its
        height; or, where the pad just around the H is plain, that pad measured along rays.

        The H's minimum-area rectangle gives its height along the posts and its width across;
        the disc spans that many heights along the posts and as many (typical) widths across.
        Only a ringed H or one on a plain pad scores as a pad; the others stay below ``conf``.
        """
        (cx, cy), (rw, rh), degrees = cv2.minAreaRect(cv2.convexHull(mark.contour))
        angle = math.radians(degrees)
        along = abs(math.cos(angle) * mark.axis[0] + math.sin(angle) * mark.axis[1])  # rect width ∥ posts?
        height, width = (rw, rh) if along > 0.707 else (rh, rw)
        diameter, confidence = self.config.pad_to_h, FALLBACK_CONFIDENCE * mark.score
        gray = None
        if mark.score >= MIN_RINGED_H_SCORE:
            gray, at, h_level, polarity = _around(image, mark, (cx, cy), max(height, width))
        if gray is not None:
            ox, oy = cx - at[0], cy - at[1]  # the window's corner in the image
            ring = ring_diameter(gray, at, mark.axis, height, width / H_WIDTH, polarity)
            h_outline = mark.contour - np.float32([ox, oy])
            fitted = None if ring is not None else ring_ellipse(gray, at, max(height, width), polarity, h_outline)
            if ring is None and fitted is None and image.ndim == 3:  # a coloured paint about as bright as the ground
                paint = _paint_plane(image, gray.shape, (ox, oy), h_outline)
                if paint is not None:
                    ring = ring_diameter(paint, at, mark.axis, height, width / H_WIDTH, 1)
                    fitted = None if ring is not None else ring_ellipse(paint, at, max(height, width), 1, h_outline)
            if ring is not None:
                diameter, confidence = ring, 0.55 + 0.45 * mark.score
            elif fitted is not None:
                x0, y0, x1, y1 = fitted
                return _pad(x0 + ox, y0 + oy, x1 + ox, y1 + oy, 0.55 + 0.45 * mark.score)
            elif mark.score >= MIN_PLAIN_H_SCORE and plain_around(gray, at, mark.axis, height, width / H_WIDTH,
                                                                  h_level):
                confidence = 0.55 + 0.45 * mark.score
                rays = radial_extent(image, (cx, cy), H_REACH * max(height, width), min_ratio=1.2)
                if rays is not None:
                    return _pad(*rays, confidence)
        post_angle = math.atan2(mark.axis[1], mark.axis[0])
        corners = ellipse_box(cx + 0.5, cy + 0.5, diameter * height / 2, diameter * width / H_WIDTH / 2, post_angle)
        return _pad(*corners, confidence)


def _platform_along_rays(image: np.ndarray, mark: Mark) -> Box | None:
    """A platform's centre mark without a grown outline: the plain pad around it measured along
    rays (``pad_ring.radial_extent``; its colour may run into the ground's in a few places)."""
    found = radial_extent(image, mark.centre, mark.size / 2)
    return None if found is None else _pad(*found, 0.5 + 0.4 * mark.score)


def _around(image: np.ndarray, mark: Mark, centre, size: float):
    """(grey window around an H, the H's centre in it, its grey level, its polarity: +1 lighter
    than its surroundings, -1 darker); a None window where the H's outline is off it."""
    reach = int(size * (float(RING_SCALES[-1]) / 2 + 0.5)) + 2
    x0, y0 = max(int(centre[0]) - reach, 0), max(int(centre[1]) - reach, 0)
    gray = _gray(image[y0 : int(centre[1]) + reach, x0 : int(centre[0]) + reach])
    inside = np.zeros(gray.shape, np.uint8)
    cv2.fillPoly(inside, [np.round(mark.contour.reshape(-1, 2) - [x0, y0]).astype(np.int32)], 1)
    if not inside.any():
        return None, None, 0.0, 0
    h_level = cv2.mean(gray, inside)[0]
    return gray, (centre[0] - x0, centre[1] - y0), h_level, 1 if h_level > float(np.median(gray)) else -1


def _paint_plane(image: np.ndarray, shape, corner, h_outline: np.ndarray) -> np.ndarray | None:
    """The window of ``_around`` (``shape``, its ``corner`` in the image) as how much each pixel is of the H's paint:
    its Lab colour's distance from the window's median projected on the H's (the ring of a painted helipad is the
    H's paint, and a yellow ring on brown earth barely differs from it in grey). None where the H's hue is the
    ground's: grey shows such a paint as well (a white H on a grey road), and textured ground's H-shaped blobs
    would each cost the search."""
    x0, y0 = int(round(corner[0])), int(round(corner[1]))
    lab = cv2.cvtColor(image[y0 : y0 + shape[0], x0 : x0 + shape[1]], cv2.COLOR_RGB2Lab).astype(np.float32)
    inside = np.zeros(shape, np.uint8)
    cv2.fillPoly(inside, [np.round(h_outline.reshape(-1, 2)).astype(np.int32)], 1)
    ground = np.median(lab.reshape(-1, 3), axis=0)
    towards = np.array(cv2.mean(lab, inside)[:3], np.float32) - ground
    if float(np.linalg.norm(towards[1:])) < MIN_PAINT_CHROMA:
        return None
    return ((lab - ground) @ (towards / float(np.linalg.norm(towards)))).astype(np.float32)


MIN_PAINT_CHROMA = 15.0
"""Least distance in Lab's a, b (OpenCV's 8-bit scale) between an H's colour and its window's median for its ring
to be looked for in its paint (the test's yellow on brown: 35)."""

MIN_H_SCORE = 0.15
"""An H scoring less is not reported even inside a pad outline (on karma.mp4 such outlines were
rocks and surf)."""
FALLBACK_CONFIDENCE = 0.45
"""An H without a pad outline scores at most this: below the default ``conf``, so such boxes are
reported only when asked for (on the labelled set they were mostly texture, not pads)."""
MIN_RINGED_H_SCORE = 0.05
"""Least H score for an H inside a ring of its colour to count as a pad (a ring is strong
evidence; a painted H on rough ground outlines raggedly and scores low)."""
MIN_PLAIN_H_SCORE = 0.45
"""Least H score for an H on a plain pad without an outline to count as a pad."""
H_REACH = 0.6
"""Where rays from an H's centre start, in H sizes: clear of its corners."""
H_WIDTH = 0.82
"""A typical H's width / height (the fallback's assumption across the posts)."""


def _pad(x0: float, y0: float, x1: float, y1: float, confidence: float) -> Box:
    """A pad's box from its corners (continuous full-resolution pixels)."""
    return Box((x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0, confidence, PAD_CLASS)


def _nested_box(image: np.ndarray, pad: NestedPad) -> Box | None:
    """A pad found whole (``pad_nested.py``) as a box, or None where its colours fail."""
    found = pad_box(image, pad) if pad.mark is None else painted_box(image, pad)
    if found is None:
        return None
    *corners, score = found
    return _pad(*corners, NESTED_CONFIDENCE + 0.3 * score)


NESTED_CONFIDENCE = 0.5
"""A pad found whole scores this plus 0.3 × its mark's contrast (of 200 grey levels)."""


def _to_full(contour: np.ndarray, factor: int) -> np.ndarray:
    """A reduced image's contour (pixel indices) in full-resolution pixel indices, float32."""
    points = contour.astype(np.float32)
    return points if factor == 1 else (points + 0.5) * factor - 0.5


MAX_TRIES = 3
"""Most marks found at one place whose pad is measured, until one has a pad."""
MAX_SMALL = 8
"""Most small blobs per level and polarity judged again at full resolution."""
MAX_RANKED = 24
"""Most small blobs per level and polarity ranked for that (the largest)."""
MAX_INNER = 2
"""Most holes of small blobs per level and polarity judged again at full resolution as marks."""
NESTED_AREA = 0.05
"""Smallest outline (of the blob's box area) tried as an H nested in a small blob's window."""
MAX_NESTED = 3
"""Most such outlines judged per window."""
RING_CUTS = (0.05, 0.09)
"""Widths (of a ringed blob's size) cut from its edge to free an H that touches its ring."""


def _inner_mark(hole: np.ndarray, area: float) -> list[tuple[float, tuple[int, int, int, int]]]:
    """[(rank, box)] of a blob's hole that could be a mark of the other polarity (an H fills
    0.1–0.4 of its pad's outline), [] if it could not; lower ranks are likelier."""
    share = cv2.contourArea(hole) / max(area, 1.0)
    x, y, w, h = cv2.boundingRect(hole)
    if not 0.08 <= share <= 0.5 or min(w, h) < 3:
        return []
    return [(abs(share - 0.25), (x, y, w, h))]


def _small_rank(contour: np.ndarray, area: float) -> float:
    """Rank of a small blob for a closer look (lower first): the marks (H, cross, ring) are
    point-symmetric and larger than most specks of texture. On the labelled set's seed 1 the
    8 first per mask held 88% of the blobs that were a pad's mark (ranked by how plain the
    band around each was, as before: 44%)."""
    return -(point_symmetry(contour) + 0.1 * math.log(max(area, 1.0)))


def _is_quad(hull: np.ndarray) -> bool:
    """Whether a convex hull is about a quadrilateral."""
    return len(cv2.approxPolyDP(hull, 0.08 * cv2.arcLength(hull, True), True)) == 4


def _notch_counts(contour: np.ndarray) -> tuple[int, int]:
    """The deep notches ``h_fit`` and ``cross_score`` would each count in an outline (an H needs
    exactly 2, a cross 4): one convexity-defect pass instead of one in each, -1 where neither
    would count any. Both thresholds are those functions' own (0.15 × √ hull area)."""
    if len(contour) < 8:
        return -1, -1
    contour = contour.astype(np.float32) if contour.dtype != np.int32 else contour
    as_int = np.round(contour).astype(np.int32) if contour.dtype != np.int32 else contour
    hull = cv2.convexHull(as_int, returnPoints=False)
    try:
        defects = cv2.convexityDefects(as_int, hull)
    except cv2.error:  # self-intersecting outline of a noisy blob
        return -1, -1
    if defects is None:
        return 0, 0
    depth = defects[:, 0, 3] / 256.0
    h_area = cv2.contourArea(cv2.convexHull(contour))
    cross_area = cv2.contourArea(as_int[hull[:, 0]])
    return (int(np.count_nonzero(depth > 0.15 * math.sqrt(max(h_area, 0.0)))),
            int(np.count_nonzero(depth > 0.15 * math.sqrt(max(cross_area, 0.0)))))


MAX_REGION_MARKS = 40
"""Most stable regions with an H's two notches judged as an H per frame, the most point-symmetric
first (a textured frame has ~90 H-sized regions, most of them blobs without notches)."""


def region_marks(outlines: list[np.ndarray]) -> list[Mark]:
    """The H's among stable regions' outlines (``pad_regions.mark_outlines``)."""
    notched = [c for c in outlines if _notch_counts(c)[0] == 2]
    if len(notched) > MAX_REGION_MARKS:
        notched = sorted(notched, key=lambda c: -point_symmetry(c))[:MAX_REGION_MARKS]
    return [m for c in notched if (m := _h_mark(c)) is not None]


def _h_mark(contour: np.ndarray) -> Mark | None:
    score, axis = h_fit(contour)
    return Mark("h", contour, score, axis) if score > 0 else None


class _Holes:
    """The holes of a RETR_CCOMP hierarchy: ``i in holes`` (outline ``i`` has one) and
    ``holes.get(i)`` (its largest, by points; None if none), found only when asked for."""

    def __init__(self, contours, tree):
        self._contours = contours
        self._parents = tree[0][:, 3] if tree is not None else np.empty(0, np.int32)
        self._with = set(np.unique(self._parents[self._parents >= 0]).tolist())

    def __contains__(self, i: int) -> bool:
        return i in self._with

    def get(self, i: int) -> np.ndarray | None:
        if i not in self._with:
            return None
        return self._contours[max(np.flatnonzero(self._parents == i).tolist(), key=lambda k: len(self._contours[k]))]


def _fiducial_box(mark: Mark) -> Box:
    """A marker without a found outline: its corners and a margin of one cell (``mark.axis[0]``
    cells across the marker) all round."""
    points = mark.contour.reshape(-1, 2).astype(np.float64) + 0.5
    centre = points.mean(0)
    grown = centre + (points - centre) * (mark.axis[0] + 2) / mark.axis[0]
    (x0, y0), (x1, y1) = grown.min(0), grown.max(0)
    return _pad(x0, y0, x1, y1, 0.9)


def _gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image


def _odd(n: int) -> int:
    return int(n) | 1


def h_score(contour: np.ndarray) -> float:
    """How much an outline looks like an H: 1 for a perfect block H, 0 for anything else (``h_fit``)."""
    return h_fit(contour)[0]


def h_fit(contour: np.ndarray) -> tuple[float, tuple[float, float]]:
    """(H score, unit vector along the posts) of an outline.

    An H is its convex hull (a quadrilateral) minus two rectangular notches, the gaps between
    the posts above and below the bar. So: a polygon of about 12 corners, exactly two deep
    convexity defects, on opposite sides of the centroid, of similar depth (the bar near the
    middle), each reaching ~0.38 of the way across (to the bar), and a solidity near 0.58
    (posts ~0.22 of the width). Each of the last three, scored in [0, 1], multiplies the result.
    Rotation and scale do not matter; perspective moves the bar off-centre and costs some score.
    """
    none = 0.0, (0.0, 1.0)
    if len(contour) < 8:
        return none
    contour = contour.astype(np.float32) if contour.dtype != np.int32 else contour
    area = cv2.contourArea(contour)
    hull_area = cv2.contourArea(cv2.convexHull(contour))
    if area <= 0 or hull_area <= 0:
        return none
    solidity = area / hull_area
    if not 0.35 <= solidity <= 0.85:
        return none
    # 12 corners (8 at the least once pixelated): this rejects hourglass and bow-tie shapes,
    # whose two triangular notches would pass every test below.
    if len(cv2.approxPolyDP(contour, 0.02 * cv2.arcLength(contour, True), True)) < 8:
        return none
    # Its hull is a quadrilateral (a rectangle in perspective): an arrow's is a pentagon, a
    # cross's an octagon.
    hull = cv2.convexHull(contour)
    if len(cv2.approxPolyDP(hull, 0.05 * cv2.arcLength(hull, True), True)) != 4:
        return none
    as_int = np.round(contour).astype(np.int32) if contour.dtype != np.int32 else contour
    try:
        defects = cv2.convexityDefects(as_int, cv2.convexHull(as_int, returnPoints=False))
    except cv2.error:  # self-intersecting outline of a noisy blob
        return none
    if defects is None:
        return none
    depth = defects[:, 0, 3] / 256.0  # fixed point, 8 fractional bits
    deep = defects[depth > 0.15 * math.sqrt(hull_area), 0]
    if len(deep) != 2:
        return none
    points = as_int.reshape(-1, 2).astype(np.float64)
    m = cv2.moments(as_int)
    centroid = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
    mouths = [(points[s] + points[e]) / 2 for s, e, _, _ in deep]  # middle of each hull edge
    to_a, to_b = mouths[0] - centroid, mouths[1] - centroid
    cosine = float(np.dot(to_a, to_b)) / max(math.hypot(*to_a) * math.hypot(*to_b), 1e-9)
    if cosine > -0.8:  # the two notches must face away from each other
        return none
    across = mouths[0] - mouths[1]
    height = math.hypot(*across)  # across the bar
    # The bar lies across the middle: the notches' mouths sit either side of the centroid, at
    # similar distances (an arrow's or a flag's notches both sit near one end).
    if abs(math.hypot(*to_a) - math.hypot(*to_b)) > 0.25 * height:
        return none
    d = deep[:, 3] / 256.0
    symmetry = float(d.min() / d.max())
    depth_term = max(0.0, 1.0 - abs(d.mean() / max(height, 1e-9) - H_NOTCH_DEPTH) / 0.2)
    solidity_term = max(0.0, 1.0 - abs(solidity - H_SOLIDITY) / 0.3)
    score = symmetry * depth_term * solidity_term
    if score > 0:
        score *= max(0.0, min(1.0, (point_symmetry(as_int) - 0.6) / 0.25))
    return score, (float(across[0] / height), float(across[1] / height))


def point_symmetry(contour: np.ndarray, side: int = 32) -> float:
    """IoU of a shape with itself turned half a turn about its centroid: an H (or a cross, a
    ring) is ~1 and stays near it in perspective; an arrow or a flag is not."""
    points = contour.reshape(-1, 2).astype(np.float64)
    m = cv2.moments(contour)
    centroid = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
    reach = np.abs(points - centroid).max() + 1
    scaled = (points - centroid) * (side / 2 - 1) / reach + (side - 1) / 2
    shape = np.zeros((side, side), np.uint8)
    cv2.fillPoly(shape, [np.round(scaled * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
    turned = np.zeros_like(shape)
    cv2.fillPoly(turned, [np.round((side - 1 - scaled) * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
    union = np.count_nonzero(shape | turned)
    return np.count_nonzero(shape & turned) / union if union else 0.0


def _by_pad(marks: list[Mark]) -> list[list[Mark]]:
    """The marks grouped by pad, best first in each group and the groups by their best: the same
    H is often found alone, inside its opened rim, in both polarities' masks and as a stable
    region; a decoded fiducial outranks any H-like blob in its code."""
    groups: list[list[Mark]] = []
    rank = {"fiducial": 2.0, "h": 1.0}

    def order(m: Mark) -> float:  # a decoded marker first, then a fair H, then the rest by score
        return m.score + (rank.get(m.kind, 0.0) if m.kind != "h" or m.score >= 0.3 else 0.0)

    for mark in sorted(marks, key=lambda m: -order(m)):
        c, s = mark.centre, mark.size
        first = next((g for g in groups if math.hypot(c[0] - g[0].centre[0], c[1] - g[0].centre[1])
                      <= 0.3 * max(s, g[0].size)), None)
        if first is None:
            groups.append([mark])
        else:
            first.append(mark)
    return groups


def _suppress_overlaps(boxes: list[Box], limit: int) -> list[Box]:
    """The most confident of each group of overlapping boxes, at most ``limit``. A box centred in a
    larger one that is kept gives way to it whatever its confidence: it is a part of that pad (a
    ring printed on it, its H)."""
    outer = _most_confident([b for b in boxes if not any(_centred_in(b, o) for o in boxes)])
    inner = [b for b in boxes if not any(_centred_in(b, o) for o in outer) and b not in outer]
    return sorted(_most_confident(outer + inner, first=len(outer)), key=lambda b: -b.confidence)[:limit]


def _most_confident(boxes: list[Box], first: int = 0) -> list[Box]:
    """Greedy suppression: each box, most confident first, unless it overlaps one already taken; the
    ``first`` boxes are taken as they are."""
    kept = boxes[:first]
    for box in sorted(boxes[first:], key=lambda b: -b.confidence):
        if all(_overlap(box, k) < 0.3 for k in kept):
            kept.append(box)
    return kept


CENTRED = 0.15
"""Most distance between two boxes' centres, of the larger's size, for one to be centred in the other."""


def _centred_in(inner: Box, outer: Box) -> bool:
    """Whether ``inner`` is smaller than ``outer`` (under half its area), inside it and centred in it."""
    return (inner.w * inner.h < 0.5 * outer.w * outer.h and inner.w <= outer.w and inner.h <= outer.h
            and math.hypot(inner.cx - outer.cx, inner.cy - outer.cy) <= CENTRED * max(outer.w, outer.h))


def _overlap(a: Box, b: Box) -> float:
    ix = max(0.0, min(a.cx + a.w / 2, b.cx + b.w / 2) - max(a.cx - a.w / 2, b.cx - b.w / 2))
    iy = max(0.0, min(a.cy + a.h / 2, b.cy + b.h / 2) - max(a.cy - a.h / 2, b.cy - b.h / 2))
    inter = ix * iy
    return inter / (a.w * a.h + b.w * b.h - inter)
