"""The camera's disturbance from its own frames: image rotation minus the recorded gimbal motion.

Between consecutive frames the camera turns by a rotation Q (in the first frame's camera axes:
x right, y down, z forward, DESIGN.md's r, b, d). Corners are tracked with pyramidal Lucas-Kanade
(forward and back, to drop bad tracks) outside the target's box, turned into unit bearing vectors
through the pinhole model, and Q is fitted to them by RANSAC over two-point Kabsch solutions, then
refined on the inliers. A distant scene moves only by rotation; the target and other moving
things are outliers.

A rotation vector ω = (ω_r, ω_b, ω_d) is what the gimbal's two axes would make of it at pitch θ
(a yaw change turns about the world vertical, a pitch change about the camera's right axis):
``ω = (Δθ, Δψ cos θ, −Δψ sin θ)``, so ``Δθ = ω_r``, ``Δψ = ω_b cos θ − ω_d sin θ`` (least squares)
and the rest, ``ω_b sin θ + ω_d cos θ``, is image roll no 2-axis gimbal makes. The disturbance is
this image motion minus the recorded angles' change, per frame period: the camera's angular rate
(deg/s, about the gimbal's yaw and pitch axes) that the recorded gimbal motion does not explain.
Where the recorded angles already hold the shake (a camera IMU's attitude), it is not in the
disturbance: the recorded motion explains it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from flightrl.dataset import schema


@dataclass(frozen=True)
class FlowSettings:
    max_corners: int = 250
    quality: float = 0.005
    min_distance_px: int = 8
    window_px: int = 15
    levels: int = 3
    max_fb_error_px: float = 0.7
    """Largest forward-backward disagreement of a kept track (pixels)."""
    inlier_px: float = 1.0
    """RANSAC: a track agrees with a rotation within this many pixels."""
    hypotheses: int = 100
    min_tracks: int = 12
    """Fewer inlier tracks than this: the step is not measured (and is interpolated)."""
    target_margin: float = 0.3
    """The target's box, grown by this share of its size on every side, is left out of the tracking."""
    max_width_px: int = 960
    """Frames wider than this are downscaled before tracking (the focal length with them)."""
    seed: int = 0
    """RANSAC's sampling seed: the same frames give the same estimate."""
    model: str = "homography"
    """homography: the rotation that moves the central region as the frame-to-frame homography does (a
    flat scene's parallax under translation included); rotation: a rotation fitted to all tracks."""
    centre_share: float = 0.4
    """homography: the central region, this share of the image's width and height."""


@dataclass
class EpisodeEstimate:
    """One episode's measured rates: row k is the mean over frames k → k + 1 (n − 1 rows)."""

    rate_dps: np.ndarray
    """(n − 1, 2) the disturbance, yaw and pitch rate (image motion − recorded motion)."""
    image_dps: np.ndarray
    """(n − 1, 2) the whole image motion as gimbal yaw and pitch rate."""
    gimbal_dps: np.ndarray
    """(n − 1, 2) the recorded angles' rate (what was removed)."""
    roll_dps: np.ndarray
    """(n − 1,) image roll rate (positive: clockwise about the optical axis)."""
    valid: np.ndarray
    """(n − 1,) measured (False: too few tracks; the row is interpolated from its neighbours)."""
    tracks: np.ndarray
    """(n − 1,) inlier tracks per step."""


def kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotations R (..., 3, 3) minimising Σ |b − R a|² over the pairs of unit vectors a, b (..., n, 3)."""
    h = np.swapaxes(a, -1, -2) @ b
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    fix = np.ones(d.shape + (3,))
    fix[..., 2] = d
    return np.swapaxes(vt, -1, -2) @ (fix[..., :, None] * np.swapaxes(u, -1, -2))


def fit_rotation(a: np.ndarray, b: np.ndarray, tol: float, hypotheses: int, rng: np.random.Generator):
    """RANSAC rotation with b ≈ R a (a, b: (n, 3) unit bearings); returns (R, inlier mask)."""
    n = len(a)
    pick = rng.integers(0, n, size=(hypotheses, 2))
    pick = pick[pick[:, 0] != pick[:, 1]]
    candidates = kabsch(a[pick], b[pick])  # (H, 3, 3)
    miss = b.T[None] - candidates @ a.T  # (H, 3, n)
    inliers = np.einsum("hkn,hkn->hn", miss, miss) < tol * tol
    best = inliers[np.argmax(inliers.sum(1))]
    for _ in range(2):  # refine on the inliers, then re-select them
        rotation = kabsch(a[best], b[best])
        miss = b - a @ rotation.T
        best = np.einsum("nk,nk->n", miss, miss) < tol * tol
    return rotation, best


def bearings(points: np.ndarray, f_px: float, width: int, height: int) -> np.ndarray:
    """Unit camera-frame rays (n, 3) of OpenCV pixel indices (n, 2) (continuous = index + ½, DESIGN.md)."""
    x = (points[:, 0] + 0.5 - width / 2.0) / f_px
    y = (points[:, 1] + 0.5 - height / 2.0) / f_px
    ray = np.stack([x, y, np.ones_like(x)], -1)
    return ray / np.linalg.norm(ray, axis=-1, keepdims=True)


def target_mask(shape: tuple[int, int], box_rows: list[np.ndarray], margin: float) -> np.ndarray:
    """uint8 mask, 0 inside each visible target box (grown by ``margin``), 255 elsewhere."""
    mask = np.full(shape, 255, np.uint8)
    h, w = shape
    for row in box_rows:
        if row[schema.TVIS] <= 0:
            continue
        cx, cy, bw, bh = row[:4] * np.array([w, h, w, h])
        gx, gy = bw * (0.5 + margin), bh * (0.5 + margin)
        x0, x1 = int(max(cx - gx, 0)), int(min(np.ceil(cx + gx), w))
        y0, y1 = int(max(cy - gy, 0)), int(min(np.ceil(cy + gy), h))
        mask[y0:y1, x0:x1] = 0
    return mask


def camera_rotation(prev: np.ndarray, cur: np.ndarray, mask: np.ndarray, f_px: float, s: FlowSettings,
                    rng: np.random.Generator) -> tuple[np.ndarray | None, int]:
    """The camera's rotation vector (rad, first frame's axes) from grey frame ``prev`` to ``cur``, and its inliers."""
    h, w = prev.shape
    corners = cv2.goodFeaturesToTrack(prev, s.max_corners, s.quality, s.min_distance_px, mask=mask)
    if corners is None or len(corners) < s.min_tracks:
        return None, 0
    lk = {"winSize": (s.window_px, s.window_px), "maxLevel": s.levels,
          "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)}
    nxt, ok, _ = cv2.calcOpticalFlowPyrLK(prev, cur, corners, None, **lk)
    back, ok_back, _ = cv2.calcOpticalFlowPyrLK(cur, prev, nxt, None, **lk)
    p0, p1 = corners.reshape(-1, 2), nxt.reshape(-1, 2)
    good = (ok.ravel() > 0) & (ok_back.ravel() > 0) & (np.linalg.norm(back.reshape(-1, 2) - p0, axis=1)
                                                        < s.max_fb_error_px)
    inside = (p1[:, 0] >= 0) & (p1[:, 0] < w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] < h - 1)
    good &= inside
    good[inside] &= mask[p1[inside, 1].astype(int), p1[inside, 0].astype(int)] > 0  # not into the target
    if good.sum() < s.min_tracks:
        return None, 0
    if s.model == "rotation":
        a, b = bearings(p0[good], f_px, w, h), bearings(p1[good], f_px, w, h)
        r, inliers = fit_rotation(a, b, s.inlier_px / f_px, s.hypotheses, rng)
    else:
        r, inliers = centre_rotation(p0[good], p1[good], f_px, w, h, s)
    if r is None or inliers.sum() < s.min_tracks:
        return None, int(0 if inliers is None else inliers.sum())
    # Bearings of fixed points turn against the camera: b = Qᵀ a, so the camera's rotation is Rᵀ.
    rotvec, _ = cv2.Rodrigues(r.T)
    return rotvec.ravel(), int(inliers.sum())


def centre_rotation(p0: np.ndarray, p1: np.ndarray, f_px: float, w: int, h: int, s: FlowSettings):
    """The rotation that moves the image's central region as the frame-to-frame homography does, and its inliers.

    A homography (RANSAC) follows a camera over a flat scene exactly, translation included; its motion
    of a grid over the central ``centre_share`` of the image, as bearings, gives the rotation
    (Kabsch) that displaces the aimed-at region as the camera did. For a pure rotation it is that
    rotation.
    """
    hom, mask = cv2.findHomography(p0, p1, cv2.RANSAC, s.inlier_px, maxIters=2000, confidence=0.999)
    if hom is None:
        return None, None
    half = 0.5 * s.centre_share
    gx, gy = np.meshgrid(np.linspace(-half, half, 5) * w, np.linspace(-half, half, 5) * h)
    grid = np.stack([gx.ravel() + w / 2.0 - 0.5, gy.ravel() + h / 2.0 - 0.5], -1)
    moved = cv2.perspectiveTransform(grid[None].astype(np.float64), hom)[0]
    return kabsch(bearings(grid, f_px, w, h), bearings(moved, f_px, w, h)), mask.ravel() > 0


def gimbal_axes(rotvec: np.ndarray, pitch_deg) -> np.ndarray:
    """(..., 3) camera rotation vectors (rad) → (..., 3) yaw, pitch and roll changes (deg) at pitch θ."""
    theta = np.radians(np.asarray(pitch_deg, dtype=np.float64))
    st, ct = np.sin(theta), np.cos(theta)
    wr, wb, wd = np.moveaxis(np.asarray(rotvec, dtype=np.float64), -1, 0)
    return np.degrees(np.stack([wb * ct - wd * st, wr, wb * st + wd * ct], -1))


def _grey(rgb: np.ndarray, scale: float) -> np.ndarray:
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    if scale != 1.0:
        grey = cv2.resize(grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return grey


def image_motion(frames: Iterable[np.ndarray], target: np.ndarray, pitch_deg: np.ndarray, f_px: float,
                 settings: FlowSettings = FlowSettings()) -> tuple[np.ndarray, np.ndarray]:
    """The image's rotation between consecutive frames as gimbal (yaw, pitch, roll) changes, degrees.

    ``frames``: the episode's RGB frames in order; ``target``: its (n, 6) boxes (masked out);
    ``pitch_deg``: (n,) the camera's pitch (the recorded angles). Returns ((n − 1, 3) changes, NaN
    where not measured, (n − 1,) inlier tracks).
    """
    rng = np.random.default_rng(settings.seed)
    changes, tracks, prev, scale = [], [], None, 1.0
    for k, rgb in enumerate(frames):
        if prev is None:
            scale = min(1.0, settings.max_width_px / rgb.shape[1])
        grey = _grey(rgb, scale)
        if prev is not None:
            mask = target_mask(prev.shape, [target[k - 1], target[k]], settings.target_margin)
            rotvec, inliers = camera_rotation(prev, grey, mask, f_px * scale, settings, rng)
            theta = 0.5 * (pitch_deg[k - 1] + pitch_deg[k])
            changes.append(np.full(3, np.nan) if rotvec is None else gimbal_axes(rotvec, theta))
            tracks.append(inliers)
        prev = grey
    return np.array(changes).reshape(-1, 3), np.array(tracks, dtype=np.int64)


def fill_gaps(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, k) with NaN rows → the rows linearly interpolated (held at the ends; zero if none is valid), valid mask."""
    valid = ~np.isnan(x).any(-1)
    if not valid.any():
        return np.zeros_like(x), valid
    idx = np.arange(len(x))
    out = np.stack([np.interp(idx, idx[valid], x[valid, j]) for j in range(x.shape[1])], -1)
    return out, valid


