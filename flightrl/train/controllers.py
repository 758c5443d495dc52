"""Controllers as evaluation runs them: the `Controller` interface, a trained actor behind it, and the
controller a run folder holds.

Every controller offers batched actions in [−1, 1]² for (N, 11) observations and a per-env reset:
`PIDController` and `IBVSController` (`flightrl.agents.pid`), and `PolicyController`, which
wraps a trained DDPG actor with its policy input (`flightrl.env.policy_input`).
`load_run_controller` reads whichever a ``flightrl train`` run folder holds; `make_controller`
builds a baseline by name.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from flightrl.agents.pid import IBVSController, IBVSGains, PIDController
from flightrl.env.config import EnvConfig
from flightrl.env.policy_input import DriftSpec, MemorySpec, PolicyInput, policy_input_dim
from flightrl.errors import CheckpointError, ConfigError
from flightrl.train import run_dir as names
from flightrl.train.tuning import PID_BASELINES

BASELINES = (*PID_BASELINES, "kalman", "ibvs", "oracle")
"""Baselines by name: the tuned PIDs (`flightrl.train.tuning.PID_BASELINES`: pid, pid-ff, pid-legacy), the tuned
model-based tracker (`flightrl.agents.tracker`: drift observer, Kalman filter, one-step aim), IBVS, and the
full-state oracle (`flightrl.agents.oracle`: a bound that reads the world's true state, not a controller)."""


class Controller(Protocol):
    """What every controller offers: batched actions in [−1, 1]² and a per-env reset."""

    def act(self, obs: np.ndarray) -> np.ndarray: ...

    def reset(self, mask: np.ndarray | None = None) -> None: ...


class PolicyController:
    """A trained DDPG actor as a controller: deterministic actions (no exploration noise).

    ``source`` (e.g. ``{"checkpoint": "best", "checkpoint_step": 60000}``) says which saved policy it
    is; `evaluate` copies it into each result, so ``eval --json`` and the table name it.
    """

    def __init__(self, agent, obs_delta: bool, source: dict[str, Any] | None = None, *,
                 memory: MemorySpec | None = None, drift: DriftSpec | None = None, history: int = 0):
        self.agent = agent
        self.history = PolicyInput(obs_delta, memory, drift, history)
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


def run_env_config(run_config: dict[str, Any]) -> EnvConfig:
    """The env config a run trained in (resolved against its dataset when it was saved)."""
    return EnvConfig.from_dict(run_config["env"])


def load_run_controller(run_dir: str | Path, num_envs: int, env_config: EnvConfig, *,
                        checkpoint: str = "best") -> Controller:
    """The controller a run folder holds: a tuned PID, with or without feed-forward, or the tuned tracker
    (pid.json), or a DDPG actor.

    For DDPG, ``checkpoint="best"`` takes ``RUN_DIR/best/`` (the best validation of the run), or the
    latest checkpoint when the run has none yet; ``"latest"`` the latest checkpoint. The controller's
    ``source`` says which was loaded and its env step.
    """
    run_dir = Path(run_dir)
    cfg = names.read_config(run_dir)
    kind = cfg.get("controller")
    if kind in ("pid", "pid-ff", "kalman"):
        return _saved_base(run_dir, kind).controller(env_config, num_envs)
    if kind == "ddpg":  # the actor runs in numpy (`load_saved_actor`): evaluating a run needs no torch
        from flightrl.env.observation import OBS_NAMES
        from flightrl.train.export import load_saved_actor

        obs_delta, memory = bool(cfg.get("obs_delta", False)), bool(cfg.get("policy_memory", False))
        drift, history = bool(cfg.get("policy_drift", False)), int(cfg.get("policy_history", 0))
        actor, which, step = load_saved_actor(run_dir, checkpoint,
                                              obs_dim=policy_input_dim(len(OBS_NAMES), obs_delta, memory, drift, history))
        # the memory filters and the drift observer run on the run's own env model: they are part of the policy
        trained_in = run_env_config(cfg)
        policy = PolicyController(actor, obs_delta, {"checkpoint": which, "checkpoint_step": step},
                                  memory=MemorySpec.for_env(trained_in) if memory else None,
                                  drift=DriftSpec.for_env(trained_in) if drift else None, history=history)
        if cfg.get("residual", "none") == "none":
            return policy
        from flightrl.train.residual import ResidualController

        # a correction on top of the baseline the run was trained with (its pid.json), on this env's time step
        return ResidualController(policy, _saved_base(run_dir, cfg["residual"]), env_config, cfg["residual_scale"])
    raise CheckpointError(f"config.json names controller {kind!r}", where=names.config_path(run_dir),
                          fix="expected 'ddpg', 'pid', 'pid-ff' or 'kalman': pass a `flightrl train` run folder")


def _saved_base(run_dir: Path, kind: str):
    """The base of a residual run, or a PID run's own gains, from ``RUN_DIR/pid.json``."""
    from flightrl.train.residual import Baseline

    path = names.pid_path(run_dir)
    if not path.is_file():
        raise CheckpointError("the run has no pid.json (its tuned gains)", where=run_dir,
                              fix=f"run `flightrl train --controller {kind}` (or the --residual run) again")
    return Baseline.from_saved(kind, json.loads(path.read_text()))


def make_controller(kind: str, env_config: EnvConfig, num_envs: int, *, gains=None) -> Controller:
    """A baseline by name: a tuned PID of `PID_BASELINES` (``gains``: its PIDGains), the tuned ``kalman`` tracker
    (``gains``: its TrackerGains), ``ibvs`` or the ``oracle``."""
    if kind in (*PID_BASELINES, "kalman") and gains is None:
        raise ConfigError(f"the {kind} baseline needs its tuned gains", where=f"--controller {kind}",
                          fix="tune them first (flightrl.train.tuning.tuned_gains, tracker_tuning.tuned_tracker)")
    if kind in PID_BASELINES:
        return PIDController(gains, env_config.dt, num_envs)
    if kind == "kalman":
        from flightrl.agents.tracker import KalmanTracker, TrackerModel

        return KalmanTracker(gains, TrackerModel.for_env(env_config), num_envs)
    if kind == "ibvs":
        return IBVSController(IBVSGains.for_env(env_config), num_envs)
    if kind == "oracle":
        from flightrl.agents.oracle import FullStateOracle

        return FullStateOracle()
    raise ConfigError(f"unknown controller {kind!r}", where="--controller", fix=f"choose one of: {', '.join(BASELINES)}")
