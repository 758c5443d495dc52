"""The policy input: the observation plus what a tracking controller needs most and the observation shows least.

A DDPG run with ``obs_delta`` (the default) feeds its actor the 11 observations
(`flightrl.env.observation`) followed by the image error magnified and its change since the
previous step (15 values; docs/DESIGN.md). With ``policy_memory`` four more follow (19 values): the
state a PID+FF keeps and a single observation cannot show (`MemorySpec`). With ``policy_drift`` four more
(23 values): the airframe's drift in the wind, observed through the gimbal's jitter (`DriftSpec`). With
``policy_history`` K, 3·K more: the last K detections (`history_update`). The same functions build
the input in the training loop, in evaluation, for the recorded transitions and for an exported
actor's users (`PolicyInput`, `recorded_inputs`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flightrl.env.gimbal import response_alpha
from flightrl.env.wind import hover_period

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


# The drift inputs (``policy_drift``): the airframe's drift from its hover point and its rate, estimated from
# the observation. The wind that pushes the airframe also shakes the gimbal (`flightrl.env.wind`): the rate
# the gimbal turned at that it was not told to (the measured rate minus the servo model's) is the force times
# the jitter gain, and the position hold's spring turns that force into the drift, which moves the camera
# and shows in the image only later. A full-state oracle that knows the drift scores 0.69× PID+FF's error;
# without it, 0.95× (README, "How low can the error go"). ×4 brings 0.25 m of drift (a steady 4 N) and ×2
# 0.5 m/s to the input's full scale; continuous wind's drift has a std of 0.045 m and 0.16 m/s.
DRIFT_INPUTS = 4
DRIFT_GAIN = 4.0
DRIFT_RATE_GAIN = 2.0
MEASURED_RATE, PITCH = [7, 8], 6


# The history inputs (``policy_history`` K): the image error (×FINE_ERROR_GAIN, clipped) and the visible flag of
# the last K observations, newest first (this one included; at an episode start the first one, repeated). One
# difference of two detections is mostly the detector's jitter (std ~0.5 px against a target that moves ~1 px a
# step); K of them let the policy filter it and see the target's image motion, as the tracker's Kalman filter
# does. A DAgger student on the path mix validated at 68.1 m with 8, 69.3 with 16 and 69.2 without (README).
HISTORY_FEATURES = 3


def history_features(obs: np.ndarray) -> np.ndarray:
    """(N, HISTORY_FEATURES) of observations (N, 11): the fine image error and the visible flag."""
    fine = np.clip(FINE_ERROR_GAIN * obs[:, ERR], -1.0, 1.0)
    return np.concatenate([fine, obs[:, VISIBLE:VISIBLE + 1]], axis=-1).astype(np.float32)


def history_update(stack: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """The stack (N, K, HISTORY_FEATURES) after observation ``obs``: it goes in front, the oldest drops out."""
    return np.concatenate([history_features(obs)[:, None], stack[:, :-1]], axis=1)


def history_start(obs: np.ndarray, k: int) -> np.ndarray:
    """The stack at an episode's first observation: that observation K times."""
    return np.repeat(history_features(obs)[:, None], k, axis=1)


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


