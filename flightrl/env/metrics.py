"""Tracking metrics of SPEC §10, pure functions over (N, T) arrays (N episodes or envs, T steps).

Compare controllers only on identical seeds, paths and disturbance sequences: the envs make those
a function of the seed (``noise``), so the same seeds give every controller the same world.
Arrays may hold NaN after an episode ended early; those steps count nowhere.
"""

from __future__ import annotations

import math

import numpy as np

from flightrl.env.mathops import ARRAY


def pixel_error(u, v, front, width: int, height: int, xp=ARRAY):
    """Distance of the target's projected centre from the image centre (px); a target behind the camera
    counts as the image diagonal."""
    du, dv = u - width / 2.0, v - height / 2.0
    return xp.where(front, xp.sqrt(du * du + dv * dv), math.hypot(width, height))


def total_error_m(aim_error_xy: np.ndarray) -> dict[str, float]:
    """Paper's error sums (m): Σ|x error|, Σ|y error| and their sum, over all steps. aim_error_xy: (N, T, 2)."""
    e = np.abs(np.asarray(aim_error_xy, dtype=np.float64))
    x, y = float(np.nansum(e[..., 0])), float(np.nansum(e[..., 1]))
    return {"x_total_error_m": x, "y_total_error_m": y, "total_error_m": x + y}


def mean_pixel_error(pixel_errors: np.ndarray) -> float:
    return float(np.nanmean(pixel_errors))


def engaged_fraction(engaged: np.ndarray) -> float:
    """Share of steps with the target inside the engage radius (NaN steps excluded)."""
    e = np.asarray(engaged, dtype=np.float64)
    return float(np.nanmean(e))


def out_of_frame_events(left_frame: np.ndarray) -> int:
    """Times the target left the image (``info["out_of_frame"]`` is true once per exit)."""
    return int(np.nansum(np.asarray(left_frame, dtype=np.float64)))


def control_effort_deg(command_dps: np.ndarray, dt: float) -> float:
    """Σ |commanded rate| · dt over both axes (degrees): the paper's "unnecessary movement". command_dps: (N, T, 2)."""
    return float(np.nansum(np.abs(np.asarray(command_dps, dtype=np.float64))) * dt)


def summary(aim_error_xy, pixel_errors, engaged, left_frame, command_dps, dt: float) -> dict[str, float]:
    """All SPEC §10 metrics in the names of ``eval --json``."""
    steps = int(np.sum(~np.isnan(np.asarray(pixel_errors, dtype=np.float64))))
    return {
        **total_error_m(aim_error_xy),
        "steps": steps,
        "mean_pixel_error": mean_pixel_error(pixel_errors),
        "engaged_fraction": engaged_fraction(engaged),
        "out_of_frame_events": out_of_frame_events(left_frame),
        "control_effort": control_effort_deg(command_dps, dt),
    }
