"""The model-based tracker: a classical controller that estimates what the PID+FF leaves to feedback.

What a control engineer builds from the observation and a model of the aircraft, without learning:

1. **Drift observer** (`flightrl.env.policy_input.drift_update`): the wind that shakes the gimbal also
   pushes the airframe; the jitter the gimbal measures, through the position hold's model, gives the
   camera's drift from its hover point (the full-state oracle, `flightrl.agents.oracle`, shows that
   knowing it is most of what separates PID+FF from the bound).
2. **Where the target is on the ground**: the detected box centre, back through the camera (the
   observation's yaw and pitch, the drift, the flight's altitude and field of view), to the ground.
3. **Kalman filter** on the target's ground position, per axis, constant velocity with white acceleration
   (``accel_noise``) and the detection's noise (``detection_noise_m``); a missed frame only predicts.
   It smooths the detector's jitter and estimates the target's velocity, so the aim leads the target.
4. **One-step aim**: the pose that looks from the camera's next position at the target's next one
   (`geometry.look_at`), ``aim_gain`` of the turn taken per step, and the command that makes the servo
   (first-order lag, acceleration limit: the drift observer's model) turn at that rate.

Its three numbers are searched by CMA-ES on the tuning seeds (`flightrl.train.tracker_tuning`), as the
PID's gains are. It reads the env's model (altitude, camera, gimbal, position hold): on a real aircraft
those come from telemetry, the spec sheet or identification, as PID+FF's servo lag does. The
model comes from the env config (one flight); attached to a vector env (`attach`, as `flightrl eval` does), each
env flies with its own flight's altitude and focal length, what that flight's telemetry and camera say.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from flightrl.env import camera
from flightrl.env.geometry import look_at
from flightrl.env.gimbal import lag_inverse
from flightrl.env.policy_input import DRIFT_STATE, DriftSpec, drift_update

ERR, VISIBLE, YAW, PITCH = [0, 1], 4, 5, 6


@dataclass
class TrackerGains:
    """The tracker's tuned numbers."""

    accel_noise: float = 0.1
    """the Kalman filter's white acceleration of the target (m²/s⁴ per step): how fast it may turn"""
    detection_noise_m: float = 0.03
    """the detection's noise on the ground (m, one std per axis): how little one frame is trusted"""
    aim_gain: float = 1.0
    """share of the turn to the aim taken per step (1: all of it)"""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> TrackerGains:
        return cls(**{k: float(v) for k, v in data.items()})


@dataclass(frozen=True)
class TrackerModel:
    """What the tracker knows of the world, from the env config: camera, altitude, pitch limits, and the drift
    observer's model (`DriftSpec`: time step, servo, maximum rate, position hold)."""

    width: int
    height: int
    f_px: float
    altitude_m: float
    pitch_limits_deg: tuple[float, float]
    drift: DriftSpec

    @property
    def dt(self) -> float:
        return self.drift.dt

    @property
    def max_rate_dps(self) -> float:
        return self.drift.max_rate_dps

    def flying(self, params) -> TrackerModel:
        """This model with the altitude and focal length of each env's flight (a vector env's SimParams: floats,
        or (N,) arrays on a dataset of many flights)."""
        return dataclasses.replace(self, altitude_m=params.altitude, f_px=params.f_px)

    @classmethod
    def for_env(cls, c) -> TrackerModel:
        return cls(width=int(c.width), height=int(c.height), f_px=float(camera.focal_px(c.width, c.hfov_deg)),
                   altitude_m=float(c.altitude_m), pitch_limits_deg=tuple(float(x) for x in c.pitch_limits_deg),
                   drift=DriftSpec.for_env(c))


def detected_ground_point(obs: np.ndarray, cam_xy: np.ndarray, m: TrackerModel) -> tuple[np.ndarray, np.ndarray]:
    """The ground point (x, y) under the observation's box centre, seen from ``cam_xy`` at the model's altitude,
    and the pose (yaw, pitch in degrees) the observation reports."""
    lo, hi = m.pitch_limits_deg
    yaw = obs[:, YAW].astype(np.float64) * 180.0
    pitch = (lo + hi) / 2.0 + obs[:, PITCH].astype(np.float64) * (hi - lo) / 2.0
    right = obs[:, ERR[0]] * (m.width / 2.0) / m.f_px  # the ray's offsets per unit depth (pinhole)
    down = obs[:, ERR[1]] * (m.height / 2.0) / m.f_px
    sy, cy, sp, cp = np.sin(np.radians(yaw)), np.cos(np.radians(yaw)), np.sin(np.radians(pitch)), np.cos(np.radians(pitch))
    # ray = right·r + down·b + d with the camera basis of `geometry.camera_frame`
    east = right * cy + down * sp * sy + cp * sy
    north = -right * sy + down * sp * cy + cp * cy
    up = -down * cp + sp
    along = m.altitude_m / np.maximum(-up, 1e-3)  # a ray at or above the horizon: taken far out
    return np.stack([cam_xy[:, 0] + along * east, cam_xy[:, 1] + along * north], -1), (yaw, pitch)


