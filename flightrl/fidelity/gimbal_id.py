"""The recorded gimbal commands replayed open loop through the env's gimbal model, and a fitted model.

``replay`` runs ``flightrl.env.gimbal.gimbal_step`` (first-order rate lag τ, acceleration limit, pitch
stops, commands clipped to the rate limit) from the recorded first angles and rate, fed the recorded
commands only: no feedback from the recorded angles, so every mismatch of the model shows. Many
candidate models run at once (their parameters as arrays). ``fit_model`` takes the rate limit as the
largest the log shows and searches τ (log grid) and the acceleration limit (a few multiples of the
largest the log shows) for the smallest RMS error. A model "fits" when its RMS error is within ``FIT_RATIO`` of the fitted one's (or under
``FIT_FLOOR_DEG``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from flightrl.env.gimbal import gimbal_step

TAU_GRID_S = np.concatenate([[0.0], np.geomspace(0.005, 2.0, 40)])
ACCEL_SCALES = (1.0, 1.1, 1.25, 1.5, 2.0, 3.0, 10.0)
FIT_RATIO = 1.25
FIT_FLOOR_DEG = 0.5


@dataclass(frozen=True)
class GimbalModel:
    tau_s: float
    max_accel_dps2: float
    max_rate_dps: float
    source: str = "env default"

    def to_dict(self) -> dict:
        return asdict(self)


def replay(cmd_dps: np.ndarray, angles: np.ndarray, fps: float, tau_s, max_accel_dps2, max_rate_dps,
           pitch_limits: tuple[float, float], rate0=None) -> np.ndarray:
    """(..., n, 2) angles the model(s) give for the recorded commands (n, 2), from the recorded start.

    ``tau_s``, ``max_accel_dps2``, ``max_rate_dps``: floats or arrays (...,) of candidate models;
    ``rate0`` (..., 2) the servo's rate at the start (default: the first step's measured rate).
    Row k + 1 follows row k under command k (the dataset's action at frame k).
    """
    dt = 1.0 / fps
    tau = np.asarray(tau_s, dtype=np.float64)
    alpha = np.where(tau > 0, -np.expm1(-dt / np.maximum(tau, 1e-12)), 1.0)[..., None]
    change = (np.asarray(max_accel_dps2, dtype=np.float64) * dt)[..., None]
    limit = np.asarray(max_rate_dps, dtype=np.float64)[..., None]
    shape = np.broadcast_shapes(alpha.shape[:-1], change.shape[:-1], limit.shape[:-1])
    angles = np.asarray(angles, dtype=np.float64)
    if rate0 is None:
        rate0 = (angles[1] - angles[0]) * fps if len(angles) > 1 else np.zeros(2)
    shape = np.broadcast_shapes(shape, np.shape(rate0)[:-1])
    yaw, pitch = np.full(shape, angles[0, 0]), np.full(shape, angles[0, 1])
    rate = np.broadcast_to(rate0, shape + (2,)).astype(np.float64)
    out = np.empty(shape + (len(cmd_dps), 2))
    out[..., 0, 0], out[..., 0, 1] = yaw, pitch
    for k in range(len(cmd_dps) - 1):
        cmd = np.clip(cmd_dps[k], -limit, limit)
        yaw, pitch, rate[..., 0], rate[..., 1] = gimbal_step(
            yaw, pitch, rate[..., 0], rate[..., 1], cmd[..., 0], cmd[..., 1], 0.0, 0.0, dt=dt, alpha=alpha[..., 0],
            max_rate_change=change[..., 0], pitch_min=pitch_limits[0], pitch_max=pitch_limits[1])
        out[..., k + 1, 0], out[..., k + 1, 1] = yaw, pitch
    return out


def errors(replayed: np.ndarray, angles: np.ndarray) -> dict[str, list[float]]:
    """RMS and 95th percentile of |replayed − recorded| per axis (degrees)."""
    err = np.abs(replayed - angles)
    return {"rms_deg": np.sqrt(np.mean(err ** 2, -2)).tolist(), "p95_deg": np.percentile(err, 95, axis=-2).tolist()}


def observed_limits(angles: np.ndarray, fps: float) -> tuple[float, float]:
    """The largest rate and acceleration the recorded angles show (deg/s, deg/s²): what a fitted model needs."""
    rate = np.diff(angles, axis=0) * fps
    accel = np.diff(rate, axis=0) * fps
    return float(np.max(np.abs(rate), initial=1.0)), float(np.max(np.abs(accel), initial=1.0))


def start_rates(cmd_dps: np.ndarray, angles: np.ndarray, fps: float) -> np.ndarray:
    """(3, 2) candidate servo rates at the log's start: at rest, the first command, the first step's rate."""
    first = (angles[1] - angles[0]) * fps if len(angles) > 1 else np.zeros(2)
    return np.stack([np.zeros(2), np.asarray(cmd_dps[0], dtype=np.float64), first])


def best_replay(cmd_dps, angles, fps, tau, accel, max_rate, pitch_limits) -> tuple[np.ndarray, np.ndarray, tuple]:
    """Replays of every candidate (τ, accel) from each start rate: (the best run, its summed RMS grid, its index)."""
    rate0 = start_rates(cmd_dps, angles, fps).reshape((3,) + (1,) * np.ndim(tau) + (2,))
    runs = replay(cmd_dps, angles, fps, tau, accel, max_rate, pitch_limits, rate0=rate0)
    rms = np.sqrt(np.mean((runs - angles) ** 2, axis=-2)).sum(-1).min(0)  # the best start per model
    best = np.unravel_index(int(np.argmin(rms)), rms.shape)
    start = int(np.argmin(np.sqrt(np.mean((runs - angles) ** 2, axis=-2)).sum(-1)[(slice(None),) + best]))
    return runs[(start,) + best], rms, best


def fit_model(cmd_dps: np.ndarray, angles: np.ndarray, fps: float, pitch_limits) -> GimbalModel:
    """τ from TAU_GRID_S and the acceleration limit from ACCEL_SCALES × the largest the log shows (a
    finite difference of sampled angles sees a little less than the motor's limit), for the smallest
    summed RMS over both axes; the rate limit is the largest rate the log shows or commands."""
    max_rate, max_accel = observed_limits(angles, fps)
    max_rate = max(max_rate, float(np.max(np.abs(cmd_dps), initial=0.0)))
    tau, accel = np.meshgrid(TAU_GRID_S, max_accel * np.asarray(ACCEL_SCALES), indexing="ij")
    _, _, best = best_replay(cmd_dps, angles, fps, tau, accel, max_rate, pitch_limits)
    return GimbalModel(float(tau[best]), float(accel[best]), max_rate, source="fitted to the log")


def gimbal_replay(cmd_dps: np.ndarray, angles: np.ndarray, fps: float, default: GimbalModel, pitch_limits,
                  *, curves: bool = False) -> dict:
    """The default model's open-loop error, the fitted model and its error, and whether the default fits.

    Each model starts from whichever of ``start_rates`` suits it best: a log's first rate is not known.
    """
    cmd_dps, angles = np.asarray(cmd_dps, dtype=np.float64), np.asarray(angles, dtype=np.float64)
    fitted = fit_model(cmd_dps, angles, fps, pitch_limits)
    runs = [best_replay(cmd_dps, angles, fps, np.array(m.tau_s), np.array(m.max_accel_dps2), m.max_rate_dps,
                        pitch_limits)[0] for m in (default, fitted)]
    base_err, best_err = errors(runs[0], angles), errors(runs[1], angles)
    fits = sum(base_err["rms_deg"]) <= max(FIT_RATIO * sum(best_err["rms_deg"]), FIT_FLOOR_DEG)
    out = {**base_err, "model": default.to_dict(), "default_fits": bool(fits),
           "fitted": {**best_err, "model": fitted.to_dict()}}
    if curves:
        out["_curves"] = {"recorded": angles, "default": runs[0], "fitted": runs[1]}
    return out
