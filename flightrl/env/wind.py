"""Wind: a force on the hovering airframe (drift through its position hold) and jitter on the gimbal.

Modes (SPEC §4): ``none``; ``single``, one gust (a short force pulse) in the middle of each side
of the square path, or at 4 evenly spaced times for other paths; ``continuous``, a force drawn
uniformly in [−F, F] N on X, Y and Z every step (paper: F = 5 N); ``mixed``, both. Two more come
from the recording itself (``flightrl.env.disturbance``): ``recorded`` and ``fitted``, the camera's
measured shake as a gimbal jitter rate, no force.

The drone's position hold is a damped spring around the hover point:
``m ẍ = F_wind − k x − c ẋ``. With m = 1.5 kg and k = 15 N/m a steady 5 N gust drifts
5/15 ≈ 0.33 m; critical damping (c = 2√(km) ≈ 9.5 N·s/m, ω = √(k/m) ≈ 3.2 rad/s) recovers
without overshoot in about 1.5 s (to 5 %). Integrated with semi-implicit Euler in substeps of at
most 0.1 s (one per frame at 10 fps and above), well inside its stability limit c·h/m < 2.

The same force tilts the airframe, which the gimbal's stabiliser only partly cancels: a jitter
rate of ``jitter_gain`` deg/s per newton, yaw from the X (east) force, pitch from the Y (north).
"""

from __future__ import annotations

import math

import numpy as np

WIND_MODES = ("none", "single", "continuous", "mixed", "recorded", "fitted")
GUSTS_PER_EPISODE = 4
"""Gusts of ``single`` wind for paths without sides (circle, figure8, random, recorded)."""


def has_gusts(mode: str) -> bool:
    return mode in ("single", "mixed")


def has_continuous(mode: str) -> bool:
    return mode in ("continuous", "mixed")


def hold_damping(mass_kg: float, stiffness: float, damping_ratio: float) -> float:
    """Damping c (N·s/m) of the position hold for a damping ratio (1 = critical)."""
    return 2.0 * damping_ratio * math.sqrt(stiffness * mass_kg)


MAX_HOVER_DT_S = 0.1
"""Longest integration step of the position hold; slower control rates take several substeps."""


def hover_substeps(dt: float) -> int:
    """Substeps per control period so that each is at most MAX_HOVER_DT_S (stable: c·h/m ≈ 0.6)."""
    return max(1, math.ceil(dt / MAX_HOVER_DT_S - 1e-9))


def hover_step(pos, vel, force, *, dt: float, mass: float, stiffness: float, damping: float):
    """One period of the position hold along one axis: drift (m) and its rate from the hover point."""
    vel = vel + (force - stiffness * pos - damping * vel) * (dt / mass)
    return pos + vel * dt, vel


def hover_period(pos, vel, force, *, substeps: int, dt: float, mass: float, stiffness: float, damping: float):
    """One control period ``dt`` of the position hold along one axis, in ``substeps`` `hover_step`s: what
    `sim.advance` does (inline there, three axes per substep: the env's hot path), for the models that predict it
    (the drift observer, the tracker, the oracle)."""
    for _ in range(substeps):
        pos, vel = hover_step(pos, vel, force, dt=dt / substeps, mass=mass, stiffness=stiffness, damping=damping)
    return pos, vel


def continuous_force(u, force_n: float):
    """Uniform force in [−F, F] from uniforms u in [0, 1)."""
    return u * (2.0 * force_n) - force_n


def gust_starts(path: str, horizon: int, fps: float, gust_steps: int, *, side_m: float, speed_mps: float) -> np.ndarray:
    """First step of each gust, so that each pulse is centred on its moment.

    Square path: the moments the target passes the middle of a side (every lap); other paths:
    ``GUSTS_PER_EPISODE`` evenly spaced moments, at (k + ½)/4 of the episode.
    """
    if path == "square":
        lap_side_s = side_m / speed_mps
        n = int(horizon / fps / lap_side_s + 0.5) + 1
        middles = np.round((np.arange(n) + 0.5) * lap_side_s * fps).astype(np.int64)
        middles = middles[middles <= horizon]
    else:
        middles = np.round((np.arange(GUSTS_PER_EPISODE) + 0.5) / GUSTS_PER_EPISODE * horizon).astype(np.int64)
    return middles - gust_steps // 2


def gust_force(t, starts, gust_steps: int, cos_dir, sin_dir, force_n: float):
    """(fx, fy) of the gusts active at step t: starts, cos_dir, sin_dir (..., G); t (...)."""
    t = np.asarray(t)[..., None]
    active = (t >= starts) & (t < starts + gust_steps)
    return force_n * np.sum(active * cos_dir, -1), force_n * np.sum(active * sin_dir, -1)


def jitter_rates(fx, fy, gain_dps_per_n: float):
    """Gimbal jitter (yaw, pitch) in deg/s from the force on the airframe."""
    return fx * gain_dps_per_n, fy * gain_dps_per_n
