"""Pads found whole: a pad-shaped blob with a centred mark in it, from the nesting of outlines.

The pad detector's coarse search (``pad.py``) thresholds a reduced copy of the frame against
each pixel's neighbourhood mean, in both polarities. A pad up to about the neighbourhood's size
then shows as one blob of its own polarity (a white platform in the bright mask, a dark disc in
the dark one), and its mark, of the other polarity, as a hole in that blob. That nesting is
what this module looks for, whatever the mark's shape — an H, a cross, an X, a ring, a marker's
code — so it needs no mark outline sharp enough to judge, and it scales down to pads a dozen
reduced pixels across, where the mark's strokes are a pixel or two:

1. **Structure** (the reduced outlines, vectorised first on their boxes): a blob with a hole,
   ``MIN_SIDE`` reduced pixels or more, its outline convex (area ≥ ``MIN_SOLIDITY`` of its
   hull: a disc or a square seen in perspective), not a strip (minimum-area rectangle's sides
   ≥ ``MIN_ASPECT`` of each other: a car is ~0.45), its largest hole a ``MIN_SHARE`` …
   ``MAX_SHARE`` share of it and centred (off by ≤ ``MAX_OFFSET`` of its size).
2. **Colours** at full resolution (Lab, in a window around the blob): the pad's body (the blob
   less its hole), the mark (inside the hole), the ground (a band outside the blob). A pad is
   plain (its body's median distance to its colour ≤ ``MAX_SPREAD``), its mark contrasts with
   it (≥ ``MIN_MARK_CONTRAST`` grey levels; ``MIN_NOTCHED_MARK_CONTRAST`` for a cross, an X or
   an H found by shape in ``pad_regions.py``), and it stands out from the ground
   (≥ ``MIN_GROUND_CONTRAST``). A ring seen as a blob (a ring mark, a white rim) has a hole of
   the ground's or pad's colour: a hole more than ``RING_SHARE`` of the blob must differ from
   the ground as much as from the pad.

The box is the blob's outline at full resolution. Thresholds were set on the labelled set's
seed 1 (``tools/pad_testset.py --seed 1``) and on the pad-free real frames, not on seed 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

MIN_SIDE = 8
"""Smallest blob (reduced pixels, widest side of its box) looked at."""
MIN_SOLIDITY = 0.88
MIN_ASPECT = 0.55
MIN_SHARE, MAX_SHARE = 0.03, 0.55
MAX_OFFSET = 0.10
"""Most distance between the hole's and the blob's centroids, of √ blob area."""
MAX_SPREAD = 9.0
MAX_SHAPED_SPREAD = 18.0
"""The same for a pad whose outline and mark were checked by shape (``pad_regions.py``)."""
MIN_MARK_CONTRAST = 60.0
MIN_NOTCHED_MARK_CONTRAST = 40.0
"""The same for a mark checked by shape (``pad_regions.py``) whose outline is deeply notched (a
cross, an X, an H: solidity ≤ ``MAX_NOTCHED_SOLIDITY``): the platforms of the labelled set's
seeds 0 and 1 missed at 60 had marks 43–54 from their pads (a red cross on an orange one: 47). A
rounder mark keeps ``MIN_MARK_CONTRAST``: at 40 the lighter heart of a round bush on the sample
ground passed."""
MAX_NOTCHED_SOLIDITY = 0.6
MAX_NOTCHED_SIDE = 0.65
"""Widest such mark, of its pad's width (a platform's cross is 0.3–0.45, an H 0.45–0.6; a ragged
heart as wide as its bush is neither)."""
MIN_GROUND_CONTRAST = 30.0
RING_SHARE = 0.35


@dataclass(frozen=True)
class NestedPad:
    """A blob with a centred hole: both outlines in full-resolution pixel indices (float32)."""

    outline: np.ndarray
    hole: np.ndarray
    polarity: int
    share: float
    mark: np.ndarray | None = None
    """A painted helipad's H (``pad_regions.py``): the blob is its ring, ``hole`` the ring's inside."""
    shaped_mark: bool = False
    """The hole is a mark's own region, checked not solid (``pad_regions.py``): it cannot be the
    ground seen through a ring, and ``pad_box`` skips its ring test."""


def nested_pads(contours, tree, max_side: int, scale: int, polarity: int) -> list[NestedPad]:
    """The blobs of one mask (RETR_CCOMP outlines ``contours`` and ``tree``) shaped as a pad with
    a centred hole; ``scale``: full-resolution pixels per mask pixel."""
    if tree is None:
        return []
    links = tree[0]
    found = []
    for i in np.flatnonzero((links[:, 3] < 0) & (links[:, 2] >= 0)).tolist():
        contour = contours[i]
        _, _, w, h = cv2.boundingRect(contour)
        if not MIN_SIDE <= max(w, h) <= max_side or min(w, h) < MIN_ASPECT * max(w, h) - 2:
            continue
        pad = _pad_shaped(contour, contours, links, i)
        if pad is not None:
            hole, share = pad
            found.append(NestedPad(_to_full(contour, scale), _to_full(hole, scale), polarity, share))
    return found


def _pad_shaped(contour, contours, links, i: int) -> tuple[np.ndarray, float] | None:
    """(largest hole, its share of the blob) when blob ``i`` is convex, compact and its largest
    hole centred in it; None otherwise."""
    area = cv2.contourArea(contour)
    hull = cv2.convexHull(contour)
    if area <= 0 or area < MIN_SOLIDITY * cv2.contourArea(hull):
        return None
    _, (rw, rh), _ = cv2.minAreaRect(hull)
    if min(rw, rh) < MIN_ASPECT * max(rw, rh):
        return None
    holes, k = [], links[i, 2]
    while k >= 0:
        holes.append(contours[k])
        k = links[k, 0]
    hole = max(holes, key=cv2.contourArea)
    share = cv2.contourArea(hole) / area
    if not MIN_SHARE <= share <= MAX_SHARE:
        return None
    outer, inner = cv2.moments(contour), cv2.moments(hole)
    if inner["m00"] <= 0:
        return None
    offset = math.hypot(inner["m10"] / inner["m00"] - outer["m10"] / outer["m00"],
                        inner["m01"] / inner["m00"] - outer["m01"] / outer["m00"])
    return (hole, share) if offset <= MAX_OFFSET * math.sqrt(area) else None


def _to_full(contour: np.ndarray, scale: int) -> np.ndarray:
    return (contour.astype(np.float32) + 0.5) * scale - 0.5


def _window(image: np.ndarray, pad: NestedPad):
    """(the pad's box (x, y, w, h), an RGB window around it a quarter of its size wider on each
    side, the window's top-left corner), in full-resolution pixels."""
    x, y, w, h = cv2.boundingRect(np.round(pad.outline).astype(np.int32))
    g = int(0.25 * max(w, h)) + 3
    x0, y0 = max(x - g, 0), max(y - g, 0)
    window = image[y0 : y + h + g, x0 : x + w + g]
    if window.ndim != 3:
        window = cv2.cvtColor(window, cv2.COLOR_GRAY2RGB)
    return (x, y, w, h), window, (x0, y0)


def pad_box(image: np.ndarray, pad: NestedPad) -> tuple[float, float, float, float, float] | None:
    """(x0, y0, x1, y1, contrast score in [0, 1]) of a nested pad whose colours pass (module
    docstring, step 2), in continuous full-resolution pixels; None if they do not."""
    (x, y, w, h), window, (x0, y0) = _window(image, pad)
    side = max(w, h)
    parts = _regions(window.shape[:2], pad, (x0, y0), side)
    if parts is None:
        return None
    lab = cv2.cvtColor(window, cv2.COLOR_RGB2Lab)
    body, ground, mark = parts
    pad_colour = np.median(lab[body > 0], 0).astype(np.float32)
    ground_colour = np.median(lab[ground > 0], 0).astype(np.float32)
    lightness = lab[..., 0][mark > 0]
    mark_level = float(np.percentile(lightness, 10 if pad.polarity > 0 else 90))
    spread = float(np.median(np.linalg.norm(lab[body > 0].astype(np.float32) - pad_colour, axis=1)))
    mark_contrast = abs(float(pad_colour[0]) - mark_level)
    if pad.shaped_mark:
        notched = _solidity(pad.hole) <= MAX_NOTCHED_SOLIDITY and _side(pad.hole) <= MAX_NOTCHED_SIDE * side
        if spread > MAX_SHAPED_SPREAD or mark_contrast < (MIN_NOTCHED_MARK_CONTRAST if notched else MIN_MARK_CONTRAST):
            return None
    elif spread > MAX_SPREAD or mark_contrast < MIN_MARK_CONTRAST:
        return None
    if float(np.linalg.norm(pad_colour - ground_colour)) < MIN_GROUND_CONTRAST:
        return None
    if (not pad.shaped_mark and pad.share > RING_SHARE
            and abs(float(ground_colour[0]) - mark_level) < 0.5 * mark_contrast):
        return None  # a ring (a ring mark, a rim) whose hole is the ground's colour
    return float(x), float(y), float(x + w), float(y + h), min(1.0, mark_contrast / 200)


MAX_GROUND_DIFFERENCE = 25.0
"""Most Lab distance between the ground inside a painted helipad's ring and outside it (one ground)."""
MIN_PAINT_CONTRAST = 40.0
"""Least Lab distance between a painted ring and the ground inside it."""
MIN_MARK_SHARE_OF_RING = 0.4
"""The H's lightness contrast with the ground inside, of the ring's (same sign): one paint, thinner
strokes blurred a little more."""


def painted_box(image: np.ndarray, pad: NestedPad) -> tuple[float, float, float, float, float] | None:
    """(x0, y0, x1, y1, contrast score) of a painted helipad: a ring and an H of one paint, straight
    on the ground (the ground inside the ring is the ground outside it); None if the colours say
    otherwise. The ring is the box."""
    (x, y, w, h), window, (x0, y0) = _window(image, pad)
    side = max(w, h)
    shift = np.float32([x0, y0])
    disc, inside, mark = (_filled(window.shape[:2], c - shift) for c in (pad.outline, pad.hole, pad.mark))
    r = max(1, int(0.02 * side + 0.5))
    near = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    far = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * (side // 8) + 1, 2 * (side // 8) + 1))
    # The ring and the H are strokes a few pixels wide: trimmed by a pixel, the rest by a few.
    thin = np.ones((3, 3), np.uint8)
    ring = cv2.erode(disc & ~inside & 1, thin) if side >= 80 else disc & ~inside & 1
    ground_in = cv2.erode(inside, near) & ~cv2.dilate(mark, near) & 1
    ground_out = cv2.dilate(disc, far) & ~cv2.dilate(disc, near) & 1
    paint = cv2.erode(mark, thin) if side >= 80 else mark
    if not (ring.any() and ground_in.any() and ground_out.any() and paint.any()):
        return None
    lab = cv2.cvtColor(window, cv2.COLOR_RGB2Lab).astype(np.float32)
    ring_colour, in_colour, out_colour, paint_colour = (np.median(lab[m > 0], 0) for m in
                                                        (ring, ground_in, ground_out, paint))
    contrast = float(np.linalg.norm(ring_colour - in_colour))
    ring_step, mark_step = ring_colour[0] - in_colour[0], paint_colour[0] - in_colour[0]
    if (contrast < MIN_PAINT_CONTRAST or ring_step * mark_step <= 0
            or abs(mark_step) < MIN_MARK_SHARE_OF_RING * abs(ring_step)
            or np.linalg.norm(in_colour - out_colour) > MAX_GROUND_DIFFERENCE):
        return None
    return float(x), float(y), float(x + w), float(y + h), min(1.0, contrast / 200)


def _solidity(contour: np.ndarray) -> float:
    """An outline's area over its convex hull's."""
    hull = cv2.contourArea(cv2.convexHull(contour))
    return cv2.contourArea(contour) / hull if hull > 0 else 1.0


def _side(contour: np.ndarray) -> int:
    """The longer side of an outline's box."""
    return max(cv2.boundingRect(np.round(contour).astype(np.int32))[2:])


def _filled(shape, contour: np.ndarray) -> np.ndarray:
    mask = np.zeros(shape, np.uint8)
    cv2.fillPoly(mask, [np.round(contour).astype(np.int32)], 1)
    return mask


def _regions(shape, pad: NestedPad, origin, side: int):
    """(pad body, ground band, mark) masks in a window at ``origin``; None if any is empty."""
    shift = np.float32(origin)
    blob = np.zeros(shape, np.uint8)
    cv2.fillPoly(blob, [np.round(pad.outline - shift).astype(np.int32)], 1)
    hole = np.zeros(shape, np.uint8)
    cv2.fillPoly(hole, [np.round(pad.hole - shift).astype(np.int32)], 1)
    r = max(1, int(0.04 * side + 0.5))
    near = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    far = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * (side // 8) + 1, 2 * (side // 8) + 1))
    ground = cv2.dilate(blob, far) & ~cv2.dilate(blob, near) & 1
    body = cv2.erode(blob, near) & ~cv2.dilate(hole, near) & 1
    mark = cv2.erode(hole, np.ones((3, 3), np.uint8)) if hole.sum() > 30 else hole
    if not ground.any() or not body.any() or not mark.any():
        return None
    return body, ground, mark
