"""Evaluation: controllers on identical seeds, paths and disturbance sequences (SPEC §10).

Reading order: `eval_env_config` (the training env set for testing), `rollout` (one vector env,
one episode per env, the whole path), `summarize` (SPEC §10 metrics per episode, their mean and
95 % confidence interval), then `evaluate`. The controllers are `flightrl.train.controllers`'; the
table ``flightrl eval`` prints is `flightrl.train.report.format_table`.

Why the comparison is fair: env i of a vector env reset with seed s replays exactly the world a
single env reset with seed s + i would (target path, wind forces, detector draws are functions of
the episode key and the step, never of the actions). Every controller gets a fresh vector env
reset with the same seed, so the disturbance sequences are identical, step for step. In eval an
episode is the full path: ``terminate_on_engage=False``, ``terminate_on_out_of_frame=False``
(a target that leaves the image is counted as an event, not ended on).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from flightrl.env import metrics
from flightrl.env.config import EnvConfig, make_config
from flightrl.train.controllers import Controller

METRIC_KEYS = ("x_total_error_m", "y_total_error_m", "total_error_m", "mean_pixel_error", "engaged_fraction",
               "out_of_frame_events", "control_effort")


# ---- running episodes ---------------------------------------------------------------------------------


def eval_env_config(flight, base: EnvConfig | None = None, **overrides) -> EnvConfig:
    """``base`` (e.g. a run's env config) set for evaluation: the whole path, nothing ends an episode early."""
    base = dataclasses.replace(base) if base is not None else EnvConfig()
    overrides = {"terminate_on_engage": False, "terminate_on_out_of_frame": False, **overrides}
    if "episode_steps" not in overrides and base.episode_steps is not None and base.path != overrides.get("path", base.path):
        base.episode_steps = None  # one lap of the new path, not the training episode length
    return make_config(flight, base, **overrides)


@dataclass
class Rollout:
    """What happened in N episodes of T steps (arrays (N, T, ...), one row per episode)."""

    target_xy: np.ndarray
    aim_xy: np.ndarray
    aim_error_m: np.ndarray
    pixel_error: np.ndarray
    engaged: np.ndarray
    out_of_frame: np.ndarray
    command_dps: np.ndarray
    wind_force: np.ndarray
    action: np.ndarray
    dt: float

    @property
    def episodes(self) -> int:
        return self.aim_error_m.shape[0]

    @property
    def steps(self) -> int:
        return self.aim_error_m.shape[1]

    @property
    def time_s(self) -> np.ndarray:
        return (np.arange(self.steps) + 1) * self.dt


def rollout(flight, env_config: EnvConfig, controller: Controller, *, episodes: int, seed: int,
            steps: int | None = None, perception=None) -> Rollout:
    """Run ``controller`` for ``episodes`` episodes (one per env, env i seeded ``seed + i``) of ``steps`` steps.

    ``perception`` (a ``flightrl.train.perception.Perception``, or anything with ``reset(mask)`` and
    ``observe(envs, obs) -> obs``): the controller acts on what it perceives instead of the env's emulated
    detection; the world and the metrics are the env's either way."""
    from flightrl.env.vector_env import GimbalTrackVectorEnv

    envs = GimbalTrackVectorEnv(episodes, flight, config=env_config)
    if hasattr(controller, "attach"):  # a bound that reads the world's true state (`flightrl.agents.oracle`)
        controller.attach(envs)
    steps = int(steps or env_config.episode_steps)
    keys = ("target_xy", "aim_xy", "aim_error_m", "pixel_error", "engaged", "out_of_frame", "command_dps",
            "wind_force")
    record: dict[str, list] = {k: [] for k in (*keys, "action")}
    obs, _ = envs.reset(seed=seed)
    controller.reset()
    if perception is not None:
        perception.reset()
        obs = perception.observe(envs, obs)
    for _ in range(steps):
        action = controller.act(obs)
        obs, _, terminated, truncated, info = envs.step(action)
        for k in keys:
            record[k].append(np.array(info[k]))
        record["action"].append(np.array(action))
        ended = terminated | truncated
        if ended.any():  # only at the horizon in eval; the next episode is not part of this test
            controller.reset(ended)
            if perception is not None:
                perception.reset(ended)
        if perception is not None:
            obs = perception.observe(envs, obs)
    return Rollout(**{k: np.stack(v, axis=1) for k, v in record.items()}, dt=env_config.dt)


# ---- metrics ------------------------------------------------------------------------------------------

# Student t quantile t_{0.975, df} for df = 1 … 30 (beyond that the normal 1.96 is within 2 %).
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
         2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


def ci95_half_width(values: np.ndarray) -> float:
    """Half width of the 95 % confidence interval of the mean (Student t); 0 for a single value."""
    values = np.asarray(values, dtype=np.float64)
    n = len(values)
    if n < 2:
        return 0.0
    t = _T975[n - 2] if n - 1 <= len(_T975) else 1.96
    return float(t * values.std(ddof=1) / math.sqrt(n))


def per_episode_metrics(r: Rollout) -> dict[str, np.ndarray]:
    """SPEC §10 metrics of each episode: arrays (N,) keyed by METRIC_KEYS."""
    rows = [metrics.summary(r.aim_error_m[i:i + 1], r.pixel_error[i:i + 1], r.engaged[i:i + 1],
                            r.out_of_frame[i:i + 1], r.command_dps[i:i + 1], r.dt) for i in range(r.episodes)]
    return {k: np.array([row[k] for row in rows], dtype=np.float64) for k in METRIC_KEYS}


def summarize(r: Rollout, **labels) -> dict[str, Any]:
    """One ``eval --json`` object: each metric as the mean over episodes (per episode = one test of the
    path, the paper's unit) with ``<metric>_ci95``, the half width of its 95 % confidence interval."""
    per_episode = per_episode_metrics(r)
    out: dict[str, Any] = {**labels, "episodes": r.episodes, "steps": r.steps}
    for k, values in per_episode.items():
        out[k] = float(values.mean())
        out[f"{k}_ci95"] = ci95_half_width(values)
    out["per_episode"] = {k: v.tolist() for k, v in per_episode.items()}
    return out


def evaluate(flight, env_config: EnvConfig, controllers: dict[str, Controller], *, episodes: int, seed: int,
             steps: int | None = None, perception=None) -> tuple[list[dict[str, Any]], dict[str, Rollout]]:
    """Every controller on the same seeds, path and wind: (``eval --json`` objects, rollouts by name).

    With ``perception`` (``flightrl.train.perception.Perception``) each controller flies twice on the same
    seeds, on the env's emulated detection (``detection: "emulated"``) and on what the detector perceives
    (``detection: perception.label``, rollout ``"<name> (<label>)"``, with the perceived rollout's frames/s)."""
    results, rollouts = [], {}
    for name, controller in controllers.items():
        source = getattr(controller, "source", {})  # which checkpoint a trained policy came from
        labels = dict(controller=name, wind=env_config.wind, path=env_config.path, seed=seed, **source)
        r = rollout(flight, env_config, controller, episodes=episodes, seed=seed, steps=steps)
        rollouts[name] = r
        if perception is None:
            results.append(summarize(r, **labels))
            continue
        results.append(summarize(r, **labels, detection="emulated"))
        start = time.perf_counter()
        r = rollout(flight, env_config, controller, episodes=episodes, seed=seed, steps=steps, perception=perception)
        seconds = time.perf_counter() - start
        rollouts[f"{name} ({perception.label})"] = r
        timing = perception.timings()
        results.append(summarize(r, **labels, detection=perception.label, perception_frames=timing["frames"],
                                 perception_s=seconds, perception_fps=timing["frames"] / max(seconds, 1e-9),
                                 render_s=timing["render_s"], detect_s=timing["detect_s"]))
    return results, rollouts
