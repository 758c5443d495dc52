"""Residual RL (issue 16): a learned correction on top of a tuned classical controller: the PID, PID +
feed-forward, or the model-based tracker (``kalman``, `flightrl.agents.tracker`).

The gimbal is driven by ``clip(base(obs) + scale · a, −1, 1)``: ``base`` is the tuned classical
controller, ``a ∈ [−1, 1]²`` the actor's action and ``scale`` (``--residual-scale``) how far the actor
may move the baseline's command. An actor that outputs 0 flies exactly the baseline, so learning
starts from the baseline's error instead of from scratch: the usual way a learned controller beats a
strong classical one (residual policy learning, Silver et al. 2018; Johannink et al. 2019).

Nothing in the agent, the buffers or the loop knows about it:

- `ResidualVectorEnv` hides the base inside the training env: the actions the loop stores are residuals;
- `ResidualController` is the same sum for validation and `flightrl eval`;
- `residual_actions` turns a recording's actions into the residuals that would have produced them, so the
  recorded flight still seeds the buffer.

The base (`Baseline`: its kind and tuned numbers) is the one ``flightrl eval --controller pid|pid-ff|kalman``
compares against (the same search on the same training conditions, from the same cache), saved as
``RUN_DIR/pid.json`` with the run (for ``kalman``, the tracker's numbers).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from flightrl.agents.pid import PIDController, PIDGains
from flightrl.agents.tracker import KalmanTracker, TrackerGains, TrackerModel


@dataclass(frozen=True)
class Baseline:
    """A residual run's base: ``kind`` (pid, pid-ff or kalman) and its tuned ``gains``."""

    kind: str
    gains: PIDGains | TrackerGains

    def controller(self, env_config, num_envs: int):
        """The base as a batched controller of ``num_envs`` envs flying ``env_config``."""
        if self.kind == "kalman":
            return KalmanTracker(self.gains, TrackerModel.for_env(env_config), num_envs)
        return PIDController(self.gains, env_config.dt, num_envs)

    @classmethod
    def from_saved(cls, kind: str, data: dict[str, Any]) -> Baseline:
        """The base of a run's ``pid.json``."""
        return cls(kind, TrackerGains.from_dict(data["gains"]) if kind == "kalman" else PIDGains.from_dict(data["gains"]))


def combine(base_action: np.ndarray, residual: np.ndarray, scale: float) -> np.ndarray:
    """The command the gimbal gets: the baseline's plus the scaled residual, in the action space."""
    return np.clip(np.asarray(base_action, np.float64) + scale * np.asarray(residual, np.float64), -1.0, 1.0
                   ).astype(np.float32)


class ResidualVectorEnv:
    """A vector env whose actions are residuals on top of ``base`` (a batched base controller over the same envs).

    Reset, step, spaces and ``state_dict`` as the wrapped env's; the base's memory (integral, filters)
    is reset with each ended episode and saved in ``state_dict`` for an exact resume.
    """

    def __init__(self, envs, base, scale: float):
        if base.num_envs != envs.num_envs:
            raise ValueError(f"a base controller of {base.num_envs} envs for {envs.num_envs}")
        self.envs, self.base, self.scale = envs, base, float(scale)
        if hasattr(base, "attach"):  # the tracker flies each env with its flight's altitude and camera
            base.attach(envs)
        self.num_envs = envs.num_envs
        self.single_observation_space, self.single_action_space = envs.single_observation_space, envs.single_action_space
        self.observation_space, self.action_space = envs.observation_space, envs.action_space
        self._obs: np.ndarray | None = None
        self._base_action: np.ndarray | None = None

    def reset(self, *, seed=None, options=None):
        obs, info = self.envs.reset(seed=seed, options=options)
        self.base.reset()
        self._obs, self._base_action = obs, None
        return obs, info

    def base_action(self) -> np.ndarray:
        """The base's command for the current observation: computed once per step (the base keeps state), so a
        teacher may read it before `step` uses it (`flightrl.train.dagger`)."""
        if self._base_action is None:
            self._base_action = self.base.act(self._obs)
        return self._base_action

    def step(self, residual: np.ndarray):
        action = combine(self.base_action(), residual, self.scale)
        obs, reward, terminated, truncated, info = self.envs.step(action)
        self.base.reset(terminated | truncated)  # the env autoreset: the next observation starts an episode
        self._obs, self._base_action = obs, None
        return obs, reward, terminated, truncated, info

    def state_dict(self) -> dict[str, Any]:
        return {"env": self.envs.state_dict(), "base": self.base.state_dict(), "obs": np.array(self._obs)}

    def load_state_dict(self, snapshot: dict[str, Any]) -> None:
        self.envs.load_state_dict(snapshot["env"])
        self.base.load_state_dict(snapshot["base"])
        self._obs, self._base_action = np.array(snapshot["obs"], dtype=np.float32), None


