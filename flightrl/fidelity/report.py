"""`flightrl fidelity`'s two jobs: measure a dataset's disturbance, and compare the replay with the recording.

``measure_dataset`` decodes every episode's frames once and returns the ``Disturbance`` the side
file holds (series, fitted models, how it was measured). ``build_report`` compares, per episode:

- ``disturbance``: the recorded series' RMS, dominant frequencies and band powers against the same
  numbers of ``wind="fitted"`` draws (``seeds`` episodes, the env's own function and episode keys);
- ``gimbal_replay``: the recorded commands through the env's gimbal model against the recorded
  angles, and the fitted model (``gimbal_id``);
- ``detection``: miss runs and jitter, recorded against emulated (``detection``);
- ``path``: the recorded target's speed, acceleration and turn rate against ``path="fitted"`` draws.

The top level holds the whole dataset (every episode's rows pooled, band powers weighted by length);
``episodes`` each episode, when there are several (SPEC §13).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from flightrl.dataset.disturbance import Disturbance, EpisodeDisturbance
from flightrl.env import camera, spectral, target
from flightrl.env.disturbance import FittedBank, fitted_rates
from flightrl.errors import DatasetError
from flightrl.fidelity import detection, gimbal_id
from flightrl.fidelity.disturbance import FlowSettings, estimate_episode, fit_span, held_ends, second_estimate
from flightrl.fidelity.spectrum import band_powers, fit_axis, stationary_span, welch

MIN_FIT_ROWS = 16
"""Fewest measured rows an episode's disturbance model is fitted to (its spectrum needs a few periods)."""

SEEDS = 10
"""``wind="fitted"`` / ``path="fitted"`` draws compared per episode (env seeds 0 … SEEDS − 1)."""


def episode_keys(seeds: int) -> np.ndarray:
    """The first episode key of an env reset with seed 0 … seeds − 1 (what ``GimbalTrackEnv.reset(seed=s)`` draws)."""
    from gymnasium.utils import seeding

    from flightrl.env import noise

    return np.array([noise.key_from_rng(seeding.np_random(s)[0]) for s in range(seeds)], dtype=np.uint64)


def measure_dataset(flight, settings: FlowSettings | None = None, say: Callable[[str], None] = print) -> Disturbance:
    """Every episode's disturbance from its frames, with the fitted models: what ``--update`` writes."""
    settings = settings or FlowSettings()
    meta = flight.metadata
    f_px = float(camera.focal_px(flight.width, meta.camera.hfov_deg))
    rates, rolls, valid, bounds, episodes = [], [], [], [], []
    start = 0
    aircraft = getattr(flight, "aircraft", None)
    for ep in range(flight.num_episodes):
        rows = flight.episode(ep)
        f_px_ep = float(camera.focal_px(flight.width, flight.episode_record(ep).camera.hfov_deg))  # its own camera
        est = estimate_episode((rgb for _, rgb in flight.frames(ep)), flight.state[rows], flight.target[rows],
                               flight.fps, f_px_ep, settings)
        n = len(est.rate_dps)
        held = held_ends(flight.state[rows]) if meta.gimbal.angles_source == "recorded" else np.zeros(n, bool)
        est.valid &= ~held
        span = fitted_rows(est.rate_dps, est.valid, flight.fps)
        if span.stop - span.start < MIN_FIT_ROWS:
            raise DatasetError(f"episode {ep}: the disturbance was measured on {int(est.valid.sum())} of {n} frames, "
                               f"too few to fit a model (at least {MIN_FIT_ROWS} needed)", where=flight.root,
                               fix="fidelity needs episodes of a few seconds over textured ground (it tracks image "
                                   "features outside the target box); re-ingest a longer recording")
        yaw, pitch = (fit_axis(est.rate_dps[span, j], flight.fps) for j in range(2))
        summary = {"roll_rms_dps": _rms(est.roll_dps), "image_rms_dps": _rms(est.image_dps, 0),
                   "angles_held_steps": int(held.sum()), "fitted_rows": [span.start, span.stop],
                   "gimbal_removed_rms_dps": _rms(est.gimbal_dps, 0), "tracks_mean": float(np.mean(est.tracks)),
                   "second_estimate": second_estimate(None if aircraft is None else aircraft[rows], flight.fps,
                                                      est.rate_dps)}
        episodes.append(EpisodeDisturbance(ep, n, float(np.mean(est.valid)) if n else 0.0, yaw, pitch, summary))
        rates.append(est.rate_dps)
        rolls.append(est.roll_dps)
        valid.append(est.valid)
        bounds.append((start, start + n))
        start += n
        say(f"episode {ep}: {n} steps, disturbance RMS yaw {yaw.rms_dps:.2f} pitch {pitch.rms_dps:.2f} deg/s, "
            f"{100 * episodes[-1].valid_share:.0f}% measured")
    method = {"estimator": "pyramidal Lucas-Kanade tracks outside the target box, RANSAC rotation (Kabsch), "
                           "minus the recorded angles' change", "f_px": f_px, "hfov_deg": meta.camera.hfov_deg,
              "angles_source": meta.gimbal.angles_source, "settings": dataclasses.asdict(settings)}
    return Disturbance(fps=flight.fps, rate_dps=np.concatenate(rates).reshape(-1, 2), roll_dps=np.concatenate(rolls),
                       valid=np.concatenate(valid), bounds=np.array(bounds, dtype=np.int64).reshape(-1, 2),
                       episodes=episodes, method=method)


