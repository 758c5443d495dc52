"""Pads found whole from stable regions: a disc or a square of one colour with a mark centred in it.

The coarse search of ``pad.py`` thresholds the frame against each pixel's neighbourhood mean. A pad
much wider than that neighbourhood, or one barely brighter or darker than its ground, then never
forms a blob of its own, and a plain platform's thin mark never forms an outline worth judging.
Maximally stable extremal regions (OpenCV's MSER) do not depend on a neighbourhood: a region is a
set of connected pixels all brighter (or all darker) than its border, whose size barely changes
over a range of thresholds. A printed pad on the ground is such a region at any size, in the grey
image or, for a coloured pad on ground of about its brightness, in the Lab image's a (green–red)
or b (blue–yellow) channel. Its mark is another such region inside it.

The grey plane is searched in the image ``region_pads`` is given (the frame itself up to 960
pixels wide: ``PadDetectorConfig.region_width``; ``scale`` full-resolution pixels per pixel), the
colour planes at half that. A region is taken as a pad when:

1. **its outline is a pad's**: ``MIN_SIDE`` pixels or more, not a strip (minimum-area
   rectangle's sides ≥ ``MIN_ASPECT`` of each other), convex (its filled outline ≥
   ``MIN_SOLIDITY`` of its hull), and a disc or a square in perspective (it overlaps the ellipse,
   the quadrilateral or the rectangle fitted to it by IoU ≥ ``MIN_SHAPE_FIT``: most traffic
   islands, lawns and roofs are irregular; a compact rounded one passes, and is told by its mark);
2. **a mark is centred in it**: another region inside its box, ``MIN_MARK_SHARE`` …
   ``MAX_MARK_SHARE`` of its area, its centroid off the pad's by ≤ ``MAX_OFFSET`` of √ area, not
   a strip (``MIN_MARK_ASPECT``) and not a solid blob (pixels ≤ ``MAX_MARK_SOLIDITY`` of its
   hull: an H, a cross, an X, a ring, a marker's code; a stone or a bush on a lawn is solid). A
   mark of the pad's own plane lies mostly outside the pad's pixels (else it is the pad at
   another threshold); one of another plane is narrower than ``MAX_OTHER_PLANE_MARK`` of the pad
   (else it is the pad seen in that plane);
3. **its colours pass** ``pad_nested.pad_box`` at full resolution: a plain body (less strictly
   than for the threshold masks' blobs, ``MAX_SHAPED_SPREAD``), a contrasting mark, distinct from
   the ground.

A region that is a ring (it covers under ``RING_FILL`` of its filled outline and has a hole) is
also offered as a painted helipad, its mark the H inside: ``pad_nested.painted_box`` then asks for
the ring and the H in one paint and the same ground inside the ring and around it.

Thresholds were set on the labelled set's seed 1 (``tools/pad_testset.py --seed 1``) and on the
pad-free real frames (karma.mp4, AU-AIR), not on seeds 0 or 2.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from flightrl.ingest.detect.pad_nested import MIN_ASPECT, MIN_SOLIDITY, NestedPad, _to_full

MIN_SHAPE_FIT = 0.92
MIN_MARK_SHARE, MAX_MARK_SHARE = 0.03, 0.55
MAX_OFFSET = 0.10
MIN_MARK_ASPECT = 0.45
MAX_OTHER_PLANE_MARK = 0.85
"""Widest mark found in another plane than its pad, of the pad's width (wider: the pad itself)."""
MAX_MARK_SOLIDITY = 0.75
DELTA = 8
"""MSER's stability step in the grey plane (grey levels)."""
COLOUR_DELTA = 4
"""The same in the a and b planes, whose contrasts are smaller."""
MAX_VARIATION = 0.5
"""MSER's largest relative change of a region's area over one step."""
MIN_SIDE = 16
"""Smallest pad (pixels of the searched image, widest side of its box)."""
MIN_AREA = 60
"""Smallest region (pixels of the searched image) MSER keeps: the mark of a pad ~25 pixels across."""
MAX_AREA_SHARE = 0.15
"""Largest region, of the searched image's area."""
MAX_SIDE_SHARE = 0.5
"""Widest pad, of the searched image's height."""


