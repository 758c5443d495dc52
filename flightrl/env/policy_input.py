"""The policy input: the observation plus what a tracking controller needs most and the observation shows least.

A DDPG run with ``obs_delta`` (the default) feeds its actor the 11 observations
(`flightrl.env.observation`) followed by the image error magnified and its change since the
previous step (15 values; docs/DESIGN.md). With ``policy_memory`` four more follow (19 values): the
state a PID+FF keeps and a single observation cannot show (`MemorySpec`). The same functions build
the input in the training loop, in evaluation, for the recorded transitions and for an exported
actor's users (`PolicyInput`, `recorded_inputs`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The policy's extra inputs magnify what a tracking controller needs most and the 11 observations show
# least: the image error near the centre (0.1 m on the ground is ~0.01 of the half-image) and its change
# per step (the target's image velocity, ~0.005 per step at 0.5 m/s). Clipped to ±1 like the rest.
FINE_ERROR_GAIN = 10.0
ERROR_RATE_GAIN = 25.0
EXTRA_INPUTS = 4

# The memory inputs (``policy_memory``): a leaky integral of the image error and the servo model's rate.
# A tuned PID+FF leans on both (its integral gain on yaw sits at the search's bound), and a policy of the
# current observation alone cannot copy it: cloning the PID+FF's recordings came within 14% of it without
# them, within 6% with them (README, offline RL). The leak keeps an integral learned from a recording from
# drifting where the recording never went (a pure integral cloned worse than none); 3 s lies between the
# 2 s and 5 s that did equally well on the validation seeds. ×10 brings an error held for a second
# (0.1 · 1 s) to the input's full scale.
MEMORY_INPUTS = 4
INTEGRAL_TAU_S = 3.0
INTEGRAL_GAIN = 10.0
ERR, VISIBLE, PREV_COMMAND = [0, 1], 4, [9, 10]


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


@dataclass(frozen=True)
class MemorySpec:
    """The memory inputs' two filters, on the run's time step ``dt`` (s):

    - the image error's leaky integral (time constant ``INTEGRAL_TAU_S``), accumulated while the target is
      seen and bounded so that the input saturates at ±1 instead of winding up: a PID's integral term;
    - the commanded rate through a first-order lag of ``servo_tau_s`` (the env's ``response_tau_s``): the rate
      the gimbal is moving towards, what PID+FF's command feed-forward uses (`flightrl.agents.pid`).
    """

    dt: float
    servo_tau_s: float

    @classmethod
    def for_env(cls, env_config) -> MemorySpec:
        return cls(dt=float(env_config.dt), servo_tau_s=float(env_config.response_tau_s))

    @property
    def leak(self) -> float:
        return float(np.exp(-self.dt / INTEGRAL_TAU_S))

    @property
    def servo_alpha(self) -> float:
        return 1.0 if self.servo_tau_s <= 0 else float(1.0 - np.exp(-self.dt / self.servo_tau_s))


def memory_update(integral: np.ndarray, commanded: np.ndarray, obs: np.ndarray, spec: MemorySpec
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The filters' state (each (N, 2)) after observation ``obs`` (N, 11). Pure: returns new arrays."""
    seen = obs[:, VISIBLE:VISIBLE + 1] > 0.5
    bound = 1.0 / INTEGRAL_GAIN
    integral = np.clip(spec.leak * integral + np.where(seen, obs[:, ERR] * spec.dt, 0.0), -bound, bound)
    commanded = commanded + spec.servo_alpha * (obs[:, PREV_COMMAND] - commanded)
    return integral, commanded


def memory_inputs(integral: np.ndarray, commanded: np.ndarray) -> np.ndarray:
    """The four memory inputs (N, 4): the integral ×``INTEGRAL_GAIN`` (within ±1 by its bound), the modelled rate."""
    return np.concatenate([INTEGRAL_GAIN * integral, commanded], axis=-1).astype(np.float32)


class PolicyInput:
    """Builds each env's policy input step by step: keeps the previous observation (``obs_delta``) and the
    memory filters' state (``memory``, a MemorySpec, or None for none)."""

    def __init__(self, obs_delta: bool, memory: MemorySpec | None = None):
        self.enabled, self.memory = obs_delta, memory
        self.prev: np.ndarray | None = None
        self.integral: np.ndarray | None = None
        self.commanded: np.ndarray | None = None

    def start(self, obs: np.ndarray) -> np.ndarray:
        """The input at an episode start (every env): no change yet, empty memory."""
        obs = np.asarray(obs, dtype=np.float32)
        self.prev = obs.copy()
        self.integral, self.commanded = np.zeros((len(obs), 2)), np.zeros((len(obs), 2))
        return self._store(obs, self.prev)

    def peek(self, obs: np.ndarray) -> np.ndarray:
        """The input for ``obs`` following the stored state, without storing it."""
        return self._build(obs, self.prev, self.integral, self.commanded)[0]

    def advance(self, obs: np.ndarray, new_episode: np.ndarray) -> np.ndarray:
        """The input for this step's ``obs``; envs in ``new_episode`` start afresh (obs is a reset one)."""
        new = np.asarray(new_episode, bool)
        prev = np.where(new[:, None], obs, self.prev)
        if self.memory is not None:
            self.integral[new], self.commanded[new] = 0.0, 0.0
        return self._store(obs, prev)

    def _store(self, obs, prev) -> np.ndarray:
        x, self.integral, self.commanded = self._build(obs, prev, self.integral, self.commanded)
        self.prev = np.array(obs, dtype=np.float32)
        return x

    def _build(self, obs, prev, integral, commanded):
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float32))
        x = with_delta(obs, prev) if self.enabled else obs
        if self.memory is None:
            return x, integral, commanded
        integral, commanded = memory_update(integral, commanded, obs, self.memory)
        return np.concatenate([x, memory_inputs(integral, commanded)], axis=-1), integral, commanded

    def state_dict(self) -> dict[str, list]:
        """What a resumed training run needs to build the next input exactly (lists: JSON)."""
        state = {"prev_obs": self.prev.tolist()}
        if self.memory is not None:
            state |= {"integral": self.integral.tolist(), "commanded": self.commanded.tolist()}
        return state

    def load_state_dict(self, state: dict[str, list]) -> None:
        self.prev = np.array(state["prev_obs"], dtype=np.float32)
        if self.memory is not None:
            self.integral, self.commanded = np.array(state["integral"]), np.array(state["commanded"])