def estimate_episode(frames: Iterable[np.ndarray], state: np.ndarray, target: np.ndarray, fps: float, f_px: float,
                     settings: FlowSettings = FlowSettings()) -> EpisodeEstimate:
    """One episode's disturbance: the image's rotation rate minus the recorded angles' rate (deg/s)."""
    state = np.asarray(state, dtype=np.float64)
    changes, tracks = image_motion(frames, target, state[:, 1], f_px, settings)
    return remove_gimbal(changes, tracks, state, fps)


def remove_gimbal(changes: np.ndarray, tracks: np.ndarray, state: np.ndarray, fps: float) -> EpisodeEstimate:
    """The image motion (``image_motion``'s changes, NaN where unmeasured) minus the recorded angles' change."""
    changes, valid = fill_gaps(changes)
    gimbal = np.diff(np.asarray(state, dtype=np.float64), axis=0) * fps
    image = changes[:, :2] * fps
    return EpisodeEstimate(rate_dps=image - gimbal, image_dps=image, gimbal_dps=gimbal, roll_dps=changes[:, 2] * fps,
                           valid=valid, tracks=tracks)


def held_ends(state: np.ndarray, min_steps: int = 3) -> np.ndarray:
    """(n − 1,) steps at an episode's start or end over which the recorded angles do not change at all.

    Ingest holds a stream's first and last values over frames it does not cover: a telemetry that
    starts late or ends early leaves the angles exactly constant there, and the image's motion
    there is not the disturbance. Runs shorter than ``min_steps`` are left alone.
    """
    still = np.all(np.diff(np.asarray(state), axis=0) == 0, axis=1)
    held = np.zeros(len(still), bool)
    if still.all():  # never moved: fixed angles, nothing held
        return held
    first, last = int(np.argmin(still)), int(np.argmin(still[::-1]))
    if first >= min_steps:
        held[:first] = True
    if last >= min_steps:
        held[len(still) - last:] = True
    return held


