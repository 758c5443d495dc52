"""Evaluation: controllers on identical seeds, paths and disturbance sequences (SPEC §10).

Reading order: the controller interface (`PolicyController` wraps a trained DDPG actor so that it
acts like `PIDController`), `rollout` (one vector env, one episode per env, the whole path),
`summarize` (SPEC §10 metrics per episode, their mean and 95 % confidence interval), then
`evaluate` and `format_table`, which ``flightrl eval`` prints.

Why the comparison is fair: env i of a vector env reset with seed s replays exactly the world a
single env reset with seed s + i would (target path, wind forces, detector draws are functions of
the episode key and the step, never of the actions). Every controller gets a fresh vector env
reset with the same seed, so the disturbance sequences are identical, step for step. In eval an
episode is the full path: ``terminate_on_engage=False``, ``terminate_on_out_of_frame=False``
(a target that leaves the image is counted as an event, not ended on).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from flightrl.agents.pid import IBVSController, IBVSGains, PIDController, PIDGains
from flightrl.env import metrics
from flightrl.env.config import EnvConfig, make_config
from flightrl.errors import CheckpointError, ConfigError

CONFIG_FILE = "config.json"
PID_FILE = "pid.json"
METRIC_KEYS = ("x_total_error_m", "y_total_error_m", "total_error_m", "mean_pixel_error", "engaged_fraction",
               "out_of_frame_events", "control_effort")


class Controller(Protocol):
    """What every controller offers: batched actions in [−1, 1]² and a per-env reset."""

    def act(self, obs: np.ndarray) -> np.ndarray: ...

    def reset(self, mask: np.ndarray | None = None) -> None: ...


# ---- observation history: what the policy sees ------------------------------------------------------


# The policy's extra inputs magnify what a tracking controller needs most and the 11 observations show
# least: the image error near the centre (0.1 m on the ground is ~0.01 of the half-image) and its change
# per step (the target's image velocity, ~0.005 per step at 0.5 m/s). Clipped to ±1 like the rest.
FINE_ERROR_GAIN = 10.0
ERROR_RATE_GAIN = 25.0
EXTRA_INPUTS = 4


def with_delta(obs: np.ndarray, prev_obs: np.ndarray) -> np.ndarray:
    """The policy input with history (N, 15): the 11 observations, then the image error magnified
    (``FINE_ERROR_GAIN``) and its change since the previous step (``ERROR_RATE_GAIN``).

    The error's change is the target's image velocity, which a PID gets from its derivative term;
    with it the actor can lead a moving target instead of lagging behind it.
    """
    err, prev_err = obs[..., :2], prev_obs[..., :2]
    fine = np.clip(FINE_ERROR_GAIN * err, -1.0, 1.0)
    rate = np.clip(ERROR_RATE_GAIN * (err - prev_err), -1.0, 1.0)
    return np.concatenate([obs, fine, rate], axis=-1).astype(np.float32)


class ObservationHistory:
    """Keeps each env's previous observation to build `with_delta` inputs (or passes obs through)."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.prev: np.ndarray | None = None

    def start(self, obs: np.ndarray) -> np.ndarray:
        """The input at an episode start: no change yet."""
        self.prev = np.array(obs, dtype=np.float32)
        return self.peek(obs)

    def peek(self, obs: np.ndarray) -> np.ndarray:
        """The input for ``obs`` following the stored previous one, without storing it."""
        return with_delta(obs, self.prev) if self.enabled else np.asarray(obs, dtype=np.float32)

    def advance(self, obs: np.ndarray, new_episode: np.ndarray) -> np.ndarray:
        """The input for this step's ``obs``; envs in ``new_episode`` start afresh (obs is a reset one)."""
        prev = np.where(np.asarray(new_episode, bool)[:, None], obs, self.prev)
        out = with_delta(obs, prev) if self.enabled else np.asarray(obs, dtype=np.float32)
        self.prev = np.array(obs, dtype=np.float32)
        return out


