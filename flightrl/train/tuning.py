"""PID gains chosen by search on the training conditions, so the baseline is as good as we can make it.

The search minimises the paper's metric, the total tracking error (Σ |aim − target| over X and
Y, metres), of the PID over fixed tuning seeds (``TuningConfig.seed`` 2024…, never a test or
validation seed: `check_tuning`) of the vector env under the training wind and target motion of
the run it belongs to (``flightrl train``'s path: square by default, so the PID is tuned on
exactly what DDPG trains on; circle and figure8 stay unseen by both). Candidates are scored on
whole episodes, one lap of the path, as ``flightrl eval`` tests them (``episode_steps``).

Two methods (``TuningConfig.method``):

* **cma** (default): CMA-ES (`CMAES`, Hansen's (μ/μ_w, λ) rules) over every gain of both axes and
  the derivative filter's time constant. Each coordinate is mapped onto [0, 1] (`SPACE`: log scale,
  the range's low end switching ki and kd off); the run starts at the box centre (≈ the hand-set
  ``PIDGains()``) and stops after ``budget`` candidates. A whole generation is scored in one vector
  env (population × episodes envs, each its own gains: `PopulationScorer`). With ``feedforward=True``
  (``flightrl train --controller pid-ff``) a second run starts from the tuned PID and adds the
  feed-forward gains k_rate and k_command (`FEEDFORWARD_SPACE`, linear, signed), the servo model
  being the env's gimbal (``response_tau_s``): the result is never worse than the PID on the
  tuning episodes.
* **random-refine**: the search before CMA-ES, kept so that the README's and the paper tables' first
  "tuned PID" rows can be reproduced (with ``--tuning-episode-steps 300``, as it then ran): random
  log-uniform samples of the six gains, then coordinate refinement with a shrinking step.

Every candidate is scored on the same episodes (same seeds, same disturbances), so differences
are the gains' alone. ``TuningResult.history`` records every candidate for the report.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightrl.agents.pid import PIDController, PIDGains
from flightrl.env.config import EnvConfig
from flightrl.errors import ConfigError
from flightrl.fileio import write_json_atomic

METHODS = ("cma", "random-refine")
# random-refine's ranges (log-uniform), per axis: action units per unit of normalised image error.
KP_RANGE = (0.1, 10.0)
KI_RANGE = (0.01, 5.0)
KD_RANGE = (0.001, 1.0)
# A gain below its range's low end counts as zero for ki and kd (the search may switch a term off).
OFF = {"ki": KI_RANGE[0], "kd": KD_RANGE[0]}

RESERVED_SEEDS = {"flightrl eval's test seeds": (0, 1_000), "flightrl reproduce's test seeds": (50_000, 51_000),
                  "training validation seeds": (1_000_000, 1_001_000)}
"""Seed ranges [first, end) the gain search must never score on (`check_tuning`)."""


@dataclass
class TuningConfig:
    """How the PID gains are searched. The defaults take ~1-2 minutes of one core on the sample flight."""

    method: str = field(default="cma", metadata={"choices": METHODS})
    """cma: CMA-ES over all gains and the derivative filter; random-refine: the older random search plus
    coordinate refinement of the six gains (the README's first tuned-PID rows, with episode_steps 300)"""
    budget: int = 2_000
    """cma: candidates per CMA-ES run (population × generations); pid-ff makes two runs, the PID's, then the
    feed-forward's from its result"""
    population: int = 32
    """cma: candidates per generation, scored together in one vector env"""
    episodes: int = 16
    """episodes each candidate is scored on (tuning seeds seed … seed + episodes − 1)"""
    episode_steps: int | None = None
    """steps per scoring episode; None: one lap of the path, as flightrl eval tests"""
    seed: int = 2024
    """seed of the scoring episodes (episode i gets seed + i): never a test or validation seed"""
    random_samples: int = 32
    """random-refine: candidates of the random stage"""
    refine_rounds: int = 4
    """random-refine: rounds of coordinate refinement"""
    search_seed: int = 0
    """seed of the search's own draws (CMA-ES samples, random-refine's random stage)"""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def generations(self) -> int:
        """cma: generations of one CMA-ES run (the budget rounded down to whole generations)."""
        return max(1, self.budget // self.population)

    def planned_evaluations(self, feedforward: bool = False) -> int:
        """Candidates the search will score, the hand-set defaults included (for a progress bar)."""
        if self.method == "cma":
            return 1 + (2 if feedforward else 1) * self.generations() * self.population
        return self.random_samples + 1 + self.refine_rounds * 12


PID_BASELINES = ("pid", "pid-ff", "pid-legacy")
"""The tuned-PID baselines by name (``flightrl eval --controller``): pid, CMA-ES over the PID's gains (the
default search); pid-ff, the same plus feed-forward; pid-legacy, the older random-refine search as the
README's first tuned-PID rows ran it (300-step scoring episodes)."""


def baseline_search(kind: str) -> tuple[TuningConfig, bool]:
    """(the search, whether it adds feed-forward) of a PID baseline in `PID_BASELINES`."""
    if kind == "pid-legacy":
        return TuningConfig(method="random-refine", episode_steps=300), False
    return TuningConfig(), kind == "pid-ff"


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
    method: str = "random-refine"
    feedforward: bool = False
    """whether the feed-forward gains were searched too (controller pid-ff)"""
    wall_s: float = 0.0
    """wall time of the search (s)"""

    def to_dict(self) -> dict[str, Any]:
        return {"gains": self.gains.to_dict(), "total_error_m": self.total_error_m,
                "untuned_error_m": self.untuned_error_m, "evaluations": self.evaluations, "method": self.method,
                "feedforward": self.feedforward, "wall_s": self.wall_s, "history": self.history}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TuningResult:
        return cls(gains=PIDGains.from_dict(data["gains"]), total_error_m=data["total_error_m"],
                   untuned_error_m=data["untuned_error_m"], evaluations=data["evaluations"],
                   history=data.get("history", []), method=data.get("method", "random-refine"),
                   feedforward=bool(data.get("feedforward", False)), wall_s=float(data.get("wall_s", 0.0)))

    def summary(self) -> str:
        """One line for the CLI: method, budget, wall time, the result and the gains."""
        g = self.gains
        text = (f"{self.method}{' with feed-forward' if self.feedforward else ''}: {self.evaluations} candidates "
                f"in {self.wall_s:.0f} s, total error {self.total_error_m:.1f} m per tuning episode "
                f"(hand-set gains {self.untuned_error_m:.1f}); kp {_pair(g.kp)} ki {_pair(g.ki)} kd {_pair(g.kd)} "
                f"tau {g.derivative_tau_s:.3g} s")
        if g.has_feedforward:
            text += f" k_rate {_pair(g.k_rate)} k_command {_pair(g.k_command)}"
        return text


def _pair(pair) -> str:
    return "(" + ", ".join(f"{v:.3g}" for v in pair) + ")"


def check_tuning(tuning: TuningConfig) -> None:
    """Refuse a search that cannot run, or that would score on test or validation seeds (`RESERVED_SEEDS`)."""
    if tuning.method not in METHODS:
        raise ConfigError(f"unknown tuning method {tuning.method!r}", where="--tuning-method",
                          fix=f"choose one of: {', '.join(METHODS)}")
    for name in ("episodes", "population", "budget"):
        if getattr(tuning, name) < (2 if name == "population" else 1):
            raise ConfigError(f"tuning {name} {getattr(tuning, name)} is too small", where=f"--tuning-{name}",
                              fix="give a positive number (population: at least 2)")
    first, end = tuning.seed, tuning.seed + tuning.episodes
    for name, (lo, hi) in RESERVED_SEEDS.items():
        if first < hi and lo < end:
            raise ConfigError(f"tuning seeds {first}…{end - 1} overlap {name} ({lo}…{hi - 1})", where="--tuning-seed",
                              fix="keep the default 2024, or another seed whose range avoids them")


# ---- scoring ------------------------------------------------------------------------------------------


def scoring_config(flight, env_config: EnvConfig, tuning: TuningConfig) -> EnvConfig:
    """The env the gains are scored in: ``env_config``'s conditions, whole episodes (one lap unless
    ``tuning.episode_steps``), nothing ending an episode early: as ``flightrl eval`` tests."""
    from flightrl.train.evaluate import eval_env_config

    return eval_env_config(flight, env_config, episode_steps=tuning.episode_steps)


class PopulationScorer:
    """Scores many gain sets in one vector env: env j runs candidate j // episodes on tuning seed
    ``seed + j % episodes``, so every candidate meets the same episodes. Returns the mean total error (m) per
    episode of each candidate. The vector env is built once per size and reset for every call.
    ``controller_for(per_env_gains, cfg)``: the batched controller of those gains (default: the PID)."""

    def __init__(self, flight, cfg: EnvConfig, tuning: TuningConfig, controller_for=None):
        self.flight, self.cfg, self.tuning = flight, cfg, tuning
        self.controller_for = controller_for or (lambda gains, c: PIDController(gains, c.dt, len(gains)))
        self._envs: dict[int, Any] = {}

    def __call__(self, candidates: list[PIDGains]) -> np.ndarray:
        from flightrl.env.vector_env import GimbalTrackVectorEnv

        episodes = self.tuning.episodes
        n = len(candidates) * episodes
        if n not in self._envs:
            self._envs[n] = GimbalTrackVectorEnv(n, self.flight, config=self.cfg)
        envs = self._envs[n]
        controller = self.controller_for([g for g in candidates for _ in range(episodes)], self.cfg)
        if hasattr(controller, "attach"):  # the tracker: each env's flight's altitude and camera
            controller.attach(envs)
        obs, _ = envs.reset(seed=[self.tuning.seed + j % episodes for j in range(n)])
        total = np.zeros(n)
        for _ in range(self.cfg.episode_steps):  # nothing ends early: every env ends at the last step
            obs, _, _, _, info = envs.step(controller.act(obs))
            total += np.abs(info["aim_error_m"]).sum(axis=1)
        return total.reshape(len(candidates), episodes).mean(axis=1)


def score(gains: PIDGains, flight, env_config: EnvConfig, tuning: TuningConfig) -> float:
    """Mean total error (m) per episode of a PID with ``gains`` on the scoring episodes (``env_config``: a
    `scoring_config`)."""
    return float(PopulationScorer(flight, env_config, tuning)([gains])[0])


# ---- the search space of CMA-ES -----------------------------------------------------------------------


@dataclass(frozen=True)
class Coordinate:
    """One searched number: PIDGains field ``name`` (``axis`` 0 yaw, 1 pitch; None: a scalar field) over
    [lo, hi], mapped onto u ∈ [0, 1]."""

    name: str
    axis: int | None
    lo: float
    hi: float
    log: bool = True
    """log scale (a positive gain); else linear (a signed feed-forward gain)"""

    def value(self, u: float) -> float:
        if not self.log:
            return self.lo + u * (self.hi - self.lo)
        if u <= 0.0 and self.name in ("ki", "kd"):
            return 0.0  # the low end switches the integral or the derivative term off
        return self.lo * (self.hi / self.lo) ** u

    def unit(self, value: float) -> float:
        """The inverse of `value`, clipped to [0, 1]."""
        if not self.log:
            u = (value - self.lo) / (self.hi - self.lo)
        else:
            u = math.log(max(value, self.lo) / self.lo) / math.log(self.hi / self.lo)
        return min(max(u, 0.0), 1.0)

    def of(self, gains: PIDGains) -> float:
        value = getattr(gains, self.name)
        return float(value if self.axis is None else value[self.axis])


def _both_axes(name: str, lo: float, hi: float, log: bool = True) -> tuple[Coordinate, Coordinate]:
    return Coordinate(name, 0, lo, hi, log), Coordinate(name, 1, lo, hi, log)


# The box centre (u = 0.5) is about the hand-set PIDGains(): kp 1, ki 0.1, kd 0.05, tau 0.05 s, no feed-forward.
SPACE = (*_both_axes("kp", 0.05, 20.0), *_both_axes("ki", 1e-3, 10.0), *_both_axes("kd", 1e-3, 2.5),
         Coordinate("derivative_tau_s", None, 2.5e-3, 1.0))
FEEDFORWARD_SPACE = (*_both_axes("k_rate", -2.0, 2.0, log=False), *_both_axes("k_command", -2.0, 2.0, log=False))
SIGMA0 = 0.25
"""CMA-ES's initial step size, in box widths."""
SIGMA0_FEEDFORWARD = 0.15
"""The same for the feed-forward search, which starts from the tuned PID."""
HISTORY_GAINS = ("kp_yaw", "kp_pitch", "ki_yaw", "ki_pitch", "kd_yaw", "kd_pitch", "derivative_tau_s",
                 "k_rate_yaw", "k_rate_pitch", "k_command_yaw", "k_command_pitch", "servo_tau_s")
"""The order of the numbers of each ``history`` entry's ``gains``."""


def gains_at(u: np.ndarray, space: tuple[Coordinate, ...], fixed: dict[str, Any] | None = None) -> PIDGains:
    """The gains at box point ``u`` (one number per coordinate of ``space``, in [0, 1]), the other fields
    ``fixed`` or PIDGains' defaults."""
    values: dict[str, Any] = dict(fixed or {})
    for c, ui in zip(space, u, strict=True):
        if c.axis is None:
            values[c.name] = c.value(float(ui))
        else:
            values.setdefault(c.name, [0.0, 0.0])[c.axis] = c.value(float(ui))
    return PIDGains(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


def _history_gains(g: PIDGains) -> list[float]:
    numbers = [*g.kp, *g.ki, *g.kd, g.derivative_tau_s, *g.k_rate, *g.k_command, g.servo_tau_s]
    return [float(f"{v:.5g}") for v in numbers]


class CMAES:
    """CMA-ES, minimising: (μ/μ_w, λ) selection, rank-one and rank-μ covariance updates and cumulative
    step-size adaptation, with the default constants of N. Hansen, "The CMA Evolution Strategy: A Tutorial"
    (2016). ``ask()`` gives ``popsize`` points, ``tell(points, values)`` moves the distribution."""

    def __init__(self, x0: np.ndarray, sigma0: float, popsize: int, seed: int):
        n = len(x0)
        self.mean, self.sigma, self.popsize = np.array(x0, dtype=np.float64), float(sigma0), int(popsize)
        self.rng = np.random.default_rng(seed)
        mu = self.popsize // 2
        w = np.log((self.popsize + 1) / 2) - np.log(np.arange(1, mu + 1))
        self.weights = w / w.sum()
        self.mueff = 1.0 / np.sum(self.weights ** 2)
        self.cc = (4 + self.mueff / n) / (n + 4 + 2 * self.mueff / n)
        self.cs = (self.mueff + 2) / (n + self.mueff + 5)
        self.c1 = 2 / ((n + 1.3) ** 2 + self.mueff)
        self.cmu = min(1 - self.c1, 2 * (self.mueff - 2 + 1 / self.mueff) / ((n + 2) ** 2 + self.mueff))
        self.damps = 1 + 2 * max(0.0, math.sqrt((self.mueff - 1) / (n + 1)) - 1) + self.cs
        self.chi_n = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))  # E‖N(0, I)‖
        self.pc, self.ps = np.zeros(n), np.zeros(n)
        self.B, self.D = np.eye(n), np.ones(n)  # C = B diag(D²) Bᵀ
        self.generation = 0

    def ask(self) -> np.ndarray:
        z = self.rng.standard_normal((self.popsize, len(self.mean)))
        return self.mean + self.sigma * ((z * self.D) @ self.B.T)

    def tell(self, points: np.ndarray, values: np.ndarray) -> None:
        n, cs, cc, c1, cmu = len(self.mean), self.cs, self.cc, self.c1, self.cmu
        chosen = np.argsort(values, kind="stable")[: len(self.weights)]
        y = (points[chosen] - self.mean) / self.sigma  # the μ best steps, in units of σ
        y_w = self.weights @ y
        self.mean = self.mean + self.sigma * y_w
        self.generation += 1
        # Evolution paths: of the (whitened) mean steps for σ, of the mean steps for C.
        self.ps = (1 - cs) * self.ps + math.sqrt(cs * (2 - cs) * self.mueff) * (self.B @ ((self.B.T @ y_w) / self.D))
        ps_norm = np.linalg.norm(self.ps)
        stalled = ps_norm / math.sqrt(1 - (1 - cs) ** (2 * self.generation)) / self.chi_n >= 1.4 + 2 / (n + 1)
        self.pc = (1 - cc) * self.pc + (not stalled) * math.sqrt(cc * (2 - cc) * self.mueff) * y_w
        C = (self.B * self.D ** 2) @ self.B.T
        C = ((1 - c1 - cmu + stalled * c1 * cc * (2 - cc)) * C + c1 * np.outer(self.pc, self.pc)
             + cmu * (y.T * self.weights) @ y)
        self.sigma *= math.exp((cs / self.damps) * (ps_norm / self.chi_n - 1))
        d2, self.B = np.linalg.eigh((C + C.T) / 2)
        self.D = np.sqrt(np.maximum(d2, 1e-20))


# ---- the search ---------------------------------------------------------------------------------------


def tune_pid(flight, env_config: EnvConfig, tuning: TuningConfig | None = None, *, feedforward: bool = False,
             progress=None, pid_stage: TuningResult | None = None) -> TuningResult:
    """Search PID gains for ``env_config``'s training conditions (see the module docstring).

    ``flight``: a FlightData (or dataset folder); ``env_config``: a resolved EnvConfig (its wind and
    path are the conditions). ``feedforward``: search the feed-forward gains too (CMA-ES only).
    ``progress``: optional callable(done, total, best_error). ``pid_stage``: with ``feedforward``, the result
    of the same search without it (e.g. cached): the PID stage is taken from it, not run again. The stages
    are deterministic, so the result is the one a search from scratch finds (tested).
    """
    from flightrl.dataset.load import open_flight

    tuning = tuning or TuningConfig()
    check_tuning(tuning)
    if feedforward and tuning.method != "cma":
        raise ConfigError("the feed-forward gains are searched by CMA-ES only", where="--tuning-method",
                          fix="use --tuning-method cma with --controller pid-ff")
    flight = open_flight(flight)
    score_all = PopulationScorer(flight, scoring_config(flight, env_config, tuning), tuning)
    # The PID stage's own result is reusable unless the hand-set gains beat it (then its CMA-ES best is not kept).
    reuse = feedforward and pid_stage is not None and pid_stage.total_error_m < pid_stage.untuned_error_m
    history: list[dict[str, Any]] = list(pid_stage.history) if reuse else []
    total = tuning.planned_evaluations(feedforward)
    started = time.perf_counter() - (pid_stage.wall_s if reuse else 0.0)

    def evaluate(candidates: list[PIDGains], stage: str) -> np.ndarray:
        errors = score_all(candidates)
        for g, error in zip(candidates, errors, strict=True):
            history.append({"stage": stage, "gains": _history_gains(g), "total_error_m": float(error)})
        if progress is not None:
            progress(len(history), total, min(h["total_error_m"] for h in history))
        return errors

    if reuse:
        untuned, gains, best = pid_stage.untuned_error_m, pid_stage.gains, pid_stage.total_error_m
    else:
        untuned = float(evaluate([PIDGains()], "default")[0])
        gains, best = (cma_search(evaluate, tuning, lambda u: gains_at(u, SPACE), np.full(len(SPACE), 0.5), SIGMA0,
                                  "cma")
                       if tuning.method == "cma" else _random_refine(evaluate, tuning, untuned))
    if feedforward:  # from the tuned PID, no feed-forward yet; the servo model is the env's gimbal
        space = SPACE + FEEDFORWARD_SPACE
        start = np.array([c.unit(c.of(gains)) for c in space])
        fixed = {"servo_tau_s": env_config.response_tau_s}
        ff_gains, ff_best = cma_search(evaluate, tuning, lambda u: gains_at(u, space, fixed), start,
                                       SIGMA0_FEEDFORWARD, "cma-ff")
        if ff_best < best:
            gains, best = ff_gains, ff_best
    if untuned <= best:
        gains, best = PIDGains(), untuned
    return TuningResult(gains=gains, total_error_m=best, untuned_error_m=untuned, evaluations=len(history),
                        history=history, method=tuning.method, feedforward=feedforward,
                        wall_s=time.perf_counter() - started)


def cma_search(evaluate, tuning: TuningConfig, decode, start: np.ndarray, sigma0: float, stage: str):
    """One CMA-ES run in the unit box from ``start``: ``budget`` candidates (whole generations), each box point
    made a candidate by ``decode(u)`` and scored by ``evaluate(candidates, stage)``. A point outside the box is
    scored where it is clipped to, the value told to CMA-ES growing with its distance from the box, so the
    search is drawn back inside. Returns the best candidate and its error."""
    es = CMAES(start, sigma0, tuning.population, tuning.search_seed)
    best_gains, best = None, math.inf
    for generation in range(tuning.generations()):
        points = es.ask()
        inside = np.clip(points, 0.0, 1.0)
        candidates = [decode(u) for u in inside]
        errors = evaluate(candidates, f"{stage} {generation}")
        es.tell(points, errors * (1.0 + np.sum((points - inside) ** 2, axis=1)))
        i = int(np.argmin(errors))
        if errors[i] < best:
            best_gains, best = candidates[i], float(errors[i])
    return best_gains, best


def _random_refine(evaluate, tuning: TuningConfig, untuned: float) -> tuple[PIDGains, float]:
    """The older search of the six gains (log space): random samples, then coordinate refinement."""
    lo = np.log([KP_RANGE[0]] * 2 + [KI_RANGE[0]] * 2 + [KD_RANGE[0]] * 2)
    hi = np.log([KP_RANGE[1]] * 2 + [KI_RANGE[1]] * 2 + [KD_RANGE[1]] * 2)

    def error_at(x: np.ndarray, stage: str) -> float:
        return float(evaluate([_gains(np.clip(x, lo, hi))], stage)[0])

    # Stage 1: the hand-set defaults (scored by tune_pid as "default"; here in log coordinates), then
    # log-uniform random candidates.
    best_x, best = np.log(np.maximum(PIDGains().to_vector(), np.exp(lo))), untuned
    rng = np.random.default_rng(tuning.search_seed)
    for _ in range(tuning.random_samples):
        x = rng.uniform(lo, hi)
        error = error_at(x, "random")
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
                error = error_at(x, f"refine x{step:.2f}")
                if error < best:
                    best_x, best = x, error
                    break  # this coordinate improved; go on to the next
    return _gains(np.clip(best_x, lo, hi)), best


def _gains(x: np.ndarray) -> PIDGains:
    """random-refine: the 6-vector of log-space search coordinates → gains (terms below their range off)."""
    kp_y, kp_p, ki_y, ki_p, kd_y, kd_p = np.exp(x)
    ki = [0.0 if k <= OFF["ki"] * 1.0001 else k for k in (ki_y, ki_p)]
    kd = [0.0 if k <= OFF["kd"] * 1.0001 else k for k in (kd_y, kd_p)]
    return PIDGains.from_vector([kp_y, kp_p, *ki, *kd])


# ---- saving, and the cache `flightrl eval --controller pid` uses --------------------------------------


def save_tuning(path: str | os.PathLike, result: TuningResult, env_config: EnvConfig, tuning: TuningConfig) -> Path:
    """Write the tuned gains with the conditions and the search record (``pid.json``), atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"controller": "pid-ff" if result.feedforward else "pid", **result.to_dict(), "env": env_config.to_dict(),
            "tuning": tuning.to_dict()}
    return write_json_atomic(path, data)


def load_tuning(path: str | os.PathLike) -> TuningResult:
    return TuningResult.from_dict(json.loads(Path(path).read_text()))


def cache_path(flight, env_config: EnvConfig, tuning: TuningConfig, cache_dir: str | os.PathLike | None = None, *,
               feedforward: bool = False, controller: str = "pid") -> Path:
    """Where tuned gains for this dataset, these conditions and this search (with or without feed-forward) are
    cached; ``controller``: whose (pid, or the model-based tracker's ``kalman``)."""
    base = Path(cache_dir) if cache_dir is not None else \
        Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "flightrl" / "pid"
    meta = json.dumps(dataclasses.asdict(flight.metadata), sort_keys=True, default=str)
    key = {"meta": meta, "env": env_config.to_dict(), "tuning": tuning.to_dict(), "feedforward": feedforward}
    if controller != "pid":  # the PID's keys stay what they were: its cached searches stay valid
        key["controller"] = controller
    digest = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]
    return base / f"{controller}-{digest}.json"


def tuned_gains(flight, env_config: EnvConfig, tuning: TuningConfig | None = None, *,
                cache_dir: str | os.PathLike | None = None, feedforward: bool = False,
                progress=None) -> tuple[TuningResult, Path, bool]:
    """Cached tuned gains, or a fresh search saved to the cache: (result, cache file, was_cached).

    A PID+FF search (``feedforward``, CMA-ES) starts from the plain PID search of the same conditions, itself
    taken from the cache (or run and cached first), so tuning PID and then PID+FF runs the PID stage once."""
    tuning = tuning or TuningConfig()
    path = cache_path(flight, env_config, tuning, cache_dir, feedforward=feedforward)
    if path.is_file():
        try:
            return load_tuning(path), path, True
        except (ValueError, KeyError, TypeError):
            pass  # a damaged cache entry: tune again
    pid_stage = None
    if feedforward and tuning.method == "cma":
        pid_stage, _, _ = tuned_gains(flight, env_config, tuning, cache_dir=cache_dir, progress=progress)
    result = tune_pid(flight, env_config, tuning, feedforward=feedforward, progress=progress, pid_stage=pid_stage)
    save_tuning(path, result, env_config, tuning)
    return result, path, False
