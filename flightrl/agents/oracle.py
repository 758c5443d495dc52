"""The full-state oracle: how low the error can go when nothing but the wind's next random draw is unknown.

Not a controller one could fly. It reads the replay world's true state through the vector env
(`GimbalTrackVectorEnv.privileged`): the target's next position on its path, the airframe's drift
and its rate, the gimbal's angles and servo rates, and the gust schedule. Each step it aims the
camera at where the target will be, one control period ahead: it predicts the drift with the wind's
known part (gusts; continuous wind's force has mean 0), turns the pose that looks at the target from
there (`geometry.look_at`) into the servo rate that reaches it, and inverts the gimbal's rate lag for
the command that produces that rate (clipped to what the motor can do). What it cannot know is the
step's own random force: its drift and the jitter it puts on the gimbal are the error left.

So its error is an (approximate) lower bound for every controller of the observation, which sees the
same world through a noisy, sometimes missing detection and knows neither the drift nor the path. It
answers "how much better than PID+FF can anything be here?" (issue 16's ≤ 0.8× target) with a number:
``flightrl eval --controller oracle``. The one-step aim is greedy, not optimal under the rate and
acceleration limits, so the bound is approximate where those limits bind (the square's corners).
"""

from __future__ import annotations

import numpy as np

from flightrl.env import wind
from flightrl.env.geometry import look_at
from flightrl.env.gimbal import lag_inverse
from flightrl.errors import ConfigError


class FullStateOracle:
    """Batched actions in [−1, 1]² from the attached vector env's true state (`attach` before `act`)."""

    def __init__(self, knows_drift: bool = True):
        self.envs, self.knows_drift = None, bool(knows_drift)
        """False: the oracle takes the camera to be at its hover point (what a controller without a drift
        estimate assumes): the share of the bound the drift is worth (`tools/bench_bounds.py`)."""
        self.source = {"privileged": "true state" if knows_drift else "true state but the drift"}

    def attach(self, envs) -> None:
        """Read ``envs`` (a `GimbalTrackVectorEnv`) from now on; `flightrl.train.evaluate.rollout` calls it."""
        self.envs = envs

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Nothing to forget: the oracle keeps no state of its own."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.envs is None:
            raise ConfigError("the oracle reads the env's true state and has no env", where="--controller oracle",
                              fix="evaluate it with `flightrl eval --controller oracle` (rollout attaches the env)")
        world = self.envs.privileged()
        s, p = world.state, world.params
        t_next = s.t + 1
        target = world.world.step_inputs(world.keys, world.plan, t_next)
        force = expected_force(world, t_next)
        cam = predicted_drift(s, p, force) if self.knows_drift else (s.dx * 0.0, s.dy * 0.0, p.altitude + s.dz * 0.0)
        yaw_goal, pitch_goal = look_at(np.stack(cam, -1), np.stack([target.target_x, target.target_y], -1))
        pitch_goal = np.clip(pitch_goal, p.pitch_min, p.pitch_max)
        if p.camera_disturbance:  # the recording's shake: assume it persists for one step
            jitter_yaw, jitter_pitch = s.jitter_yaw_dps, s.jitter_pitch_dps
        else:
            jitter_yaw, jitter_pitch = wind.jitter_rates(force[0], force[1], p.jitter_gain)
        turn_yaw = (yaw_goal - s.yaw + 180.0) % 360.0 - 180.0
        rate_yaw = turn_yaw / p.dt - jitter_yaw
        rate_pitch = (pitch_goal - s.pitch) / p.dt - jitter_pitch
        cmd = np.stack([lag_inverse(rate_yaw, s.yaw_rate, p.alpha), lag_inverse(rate_pitch, s.pitch_rate, p.alpha)], -1)
        return np.clip(cmd / p.max_rate, -1.0, 1.0).astype(np.float32)


def expected_force(world, t):
    """(fx, fy, fz) the oracle expects at step t: the gusts it knows of; continuous wind's draw has mean 0."""
    w = world.world
    zeros = np.zeros(np.shape(t))
    if not w.gusts:
        return zeros, zeros, zeros
    gx, gy = wind.gust_force(t, world.plan.gust_starts, w.gust_steps, world.plan.gust_cos, world.plan.gust_sin,
                             w.config.gust_force_n)
    return gx, gy, zeros


def predicted_drift(s, p, force):
    """The camera's position (x, y, z) after one step of the position hold under ``force``, as `sim.advance`."""
    hold = dict(substeps=p.hover_substeps, dt=p.dt, mass=p.mass, stiffness=p.stiffness, damping=p.damping)
    x, y, z = (wind.hover_period(pos, vel, f, **hold)[0]
               for pos, vel, f in ((s.dx, s.vx, force[0]), (s.dy, s.vy, force[1]), (s.dz, s.vz, force[2])))
    return x, y, p.altitude + z
