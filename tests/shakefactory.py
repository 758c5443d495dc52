"""Camera shake with a known truth, and recordings made by warping a real frame with it.

``known_shake`` is a sum of sinusoids plus coloured (AR(1)) noise plus one gust per axis, as yaw and
pitch rates (deg/s). ``warped_recording`` turns a real aerial photograph into the frames a gimbal
camera would record while its gimbal moves as logged and the shake moves it further: each frame is
the photograph re-projected through the pure rotation between a reference camera and the frame's
camera (a rotation needs no depth, so the warp is exact), with a bright moving target pasted on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from flightrl.env.camera import camera_basis


@dataclass
class Shake:
    fps: float
    rate_dps: np.ndarray
    """(n, 2) yaw, pitch shake rate at the frame times."""
    tones_hz: list[list[float]] = field(default_factory=list)
    """Per axis, the sinusoids' frequencies, strongest first."""

    def angles(self) -> np.ndarray:
        """(n, 2) the shake's angle (deg), integrated from 0 with the trapezoid rule."""
        steps = 0.5 * (self.rate_dps[1:] + self.rate_dps[:-1]) / self.fps
        return np.concatenate([np.zeros((1, 2)), np.cumsum(steps, 0)])

    def frame_rates(self) -> np.ndarray:
        """(n − 1, 2) the mean rate between consecutive frames: what a frame-to-frame measurement sees."""
        return np.diff(self.angles(), axis=0) * self.fps


def known_shake(n: int, fps: float, *, seed: int = 0, noise_dps: float = 1.0) -> Shake:
    """Yaw: 3.0 deg/s at 2.3 Hz + 2.0 at 4.1 Hz, a +10 deg/s 1 s gust at a third of the way; pitch: 2.5 at 1.7 Hz
    + 1.5 at 3.3 Hz, a −8 deg/s gust at two thirds; both + AR(1) noise (φ 0.9, std ``noise_dps``)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    spec = [((3.0, 2.3, 0.3), (2.0, 4.1, 1.0), n / 3 / fps, 10.0), ((2.5, 1.7, 2.0), (1.5, 3.3, 0.5), 2 * n / 3 / fps, -8.0)]
    axes = []
    for tone_a, tone_b, gust_t, gust_peak in spec:
        coloured = np.zeros(n)
        kicks = rng.standard_normal(n) * np.sqrt(1 - 0.81) * noise_dps
        for k in range(1, n):
            coloured[k] = 0.9 * coloured[k - 1] + kicks[k]
        gust = np.where((t >= gust_t) & (t < gust_t + 1.0), gust_peak * np.sin(np.pi * (t - gust_t)), 0.0)
        waves = sum(a * np.sin(2 * np.pi * f * t + p) for a, f, p in (tone_a, tone_b))
        axes.append(waves + coloured + gust)
    return Shake(fps, np.stack(axes, 1), [[2.3, 4.1], [1.7, 3.3]])


def camera_matrix(f: float, width: int, height: int) -> np.ndarray:
    """Intrinsics in OpenCV's pixel indices (continuous pixel = index + ½, DESIGN.md)."""
    return np.array([[f, 0.0, width / 2.0 - 0.5], [0.0, f, height / 2.0 - 0.5], [0.0, 0.0, 1.0]])


def rotation(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """Camera → world rotation: columns right, down, forward (DESIGN.md's r, b, d)."""
    d, r, b = camera_basis(yaw_deg, pitch_deg)
    return np.column_stack([r, b, d])


@dataclass
class Recording:
    frames: list[np.ndarray]
    state: np.ndarray
    """(n, 2) the logged gimbal angles (without the shake)."""
    target: np.ndarray
    """(n, 6) the pasted target's box, as observation.target."""
    f_px: float
    fps: float


def warped_recording(photo: np.ndarray, gimbal: np.ndarray, shake: Shake, *, width: int = 320, height: int = 180,
                     hfov_deg: float = 50.0) -> Recording:
    """Frames of a camera whose pose is ``gimbal`` (n, 2) + the shake's angles, looking at ``photo``.

    The photograph is the view of a reference camera at the mean gimbal pose with the same focal
    length; a 24-px white square with a dark centre moves across the frames as the target.
    """
    n = len(gimbal)
    f = width / 2.0 / np.tan(np.radians(hfov_deg) / 2.0)
    ref_h, ref_w = photo.shape[:2]
    k_ref, k_view = camera_matrix(f, ref_w, ref_h), camera_matrix(f, width, height)
    m_ref = rotation(*gimbal.mean(0))
    pose = gimbal + shake.angles()
    frames, target = [], np.zeros((n, 6), np.float32)
    for k in range(n):
        view_to_ref = k_ref @ m_ref.T @ rotation(*pose[k]) @ np.linalg.inv(k_view)
        frame = cv2.warpPerspective(photo, view_to_ref, (width, height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                    borderMode=cv2.BORDER_REFLECT)
        cx, cy = width * (0.3 + 0.4 * k / n), height * (0.5 + 0.2 * np.sin(k / 15.0))
        x0, y0 = int(cx) - 12, int(cy) - 12
        frame[y0:y0 + 24, x0:x0 + 24] = 245
        frame[y0 + 8:y0 + 16, x0 + 8:x0 + 16] = 30
        frames.append(frame)
        target[k] = (cx / width, cy / height, 24 / width, 24 / height, 0.9, 1.0)
    return Recording(frames, gimbal.astype(np.float64), target, float(f), shake.fps)
