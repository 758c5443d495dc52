"""Centre marks of plain landing platforms: a cross (or an X: the same shape turned) and a ring.

Both scores are rotation- and scale-invariant and tolerate the perspective of views up to
~50° off vertical; each is 0 for anything else and up to 1 for a clean mark. The pad detector
(``pad.py``) then requires a plain, convex platform around the mark (``pad_outline.py``), which
is what keeps crosses and rings of the ground itself (road marks, wheels, manholes) out.
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def cross_score(contour: np.ndarray) -> float:
    """A plus sign: four deep notches of similar depth, a quarter turn apart around the
    centroid, solidity 0.3–0.65 (arms 0.12–0.25 of its span)."""
    if len(contour) < 8:
        return 0.0
    as_int = np.round(contour).astype(np.int32) if contour.dtype != np.int32 else contour
    area = cv2.contourArea(as_int)
    hull_area = cv2.contourArea(cv2.convexHull(as_int))
    if area <= 0 or hull_area <= 0 or not 0.28 <= area / hull_area <= 0.7:
        return 0.0
    try:
        defects = cv2.convexityDefects(as_int, cv2.convexHull(as_int, returnPoints=False))
    except cv2.error:
        return 0.0
    if defects is None:
        return 0.0
    depth = defects[:, 0, 3] / 256.0
    deep = defects[depth > 0.15 * math.sqrt(hull_area), 0]
    if len(deep) != 4:
        return 0.0
    d = deep[:, 3] / 256.0
    points = as_int.reshape(-1, 2).astype(np.float64)
    m = cv2.moments(as_int)
    centroid = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
    corners = np.array([points[f] for _, _, f, _ in deep])  # the notches' deepest points
    angles = np.sort(np.arctan2(*(corners - centroid).T[::-1]))
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2 * math.pi]))
    # Perspective squeezes the quarter turns; up to ~50° off vertical they stay within 0.5 rad.
    regular = max(0.0, 1.0 - float(np.abs(gaps - math.pi / 2).max()) / 0.6)
    spread = np.linalg.norm(corners - centroid, axis=1)
    centred = float(spread.min() / max(spread.max(), 1e-9))
    return float(d.min() / d.max()) * regular * centred


def ring_score(contour: np.ndarray, inner: np.ndarray | None) -> float:
    """A ring: an elliptical outline with an elliptical hole, concentric, 0.4–0.85 of its size.

    ``inner``: the hole's outline (None: no hole found, score 0)."""
    if inner is None or len(contour) < 6 or len(inner) < 5:
        return 0.0
    hole = cv2.contourArea(inner) / max(cv2.contourArea(contour), 1e-9)
    if not 0.1 <= hole <= 0.8:  # (0.4 … 0.88)², with room for pixelation
        return 0.0
    outer_fit, inner_fit = _ellipse_fit(contour), _ellipse_fit(inner)
    if outer_fit is None or inner_fit is None:
        return 0.0
    (ocx, ocy), (oa, ob), oq = outer_fit
    (icx, icy), (ia, ib), iq = inner_fit
    ratio = math.sqrt(ia * ib) / max(math.sqrt(oa * ob), 1e-9)
    if not 0.4 <= ratio <= 0.88:
        return 0.0
    offset = math.hypot(ocx - icx, ocy - icy) / max(math.sqrt(oa * ob), 1e-9)
    if offset > 0.12:
        return 0.0
    if min(oa, ob) < 0.55 * max(oa, ob):
        return 0.0  # a circle seen more than ~55° off vertical, or not a circle
    return oq * iq * max(0.0, 1.0 - offset / 0.12)


def _ellipse_fit(contour: np.ndarray):
    """((cx, cy), (axis, axis), quality): how well the outline fills its fitted ellipse (1 = exactly)."""
    points = contour.reshape(-1, 2).astype(np.float32)
    if len(points) < 5:
        return None
    (cx, cy), (a, b), _ = cv2.fitEllipse(points)
    area = cv2.contourArea(points)
    ellipse_area = math.pi * a * b / 4
    if ellipse_area <= 0 or a <= 0 or b <= 0:
        return None
    fill = area / ellipse_area
    hull_area = cv2.contourArea(cv2.convexHull(points))
    solidity = area / hull_area if hull_area > 0 else 0.0
    quality = max(0.0, 1.0 - abs(1.0 - fill) / 0.35) * max(0.0, 1.0 - (1.0 - solidity) / 0.2)
    return (cx, cy), (a, b), quality