@dataclass(frozen=True)
class DriftSpec:
    """The drift observer's model, from the run's env config: the gimbal's servo (first-order lag ``servo_tau_s``,
    rate change per step at most ``max_rate_change``, both in the observation's rate unit, a share of the
    maximum rate ``max_rate_dps``), its jitter per newton (``jitter_gain``, deg/s per N; 0: no force to
    observe) and the position hold (``mass_kg``, ``stiffness``, ``damping``, integrated as
    `flightrl.env.wind.hover_step` in ``substeps`` per step of ``dt``)."""

    dt: float
    servo_tau_s: float
    max_rate_change: float
    max_rate_dps: float
    jitter_gain: float
    mass_kg: float
    stiffness: float
    damping: float
    substeps: int

    @property
    def servo_alpha(self) -> float:
        return response_alpha(self.dt, self.servo_tau_s)

    def hold_period(self, pos, vel, force):
        """The position hold's drift and rate along one axis after one step under ``force`` (N)."""
        return hover_period(pos, vel, force, substeps=self.substeps, dt=self.dt, mass=self.mass_kg,
                            stiffness=self.stiffness, damping=self.damping)

    @classmethod
    def for_env(cls, env_config) -> DriftSpec:
        from flightrl.env import disturbance, wind

        c = env_config
        # wind recorded | fitted: the shake is the camera's own, no force pushes the airframe (`sim.advance`)
        gain = 0.0 if disturbance.is_disturbance(c.wind) else float(c.gimbal_jitter_dps_per_n)
        return cls(dt=float(c.dt), servo_tau_s=float(c.response_tau_s),
                   max_rate_change=float(c.max_accel_dps2 * c.dt / c.max_rate_dps), max_rate_dps=float(c.max_rate_dps),
                   jitter_gain=gain, mass_kg=float(c.drone_mass_kg), stiffness=float(c.hold_stiffness_n_per_m),
                   damping=float(c.hold_damping_n_s_per_m), substeps=wind.hover_substeps(c.dt))


DRIFT_STATE = 6
"""The observer's state per env: the servo model's rate (yaw, pitch), then x, x rate, y, y rate (m, m/s)."""


def drift_update(state: np.ndarray, obs: np.ndarray, spec: DriftSpec) -> np.ndarray:
    """The observer's state (N, ``DRIFT_STATE``) after observation ``obs`` (N, 11). Pure: returns a new array.

    The servo model is `flightrl.env.gimbal.gimbal_step`'s, acceleration limit included (a lag alone
    misreads every large step of the command as jitter)."""
    out = np.zeros_like(state)
    step = np.clip(spec.servo_alpha * (obs[:, PREV_COMMAND] - state[:, :2]),
                   -spec.max_rate_change, spec.max_rate_change)
    servo = state[:, :2] + step
    # at a pitch stop the motor stalls (its rate drops to 0) and the measured rate says nothing of the wind
    at_stop = np.abs(obs[:, PITCH]) >= 1.0
    servo[:, 1] = np.where(at_stop, 0.0, servo[:, 1])
    out[:, :2] = servo
    if spec.jitter_gain == 0.0:
        return out
    # yaw jitter comes from the east force, pitch jitter from the north force (`wind.jitter_rates`); a measured
    # rate at the observation's bound (±max rate) is clipped and tells nothing either
    measured = obs[:, MEASURED_RATE]
    force = (measured - servo) * (spec.max_rate_dps / spec.jitter_gain)
    force = np.where((np.abs(measured) >= 1.0) | np.c_[np.zeros_like(at_stop), at_stop], 0.0, force)
    for axis in (0, 1):
        out[:, 2 + 2 * axis], out[:, 3 + 2 * axis] = spec.hold_period(state[:, 2 + 2 * axis], state[:, 3 + 2 * axis],
                                                                      force[:, axis])
    return out


def drift_inputs(state: np.ndarray) -> np.ndarray:
    """The four drift inputs (N, 4): position ×``DRIFT_GAIN`` and rate ×``DRIFT_RATE_GAIN``, clipped to ±1."""
    gains = np.array([DRIFT_GAIN, DRIFT_RATE_GAIN, DRIFT_GAIN, DRIFT_RATE_GAIN])
    return np.clip(state[:, 2:] * gains, -1.0, 1.0).astype(np.float32)


def memory_inputs(integral: np.ndarray, commanded: np.ndarray) -> np.ndarray:
    """The four memory inputs (N, 4): the integral ×``INTEGRAL_GAIN`` (within ±1 by its bound), the modelled rate."""
    return np.concatenate([INTEGRAL_GAIN * integral, commanded], axis=-1).astype(np.float32)