class KalmanTracker:
    """The tracker as a controller (``act(obs (N, 11)) -> (N, 2)``, ``reset(mask)``), batched over N envs.

    ``gains``: one TrackerGains for every env, or ``num_envs`` of them (the tuning scores a population in one
    vector env). Both axes share one covariance: same model, same noise, same frames seen.
    """

    def __init__(self, gains: TrackerGains | Sequence[TrackerGains], model: TrackerModel, num_envs: int = 1):
        per_env = not isinstance(gains, TrackerGains)
        if per_env and len(gains) != num_envs:
            raise ValueError(f"{len(gains)} gain sets for {num_envs} envs")
        self.gains, self.model, self.num_envs = gains, model, num_envs
        self.envs = None

        def array(name: str) -> np.ndarray:
            return np.asarray([getattr(g, name) for g in gains] if per_env else getattr(gains, name), np.float64)

        dt = model.dt
        q = array("accel_noise")
        # discrete white acceleration: G = (dt²/2, dt), Q = q G Gᵀ
        self.q00, self.q01, self.q11 = q * dt ** 4 / 4.0, q * dt ** 3 / 2.0, q * dt ** 2
        self.r = array("detection_noise_m") ** 2
        self.aim_gain = array("aim_gain")
        self.reset()

    def attach(self, envs) -> None:
        """Fly each env of ``envs`` (a `GimbalTrackVectorEnv`) with its own flight's altitude and focal length (its
        per-env parameters, never its state): `flightrl.train.evaluate.rollout` and the tuning call it."""
        self.envs = envs

    def reset(self, mask: np.ndarray | None = None) -> None:
        n = self.num_envs
        if mask is None:
            self.pos, self.vel = np.zeros((n, 2)), np.zeros((n, 2))  # the target's ground position, velocity
            self.p00, self.p01, self.p11 = np.ones(n), np.zeros(n), np.ones(n)
            self.found = np.zeros(n, bool)
            self.drift = np.zeros((n, DRIFT_STATE))
            return
        mask = np.asarray(mask, bool)
        self.found[mask] = False
        self.drift[mask] = 0.0

    def act(self, obs: np.ndarray) -> np.ndarray:
        m, dt = self.model if self.envs is None else self.model.flying(self.envs.params), self.model.dt
        obs = np.atleast_2d(obs)
        self.drift = drift_update(self.drift, obs, m.drift)
        cam_xy = self.drift[:, [2, 4]]
        z, (yaw, pitch) = detected_ground_point(obs, cam_xy, m)
        self._filter(z, obs[:, VISIBLE] > 0.5)
        target_next = np.where(self.found[:, None], self.pos + self.vel * dt, z)
        cam_next = np.stack([m.drift.hold_period(self.drift[:, 2 + 2 * a], self.drift[:, 3 + 2 * a], 0.0)[0]
                             for a in (0, 1)] + [np.full(len(obs), m.altitude_m)], -1)
        yaw_goal, pitch_goal = look_at(cam_next, target_next)
        pitch_goal = np.clip(pitch_goal, *m.pitch_limits_deg)
        turn = np.stack([(yaw_goal - yaw + 180.0) % 360.0 - 180.0, pitch_goal - pitch], -1)
        rate_goal = self.aim_gain[..., None] * turn / dt / m.max_rate_dps  # command units
        return np.clip(lag_inverse(rate_goal, self.drift[:, :2], m.drift.servo_alpha), -1.0, 1.0).astype(np.float32)

    def _filter(self, z: np.ndarray, seen: np.ndarray) -> None:
        """One Kalman step per env: predict, then update where the target is seen (first sight: start there)."""
        dt = self.model.dt
        self.pos = self.pos + self.vel * dt
        p00 = self.p00 + 2.0 * dt * self.p01 + dt * dt * self.p11 + self.q00
        p01 = self.p01 + dt * self.p11 + self.q01
        p11 = self.p11 + self.q11
        first = seen & ~self.found
        update = seen & self.found
        k0, k1 = p00 / (p00 + self.r), p01 / (p00 + self.r)
        innovation = z - self.pos
        self.pos = np.where(update[:, None], self.pos + k0[..., None] * innovation, self.pos)
        self.vel = np.where(update[:, None], self.vel + k1[..., None] * innovation, self.vel)
        self.p00 = np.where(update, (1.0 - k0) * p00, p00)
        self.p01 = np.where(update, (1.0 - k0) * p01, p01)
        self.p11 = np.where(update, p11 - k1 * p01, p11)
        # first sight: the target is where it is seen, at rest, as uncertain as one detection (and 1 m/s)
        self.pos[first], self.vel[first] = z[first], 0.0
        self.p00 = np.where(first, self.r, self.p00)
        self.p01 = np.where(first, 0.0, self.p01)
        self.p11 = np.where(first, 1.0, self.p11)
        self.found |= seen

    def state_dict(self) -> dict:
        return {k: np.array(getattr(self, k)) for k in ("pos", "vel", "p00", "p01", "p11", "found", "drift")}

    def load_state_dict(self, state: dict) -> None:
        for k, v in state.items():
            setattr(self, k, np.array(v))
