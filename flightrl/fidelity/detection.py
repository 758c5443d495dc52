"""Detector fidelity: miss runs and centre jitter of the recording against the env's emulated detector.

Both sides are measured by the same functions. *Miss runs* are the maximal runs of frames without a
box. *Jitter* is the per-frame centre error a white jitter of that std would give: where three
consecutive frames are boxed, ``c_k − (c_{k−1} + c_{k+1}) / 2`` has variance 1.5 σ² (smooth motion
cancels). The recording's boxes also move with the camera's own shake, which is not the detector's:
where the camera's frame-to-frame rotation is known (the measured disturbance plus the recorded
angles) each step's centre change is taken net of the shift that rotation gives (``camera_shift``).
The emulation runs the env's own miss chain and jitter (``flightrl.env.detection``, from the
dataset's ``DetectionStats``) over the recorded centre track, smoothed, for as many frames.

Also here: the target's ground motion statistics (speed, acceleration, turn rate) that path
``fitted`` is compared by.
"""

from __future__ import annotations

import numpy as np

from flightrl.dataset import schema
from flightrl.env import noise
from flightrl.env.detection import DetectorNoise, detector_missing, jitter
from flightrl.env.target import FITTED_CUTOFF_HZ, lowpass

EMULATION_KEY = 2024


def miss_runs(visible: np.ndarray) -> np.ndarray:
    """Lengths of the maximal runs of False in ``visible``."""
    miss = ~np.asarray(visible, dtype=bool)
    edges = np.diff(np.concatenate([[0], miss.astype(np.int8), [0]]))
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


def centre_jitter(centre: np.ndarray, visible: np.ndarray, shift: np.ndarray | None = None) -> float:
    """Per-frame centre error std (normalised image units, both axes pooled) from second differences,
    each step's change net of ``shift`` (n − 1, 2) where given (the camera's own motion of the image)."""
    v = np.asarray(visible, dtype=bool)
    three = v[:-2] & v[1:-1] & v[2:]
    if three.sum() < 3:
        return 0.0
    step = np.diff(centre, axis=0) - (0.0 if shift is None else shift)
    residual = 0.5 * (step[:-1] - step[1:])
    return float(np.sqrt(np.mean(residual[three] ** 2) / 1.5))


def camera_shift(target: np.ndarray, changes_deg: np.ndarray, pitch_deg: np.ndarray, f_px: float, width: int,
                 height: int) -> np.ndarray:
    """(n − 1, 2) how far each frame's box centre moves (normalised units) by the camera's rotation alone.

    ``changes_deg`` (n − 1, 3): the camera's yaw, pitch and roll change per step (the image motion the
    disturbance was measured from, ``flightrl.fidelity.disturbance.gimbal_axes``'s axes).
    """
    import cv2

    theta = np.radians(0.5 * (pitch_deg[:-1] + pitch_deg[1:]))
    dyaw, dpitch, roll = np.radians(np.asarray(changes_deg, dtype=np.float64)).T
    st, ct = np.sin(theta), np.cos(theta)
    omega = np.stack([dpitch, dyaw * ct + roll * st, -dyaw * st + roll * ct], -1)  # gimbal_axes inverted
    x = (target[:-1, schema.TX] - 0.5) * width / f_px
    y = (target[:-1, schema.TY] - 0.5) * height / f_px
    rays = np.stack([x, y, np.ones_like(x)], -1)
    moved = np.stack([cv2.Rodrigues(w)[0].T @ r for w, r in zip(omega, rays, strict=True)])
    u = moved[:, 0] / moved[:, 2] * f_px / width - (x * f_px / width)
    v = moved[:, 1] / moved[:, 2] * f_px / height - (y * f_px / height)
    return np.stack([u, v], -1)