class PolicyInput:
    """Builds each env's policy input step by step: keeps the previous observation (``obs_delta``), the
    memory filters' state (``memory``, a MemorySpec, or None for none) and the drift observer's (``drift``, a
    DriftSpec, or None)."""

    def __init__(self, obs_delta: bool, memory: MemorySpec | None = None, drift: DriftSpec | None = None,
                 history: int = 0):
        self.enabled, self.memory, self.drift_spec, self.history_len = obs_delta, memory, drift, int(history)
        self.prev: np.ndarray | None = None
        self.integral: np.ndarray | None = None
        self.commanded: np.ndarray | None = None
        self.drift: np.ndarray | None = None
        self.stack: np.ndarray | None = None
        """(N, history, HISTORY_FEATURES): the last ``history`` detections, the latest stored step's first."""

    def start(self, obs: np.ndarray) -> np.ndarray:
        """The input at an episode start (every env): no change yet, empty memory."""
        obs = np.asarray(obs, dtype=np.float32)
        self.prev = obs.copy()
        self.integral, self.commanded = np.zeros((len(obs), 2)), np.zeros((len(obs), 2))
        self.drift = np.zeros((len(obs), DRIFT_STATE))
        self.stack = history_start(obs, self.history_len)
        return self._store(obs, self.prev)

    def peek(self, obs: np.ndarray) -> np.ndarray:
        """The input for ``obs`` following the stored state, without storing it."""
        return self._build(obs, self.prev, self.integral, self.commanded, self.drift, self.stack)[0]

    def advance(self, obs: np.ndarray, new_episode: np.ndarray) -> np.ndarray:
        """The input for this step's ``obs``; envs in ``new_episode`` start afresh (obs is a reset one)."""
        new = np.asarray(new_episode, bool)
        prev = np.where(new[:, None], obs, self.prev)
        if self.memory is not None:
            self.integral[new], self.commanded[new] = 0.0, 0.0
        if self.drift_spec is not None:
            self.drift[new] = 0.0
        if self.history_len and new.any():  # _build shifts this observation in: the stack holds it K times
            self.stack[new] = history_start(np.atleast_2d(obs)[new], self.history_len)
        return self._store(obs, prev)

    def _store(self, obs, prev) -> np.ndarray:
        x, self.integral, self.commanded, self.drift, self.stack = self._build(obs, prev, self.integral,
                                                                               self.commanded, self.drift, self.stack)
        self.prev = np.array(obs, dtype=np.float32)
        return x

    def _build(self, obs, prev, integral, commanded, drift, stack):
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float32))
        parts = [with_delta(obs, prev) if self.enabled else obs]
        if self.memory is not None:
            integral, commanded = memory_update(integral, commanded, obs, self.memory)
            parts.append(memory_inputs(integral, commanded))
        if self.drift_spec is not None:
            drift = drift_update(drift, obs, self.drift_spec)
            parts.append(drift_inputs(drift))
        if self.history_len:
            stack = history_update(stack, obs)
            parts.append(stack.reshape(len(obs), -1))
        x = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=-1)
        return x, integral, commanded, drift, stack

    def state_dict(self) -> dict[str, list]:
        """What a resumed training run needs to build the next input exactly (lists: JSON)."""
        state = {"prev_obs": self.prev.tolist()}
        if self.memory is not None:
            state |= {"integral": self.integral.tolist(), "commanded": self.commanded.tolist()}
        if self.drift_spec is not None:
            state["drift"] = self.drift.tolist()
        if self.history_len:
            state["history"] = self.stack.tolist()
        return state

    def load_state_dict(self, state: dict[str, list]) -> None:
        self.prev = np.array(state["prev_obs"], dtype=np.float32)
        if self.memory is not None:
            self.integral, self.commanded = np.array(state["integral"]), np.array(state["commanded"])
        if self.drift_spec is not None:
            self.drift = np.array(state["drift"])
        if self.history_len:
            self.stack = np.array(state["history"], dtype=np.float32)