def fitted_rows(rate_dps: np.ndarray, valid: np.ndarray, fps: float) -> slice:
    """The rows a model is fitted to: measured (``fit_span``), without an excursion cut by either end on either
    axis (``spectrum.stationary_span``)."""
    span = fit_span(valid)
    start, stop = span.start, span.stop
    for j in range(rate_dps.shape[1] if stop > start else 0):  # nothing measured: nothing to trim
        inner = stationary_span(rate_dps[start:stop, j], fps)
        start, stop = start + inner.start, start + inner.stop
    return slice(start, stop)


def _rms(x, axis=None):
    value = np.sqrt(np.mean(np.asarray(x, dtype=np.float64) ** 2, axis=axis))
    return value.tolist() if np.ndim(value) else float(value)


def fitted_draws(model: EpisodeDisturbance, fps: float, steps: int, seeds: int) -> np.ndarray:
    """(seeds, steps, 2) ``wind="fitted"`` series of this episode's model (env steps 1 … steps)."""
    bank = FittedBank.from_models([model])
    t = np.arange(1, steps + 1) / fps
    return np.stack([fitted_rates(bank, 0, key, t) for key in episode_keys(seeds)])


def disturbance_section(series: np.ndarray, model: EpisodeDisturbance, fps: float, seeds: int) -> tuple[dict, dict]:
    """The recorded series against ``seeds`` fitted draws of the same length: JSON and the figures' arrays."""
    axes = (model.yaw, model.pitch)
    edges = axes[0].band_edges_hz
    draws = fitted_draws(model, fps, len(series), seeds)
    freq, psd = spectral.periodogram(series.T, fps)
    _, draw_psd = spectral.periodogram(np.moveaxis(draws, -1, -2), fps)
    recorded = band_powers(freq, psd, edges)
    fitted = band_powers(freq, draw_psd, edges).mean(0)
    freq, psd = welch(series.T, fps)  # the figures: Welch's smoother estimate
    _, draw_psd = welch(np.moveaxis(draws, -1, -2), fps)
    section = {"rms_dps": [m.rms_dps for m in axes], "mean_dps": [m.mean_dps for m in axes],
               "dominant_hz": [m.dominant_hz for m in axes],
               "band_power": {"edges_hz": edges, "recorded": recorded.tolist(), "fitted": fitted.tolist(),
                              "ratio": np.where(recorded > 0, fitted / np.maximum(recorded, 1e-300), np.nan).tolist(),
                              "share": (recorded / np.maximum(recorded.sum(-1, keepdims=True), 1e-300)).tolist()},
               "fitted_rms_dps": _rms(draws, (0, 1)),
               "tones": [[{"hz": f, "amp_dps": a} for f, a in zip(m.tone_hz, m.tone_amp_dps, strict=True)] for m in axes],
               "gusts": [{"count": m.gust_count, "per_minute": 60.0 * m.gust_rate_per_s,
                          "peak_dps": m.gust_peak_dps, "duration_s": m.gust_duration_s} for m in axes],
               "quantiles_dps": {"recorded": [m.quantiles_dps for m in axes],
                                 "fitted": np.quantile(draws.reshape(-1, 2), (0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99),
                                                       axis=0).T.tolist()},
               "valid_share": model.valid_share, **model.summary}
    figures = {"series": series, "draw": draws[0], "freq": freq, "psd": psd, "draw_psd": draw_psd.mean(0),
               "edges": edges}
    return section, figures


def gimbal_section(flight, ep: int, default: gimbal_id.GimbalModel, pitch_limits) -> tuple[dict | None, dict]:
    meta = flight.metadata
    if meta.gimbal.angles_source == "fixed":
        return None, {}
    rows = flight.episode(ep)
    out = gimbal_id.gimbal_replay(flight.action[rows], flight.state[rows], flight.fps, default, pitch_limits, curves=True)
    curves = out.pop("_curves")
    out["action_source"] = meta.gimbal.action_source
    if meta.gimbal.action_source != "commanded":
        out["note"] = "actions derived from the angles: the replay checks the model's lag only"
    return out, curves


