"""Residual RL (issue 16): a learned correction on top of the tuned PID or PID + feed-forward.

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

The base's gains are the ones ``flightrl eval --controller pid|pid-ff`` compares against (the same search on
the same training conditions, from the same cache), saved as ``RUN_DIR/pid.json`` with the run.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from flightrl.agents.pid import PIDController, PIDGains


def combine(base_action: np.ndarray, residual: np.ndarray, scale: float) -> np.ndarray:
    """The command the gimbal gets: the baseline's plus the scaled residual, in the action space."""
    return np.clip(np.asarray(base_action, np.float64) + scale * np.asarray(residual, np.float64), -1.0, 1.0
                   ).astype(np.float32)


class ResidualVectorEnv:
    """A vector env whose actions are residuals on top of ``base`` (a batched PID over the same envs).

    Reset, step, spaces and ``state_dict`` as the wrapped env's; the base's memory (integral, filters)
    is reset with each ended episode and saved in ``state_dict`` for an exact resume.
    """

    def __init__(self, envs, base: PIDController, scale: float):
        if base.num_envs != envs.num_envs:
            raise ValueError(f"a base controller of {base.num_envs} envs for {envs.num_envs}")
        self.envs, self.base, self.scale = envs, base, float(scale)
        self.num_envs = envs.num_envs
        self.single_observation_space, self.single_action_space = envs.single_observation_space, envs.single_action_space
        self.observation_space, self.action_space = envs.observation_space, envs.action_space
        self._obs: np.ndarray | None = None

    def reset(self, *, seed=None, options=None):
        obs, info = self.envs.reset(seed=seed, options=options)
        self.base.reset()
        self._obs = obs
        return obs, info

    def step(self, residual: np.ndarray):
        action = combine(self.base.act(self._obs), residual, self.scale)
        obs, reward, terminated, truncated, info = self.envs.step(action)
        self.base.reset(terminated | truncated)  # the env autoreset: the next observation starts an episode
        self._obs = obs
        return obs, reward, terminated, truncated, info

    def state_dict(self) -> dict[str, Any]:
        return {"env": self.envs.state_dict(), "base": self.base.state_dict(), "obs": np.array(self._obs)}

    def load_state_dict(self, snapshot: dict[str, Any]) -> None:
        self.envs.load_state_dict(snapshot["env"])
        self.base.load_state_dict(snapshot["base"])
        self._obs = np.array(snapshot["obs"], dtype=np.float32)


class ResidualController:
    """A controller (`flightrl.train.controllers.Controller`) that adds ``policy``'s scaled action to the
    baseline's. Like the policy it wraps, it takes any number of envs: the base PID is made for the
    batch it first sees after a full reset."""

    def __init__(self, policy, gains: PIDGains, dt: float, scale: float):
        self.policy, self.gains, self.dt, self.scale = policy, gains, float(dt), float(scale)
        self.source = dict(getattr(policy, "source", {}))
        self.base: PIDController | None = None

    def reset(self, mask: np.ndarray | None = None) -> None:
        self.policy.reset(mask)
        if mask is None:
            self.base = None
        elif self.base is not None:
            self.base.reset(mask)

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.atleast_2d(obs)
        if self.base is None or self.base.num_envs != len(obs):
            self.base = PIDController(self.gains, self.dt, len(obs))
        return combine(self.base.act(obs), self.policy.act(obs), self.scale)


def start_at_the_base(agent) -> None:
    """Zero the actor's output layer (and its target's): its first action is 0 everywhere, so the run's first
    policy is the baseline itself and exploration starts around it."""
    import torch

    with torch.no_grad():
        for actor in (agent.actor, agent.actor_target):
            actor.mu.weight.zero_()
            actor.mu.bias.zero_()


def residual_actions(obs: np.ndarray, actions: np.ndarray, episode: np.ndarray, gains: PIDGains, dt: float,
                     scale: float) -> np.ndarray:
    """The residuals (clipped to [−1, 1]) that, added to the base run over each recorded episode in order,
    give the recorded ``actions`` (as far as the clip allows)."""
    base = PIDController(gains, dt, 1)
    out = np.empty((len(obs), 2), np.float32)
    for i in range(len(obs)):
        if i == 0 or episode[i] != episode[i - 1]:
            base.reset()
        out[i] = (actions[i] - base.act(obs[i : i + 1])[0]) / scale
    return np.clip(out, -1.0, 1.0)


def base_gains(cfg, flight, run_dir, resume: bool) -> PIDGains:
    """The base controller's gains for a ``--residual`` run: the run's own ``pid.json`` when it resumes,
    else the tuned baseline (cached, as ``flightrl eval --controller`` uses it), saved as ``pid.json``."""
    from flightrl.train import run_dir as names
    from flightrl.train.tuning import load_tuning, save_tuning, tuned_gains

    path = names.pid_path(run_dir)
    if resume and path.is_file():
        return load_tuning(path).gains
    result, cache, cached = tuned_gains(flight, cfg.env, cfg.tuning, feedforward=cfg.residual == "pid-ff")
    print(f"residual base {cfg.residual}: gains {'from the cache' if cached else 'tuned'} ({cache}): "
          f"{result.summary()}")
    save_tuning(path, result, cfg.env, cfg.tuning)
    return result.gains