def region_pads(small: np.ndarray, scale: int, marks: list[np.ndarray] | None = None) -> list[NestedPad]:
    """The pads (as ``NestedPad``: outline, mark, polarity, mark share) among the stable regions of
    ``small`` (RGB, the frame reduced by ``scale``); their colours are not checked yet. Given a
    list ``marks``, the outlines of the regions that may be a pad's H are added to it
    (``mark_outlines``), the colour planes' too: a yellow H whose grey region is never stable (it
    joins its ring and the grass at one threshold after another) may be in the b plane."""
    if small.ndim == 2:
        small = cv2.cvtColor(small, cv2.COLOR_GRAY2RGB)
    gray = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)
    regions, boxes = _stable_regions(gray, 1)
    if marks is not None:
        marks.extend(mark_outlines(regions, boxes, scale))
    planes = [0] * len(regions)
    # The colour planes only matter for pads about as bright as their ground; they are searched at
    # half the size (a quarter of the cost), their regions brought back to ``small``'s pixels.
    half = cv2.resize(small, (small.shape[1] // 2, small.shape[0] // 2), interpolation=cv2.INTER_AREA)
    lab = cv2.cvtColor(half, cv2.COLOR_RGB2Lab)
    for index, plane in enumerate((lab[..., 1], lab[..., 2]), start=1):
        found, rects = _stable_regions(plane, 2, COLOUR_DELTA)
        if marks is not None:
            marks.extend(mark_outlines(found, rects, scale))
        regions += found
        boxes += rects
        planes += [index] * len(found)
    if not regions:
        return []
    boxes = np.asarray(boxes, np.int64)
    areas = np.array([len(p) for p in regions], np.float64)
    sides = boxes[:, 2:].max(1)
    shaped = ((sides >= MIN_SIDE) & (sides <= MAX_SIDE_SHARE * gray.shape[0])
              & (boxes[:, 2:].min(1) >= MIN_ASPECT * sides - 2))
    stable = _Regions(regions, boxes, areas, np.asarray(planes))
    pads: list[NestedPad] = []
    for k in _distinct(boxes, areas, np.flatnonzero(shaped)).tolist():
        pads.extend(p for p in _pads_of(k, stable, gray, scale) if not any(_same(p, q) for q in pads))
    return pads


MIN_H_SIDE = 10
"""Smallest region (pixels of the searched image, widest side of its box) offered as an H."""
H_FILL = (0.2, 0.8)
"""Share of its box an H's region covers (0.58 upright; turned 45°, about 0.3)."""
MAX_H_OFFSET = 0.08
"""Most distance between an H region's centroid and its box's centre, of its box's longer side."""


def mark_outlines(regions: list[np.ndarray], boxes, scale: int) -> list[np.ndarray]:
    """Outlines (full-resolution pixel indices) of the stable regions that may be an H: about
    square boxes, ``H_FILL`` of them covered, the centroid at the middle.

    The coarse search thresholds against a neighbourhood mean at half the resolution, where a
    painted helipad's H, 15–25 pixels tall with strokes of 3 or 4, breaks into specks or joins
    its ring. MSER keeps each region at every threshold it is stable over, so at one of them the
    H stands alone, whole, at the searched image's own resolution. Its outline is judged as the
    coarse search's H's are (``pad.region_marks``), and its pad found around it the same way."""
    if not regions:
        return []
    boxes = np.asarray(boxes, np.int64)
    areas = np.array([len(p) for p in regions], np.float64)
    sides, narrow = boxes[:, 2:].max(1), boxes[:, 2:].min(1)
    fill = areas / np.maximum(boxes[:, 2] * boxes[:, 3], 1)
    shaped = (sides >= MIN_H_SIDE) & (narrow >= 0.5 * sides) & (fill >= H_FILL[0]) & (fill <= H_FILL[1])
    outlines = []
    for k in _distinct(boxes, areas, np.flatnonzero(shaped)).tolist():
        x, y, w, h = boxes[k].tolist()
        mask, origin = _region_mask(regions[k], x, y, w, h)
        outline = _largest_outline(mask, origin)
        moments = cv2.moments(outline)
        if len(outline) < 8 or moments["m00"] <= 0:
            continue
        # An H is point-symmetric, so its centroid is its box's centre, at any turn.
        centroid = np.array([moments["m10"], moments["m01"]]) / moments["m00"]
        if np.abs(centroid - (x + (w - 1) / 2, y + (h - 1) / 2)).max() <= MAX_H_OFFSET * max(w, h):
            outlines.append(outline)
    return [_to_full(c, scale) for c in outlines]


def _same(a: NestedPad, b: NestedPad) -> bool:
    """Whether two candidates are one pad found twice (in two planes or at two thresholds): the
    same kind, boxes within a few pixels; the colour check at full resolution costs."""
    if (a.mark is None) != (b.mark is None):
        return False
    ab, bb = (np.array(cv2.boundingRect(np.round(p.outline).astype(np.int32)), float) for p in (a, b))
    return bool((np.abs(ab - bb) <= 0.05 * max(ab[2:].max(), bb[2:].max()) + 1).all())


_QUAD = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], np.int32)


