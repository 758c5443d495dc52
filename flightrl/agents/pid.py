"""Classical baselines on the image error: a per-axis PID and the IBVS proportional law.

Both read the replay environment's observation (docs/DESIGN.md: obs[0] = err_x, obs[1] = err_y
in [−1, 1], obs[4] = visible) and return actions in [−1, 1]² (yaw rate, pitch rate as a share
of the gimbal's maximum rate). They are batched over N environments, like the vector env.

Sign convention (DESIGN.md): a target right of centre (err_x > 0) is reduced by turning right
(positive yaw rate); a target below centre (err_y > 0) is reduced by pitching down (negative
pitch rate). Hence yaw follows +err_x and pitch follows −err_y.

The PID may add two feed-forward terms read from the observation (``k_rate``, ``k_command``; zero by
default, which is the plain PID exactly): the gimbal's measured rate (obs[7:9]) and the rate it was
told to turn at, both in command units. The latter is the previous command (obs[9:11]) passed through
the gimbal's first-order rate lag (``servo_tau_s``; 0: the previous command itself). Their difference
is what the gimbal turned at that it was not told to, the wind's jitter: with ``k_rate ≈ −k_command``
the pair turns against it before the image shows the drift (disturbance rejection); ``k_rate +
k_command`` ≠ 0 also feeds the gimbal's own rate back. The error's rate is the D term.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from flightrl.env.gimbal import response_alphas

ERR_X, ERR_Y, VISIBLE = 0, 1, 4
RATE, PREV_COMMAND = [7, 8], [9, 10]  # measured gimbal rate / max rate; previous action (yaw, pitch)
AXIS_SIGN = np.array([1.0, -1.0])  # error → rate command sign, per axis (yaw, pitch)


@dataclass
class PIDGains:
    """Gains per axis, in action units per unit of normalised image error (and per second)."""

    kp: tuple[float, float] = (1.0, 1.0)
    """Proportional gain (yaw, pitch)."""
    ki: tuple[float, float] = (0.0, 0.0)
    """Integral gain (yaw, pitch), per second."""
    kd: tuple[float, float] = (0.05, 0.05)
    """Derivative gain (yaw, pitch), seconds."""
    derivative_tau_s: float = 0.05
    """Time constant of the first-order filter on the derivative term."""
    output_limit: float = 1.0
    """Commands are clipped to ±output_limit (the action space is [−1, 1])."""
    k_rate: tuple[float, float] = (0.0, 0.0)
    """Feed-forward of the measured gimbal rate (yaw, pitch; obs[7:9], a share of the max rate)."""
    k_command: tuple[float, float] = (0.0, 0.0)
    """Feed-forward of the commanded rate (yaw, pitch): the previous command (obs[9:11]) through the rate lag."""
    servo_tau_s: float = 0.0
    """Time constant of the gimbal's rate response that k_command assumes (s; 0 = none, the previous command)."""

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> PIDGains:
        return cls(**{k: tuple(float(x) for x in v) if isinstance(v, list) else v for k, v in data.items()})

    @classmethod
    def from_vector(cls, x, **fixed) -> PIDGains:
        """Gains from the 6-vector (kp_yaw, kp_pitch, ki_yaw, ki_pitch, kd_yaw, kd_pitch) a search moves."""
        x = [float(v) for v in x]
        return cls(kp=(x[0], x[1]), ki=(x[2], x[3]), kd=(x[4], x[5]), **fixed)

    def to_vector(self) -> np.ndarray:
        return np.array([*self.kp, *self.ki, *self.kd], dtype=np.float64)

    @property
    def has_feedforward(self) -> bool:
        return any(self.k_rate) or any(self.k_command)