class ResidualController:
    """A controller (`flightrl.train.controllers.Controller`) that adds ``policy``'s scaled action to the
    base's. Like the policy it wraps, it takes any number of envs: the base (``base``, a `Baseline`, flying
    ``env_config``) is made for the batch it first sees after a full reset."""

    def __init__(self, policy, base: Baseline, env_config, scale: float):
        self.policy, self.baseline, self.env_config, self.scale = policy, base, env_config, float(scale)
        self.source = dict(getattr(policy, "source", {}))
        self.base, self.envs = None, None

    def attach(self, envs) -> None:
        """Passed on to the base (`flightrl.agents.tracker.KalmanTracker.attach`); rollout calls it."""
        self.envs = envs

    def reset(self, mask: np.ndarray | None = None) -> None:
        self.policy.reset(mask)
        if mask is None:
            self.base = None
        elif self.base is not None:
            self.base.reset(mask)

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.atleast_2d(obs)
        if self.base is None or self.base.num_envs != len(obs):
            self.base = self.baseline.controller(self.env_config, len(obs))
            if self.envs is not None and hasattr(self.base, "attach"):
                self.base.attach(self.envs)
        return combine(self.base.act(obs), self.policy.act(obs), self.scale)


def start_at_the_base(agent) -> None:
    """Zero the actor's output layer (and its target's): its first action is 0 everywhere, so the run's first
    policy is the baseline itself and exploration starts around it."""
    import torch

    with torch.no_grad():
        for actor in (agent.actor, agent.actor_target):
            actor.mu.weight.zero_()
            actor.mu.bias.zero_()


def residual_actions(obs: np.ndarray, actions: np.ndarray, episode: np.ndarray, base, scale: float) -> np.ndarray:
    """The residuals (clipped to [−1, 1]) that, added to ``base`` (a one-env controller) run over each recorded
    episode in order, give the recorded ``actions`` (as far as the clip allows)."""
    out = np.empty((len(obs), 2), np.float32)
    for i in range(len(obs)):
        if i == 0 or episode[i] != episode[i - 1]:
            base.reset()
        out[i] = (actions[i] - base.act(obs[i : i + 1])[0]) / scale
    return np.clip(out, -1.0, 1.0)


def base_of(cfg, flight, run_dir, resume: bool) -> Baseline:
    """The base of a ``--residual`` run: the run's own ``pid.json`` when it resumes, else the tuned baseline
    (cached, as ``flightrl eval --controller`` uses it), saved as ``pid.json``."""
    import json

    from flightrl.train import run_dir as names
    from flightrl.train.tuning import save_tuning, tuned_gains

    path = names.pid_path(run_dir)
    if resume and path.is_file():
        return Baseline.from_saved(cfg.residual, json.loads(path.read_text()))
    if cfg.residual == "kalman":
        from flightrl.train.tracker_tuning import save_tracker, tracker_search, tuned_tracker

        tuning = tracker_search(cfg.tuning)
        result, cache, cached = tuned_tracker(flight, cfg.env, tuning)
        save_tracker(path, result, cfg.env, tuning)
    else:
        result, cache, cached = tuned_gains(flight, cfg.env, cfg.tuning, feedforward=cfg.residual == "pid-ff")
        save_tuning(path, result, cfg.env, cfg.tuning)
    print(f"residual base {cfg.residual}: gains {'from the cache' if cached else 'tuned'} ({cache}): "
          f"{result.summary()}")
    return Baseline(cfg.residual, result.gains)