def path_section(tracks: list, ep: int, fps: float, seeds: int) -> tuple[dict | None, dict]:
    """The recorded target's ground motion against ``path="fitted"`` draws as long as it."""
    own = [t for t in tracks if t.episode == ep]
    if not own:
        return None, {}
    fitted = target.FittedPath.from_tracks(tracks, fps)
    t = np.arange(len(own[0].xy)) / fps
    draws = [np.stack(fitted.xy(key, t, center=(0.0, 0.0)), -1) for key in episode_keys(seeds)]
    stats = [detection.motion_stats(d, fps) for d in draws]
    mean = {k: float(np.mean([s[k] for s in stats])) for k in stats[0]}
    return {"recorded": detection.motion_stats(own[0].xy, fps), "fitted": mean}, {"recorded": own[0].xy,
                                                                                  "draws": draws[:3]}


def episode_report(flight, d: Disturbance, ep: int, env_config, tracks, seeds: int) -> tuple[dict, dict]:
    from flightrl.env.detection import DetectorNoise

    model = d.episodes[ep]
    start, _ = d.bounds[ep]
    rows = model.summary.get("fitted_rows")
    span = slice(*rows) if rows else fit_span(d.valid[start:start + model.steps])
    dist, dist_fig = disturbance_section(d.series(ep)[span], model, d.fps, seeds)
    dist["series_rms_dps"] = _rms(d.series(ep), 0)
    default = gimbal_id.GimbalModel(env_config.response_tau_s, env_config.max_accel_dps2, env_config.max_rate_dps)
    gimbal, gimbal_fig = gimbal_section(flight, ep, default, env_config.pitch_limits_deg)
    record = flight.episode_record(ep)  # the episode's own flight: its detector and camera
    noise = DetectorNoise.from_stats(record.detector.stats)
    rows = flight.episode(ep)
    state, box = flight.state[rows].astype(np.float64), flight.target[rows].astype(np.float64)
    start = d.bounds[ep][0]
    changes = np.column_stack([d.series(ep) / d.fps + np.diff(state, axis=0),
                               d.roll_dps[start:start + model.steps] / d.fps])
    f_px = float(camera.focal_px(flight.width, record.camera.hfov_deg))
    shift = detection.camera_shift(box, changes, state[:, 1], f_px, flight.width, flight.height) if model.steps else None
    detected = detection.compare(box, noise, shift)
    path, path_fig = path_section(tracks, ep, flight.fps, seeds)
    report = {"episode": ep, "steps": model.steps, "disturbance": dist, "gimbal_replay": gimbal, "detection": detected,
              "path": path}
    return report, {"disturbance": dist_fig, "gimbal": gimbal_fig, "detection": detected, "path": path_fig}


def build_report(flight, d: Disturbance, *, seeds: int = SEEDS) -> tuple[dict, list[dict]]:
    """The SPEC §13 report (a JSON-ready dict) and each episode's figure data."""
    from flightrl.env.config import make_config

    env_config = make_config(flight, detection_noise=False)
    tracks = target.recorded_tracks(flight)
    parts = [episode_report(flight, d, ep, env_config, tracks, seeds) for ep in range(flight.num_episodes)]
    reports = [p[0] for p in parts]
    top = pooled(reports, d) if len(reports) > 1 else {k: v for k, v in reports[0].items() if k not in ("episode",)}
    out = {"dataset": str(flight.root), "fps": flight.fps, "seeds": seeds, "method": d.method, **top}
    if len(reports) > 1:
        out["episodes"] = reports
    return out, [p[1] for p in parts]


def pooled(reports: list[dict], d: Disturbance) -> dict:
    """The dataset's numbers from its episodes': RMS over all rows, band powers weighted by steps, the longest
    episode's dominant frequencies, gimbal and detection of the longest episode."""
    steps = np.array([r["steps"] for r in reports], dtype=np.float64)
    longest = reports[int(np.argmax(steps))]
    weights = steps / max(steps.sum(), 1.0)
    bands = {}
    for side in ("recorded", "fitted"):
        bands[side] = np.tensordot(weights, np.array([r["disturbance"]["band_power"][side] for r in reports]), 1)
    ratio = np.where(bands["recorded"] > 0, bands["fitted"] / np.maximum(bands["recorded"], 1e-300), np.nan)
    share = bands["recorded"] / np.maximum(bands["recorded"].sum(-1, keepdims=True), 1e-300)
    dist = {"rms_dps": _rms(d.rate_dps, 0), "dominant_hz": longest["disturbance"]["dominant_hz"],
            "band_power": {"edges_hz": longest["disturbance"]["band_power"]["edges_hz"],
                           "recorded": bands["recorded"].tolist(), "fitted": bands["fitted"].tolist(),
                           "ratio": ratio.tolist(), "share": share.tolist()}}
    return {"steps": int(steps.sum()), "disturbance": dist, "gimbal_replay": longest["gimbal_replay"],
            "detection": longest["detection"], "path": longest["path"]}
