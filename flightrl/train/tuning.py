"""PID gains chosen by search on the training conditions, so the baseline is as good as we can make it.

The search minimises the paper's metric, the total tracking error (Σ |aim − target| over X and
Y, metres), of the PID over fixed seeds of the vector env under the training wind and target
motion of the run it belongs to (``flightrl train``'s path: square by default, so the PID is tuned
on exactly what DDPG trains on; circle and figure8 stay unseen by both). It has
two stages over the six gains (kp, ki, kd per axis, searched in log space):

1. **random search**: ``random_samples`` gain vectors drawn log-uniformly over wide ranges
   (plus the hand-set defaults), the best kept;
2. **coordinate refinement**: each gain in turn multiplied and divided by a step factor, a move
   kept when it lowers the error; the factor shrinks every round (2 → 1.1).

Every candidate is scored on the same episodes (same seeds, same disturbances), so differences
are the gains' alone. ``TuningResult.history`` records every candidate for the report.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightrl.agents.pid import PIDController, PIDGains
from flightrl.env.config import EnvConfig
from flightrl.fileio import write_json_atomic

# Search ranges (log-uniform), per axis: action units per unit of normalised image error.
KP_RANGE = (0.1, 10.0)
KI_RANGE = (0.01, 5.0)
KD_RANGE = (0.001, 1.0)
# A gain below its range's low end counts as zero for ki and kd (the search may switch a term off).
OFF = {"ki": KI_RANGE[0], "kd": KD_RANGE[0]}


@dataclass
class TuningConfig:
    """How hard to search. Defaults take ~1 minute on one core."""

    episodes: int = 16
    """episodes (envs stepped together) each candidate is scored on"""
    episode_steps: int = 300
    """steps per scoring episode (the training episode length is longer than needed to rank gains)"""
    seed: int = 2024
    """seed of the scoring episodes (env i gets seed + i)"""
    random_samples: int = 32
    """candidates of the random stage"""
    refine_rounds: int = 4
    """rounds of coordinate refinement"""
    search_seed: int = 0
    """seed of the random stage's draws"""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class TuningResult:
    gains: PIDGains
    total_error_m: float
    """Mean total error per scoring episode of the chosen gains."""
    untuned_error_m: float
    """The same for the hand-set default PIDGains(), for comparison."""
    evaluations: int
    history: list[dict[str, Any]] = field(default_factory=list)
    """Every candidate: stage, gain vector, error."""

    def to_dict(self) -> dict[str, Any]:
        return {"gains": self.gains.to_dict(), "total_error_m": self.total_error_m,
                "untuned_error_m": self.untuned_error_m, "evaluations": self.evaluations, "history": self.history}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TuningResult:
        return cls(gains=PIDGains.from_dict(data["gains"]), total_error_m=data["total_error_m"],
                   untuned_error_m=data["untuned_error_m"], evaluations=data["evaluations"],
                   history=data.get("history", []))


def scoring_config(flight, env_config: EnvConfig, tuning: TuningConfig) -> EnvConfig:
    """The env the gains are scored in: ``env_config``'s conditions, whole episodes of ``episode_steps``."""
    from flightrl.train.evaluate import eval_env_config

    return eval_env_config(flight, env_config, episode_steps=tuning.episode_steps)


def score(gains: PIDGains, flight, env_config: EnvConfig, tuning: TuningConfig) -> float:
    """Mean total error (m) per episode of a PID with ``gains`` on the scoring episodes."""
    from flightrl.train.evaluate import rollout

    controller = PIDController(gains, env_config.dt, tuning.episodes)
    r = rollout(flight, env_config, controller, episodes=tuning.episodes, seed=tuning.seed)
    return float(np.abs(r.aim_error_m).sum() / tuning.episodes)


def _gains(x: np.ndarray) -> PIDGains:
    """The 6-vector of log-space search coordinates → gains (terms below their range switched off)."""
    kp_y, kp_p, ki_y, ki_p, kd_y, kd_p = np.exp(x)
    ki = [0.0 if k <= OFF["ki"] * 1.0001 else k for k in (ki_y, ki_p)]
    kd = [0.0 if k <= OFF["kd"] * 1.0001 else k for k in (kd_y, kd_p)]
    return PIDGains.from_vector([kp_y, kp_p, *ki, *kd])


