"""The observation vector (DESIGN.md): one function for the simulated envs and for recorded flights.

``observation`` takes the features in physical units (normalised box, degrees, deg/s, actions in
[−1, 1]) and returns the float32 vector the policy sees, clipped to ``OBS_LOW``…``OBS_HIGH``. The
envs call it with their simulated detector's output; ``transitions_from_dataset`` with a
dataset's columns (``hold_last_seen`` gives both the same "held while lost" rule).
"""

from __future__ import annotations

import math

import numpy as np

OBS_NAMES = ("err_x", "err_y", "box_w", "box_h", "visible", "yaw", "pitch", "yaw_rate", "pitch_rate",
             "prev_yaw_cmd", "prev_pitch_cmd")
OBS_LOW = np.array([-1, -1, 0, 0, 0, -1, -1, -1, -1, -1, -1], dtype=np.float32)
OBS_HIGH = np.ones(len(OBS_NAMES), dtype=np.float32)


def observation(err_x, err_y, box_w, box_h, visible, yaw_deg, pitch_deg, yaw_rate, pitch_rate, prev_yaw_cmd,
                prev_pitch_cmd, *, pitch_limits_deg: tuple[float, float], max_rate_dps: float) -> np.ndarray:
    """(..., 11) float32. err_x/err_y = 2·(c − 0.5) of the box centre, held while the target is lost."""
    lo, hi = pitch_limits_deg
    mid, half = (lo + hi) / 2.0, (hi - lo) / 2.0
    values = (err_x, err_y, box_w, box_h, visible * 1.0, wrap_180(yaw_deg) / 180.0,
              (pitch_deg - mid) / half, yaw_rate / max_rate_dps, pitch_rate / max_rate_dps, prev_yaw_cmd,
              prev_pitch_cmd)
    if isinstance(err_x, float):  # one env: a list of floats is ~10× cheaper than stacking 0-d arrays
        obs = np.array(values, dtype=np.float32)
    else:
        obs = np.empty(np.shape(yaw_deg) + (len(values),), dtype=np.float32)  # columns broadcast on assignment
        for i, x in enumerate(values):
            obs[..., i] = x
    return np.minimum(np.maximum(obs, OBS_LOW, out=obs), OBS_HIGH, out=obs)


def wrap_180(angle_deg):
    """Angle(s) wrapped to [−180, 180) degrees."""
    floor = math.floor if isinstance(angle_deg, float) else np.floor  # float % is slow in numpy
    return angle_deg - 360.0 * floor((angle_deg + 180.0) / 360.0)


def hold_last_seen(values: np.ndarray, visible: np.ndarray, initial: float = 0.0) -> np.ndarray:
    """Each row replaced by the last row where ``visible`` was true (``initial`` before the first)."""
    values = np.asarray(values)
    seen = np.asarray(visible, dtype=bool)
    last = np.where(seen, np.arange(len(seen)), -1)
    np.maximum.accumulate(last, out=last)
    held = np.where((last >= 0)[(...,) + (None,) * (values.ndim - 1)], values[np.maximum(last, 0)], initial)
    return held.astype(values.dtype)