def _stable_regions(plane: np.ndarray, up: int, delta: int = DELTA) -> tuple[list[np.ndarray], list]:
    """MSER's regions of one plane, as pixel lists ((N, 2) x, y) and boxes, in pixels ``up`` times
    finer than the plane's (each pixel becomes up × up)."""
    area = plane.size * up * up
    mser = cv2.MSER_create(delta=delta, min_area=max(MIN_AREA // (up * up), 4),
                           max_area=int(MAX_AREA_SHARE * area / (up * up)), max_variation=MAX_VARIATION)
    regions, boxes = mser.detectRegions(np.ascontiguousarray(plane))
    if up == 1:
        return list(regions), list(boxes)
    return ([(p[:, None, :] * up + _QUAD[None]).reshape(-1, 2) for p in regions],
            [b * up for b in boxes])


class _Regions:
    """The stable regions of a frame: pixel lists, boxes, areas, and centroids (computed once, when
    first asked for: most regions are never a mark candidate)."""

    def __init__(self, pixels: list[np.ndarray], boxes: np.ndarray, areas: np.ndarray, planes: np.ndarray):
        self.pixels, self.boxes, self.areas, self.planes = pixels, boxes, areas, planes
        self._centres: dict[int, np.ndarray] = {}

    def centres(self, which: np.ndarray) -> np.ndarray:
        for j in which.tolist():
            if j not in self._centres:
                self._centres[j] = self.pixels[j].mean(0)
        return np.array([self._centres[j] for j in which.tolist()]).reshape(-1, 2)


def _distinct(boxes: np.ndarray, areas: np.ndarray, order: np.ndarray) -> np.ndarray:
    """One candidate of each group whose boxes agree to a couple of pixels and areas to a tenth:
    MSER reports a stable region once per threshold it survives, nearly the same each time (a ring
    and the disc it encloses share a box, not an area)."""
    keys = np.column_stack([boxes[order, :2] // 2, boxes[order, 2:] // 3,
                            np.round(np.log(areas[order]) / 0.1)]).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return order[np.sort(first)]


def _pads_of(k: int, stable: _Regions, gray: np.ndarray, scale: int) -> list[NestedPad]:
    """Region ``k`` as a pad with a mark centred in it (module docstring, steps 1–2), and, where
    the region is a ring, as a painted helipad (its H inside); [] if it is neither."""
    regions, boxes, areas = stable.pixels, stable.boxes, stable.areas
    x, y, w, h = boxes[k].tolist()
    pixels = regions[k]
    mask, origin = _region_mask(pixels, x, y, w, h)
    outline = _largest_outline(mask, origin)
    area = cv2.contourArea(outline)
    hull = cv2.convexHull(outline)
    if area <= 0 or area < MIN_SOLIDITY * cv2.contourArea(hull):
        return []
    _, (rw, rh), _ = cv2.minAreaRect(hull)
    if min(rw, rh) < MIN_ASPECT * max(rw, rh) or shape_fit(outline, mask.shape, origin) < MIN_SHAPE_FIT:
        return []
    moments = cv2.moments(outline)
    centre = np.array([moments["m10"], moments["m01"]]) / moments["m00"]
    share = areas / area
    marks = np.flatnonzero((boxes[:, 0] >= x) & (boxes[:, 1] >= y) & (boxes[:, 0] + boxes[:, 2] <= x + w)
                           & (boxes[:, 1] + boxes[:, 3] <= y + h)
                           & (share >= MIN_MARK_SHARE) & (share <= MAX_MARK_SHARE))
    offset = np.hypot(*(stable.centres(marks) - centre).T)
    marks = marks[offset <= MAX_OFFSET * math.sqrt(area)]
    level = gray[pixels[:, 1], pixels[:, 0]].mean()
    found = []
    for j in marks[np.argsort(-areas[marks])].tolist():  # the largest mark first: the inner ones are its parts
        points = regions[j]
        if j == k:
            continue
        if stable.planes[j] == stable.planes[k]:
            if (mask[points[:, 1] - y + 1, points[:, 0] - x + 1] > 0).mean() >= 0.5:
                continue  # the pad's own pixels: a region nested in it at another threshold
        elif boxes[j, 2:].max() > MAX_OTHER_PLANE_MARK * max(w, h):
            continue  # the pad itself (or its ring) seen in another plane
        if not _mark_shaped(points):
            continue
        mark = np.zeros_like(mask)
        mark[points[:, 1] - y + 1, points[:, 0] - x + 1] = 255
        mark_outline = _largest_outline(mark, origin)
        polarity = 1 if level > gray[points[:, 1], points[:, 0]].mean() else -1
        found.append(NestedPad(_to_full(outline, scale), _to_full(mark_outline, scale), polarity, float(share[j]),
                               shaped_mark=True))
        ring = _inside_ring(mask, origin, area) if len(pixels) < RING_FILL * area else None
        if ring is not None:
            found.append(NestedPad(found[-1].outline, _to_full(ring, scale), polarity, float(share[j]),
                                   mark=found[-1].hole))
        break
    return found


RING_FILL = 0.6
"""A region covering less of its filled outline than this may be a ring (a painted helipad's)."""
MIN_RING_HOLE = 0.3
"""Smallest inside of a ring, of its filled outline."""


def _inside_ring(mask: np.ndarray, origin, area: float) -> np.ndarray | None:
    """The inner outline of a ring-shaped region (its largest hole, ``MIN_RING_HOLE`` of its filled
    area or more), None if it has none."""
    contours, tree = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE, offset=origin)
    holes = [c for c, link in zip(contours, tree[0], strict=True) if link[3] >= 0]
    hole = max(holes, key=cv2.contourArea, default=None)
    return hole if hole is not None and cv2.contourArea(hole) >= MIN_RING_HOLE * area else None


