"""A pad's outline around its central mark (an H, a fiducial, a centre cross or ring).

The pad is the uniform region that surrounds the mark: its colour is the median of a thin band
just outside the mark (inside the notches of an H too); the region is grown over the pixels of
about that colour, connected to the band, with the mark itself counted in. A pad's outline is
convex (a disc or a square seen in perspective), centred on the mark and a few times its size;
a region that leaks out of the search window, or breaks any of those, is not a pad outline.
A rim of the mark's colour just outside the region (a white ring, a border, a painted circle)
belongs to the pad and widens the box.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

_LAB_BLUR = (3, 3)
WORK_MARK_PX = 24.0
"""Marks larger than this (√ hull area, pixels) are measured on a copy reduced to it."""
MIN_BEYOND_GROWTH = 1.15
"""Least growth (of the area) of the pad's colour past a rim for the rim to count as printed on
the pad (a pad's ring at 0.38 of its width grows by 1.2–2 to its edge)."""


def _window(image_shape, cx: float, cy: float, half: float) -> tuple[int, int, int, int]:
    x0, y0 = max(int(cx - half), 0), max(int(cy - half), 0)
    x1, y1 = min(int(math.ceil(cx + half)) + 1, image_shape[1]), min(int(math.ceil(cy + half)) + 1, image_shape[0])
    return x0, y0, x1, y1


def _disc_kernel(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def pad_outline(image: np.ndarray, mark: np.ndarray, min_ratio: float = 1.3, max_ratio: float = 3.6,
                min_contrast: float = 20.0) -> tuple[tuple[float, float, float, float], float] | None:
    """((x0, y0, x1, y1) box of the pad in continuous pixels, rim width) around ``mark``, or None.

    ``mark``: the mark's outline, (K, 1, 2) pixel indices in ``image`` (RGB). ``min_ratio`` …
    ``max_ratio``: the pad's size (√area) over the mark's hull's.
    """
    hull = cv2.convexHull(mark.astype(np.float32))
    mark_size = math.sqrt(max(cv2.contourArea(hull), 1.0))
    if mark_size > 1.25 * WORK_MARK_PX:  # measure big pads on a reduced copy: the cost goes with the area
        k = mark_size / WORK_MARK_PX
        x, y, w, h = cv2.boundingRect(hull)
        half = max(w, h) / 2 * max_ratio * 1.25 + 4 * k
        x0, y0, x1, y1 = _window(image.shape, x + w / 2, y + h / 2, half)
        small = cv2.resize(image[y0:y1, x0:x1], (max(1, round((x1 - x0) / k)), max(1, round((y1 - y0) / k))),
                           interpolation=cv2.INTER_AREA)
        sx, sy = (x1 - x0) / small.shape[1], (y1 - y0) / small.shape[0]
        moved = (mark.reshape(-1, 2) - [x0, y0] + 0.5) / [sx, sy] - 0.5
        found = _outline_at(small, moved.reshape(-1, 1, 2).astype(np.float32), min_ratio, max_ratio, min_contrast)
        if found is None:
            return None
        (bx0, by0, bx1, by1), contrast = found
        return (x0 + bx0 * sx, y0 + by0 * sy, x0 + bx1 * sx, y0 + by1 * sy), contrast
    return _outline_at(image, mark, min_ratio, max_ratio, min_contrast)


def _outline_at(image: np.ndarray, mark: np.ndarray, min_ratio: float, max_ratio: float,
                min_contrast: float) -> tuple[tuple[float, float, float, float], float] | None:
    hull = cv2.convexHull(mark.astype(np.float32))
    mark_size = math.sqrt(max(cv2.contourArea(hull), 1.0))
    m = cv2.moments(hull)
    if m["m00"] <= 0:
        return None
    cx, cy = m["m10"] / m["m00"], m["m01"] / m["m00"]
    x, y, w, h = cv2.boundingRect(hull)
    half = max(w, h) / 2 * max_ratio * 1.25 + 4
    x0, y0, x1, y1 = _window(image.shape, cx, cy, half)
    window = cv2.GaussianBlur(image[y0:y1, x0:x1], _LAB_BLUR, 0)
    lab = cv2.cvtColor(window, cv2.COLOR_RGB2Lab).astype(np.float32)
    shift = np.array([x0, y0], np.float32)
    mark_mask = np.zeros(lab.shape[:2], np.uint8)
    cv2.fillPoly(mark_mask, [np.round(mark.reshape(-1, 2) - shift).astype(np.int32)], 255)
    hull_mask = np.zeros_like(mark_mask)
    cv2.fillPoly(hull_mask, [np.round(hull.reshape(-1, 2) - shift).astype(np.int32)], 255)
    grow = max(1, int(round(0.04 * mark_size)))
    mark_wide = cv2.dilate(mark_mask, _disc_kernel(grow))
    band = cv2.dilate(hull_mask, _disc_kernel(max(2, int(round(0.12 * mark_size))))) & ~mark_wide
    core = cv2.erode(mark_mask, _disc_kernel(grow)) if mark_size > 12 else mark_mask
    if not band.any() or not core.any():
        return None
    pad_colour = np.median(lab[band > 0], axis=0)
    mark_colour = np.median(lab[core > 0], axis=0)
    contrast = float(np.linalg.norm(mark_colour - pad_colour))
    if contrast < min_contrast:
        return None
    to_pad = _squared_distance(lab, pad_colour)
    # How far a pixel of the pad may be from its colour: a few times the band's own spread (a
    # plain pad: a dozen units; a helipad painted on grass: more), never near the mark's colour.
    spread = float(np.median(np.sqrt(to_pad[band > 0])))
    tolerance = min(max(8.0, 6 + 4 * spread), 0.45 * contrast)
    similar = ((to_pad < tolerance * tolerance) | (mark_wide > 0)).astype(np.uint8)
    count, labels = cv2.connectedComponents(similar, connectivity=4)
    seeds = labels[(band > 0) & (similar > 0)]
    if seeds.size == 0:
        return None
    seed = np.bincount(seeds[seeds > 0]).argmax()
    region = (labels == seed).astype(np.uint8)
    if region[0].any() or region[-1].any() or region[:, 0].any() or region[:, -1].any():
        return None  # leaked out: the "pad" is the ground
    outline = _convex_outline(region, (cx - x0, cy - y0), mark_size, min_ratio, max_ratio)
    if outline is None:
        return None
    rim = _rim_width(lab, outline, pad_colour, mark_colour, mark_size)
    if rim:  # a ring printed on the pad, or its rim: more of the pad's colour outside it?
        wider = _beyond_rim(similar, outline, rim, (cx - x0, cy - y0), mark_size, min_ratio, max_ratio)
        if wider is not None:
            outline = wider
            rim = _rim_width(lab, outline, pad_colour, mark_colour, mark_size)
    bx, by, bw, bh = cv2.boundingRect(outline)
    return (x0 + bx - rim, y0 + by - rim, x0 + bx + bw + rim, y0 + by + bh + rim), float(contrast)


def _beyond_rim(similar: np.ndarray, outline: np.ndarray, rim: int, centre, mark_size: float, min_ratio: float,
                max_ratio: float) -> np.ndarray | None:
    """The pad's outline when the pad's colour goes on past a rim (None: it does not, or leaks)."""
    inside = np.zeros(similar.shape, np.uint8)
    cv2.fillPoly(inside, [outline.reshape(-1, 2)], 1)
    inside = cv2.dilate(inside, _disc_kernel(rim + 1))
    count, labels = cv2.connectedComponents(similar | inside, connectivity=4)
    region = (labels == labels[inside > 0].max()).astype(np.uint8)
    if region[0].any() or region[-1].any() or region[:, 0].any() or region[:, -1].any():
        return None
    if region.sum() < MIN_BEYOND_GROWTH * inside.sum():
        return None  # nothing of note beyond the rim
    return _convex_outline(region, centre, mark_size, min_ratio, max_ratio)


def _convex_outline(region: np.ndarray, centre, mark_size: float, min_ratio: float,
                    max_ratio: float) -> np.ndarray | None:
    contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return None
    contour = max(contours, key=cv2.contourArea)
    hull = cv2.convexHull(contour)
    area, hull_area = float(region.sum()), cv2.contourArea(hull)
    if hull_area <= 0 or area < 0.85 * hull_area:
        return None  # ragged: not a disc or a square
    size = math.sqrt(hull_area)
    if not min_ratio <= size / mark_size <= max_ratio:
        return None
    m = cv2.moments(hull)
    if math.hypot(m["m10"] / m["m00"] - centre[0], m["m01"] / m["m00"] - centre[1]) > 0.12 * size:
        return None  # not centred on the mark
    (_, _), (rw, rh), _ = cv2.minAreaRect(hull)
    if min(rw, rh) < 0.45 * max(rw, rh):
        return None  # a strip, not a pad seen up to ~60° off vertical
    return hull


def _rim_width(lab: np.ndarray, outline: np.ndarray, pad_colour, mark_colour, mark_size: float) -> int:
    """Pixels of mark-coloured rim just outside ``outline`` (0 if none)."""
    inside = np.zeros(lab.shape[:2], np.uint8)
    cv2.fillPoly(inside, [outline.reshape(-1, 2)], 255)
    distance = cv2.distanceTransform(255 - inside, cv2.DIST_L2, 3)
    like_mark = _squared_distance(lab, mark_colour) < _squared_distance(lab, pad_colour)
    limit = max(2, int(0.3 * mark_size))
    ring = np.ceil(distance).astype(np.int32).ravel()  # 0 inside, k on the k-th pixel ring outside
    near = ring <= limit
    totals = np.bincount(ring[near], minlength=limit + 1)
    marked = np.bincount(ring[near], weights=like_mark.ravel()[near], minlength=limit + 1)
    rim = 0
    for k in range(1, limit + 1):
        if totals[k] == 0:
            break
        if marked[k] >= 0.5 * totals[k]:
            rim = k
        elif rim or k > 2:  # the rim has ended (or never began: a blurred edge may take 2 px)
            break
    return rim


def _squared_distance(lab: np.ndarray, colour) -> np.ndarray:
    """Squared Lab distance of each pixel to ``colour`` (compared as squares: no square roots)."""
    d = lab - np.asarray(colour, np.float32)
    return np.einsum("ijk,ijk->ij", d, d)


def ellipse_box(cx: float, cy: float, a: float, b: float, angle: float) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) bounds of an ellipse with semi-axes ``a`` (along ``angle``, radians) and ``b``."""
    c, s = math.cos(angle), math.sin(angle)
    ex, ey = math.hypot(a * c, b * s), math.hypot(a * s, b * c)
    return cx - ex, cy - ey, cx + ex, cy + ey