def tune_pid(flight, env_config: EnvConfig, tuning: TuningConfig | None = None, *, progress=None) -> TuningResult:
    """Search PID gains for ``env_config``'s training conditions (see the module docstring).

    ``flight``: a FlightData (or dataset folder); ``env_config``: a resolved EnvConfig (its wind and
    path are the conditions). ``progress``: optional callable(done, total, best_error).
    """
    from flightrl.dataset.load import open_flight

    tuning = tuning or TuningConfig()
    flight = open_flight(flight)
    cfg = scoring_config(flight, env_config, tuning)
    lo = np.log([KP_RANGE[0]] * 2 + [KI_RANGE[0]] * 2 + [KD_RANGE[0]] * 2)
    hi = np.log([KP_RANGE[1]] * 2 + [KI_RANGE[1]] * 2 + [KD_RANGE[1]] * 2)
    history: list[dict[str, Any]] = []
    total = tuning.random_samples + 1 + tuning.refine_rounds * 12

    def evaluate(x: np.ndarray, stage: str) -> float:
        x = np.clip(x, lo, hi)
        error = score(_gains(x), flight, cfg, tuning)
        history.append({"stage": stage, "gains": _gains(x).to_vector().round(6).tolist(), "total_error_m": error})
        if progress is not None:
            progress(len(history), total, min(h["total_error_m"] for h in history))
        return error

    # Stage 1: the hand-set defaults, then log-uniform random candidates.
    default = PIDGains()
    x_default = np.log(np.maximum(default.to_vector(), np.exp(lo)))
    untuned = evaluate(x_default, "default")
    best_x, best = x_default, untuned
    rng = np.random.default_rng(tuning.search_seed)
    for _ in range(tuning.random_samples):
        x = rng.uniform(lo, hi)
        error = evaluate(x, "random")
        if error < best:
            best_x, best = x, error

    # Stage 2: coordinate refinement with a shrinking multiplicative step.
    for step in np.geomspace(2.0, 1.1, tuning.refine_rounds) if tuning.refine_rounds else []:
        for i in range(len(best_x)):
            for direction in (1.0, -1.0):
                x = best_x.copy()
                x[i] += direction * np.log(step)
                if not lo[i] <= x[i] <= hi[i]:
                    x[i] = np.clip(x[i], lo[i], hi[i])
                    if x[i] == best_x[i]:
                        continue
                error = evaluate(x, f"refine x{step:.2f}")
                if error < best:
                    best_x, best = x, error
                    break  # this coordinate improved; go on to the next
    return TuningResult(gains=_gains(np.clip(best_x, lo, hi)), total_error_m=best, untuned_error_m=untuned,
                        evaluations=len(history), history=history)


# ---- saving, and the cache `flightrl eval --controller pid` uses --------------------------------------


def save_tuning(path: str | os.PathLike, result: TuningResult, env_config: EnvConfig, tuning: TuningConfig) -> Path:
    """Write the tuned gains with the conditions and the search record (``pid.json``), atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {**result.to_dict(), "env": env_config.to_dict(), "tuning": tuning.to_dict()}
    return write_json_atomic(path, data)


def load_tuning(path: str | os.PathLike) -> TuningResult:
    return TuningResult.from_dict(json.loads(Path(path).read_text()))


def cache_path(flight, env_config: EnvConfig, tuning: TuningConfig, cache_dir: str | os.PathLike | None = None) -> Path:
    """Where tuned gains for this dataset, these conditions and this search are cached."""
    base = Path(cache_dir) if cache_dir is not None else \
        Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "flightrl" / "pid"
    meta = json.dumps(dataclasses.asdict(flight.metadata), sort_keys=True, default=str)
    key = json.dumps({"meta": meta, "env": env_config.to_dict(), "tuning": tuning.to_dict()}, sort_keys=True,
                     default=str)
    return base / f"pid-{hashlib.sha256(key.encode()).hexdigest()[:16]}.json"


def tuned_gains(flight, env_config: EnvConfig, tuning: TuningConfig | None = None, *,
                cache_dir: str | os.PathLike | None = None, progress=None) -> tuple[TuningResult, Path, bool]:
    """Cached tuned gains, or a fresh search saved to the cache: (result, cache file, was_cached)."""
    tuning = tuning or TuningConfig()
    path = cache_path(flight, env_config, tuning, cache_dir)
    if path.is_file():
        try:
            return load_tuning(path), path, True
        except (ValueError, KeyError, TypeError):
            pass  # a damaged cache entry: tune again
    result = tune_pid(flight, env_config, tuning, progress=progress)
    save_tuning(path, result, env_config, tuning)
    return result, path, False
