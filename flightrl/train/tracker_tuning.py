"""The model-based tracker's numbers (`flightrl.agents.tracker.TrackerGains`), searched as the PID's gains are.

The same search as `flightrl.train.tuning`'s: CMA-ES in a unit box, a whole generation scored in one vector
env on full laps of the tuning seeds (never a test, validation or reproduce seed), the result cached per
dataset, conditions and search (``~/.cache/flightrl/pid/kalman-*.json``), so ``flightrl eval --controller
kalman`` and a ``--residual kalman`` run fly the same tracker. Three numbers need fewer candidates than the
PID's seven: 20 generations of 32 (`TRACKER_BUDGET`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightrl.agents.tracker import KalmanTracker, TrackerGains, TrackerModel
from flightrl.env.config import EnvConfig
from flightrl.fileio import write_json_atomic
from flightrl.train.tuning import (
    SIGMA0,
    PopulationScorer,
    TuningConfig,
    cache_path,
    check_tuning,
    cma_search,
    scoring_config,
)

TRACKER_BUDGET = 640
# (field, low, high, log scale): the box; its centre is about the hand-set TrackerGains()
TRACKER_SPACE = (("accel_noise", 1e-3, 10.0, True), ("detection_noise_m", 3e-3, 0.3, True),
                 ("aim_gain", 0.5, 1.5, False))


def tracker_search(tuning: TuningConfig | None = None) -> TuningConfig:
    """The tracker's search: ``tuning`` (default: the PID's defaults, what ``flightrl eval --controller kalman``
    runs and caches) with at most `TRACKER_BUDGET` candidates."""
    base = tuning or TuningConfig()
    return dataclasses.replace(base, budget=min(base.budget, TRACKER_BUDGET))


def gains_at(u: np.ndarray) -> TrackerGains:
    values = {}
    for (name, lo, hi, log), ui in zip(TRACKER_SPACE, u, strict=True):
        values[name] = lo * (hi / lo) ** float(ui) if log else lo + float(ui) * (hi - lo)
    return TrackerGains(**values)


def unit_of(gains: TrackerGains) -> np.ndarray:
    """The inverse of `gains_at`, clipped to the box."""
    u = []
    for name, lo, hi, log in TRACKER_SPACE:
        v = getattr(gains, name)
        u.append(math.log(max(v, lo) / lo) / math.log(hi / lo) if log else (v - lo) / (hi - lo))
    return np.clip(u, 0.0, 1.0)


@dataclass
class TrackerTuning:
    gains: TrackerGains
    total_error_m: float
    """mean total error per scoring episode of the chosen numbers"""
    untuned_error_m: float
    """the same for the hand-set TrackerGains()"""
    evaluations: int
    wall_s: float = 0.0
    history: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"controller": "kalman", "gains": self.gains.to_dict(), "total_error_m": self.total_error_m,
                "untuned_error_m": self.untuned_error_m, "evaluations": self.evaluations, "wall_s": self.wall_s,
                "history": self.history}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrackerTuning:
        return cls(gains=TrackerGains.from_dict(data["gains"]), total_error_m=float(data["total_error_m"]),
                   untuned_error_m=float(data["untuned_error_m"]), evaluations=int(data["evaluations"]),
                   wall_s=float(data.get("wall_s", 0.0)), history=data.get("history", []))

    def summary(self) -> str:
        g = self.gains
        return (f"cma: {self.evaluations} candidates in {self.wall_s:.0f} s, total error {self.total_error_m:.1f} m "
                f"per tuning episode (hand-set {self.untuned_error_m:.1f}); accel noise {g.accel_noise:.3g}, "
                f"detection noise {g.detection_noise_m:.3g} m, aim gain {g.aim_gain:.3g}")


def tune_tracker(flight, env_config: EnvConfig, tuning: TuningConfig | None = None, *, progress=None) -> TrackerTuning:
    """CMA-ES over `TRACKER_SPACE` from the hand-set numbers, on ``env_config``'s training conditions."""
    from flightrl.dataset.load import open_flight

    tuning = tuning or tracker_search()
    check_tuning(tuning)
    flight = open_flight(flight)
    cfg = scoring_config(flight, env_config, tuning)
    model = TrackerModel.for_env(cfg)
    score_all = PopulationScorer(flight, cfg, tuning, lambda gains, c: KalmanTracker(gains, model, len(gains)))
    history: list[dict[str, Any]] = []
    started = time.perf_counter()

    def evaluate(candidates: list[TrackerGains], stage: str) -> np.ndarray:
        errors = score_all(candidates)
        history.extend({"stage": stage, "gains": g.to_dict(), "total_error_m": float(e)}
                       for g, e in zip(candidates, errors, strict=True))
        if progress is not None:
            progress(len(history), tuning.generations() * tuning.population + 1,
                     min(h["total_error_m"] for h in history))
        return errors

    untuned = float(evaluate([TrackerGains()], "default")[0])
    gains, best = cma_search(evaluate, tuning, gains_at, unit_of(TrackerGains()), SIGMA0, "cma")
    if untuned <= best:
        gains, best = TrackerGains(), untuned
    return TrackerTuning(gains, best, untuned, len(history), time.perf_counter() - started, history)


def tuned_tracker(flight, env_config: EnvConfig, tuning: TuningConfig | None = None, *,
                  cache_dir: str | os.PathLike | None = None, progress=None) -> tuple[TrackerTuning, Path, bool]:
    """Cached tracker numbers, or a fresh search saved to the cache: (result, cache file, was_cached)."""
    from flightrl.dataset.load import open_flight

    tuning = tuning or tracker_search()
    flight = open_flight(flight)
    path = cache_path(flight, env_config, tuning, cache_dir, controller="kalman")
    if path.is_file():
        try:
            return TrackerTuning.from_dict(json.loads(path.read_text())), path, True
        except (ValueError, KeyError, TypeError):
            pass  # a damaged cache entry: tune again
    result = tune_tracker(flight, env_config, tuning, progress=progress)
    save_tracker(path, result, env_config, tuning)
    return result, path, False


def save_tracker(path: str | os.PathLike, result: TrackerTuning, env_config: EnvConfig, tuning: TuningConfig) -> Path:
    """Write the tuned numbers with the conditions and the search record (a cache entry, or a run's ``pid.json``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_json_atomic(path, {**result.to_dict(), "env": env_config.to_dict(), "tuning": tuning.to_dict()})