def policy_input_dim(obs_dim: int, obs_delta: bool) -> int:
    return obs_dim + EXTRA_INPUTS if obs_delta else obs_dim


class PolicyController:
    """A trained DDPG actor as a controller: deterministic actions (no exploration noise).

    ``source`` (e.g. ``{"checkpoint": "best", "checkpoint_step": 60000}``) says which saved policy it
    is; `evaluate` copies it into each result, so ``eval --json`` and the table name it.
    """

    def __init__(self, agent, obs_delta: bool, source: dict[str, Any] | None = None):
        self.agent = agent
        self.history = ObservationHistory(obs_delta)
        self.source = dict(source or {})
        self._fresh: np.ndarray | None = None  # envs whose next observation starts an episode; None: all

    def reset(self, mask: np.ndarray | None = None) -> None:
        if mask is None or self._fresh is None:
            self._fresh = None
        else:
            self._fresh |= np.asarray(mask, bool)

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.atleast_2d(obs)
        x = self.history.start(obs) if self._fresh is None else self.history.advance(obs, self._fresh)
        self._fresh = np.zeros(len(obs), bool)
        return self.agent.act(x)


# ---- loading what `flightrl train` wrote --------------------------------------------------------------


def read_run_config(run_dir: str | Path) -> dict[str, Any]:
    """RUN_DIR/config.json as a dict; CheckpointError when the folder or file is missing."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CheckpointError("run folder not found", where=run_dir, fix="pass the --out folder of `flightrl train`")
    path = run_dir / CONFIG_FILE
    if not path.is_file():
        raise CheckpointError("no config.json in this folder, so it is not a `flightrl train` run", where=run_dir,
                              fix="pass the --out folder of `flightrl train`")
    try:
        return json.loads(path.read_text())
    except ValueError as err:
        raise CheckpointError(f"config.json is not valid JSON: {err}", where=path, fix="train the run again") from err


def run_env_config(run_config: dict[str, Any]) -> EnvConfig:
    return EnvConfig.from_dict(run_config["env"])


def load_run_controller(run_dir: str | Path, num_envs: int, env_config: EnvConfig, *,
                        checkpoint: str = "best") -> Controller:
    """The controller a run folder holds: a tuned PID (pid.json) or a DDPG actor.

    For DDPG, ``checkpoint="best"`` takes ``RUN_DIR/best/`` (the best validation of the run), or the
    latest checkpoint when the run has none yet; ``"latest"`` the latest checkpoint. The controller's
    ``source`` says which was loaded and its env step.
    """
    run_dir = Path(run_dir)
    cfg = read_run_config(run_dir)
    kind = cfg.get("controller")
    if kind == "pid":
        path = run_dir / PID_FILE
        if not path.is_file():
            raise CheckpointError("the PID run has no pid.json", where=run_dir, fix="run `flightrl train --controller pid` again")
        gains = PIDGains.from_dict(json.loads(path.read_text())["gains"])
        return PIDController(gains, env_config.dt, num_envs)
    if kind == "ddpg":
        from flightrl.env.observation import OBS_NAMES
        from flightrl.train.checkpoint import load_policy

        obs_delta = bool(cfg.get("obs_delta", False))
        policy = load_policy(run_dir, checkpoint, obs_dim=policy_input_dim(len(OBS_NAMES), obs_delta))
        return PolicyController(policy.agent, obs_delta, {"checkpoint": policy.which, "checkpoint_step": policy.step})
    raise CheckpointError(f"config.json names controller {kind!r}", where=run_dir / CONFIG_FILE,
                          fix="expected 'ddpg' or 'pid': pass a `flightrl train` run folder")


def make_controller(kind: str, env_config: EnvConfig, num_envs: int, *, pid_gains: PIDGains | None = None) -> Controller:
    """A baseline by name: 'pid' (needs ``pid_gains``) or 'ibvs'."""
    if kind == "pid":
        if pid_gains is None:
            raise ConfigError("the PID baseline needs gains", where="--controller pid", fix="tune them first (tuning.py)")
        return PIDController(pid_gains, env_config.dt, num_envs)
    if kind == "ibvs":
        return IBVSController(IBVSGains.for_env(env_config), num_envs)
    raise ConfigError(f"unknown controller {kind!r}", where="--controller", fix="choose one of: pid, ibvs")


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
            steps: int | None = None) -> Rollout:
    """Run ``controller`` for ``episodes`` episodes (one per env, env i seeded ``seed + i``) of ``steps`` steps."""
    from flightrl.env.vector_env import GimbalTrackVectorEnv

    envs = GimbalTrackVectorEnv(episodes, flight, config=env_config)
    steps = int(steps or env_config.episode_steps)
    keys = ("target_xy", "aim_xy", "aim_error_m", "pixel_error", "engaged", "out_of_frame", "command_dps",
            "wind_force")
    record: dict[str, list] = {k: [] for k in (*keys, "action")}
    obs, _ = envs.reset(seed=seed)
    controller.reset()
    for _ in range(steps):
        action = controller.act(obs)
        obs, _, terminated, truncated, info = envs.step(action)
        for k in keys:
            record[k].append(np.array(info[k]))
        record["action"].append(np.array(action))
        ended = terminated | truncated
        if ended.any():  # only at the horizon in eval; the next episode is not part of this test
            controller.reset(ended)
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
             steps: int | None = None) -> tuple[list[dict[str, Any]], dict[str, Rollout]]:
    """Every controller on the same seeds, path and wind: (``eval --json`` objects, rollouts by name)."""
    results, rollouts = [], {}
    for name, controller in controllers.items():
        r = rollout(flight, env_config, controller, episodes=episodes, seed=seed, steps=steps)
        rollouts[name] = r
        source = getattr(controller, "source", {})  # which checkpoint a trained policy came from
        results.append(summarize(r, controller=name, wind=env_config.wind, path=env_config.path, seed=seed, **source))
    return results, rollouts


def format_table(results: list[dict[str, Any]]) -> str:
    """A table like the paper's Tables 6-8 (X, Y, total error in metres) plus the other SPEC §10 metrics,
    each as mean ± 95 % CI over episodes."""
    columns = (("X error (m)", "x_total_error_m", "{:.1f}"), ("Y error (m)", "y_total_error_m", "{:.1f}"),
               ("total (m)", "total_error_m", "{:.1f}"), ("pixel err", "mean_pixel_error", "{:.1f}"),
               ("engaged", "engaged_fraction", "{:.3f}"), ("out of frame", "out_of_frame_events", "{:.1f}"),
               ("effort (deg)", "control_effort", "{:.0f}"))
    name_width = max([len("controller")] + [len(r["controller"]) for r in results])
    cells = [[(fmt + " ± " + fmt).format(r[key], r[f"{key}_ci95"]) for _, key, fmt in columns] for r in results]
    widths = [max(len(title), *(len(row[i]) for row in cells)) for i, (title, _, _) in enumerate(columns)]
    first = results[0]
    lines = [f"wind {first['wind']}, path {first['path']}, {first['episodes']} episodes × {first['steps']} steps, "
             f"seeds {first['seed']}…{first['seed'] + first['episodes'] - 1} (mean ± 95% CI per episode)",
             "  ".join(["controller".ljust(name_width), *(t.rjust(w) for (t, _, _), w in zip(columns, widths, strict=True))])]
    for r, row in zip(results, cells, strict=True):
        lines.append("  ".join([r["controller"].ljust(name_width), *(c.rjust(w) for c, w in zip(row, widths, strict=True))]))
    for r in results:
        if "checkpoint" in r:
            lines.append(f"{r['controller']}: {r['checkpoint']} policy, env step {r['checkpoint_step']}")
    return "\n".join(lines)
