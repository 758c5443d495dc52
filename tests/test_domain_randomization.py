"""Domain randomisation of the gimbal's lag (EnvConfig.lag_spread): each episode draws its own lag from
[τ/k, τ·k], log-uniformly, from the episode's key; nothing else of the episode changes; the controllers' models
keep the config's τ; a snapshot restores each env's lag."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightrl.env.config import make_config
from flightrl.env.gimbal import response_alpha
from flightrl.env.vector_env import GimbalTrackVectorEnv
from flightrl.errors import ConfigError


def alpha_of(tau: float, dt: float) -> float:
    return response_alpha(dt, tau)


def test_without_a_spread_every_episode_has_the_configs_lag(env_flight):
    envs = GimbalTrackVectorEnv(8, env_flight, path="circle", wind="continuous")
    envs.reset(seed=0)
    assert np.ndim(envs.params.alpha) == 0
    assert envs.params.alpha == alpha_of(envs.config.response_tau_s, envs.config.dt)


def test_each_episode_draws_its_lag_inside_the_spread_log_uniformly(env_flight):
    envs = GimbalTrackVectorEnv(400, env_flight, path="circle", wind="continuous", lag_spread=4.0)
    envs.reset(seed=1)
    c = envs.config
    tau = c.dt / -np.log(1.0 - envs.params.alpha)  # back from the per-step share to the time constant
    assert tau.shape == (400,)
    assert tau.min() >= c.response_tau_s / 4 - 1e-9 and tau.max() <= c.response_tau_s * 4 + 1e-9
    # log-uniform: log(τ/τ0) is uniform on [−log 4, log 4] (mean 0, std log 4 / √3)
    logs = np.log(tau / c.response_tau_s)
    assert abs(logs.mean()) < 0.1 and logs.std() == pytest.approx(math.log(4) / math.sqrt(3), rel=0.1)


def test_each_new_episode_draws_a_new_lag(env_flight):
    envs = GimbalTrackVectorEnv(3, env_flight, path="circle", wind="continuous", lag_spread=2.0, episode_steps=5)
    envs.reset(seed=2)
    first = np.array(envs.params.alpha)
    for _ in range(5):
        _, _, term, trunc, _ = envs.step(np.zeros((3, 2), np.float32))
    ended = term | trunc
    assert ended.all()
    changed = envs.params.alpha != first
    assert changed.all()


def test_the_lag_is_the_only_thing_the_spread_changes(env_flight):
    """Wind, target and detector draws come from the episode's key on their own counters: the same with and
    without randomisation, so a randomised run is comparable draw for draw."""
    # nothing ends an episode early: the two runs' episodes end together, whatever the gimbals do
    same = dict(path="square", wind="mixed", terminate_on_engage=False, terminate_on_out_of_frame=False)
    plain = GimbalTrackVectorEnv(4, env_flight, **same)
    spread = GimbalTrackVectorEnv(4, env_flight, lag_spread=3.0, **same)
    plain.reset(seed=3)
    spread.reset(seed=3)
    moved = False
    for _ in range(40):
        action = np.full((4, 2), 0.4, np.float32)
        _, _, _, _, a = plain.step(action)
        _, _, _, _, b = spread.step(action)
        np.testing.assert_array_equal(a["wind_force"], b["wind_force"])
        np.testing.assert_array_equal(a["target_xy"], b["target_xy"])
        moved |= not np.allclose(a["yaw_deg"], b["yaw_deg"])
    assert moved  # and the gimbals did answer the same commands differently


def test_a_snapshot_restores_each_envs_lag(env_flight):
    cfg = make_config(env_flight, path="circle", wind="continuous", lag_spread=2.0, episode_steps=7)
    a, b = GimbalTrackVectorEnv(3, env_flight, config=cfg), GimbalTrackVectorEnv(3, env_flight, config=cfg)
    a.reset(seed=4)
    for _ in range(9):  # past an episode end: the lags are the second episodes'
        a.step(np.full((3, 2), 0.2, np.float32))
    b.load_state_dict(a.state_dict())
    np.testing.assert_array_equal(a.params.alpha, b.params.alpha)
    for _ in range(10):
        action = np.full((3, 2), -0.3, np.float32)
        np.testing.assert_array_equal(a.step(action)[0], b.step(action)[0])


def test_the_controllers_models_keep_the_configs_lag(env_flight):
    from flightrl.agents.tracker import TrackerModel
    from flightrl.env.policy_input import MemorySpec

    cfg = make_config(env_flight, lag_spread=3.0)
    assert TrackerModel.for_env(cfg).drift.servo_alpha == pytest.approx(alpha_of(cfg.response_tau_s, cfg.dt))
    assert MemorySpec.for_env(cfg).servo_alpha == pytest.approx(alpha_of(cfg.response_tau_s, cfg.dt))


def test_a_spread_below_one_is_refused(env_flight):
    with pytest.raises(ConfigError, match="lag_spread"):
        make_config(env_flight, lag_spread=0.5)
