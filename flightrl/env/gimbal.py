"""The 2-axis gimbal: rate command → servo lag and acceleration limit → angles, pitch hard stops.

Pure and batched (floats or arrays, see ``mathops``). A real gimbal's rate loop settles in tens
of milliseconds (SPEC §1): we model it as a first-order lag of time constant ``tau`` toward the
commanded rate, discretised exactly over one control period (``alpha = 1 − exp(−dt/tau)``), with
the change of rate per period capped by the motor's acceleration limit. Wind torque adds a
jitter rate the servo does not see. Yaw is unlimited; pitch stops at its limits.
"""

from __future__ import annotations

import math

import numpy as np

from flightrl.env.mathops import ARRAY


def response_alpha(dt: float, tau: float) -> float:
    """Share of the gap to the commanded rate closed in one period by a first-order lag."""
    return 1.0 if tau <= 0 else 1.0 - math.exp(-dt / tau)


def response_alphas(dt: float, tau) -> np.ndarray:
    """`response_alpha` for an array of time constants (a PID per env, an episode's randomised lag)."""
    tau = np.asarray(tau, dtype=np.float64)
    return np.where(tau > 0, 1.0 - np.exp(-dt / np.maximum(tau, 1e-12)), 1.0)


def lag_inverse(rate_goal, rate, alpha: float):
    """The command after which the first-order rate lag (`gimbal_step`, before its acceleration limit) turns at
    ``rate_goal`` from ``rate`` (any unit, the command's)."""
    return rate + (rate_goal - rate) / alpha


def gimbal_step(yaw, pitch, yaw_rate, pitch_rate, cmd_yaw_dps, cmd_pitch_dps, jitter_yaw_dps, jitter_pitch_dps,
                *, dt: float, alpha: float, max_rate_change: float, pitch_min: float, pitch_max: float, xp=ARRAY):
    """One control period. Angles in degrees, rates in deg/s; returns (yaw, pitch, yaw_rate, pitch_rate).

    ``max_rate_change`` = max acceleration × dt. Rates returned are the servo's own (without jitter).
    """
    yaw_rate = yaw_rate + xp.clip((cmd_yaw_dps - yaw_rate) * alpha, -max_rate_change, max_rate_change)
    pitch_rate = pitch_rate + xp.clip((cmd_pitch_dps - pitch_rate) * alpha, -max_rate_change, max_rate_change)
    yaw = yaw + (yaw_rate + jitter_yaw_dps) * dt
    free_pitch = pitch + (pitch_rate + jitter_pitch_dps) * dt
    new_pitch = xp.clip(free_pitch, pitch_min, pitch_max)
    # At a hard stop the motor stalls: its rate drops to zero instead of winding up against the stop.
    pitch_rate = xp.where(free_pitch == new_pitch, pitch_rate, 0.0)
    return yaw, new_pitch, yaw_rate, pitch_rate