def _mark_shaped(points: np.ndarray) -> bool:
    """A printed mark's pixels: not a strip, not a solid blob (the hull's area counts half its
    perimeter of pixels, which the hull of pixel centres leaves out)."""
    _, (mw, mh), _ = cv2.minAreaRect(points)
    if min(mw, mh) < MIN_MARK_ASPECT * max(mw, mh):
        return False
    hull = cv2.convexHull(points)
    return len(points) <= MAX_MARK_SOLIDITY * (cv2.contourArea(hull) + 0.5 * cv2.arcLength(hull, True) + 1)


def _region_mask(pixels: np.ndarray, x: int, y: int, w: int, h: int) -> tuple[np.ndarray, tuple[int, int]]:
    """(mask, origin) of a region's pixels in its box (x, y, w, h) with a pixel's margin: outlines
    found in the mask with ``offset=origin`` are in the region's own pixels."""
    mask = np.zeros((h + 2, w + 2), np.uint8)
    mask[pixels[:, 1] - y + 1, pixels[:, 0] - x + 1] = 255
    return mask, (x - 1, y - 1)


def _largest_outline(mask: np.ndarray, origin) -> np.ndarray:
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE, offset=origin)
    return max(contours, key=cv2.contourArea)


def shape_fit(outline: np.ndarray, shape: tuple[int, int], origin) -> float:
    """The best IoU of a filled outline with the ellipse, the quadrilateral or the minimum-area
    rectangle fitted to it: near 1 for a disc or a square seen in perspective (``shape``: the window's rows and columns, ``origin``
    its top-left corner in the outline's pixels)."""
    shift = np.asarray(origin, np.int32)
    filled = np.zeros(shape, np.uint8)
    cv2.drawContours(filled, [outline - shift], -1, 1, -1)
    best = 0.0
    points = outline.reshape(-1, 2).astype(np.float32)
    if len(points) >= 5:
        (cx, cy), axes, angle = cv2.fitEllipse(points)
        ellipse = np.zeros_like(filled)
        cv2.ellipse(ellipse, ((cx - shift[0], cy - shift[1]), axes, angle), 1, -1)
        best = _iou(filled, ellipse)
    hull = cv2.convexHull(outline)
    # A square mat with rounded corners: the corners approxPolyDP keeps lie on the arcs.
    rect = np.zeros_like(filled)
    cv2.fillPoly(rect, [np.round(cv2.boxPoints(cv2.minAreaRect(hull)) - shift).astype(np.int32)], 1)
    best = max(best, _iou(filled, rect))
    for tolerance in (0.02, 0.04, 0.06, 0.08, 0.1):  # the least simplification that leaves 4 corners
        corners = cv2.approxPolyDP(hull, tolerance * cv2.arcLength(hull, True), True)
        if len(corners) <= 4:
            if len(corners) == 4:
                quad = np.zeros_like(filled)
                cv2.fillPoly(quad, [corners - shift], 1)
                best = max(best, _iou(filled, quad))
            break
    return best


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum()) / max(float((a | b).sum()), 1.0)

