"""Around a mark without a grown pad outline: a ring of its colour, or a plain pad, by sampling.

An H whose pad has no plain outline (a helipad painted on grass or concrete; a pad whose rim
touches the ground's colour) is still a pad when a ring of the H's own colour surrounds it,
concentric, at about the pad's radius. The ring is looked for along the ellipses through the
H's own perspective (``H``'s height along its posts, its width across, as the fallback disc of
``pad.py`` uses): the grey level is sampled at ``ANGLES`` angles on each of the ellipses of
``SCALES`` (diameter / H height), and a ring is the scale where the samples stand out — in the
H's polarity — from both the ellipse ``GAP`` further in and the one ``GAP`` further out, by
``MIN_CONTRAST`` grey levels or more, at ``MIN_COVER`` of the angles or more (a ring may be
broken by glare or worn paint, not half missing). Its outer edge is the pad's.

Without a ring, the H is a pad's when the ellipses just outside it (``PLAIN_SCALES``) are
plain — their samples' median absolute deviation at most ``MAX_PLAIN_SPREAD`` of their
contrast with the H, that contrast ``MIN_PLAIN_CONTRAST`` or more: a pad whose outline could
not be grown (its colour runs into the ground's somewhere), not an H-shaped patch of texture.

Such a plain pad (around an H, or a platform's centre mark) is measured along ``RAYS`` rays
from the mark (``radial_extent``): each ends where it leaves the pad's colour, the rays that
disagree with the others' median are dropped (where the pad's colour runs into the ground's),
and the ends of the rest bound the pad.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from flightrl.ingest.detect.pad_outline import ellipse_box

SCALES = np.linspace(1.3, 2.8, 31)
"""Ring diameters tried, in H heights (painted helipads: 1.6–2.2)."""
GAP = 0.3
"""How far (in H heights of diameter) the ground is sampled either side of the ring."""
ANGLES = 48
MIN_CONTRAST = 12.0
MIN_COVER = 0.65


def ring_diameter(gray: np.ndarray, centre, axis, height: float, width: float, polarity: int) -> float | None:
    """The outer diameter (in H heights) of a ring of polarity ``polarity`` (+1 lighter than the
    ground, -1 darker) around an H at ``centre`` (full-resolution pixel indices) with posts along
    unit vector ``axis``, ``height`` long and ``width`` across; None if there is none."""
    scales = np.concatenate([SCALES - GAP, SCALES, SCALES + GAP])
    profile = _sample(gray, centre, axis, height, width, scales).reshape(3, len(SCALES), ANGLES)
    inner, ring, outer = polarity * profile[0], polarity * profile[1], polarity * profile[2]
    stands_out = (ring - np.maximum(inner, outer)) >= MIN_CONTRAST
    cover = stands_out.mean(axis=1)
    best = int(np.argmax(cover))
    if cover[best] < MIN_COVER:
        return None
    last = best  # the ring's outer edge: the largest scale still standing out as well
    while last + 1 < len(SCALES) and cover[last + 1] >= MIN_COVER:
        last += 1
    return float(SCALES[last] + GAP / 3)


def _sample(gray: np.ndarray, centre, axis, height: float, width: float, scales: np.ndarray) -> np.ndarray:
    """Grey levels (len(scales) × ANGLES, bilinear) on ellipses of diameters ``scales`` × the H's
    height along ``axis`` and × its width across."""
    theta = np.linspace(0, 2 * math.pi, ANGLES, endpoint=False)
    along, across = np.cos(theta), np.sin(theta)
    ax, ay = axis
    radii = scales[:, None] / 2
    u = radii * height * along  # along the posts
    v = radii * width * across
    xs = (centre[0] + u * ax - v * ay).astype(np.float32)
    ys = (centre[1] + u * ay + v * ax).astype(np.float32)
    return cv2.remap(gray, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)


ELLIPSE_ANGLES = 64
ELLIPSE_REACH = (0.5, 1.6)
"""Radii searched for a ring along each ray, in H sizes (the H's longer side)."""
ELLIPSE_STEP = 0.5
"""Pixels between two samples along a ray."""
MAX_RING_OFFSET = 0.15
"""Most distance between the fitted ring's centre and the H's, in H sizes."""
MIN_RING_ASPECT = 0.45
"""Least minor / major axis of the fitted ring (a disc seen up to ~60° off vertical)."""


def ring_ellipse(gray: np.ndarray, centre, size: float, polarity: int, h_outline: np.ndarray):
    """The ring of polarity ``polarity`` around an H, fitted as an ellipse: ``(x0, y0, x1, y1)``
    of its outer edge (continuous pixels of ``gray``: index + 0.5) or None.

    ``ring_diameter`` samples ellipses shaped by the H's own perspective and its typical width;
    a thin painted ring is missed where the H is narrower or wider than typical, or where its
    outline is ragged. Here each of ``ELLIPSE_ANGLES`` rays from the H's centre (``size``: the
    H's longer side, ``h_outline``: its outline, both in ``gray``'s pixels) has its own peak:
    the sample past the H that stands out most, in the H's polarity, from the samples a ring's
    half-width either side. An ellipse is fitted to the peaks standing out by ``MIN_CONTRAST``
    or more (twice more, dropping the fifth that fit worst), and it is a ring when
    ``MIN_COVER`` of the rays have such a peak on it, its centre is the H's and its axes are a
    disc's in perspective.
    """
    theta = np.linspace(0, 2 * math.pi, ELLIPSE_ANGLES, endpoint=False)
    radii = np.arange(ELLIPSE_REACH[0] * size, ELLIPSE_REACH[1] * size, ELLIPSE_STEP)
    gap = max(2, round((1 + 0.1 * size) / ELLIPSE_STEP))  # samples: past a ring's half-width
    if len(radii) <= 2 * gap:
        return None
    xs = (centre[0] + radii[:, None] * np.cos(theta)).astype(np.float32)
    ys = (centre[1] + radii[:, None] * np.sin(theta)).astype(np.float32)
    profile = polarity * cv2.remap(gray.astype(np.float32), xs, ys, cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REPLICATE)
    h_mask = np.zeros(gray.shape, np.uint8)
    cv2.fillPoly(h_mask, [np.round(h_outline.reshape(-1, 2)).astype(np.int32)], 1)
    on_h = cv2.remap(cv2.dilate(h_mask, np.ones((3, 3), np.uint8)), xs, ys, cv2.INTER_NEAREST,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
    past_h = np.where(on_h.any(0), len(radii) - np.argmax(on_h[::-1], 0), 0)  # first sample off the H
    stand_out = profile[gap:-gap] - np.maximum(profile[: -2 * gap], profile[2 * gap :])
    index = np.arange(gap, len(radii) - gap)[:, None]
    stand_out[index < past_h[None] + gap] = -np.inf  # the ground between the H and the ring first
    peak = np.argmax(stand_out, axis=0)
    strong = stand_out[peak, np.arange(ELLIPSE_ANGLES)] >= MIN_CONTRAST
    if strong.mean() < MIN_COVER:
        return None
    r = radii[peak + gap]
    points = np.stack([centre[0] + r * np.cos(theta), centre[1] + r * np.sin(theta)], 1).astype(np.float32)
    used = strong
    for _ in range(3):
        (ex, ey), axes, degrees = cv2.fitEllipse(points[used])
        if min(axes) <= 0:
            return None
        off = _off_ellipse(points, (ex, ey), axes, degrees)
        tolerance = max(1.5, 0.03 * sum(axes) / 2)
        used = strong & (off <= max(tolerance, float(np.percentile(off[used], 80))))
    on_ring = strong & (off <= tolerance)
    if (on_ring.mean() < MIN_COVER or math.hypot(ex - centre[0], ey - centre[1]) > MAX_RING_OFFSET * size
            or min(axes) < MIN_RING_ASPECT * max(axes)):
        return None
    grow = 1 + 0.02 * sum(axes) / 2  # the ring's centre line to its outer edge
    return ellipse_box(ex + 0.5, ey + 0.5, axes[0] / 2 + grow, axes[1] / 2 + grow, math.radians(degrees))


def _off_ellipse(points: np.ndarray, centre, axes, degrees: float) -> np.ndarray:
    """About how far (pixels) each point lies off an ellipse (OpenCV's centre, full axes, angle)."""
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    d = points - np.float32(centre)
    u, v = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
    rho = np.hypot(u / (axes[0] / 2), v / (axes[1] / 2))  # 1 on the ellipse
    return np.abs(rho - 1) * (axes[0] + axes[1]) / 4


PLAIN_SCALES = np.array([1.5, 1.65])
"""Ellipses sampled for a plain pad around an H (its corners reach ~1.35 H heights across)."""
MAX_PLAIN_SPREAD = 0.1
MIN_PLAIN_CONTRAST = 50.0


def plain_around(gray: np.ndarray, centre, axis, height: float, width: float, h_level: float) -> bool:
    """Whether the pad around an H (grey level ``h_level``; geometry as ``ring_diameter``) is plain."""
    samples = _sample(gray, centre, axis, height, width, PLAIN_SCALES).ravel()
    level = float(np.median(samples))
    contrast = abs(level - h_level)
    spread = float(np.median(np.abs(samples - level)))
    return contrast >= MIN_PLAIN_CONTRAST and spread <= MAX_PLAIN_SPREAD * contrast


RAYS = 32
RAY_STEPS = np.linspace(1.15, 4.0, 39)
"""Radii sampled along each ray, in mark radii (a platform's mark is 0.3–0.45 of its width)."""
MIN_RAYS = 0.8
"""Least share of the rays that must leave the pad's colour inside the reach (no leak)."""
MIN_RADIAL_RATIO = 1.6
"""Least pad radius, in mark radii, of a pad measured along rays."""
MAX_PAD_SPREAD = 10.0
MIN_EDGE_CONTRAST = 25.0


def radial_extent(image: np.ndarray, centre, radius: float,
                  min_ratio: float = MIN_RADIAL_RATIO) -> tuple[float, float, float, float] | None:
    """(x0, y0, x1, y1) of the plain pad around a mark of ``radius`` (pixels) at ``centre``
    (pixel indices of ``image``, RGB), found along ``RAYS`` rays: the pad's colour is the median
    just outside the mark, each ray ends where two samples in a row leave it, and the box bounds
    the ends of the rays that agree with their median. None where the pad is not plain, the
    rays run out of reach (the pad's colour is the ground's), the pad is under ``min_ratio``
    mark radii, or the ground does not contrast."""
    reach = int(radius * RAY_STEPS[-1]) + 3
    x0, y0 = max(int(centre[0]) - reach, 0), max(int(centre[1]) - reach, 0)
    window = image[y0 : int(centre[1]) + reach + 1, x0 : int(centre[0]) + reach + 1]
    lab = cv2.cvtColor(window, cv2.COLOR_RGB2Lab) if window.ndim == 3 else window
    theta = np.linspace(0, 2 * math.pi, RAYS, endpoint=False)
    radii = radius * RAY_STEPS[:, None]
    xs = (centre[0] - x0 + radii * np.cos(theta)).astype(np.float32)
    ys = (centre[1] - y0 + radii * np.sin(theta)).astype(np.float32)
    samples = cv2.remap(lab, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    samples = samples.reshape(len(RAY_STEPS), RAYS, -1)
    pad = np.median(samples[:3].reshape(-1, samples.shape[-1]), axis=0)
    distance = np.linalg.norm(samples - pad, axis=-1)
    spread = float(np.median(distance[:3]))
    if spread > MAX_PAD_SPREAD:
        return None
    off = distance > max(10.0, 6 + 4 * spread)
    leaves = off[2:-1] & off[3:]  # two in a row, from the third sample on
    left = leaves.any(axis=0)
    if left.mean() < MIN_RAYS:
        return None
    end = np.argmax(leaves, axis=0) + 2  # the last sample on the pad, per ray
    ground = distance[np.minimum(end + 2, len(RAY_STEPS) - 1), np.arange(RAYS)][left]
    if float(np.median(ground)) < MIN_EDGE_CONTRAST:
        return None
    edge = (RAY_STEPS[end] + RAY_STEPS[end + 1]) / 2
    typical = float(np.median(edge[left]))
    if typical < min_ratio:
        return None
    kept = left & (edge > 0.7 * typical) & (edge < 1.4 * typical)
    if kept.mean() < MIN_RAYS:
        return None
    px = centre[0] + radius * edge[kept] * np.cos(theta[kept])
    py = centre[1] + radius * edge[kept] * np.sin(theta[kept])
    return float(px.min()) + 0.5, float(py.min()) + 0.5, float(px.max()) + 0.5, float(py.max()) + 0.5