def fit_span(valid: np.ndarray) -> slice:
    """The rows from the first to the last measured one (what a model is fitted to)."""
    rows = np.flatnonzero(valid)
    return slice(int(rows[0]), int(rows[-1]) + 1) if len(rows) else slice(0, 0)


def second_estimate(aircraft: np.ndarray | None, fps: float, disturbance: np.ndarray) -> dict | None:
    """Agreement of the image disturbance with the aircraft attitude's rate (a log's ATTD or IMU), where logged.

    The aircraft's (yaw, pitch) rate is what an unstabilised camera would see; a stabilised gimbal
    cancels most of it. Reports each axis' RMS and their correlation with the image estimate.
    """
    if aircraft is None or len(aircraft) < 3:
        return None
    body = np.diff(np.asarray(aircraft, dtype=np.float64)[:, [2, 1]], axis=0) * fps
    out = {"source": "aircraft attitude (observation.aircraft)", "aircraft_rms_dps": [], "image_rms_dps": [],
           "correlation": []}
    for j in range(2):
        a, b = body[:, j] - body[:, j].mean(), disturbance[:, j] - disturbance[:, j].mean()
        denom = float(np.sqrt(np.sum(a * a) * np.sum(b * b)))
        out["aircraft_rms_dps"].append(float(np.sqrt(np.mean(body[:, j] ** 2))))
        out["image_rms_dps"].append(float(np.sqrt(np.mean(disturbance[:, j] ** 2))))
        out["correlation"].append(float(np.sum(a * b) / denom) if denom > 0 else 0.0)
    return out