def recorded_inputs(obs: np.ndarray, next_obs: np.ndarray, first: np.ndarray, obs_delta: bool,
                    memory: MemorySpec | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The policy inputs of recorded transitions (rows of consecutive episodes; ``first`` marks each episode's
    first row): exactly what `PolicyInput` builds stepping through the same observations."""
    first = np.asarray(first, bool)
    prev = np.where(first[:, None], obs, np.roll(obs, 1, axis=0))
    x = with_delta(obs, prev) if obs_delta else np.asarray(obs, dtype=np.float32)
    next_x = with_delta(next_obs, obs) if obs_delta else np.asarray(next_obs, dtype=np.float32)
    if memory is None:
        return x, next_x
    # The filters run along each episode; all episodes advance together, one row position at a time.
    start = np.maximum.accumulate(np.where(first, np.arange(len(obs)), 0))
    position = np.arange(len(obs)) - start
    integral, commanded = np.zeros((len(obs), 2)), np.zeros((len(obs), 2))
    for t in range(int(position.max(initial=-1)) + 1):
        rows = np.flatnonzero(position == t)
        before = (np.zeros((len(rows), 2)),) * 2 if t == 0 else (integral[rows - 1], commanded[rows - 1])
        integral[rows], commanded[rows] = memory_update(*before, obs[rows], memory)
    after_next = memory_update(integral, commanded, np.asarray(next_obs), memory)
    return (np.concatenate([x, memory_inputs(integral, commanded)], axis=-1),
            np.concatenate([next_x, memory_inputs(*after_next)], axis=-1))


def policy_input_dim(obs_dim: int, obs_delta: bool, memory: bool = False) -> int:
    return obs_dim + (EXTRA_INPUTS if obs_delta else 0) + (MEMORY_INPUTS if memory else 0)