def recorded_inputs(obs: np.ndarray, next_obs: np.ndarray, first: np.ndarray, obs_delta: bool,
                    memory: MemorySpec | None = None, drift: DriftSpec | None = None, history: int = 0
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The policy inputs of recorded transitions (rows of consecutive episodes; ``first`` marks each episode's
    first row): exactly what `PolicyInput` builds stepping through the same observations."""
    first = np.asarray(first, bool)
    prev = np.where(first[:, None], obs, np.roll(obs, 1, axis=0))
    x = with_delta(obs, prev) if obs_delta else np.asarray(obs, dtype=np.float32)
    next_x = with_delta(next_obs, obs) if obs_delta else np.asarray(next_obs, dtype=np.float32)
    start = np.maximum.accumulate(np.where(first, np.arange(len(obs)), 0))
    x, next_x = [x], [next_x]
    if memory is not None or drift is not None:
        parts, next_parts = _recorded_filters(obs, np.asarray(next_obs), start, memory, drift)
        x, next_x = x + parts, next_x + next_parts
    if history:
        stack, next_stack = _recorded_history(obs, next_obs, start, history)
        x.append(stack)
        next_x.append(next_stack)
    if len(x) == 1:
        return x[0], next_x[0]
    return np.concatenate(x, axis=-1), np.concatenate(next_x, axis=-1)


def _recorded_filters(obs, next_obs, start, memory: MemorySpec | None, drift: DriftSpec | None):
    """The memory and drift inputs (lists of (N, 4) arrays, in input order) of each recorded row and of its next
    observation. The filters run along each episode; all episodes advance together, one row position at a time."""
    position = np.arange(len(obs)) - start
    integral, commanded, est = np.zeros((len(obs), 2)), np.zeros((len(obs), 2)), np.zeros((len(obs), DRIFT_STATE))
    for t in range(int(position.max(initial=-1)) + 1):
        rows = np.flatnonzero(position == t)
        if memory is not None:
            before = (np.zeros((len(rows), 2)),) * 2 if t == 0 else (integral[rows - 1], commanded[rows - 1])
            integral[rows], commanded[rows] = memory_update(*before, obs[rows], memory)
        if drift is not None:
            est[rows] = drift_update(np.zeros((len(rows), DRIFT_STATE)) if t == 0 else est[rows - 1], obs[rows], drift)
    parts, next_parts = [], []
    if memory is not None:
        parts.append(memory_inputs(integral, commanded))
        next_parts.append(memory_inputs(*memory_update(integral, commanded, next_obs, memory)))
    if drift is not None:
        parts.append(drift_inputs(est))
        next_parts.append(drift_inputs(drift_update(est, next_obs, drift)))
    return parts, next_parts


def _recorded_history(obs: np.ndarray, next_obs: np.ndarray, start: np.ndarray, k: int):
    """The history inputs (N, 3·k) of each recorded row and of its next observation: row i's stack holds rows
    i, i − 1, … (not before its episode's first row ``start[i]``, which fills the rest, as `history_start` does)."""
    rows = np.arange(len(obs))
    features = history_features(np.asarray(obs, dtype=np.float32))
    back = np.maximum(rows[:, None] - np.arange(k)[None], start[:, None])  # (N, k): newest first
    stack = features[back]
    next_stack = np.concatenate([history_features(np.asarray(next_obs, dtype=np.float32))[:, None], stack[:, :-1]], 1)
    return stack.reshape(len(obs), -1), next_stack.reshape(len(obs), -1)


def policy_input_dim(obs_dim: int, obs_delta: bool, memory: bool = False, drift: bool = False, history: int = 0
                     ) -> int:
    return obs_dim + (EXTRA_INPUTS if obs_delta else 0) + (MEMORY_INPUTS if memory else 0) + \
        (DRIFT_INPUTS if drift else 0) + HISTORY_FEATURES * int(history)
