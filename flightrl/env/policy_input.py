"""The policy input: the observation plus what a tracking controller needs most and the observation shows least.

A DDPG run with ``obs_delta`` (the default) feeds its actor the 11 observations
(`flightrl.env.observation`) followed by the image error magnified and its change since the
previous step (15 values; docs/DESIGN.md). The same functions build it in the training loop, in
evaluation, for the recorded transitions and for an exported actor's users.
"""

from __future__ import annotations

import numpy as np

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
