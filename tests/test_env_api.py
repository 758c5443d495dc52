"""The replay env through gymnasium's own doors: check_env, make, make_vec, seeding, vector = N singles."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import flightrl  # noqa: F401  (registers flightrl/GimbalTrack-v0)
from flightrl.dataset.load import load_flight
from flightrl.env.gimbal_env import GimbalTrackEnv
from flightrl.env.observation import OBS_NAMES
from flightrl.env.vector_env import GimbalTrackVectorEnv


@pytest.fixture(scope="module")
def dataset_dir(env_dataset_dir):
    return env_dataset_dir


@pytest.fixture(scope="module")
def flight(dataset_dir):
    return load_flight(dataset_dir)


def test_check_env_passes_for_every_path(flight):
    for path in ("square", "random", "recorded", "circle", "figure8"):
        env = GimbalTrackEnv(flight, path=path, wind="mixed")
        check_env(env.unwrapped, skip_render_check=True)
        assert env.observation_space.shape == (len(OBS_NAMES),) == (11,)
        assert env.action_space.shape == (2,)


def test_gymnasium_make_with_the_spec_arguments(dataset_dir):
    env = gymnasium.make("flightrl/GimbalTrack-v0", dataset=str(dataset_dir), reward_mode="4", wind="continuous",
                         path="square")
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and obs in env.observation_space
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    for key in ("aim_error_m", "pixel_error", "engaged", "out_of_frame", "target_xy", "aim_xy", "wind_force",
                "command_dps", "yaw_deg", "pitch_deg", "drone_pos"):
        assert key in info
    assert info["wind_force"].shape == (3,) and info["aim_error_m"].shape == (2,)


def rollout(env, seed, steps, action_seed=0):
    rng = np.random.default_rng(action_seed)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        out.append(np.concatenate([obs, [reward, terminated, truncated], info["wind_force"], info["target_xy"]]))
        if terminated or truncated:
            obs, _ = env.reset()
            out.append(obs)
    return np.concatenate(out)


def test_a_seed_gives_the_same_episode_bit_for_bit(flight):
    env = GimbalTrackEnv(flight, wind="mixed", path="random")
    a, b = rollout(env, 11, 200), rollout(env, 11, 200)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, rollout(env, 12, 200))


def test_make_vec_with_the_vector_entry_point(dataset_dir):
    envs = gymnasium.make_vec("flightrl/GimbalTrack-v0", num_envs=5, vectorization_mode="vector_entry_point",
                              dataset=str(dataset_dir))
    assert isinstance(envs.unwrapped, GimbalTrackVectorEnv)
    obs, info = envs.reset(seed=0)
    assert obs.shape == (5, 11) and obs.dtype == np.float32
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert reward.shape == terminated.shape == truncated.shape == (5,)
    assert info["aim_error_m"].shape == (5, 2) and info["wind_force"].shape == (5, 3)
    assert info["final_obs"].shape == (5, 11)


@pytest.mark.parametrize("path,wind,extra", [("square", "mixed", {}), ("random", "continuous", {}),
                                             ("recorded", "single", {}), ("figure8", "none", {}),
                                             ("circle", "continuous", {"lag_spread": 3.0})])
@pytest.mark.slow
def test_vector_env_equals_n_single_envs_step_by_step(flight, path, wind, extra):
    n, steps = 4, 120
    venv = GimbalTrackVectorEnv(n, flight, path=path, wind=wind, reward_mode="6", **extra)
    singles = [GimbalTrackEnv(flight, path=path, wind=wind, reward_mode="6", **extra) for _ in range(n)]
    vobs, _ = venv.reset(seed=7)
    sobs = np.stack([env.reset(seed=7 + i)[0] for i, env in enumerate(singles)])
    np.testing.assert_array_equal(vobs, sobs)
    rng = np.random.default_rng(1)
    episodes_ended = 0
    for _ in range(steps):
        actions = rng.uniform(-0.5, 0.5, (n, 2)).astype(np.float32)
        vobs, vrew, vterm, vtrunc, vinfo = venv.step(actions)
        for i, env in enumerate(singles):
            obs, rew, term, trunc, info = env.step(actions[i])
            np.testing.assert_array_equal(vinfo["final_obs"][i], obs)
            np.testing.assert_array_equal(vinfo["wind_force"][i], info["wind_force"])
            assert (rew, term, trunc) == (vrew[i], vterm[i], vtrunc[i])
            if term or trunc:
                episodes_ended += 1
                obs, _ = env.reset()  # same-step autoreset: the vector env already returns the new episode
            np.testing.assert_array_equal(vobs[i], obs)
    assert episodes_ended > 0  # the comparison crossed autoresets


def test_render_state_matches_the_step_and_renders_rgb_frames(dataset_dir):
    env = gymnasium.make("flightrl/GimbalTrack-v0", dataset=str(dataset_dir), render_mode="rgb_array",
                         path="recorded", wind="mixed")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.3, -0.2], np.float32))
    state = env.unwrapped.render_state()
    np.testing.assert_allclose(state.cam_pos, info["drone_pos"])
    np.testing.assert_allclose(state.target_xy, info["target_xy"])
    assert (state.yaw_deg, state.pitch_deg) == (info["yaw_deg"], info["pitch_deg"])
    assert info["drone_pos"][2] != 10.0  # the wind moved the camera, and the renderer sees it
    frame = env.render()
    assert frame.shape == (64, 96, 3) and frame.dtype == np.uint8


def test_vector_env_takes_numpy_seeds_and_one_seed_per_env(flight):
    envs = GimbalTrackVectorEnv(3, flight)
    a, _ = envs.reset(seed=np.int64(4))
    b, _ = envs.reset(seed=[4, 5, 6])
    np.testing.assert_array_equal(a, b)
    c, _ = envs.reset(seed=[6, 5, 4])
    np.testing.assert_array_equal(c, b[::-1])


def test_vector_env_state_snapshot_resumes_exactly(flight):
    envs = GimbalTrackVectorEnv(6, flight, wind="mixed", path="random")
    envs.reset(seed=3)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (80, 6, 2)).astype(np.float32)
    for a in actions[:20]:
        envs.step(a)
    snapshot = envs.state_dict()

    def run_on(env):
        return [np.concatenate([o.ravel(), r, te, tr]) for o, r, te, tr, _ in (env.step(a) for a in actions[20:])]

    first = run_on(envs)
    other = GimbalTrackVectorEnv(6, flight, wind="mixed", path="random")
    other.load_state_dict(snapshot)
    np.testing.assert_array_equal(np.array(first), np.array(run_on(other)))
    envs.load_state_dict(snapshot)  # and the snapshot was a copy: the run after it did not change it
    np.testing.assert_array_equal(np.array(first), np.array(run_on(envs)))