def detection_stats(centre: np.ndarray, visible: np.ndarray, shift: np.ndarray | None = None) -> dict:
    runs = miss_runs(visible)
    return {"frames": int(len(visible)), "miss_rate": float(1.0 - np.mean(visible)) if len(visible) else 0.0,
            "miss_runs": int(len(runs)), "miss_run_mean": float(runs.mean()) if len(runs) else 0.0,
            "miss_run_p95": float(np.percentile(runs, 95)) if len(runs) else 0.0,
            "miss_run_max": int(runs.max(initial=0)), "jitter": centre_jitter(centre, visible, shift),
            "miss_run_lengths": np.bincount(runs, minlength=2)[1:].tolist()}


def smooth_centres(target: np.ndarray, window: int = 5) -> np.ndarray:
    """(n, 2) the recorded box centres, misses interpolated, averaged over ``window`` frames."""
    seen = np.flatnonzero(target[:, schema.TVIS] > 0)
    frames = np.arange(len(target))
    track = np.stack([np.interp(frames, seen, target[seen, j]) for j in (schema.TX, schema.TY)], -1)
    kernel = np.ones(window) / window
    pad = (window // 2, window - 1 - window // 2)
    return np.stack([np.convolve(np.pad(track[:, j], pad, mode="edge"), kernel, mode="valid") for j in range(2)], -1)


def emulate(target: np.ndarray, detector_noise: DetectorNoise, key: int = EMULATION_KEY) -> tuple[np.ndarray, np.ndarray]:
    """(centres, visible) of the env's detector over the recording's smoothed centre track."""
    n = len(target)
    draws = noise.step_uniforms(np.uint64(key), np.arange(n))
    missing, visible = False, np.zeros(n, bool)
    for k in range(n):
        missing = bool(detector_missing(missing, draws[k, noise.MISS], detector_noise))
        visible[k] = not missing
    error = np.stack([jitter(draws[:, noise.JITTER_U], detector_noise), jitter(draws[:, noise.JITTER_V], detector_noise)],
                     -1)
    return smooth_centres(target) + error, visible


def compare(target: np.ndarray, detector_noise: DetectorNoise, shift: np.ndarray | None = None) -> dict | None:
    """{"recorded": stats, "emulated": stats} for one episode's boxes, or None without any.

    ``shift``: ``camera_shift`` of the recording, so that its jitter is the detector's alone."""
    target = np.asarray(target, dtype=np.float64)
    visible = target[:, schema.TVIS] > 0
    if visible.sum() < 2:
        return None
    centre, seen = emulate(target, detector_noise)
    return {"recorded": detection_stats(target[:, [schema.TX, schema.TY]], visible, shift),
            "emulated": detection_stats(centre, seen), "camera_motion_removed": shift is not None}


def motion_stats(xy: np.ndarray, fps: float) -> dict:
    """Speed (m/s), acceleration magnitude (m/s²) and turn rate (deg/s, where moving faster than 0.05 m/s) of a
    ground track (n, 2), below ``target.FITTED_CUTOFF_HZ`` as path ``fitted`` holds it: a track rebuilt
    from detected boxes carries the detector's jitter (and the drone's own drift, which no log without
    the drone's position separates), whose differences would swamp the motion."""
    xy = lowpass(np.asarray(xy, dtype=np.float64), fps, FITTED_CUTOFF_HZ)
    velocity = np.gradient(xy, axis=0) * fps
    speed = np.hypot(velocity[:, 0], velocity[:, 1])
    accel = np.hypot(*(np.gradient(velocity, axis=0) * fps).T)
    heading = np.unwrap(np.arctan2(velocity[:, 1], velocity[:, 0]))
    turn = np.degrees(np.gradient(heading)) * fps
    moving = speed > 0.05
    return {"speed_mean_mps": float(speed.mean()), "speed_p95_mps": float(np.percentile(speed, 95)),
            "accel_rms_mps2": float(np.sqrt(np.mean(accel ** 2))),
            "turn_rate_rms_dps": float(np.sqrt(np.mean(turn[moving] ** 2))) if moving.any() else 0.0}