class PIDController:
    """Per-axis PID with a filtered derivative (on the error), conditional-integration anti-windup and
    optional feed-forward (module docstring).

    Every controller in flightrl (PID, IBVS, a trained policy: ``flightrl.train.evaluate``) has
    the same two methods: ``act(obs (N, 11)) -> actions (N, 2)`` and ``reset(mask)``.
    ``gains``: one PIDGains for every env, or a sequence of ``num_envs`` of them, one per env (the gain
    search scores a whole population in one vector env this way).
    """

    def __init__(self, gains: PIDGains | Sequence[PIDGains], dt: float, num_envs: int = 1):
        self.gains, self.dt, self.num_envs = gains, float(dt), num_envs
        per_env = not isinstance(gains, PIDGains)
        if per_env and len(gains) != num_envs:
            raise ValueError(f"{len(gains)} gain sets for {num_envs} envs")

        def array(name: str) -> np.ndarray:  # (2,) or () for shared gains, (N, 2) or (N, 1) per env
            values = np.asarray([getattr(g, name) for g in gains] if per_env else getattr(gains, name), np.float64)
            return values[:, None] if per_env and values.ndim == 1 else values

        self.kp, self.ki, self.kd, self.k_rate, self.k_command = (
            array(n) for n in ("kp", "ki", "kd", "k_rate", "k_command"))
        self.limit = array("output_limit")
        self.alpha = self.dt / (array("derivative_tau_s") + self.dt)  # the derivative filter's step share
        servo_tau = array("servo_tau_s")
        self.servo_alpha = response_alphas(self.dt, servo_tau)
        self.reset()

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the state of all environments, or of those where ``mask`` is true (vector autoreset)."""
        if mask is None:
            self.integral = np.zeros((self.num_envs, 2))
            self.derivative = np.zeros((self.num_envs, 2))
            self.prev_error = np.zeros((self.num_envs, 2))
            self.has_prev = np.zeros(self.num_envs, dtype=bool)
            self.commanded_rate = np.zeros((self.num_envs, 2))  # the servo model's rate (command units)
            return
        mask = np.asarray(mask, dtype=bool)
        for arr in (self.integral, self.derivative, self.prev_error, self.commanded_rate):
            arr[mask] = 0.0
        self.has_prev[mask] = False

    STATE = ("integral", "derivative", "prev_error", "has_prev", "commanded_rate")
    """What the controller remembers between steps (per env): `state_dict` copies it for an exact resume."""

    def state_dict(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name).copy() for name in self.STATE}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        for name in self.STATE:
            value = np.asarray(state[name], dtype=getattr(self, name).dtype)
            if value.shape != getattr(self, name).shape:
                raise ValueError(f"PID state {name!r} of shape {value.shape} for {getattr(self, name).shape}")
            setattr(self, name, value.copy())

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.atleast_2d(obs)
        error = obs[:, [ERR_X, ERR_Y]].astype(np.float64) * AXIS_SIGN
        visible = obs[:, VISIBLE] > 0.5

        raw_derivative = np.where(self.has_prev[:, None], (error - self.prev_error) / self.dt, 0.0)
        self.derivative += self.alpha * (raw_derivative - self.derivative)
        self.prev_error = error
        self.has_prev[:] = True

        # Feed-forward (0 for the plain PID): the measured rate and the rate the commands asked for (servo model,
        # the same first-order lag as the gimbal's: ``flightrl.env.gimbal``).
        self.commanded_rate += self.servo_alpha * (obs[:, PREV_COMMAND] - self.commanded_rate)
        feedforward = self.k_rate * obs[:, RATE] + self.k_command * self.commanded_rate
        unsaturated = self.kp * error + self.ki * self.integral + self.kd * self.derivative + feedforward
        command = np.clip(unsaturated, -self.limit, self.limit)
        # Anti-windup: integrate only while the target is seen and the output is not pushing further
        # into saturation, so a long miss or a saturated slew does not leave a huge integral behind.
        pushing_out = (np.abs(unsaturated) > self.limit) & (np.sign(error) == np.sign(unsaturated))
        integrate = visible[:, None] & ~pushing_out
        self.integral += np.where(integrate, error * self.dt, 0.0)
        return command.astype(np.float32)


@dataclass
class IBVSGains:
    gain: float = 2.0
    """λ of the image-based visual-servoing law (1/s): angular rate = λ · angular image error."""
    hfov_deg: float = 80.0
    aspect: float = 2.0
    """Image width / height, to turn err_y into an angle."""
    max_rate_dps: float = 120.0

    @classmethod
    def for_env(cls, env_config, gain: float = 2.0) -> IBVSGains:
        """The law for a resolved EnvConfig's camera and gimbal (field of view, image shape, max rate)."""
        return cls(gain=gain, hfov_deg=env_config.hfov_deg, aspect=env_config.width / env_config.height,
                   max_rate_dps=env_config.max_rate_dps)


class IBVSController:
    """Image-based visual servoing, proportional law: rate = λ · atan(pixel offset / f), per axis."""

    def __init__(self, gains: IBVSGains, num_envs: int = 1):
        self.gains, self.num_envs = gains, num_envs

    def reset(self, mask: np.ndarray | None = None) -> None:  # stateless
        return None

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.atleast_2d(obs)
        g = self.gains
        half_w = np.tan(np.radians(g.hfov_deg) / 2.0)  # half image width in focal lengths
        offsets = obs[:, [ERR_X, ERR_Y]] * np.array([half_w, half_w / g.aspect])
        angle_error_deg = np.degrees(np.arctan(offsets)) * AXIS_SIGN
        return np.clip(g.gain * angle_error_deg / g.max_rate_dps, -1.0, 1.0).astype(np.float32)
