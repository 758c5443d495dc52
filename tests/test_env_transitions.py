"""Recorded flights as RL transitions, with the env's own observation function and reward rules."""

from __future__ import annotations

import numpy as np
import pytest

from flightrl.dataset import schema
from flightrl.dataset.load import load_flight
from flightrl.env import camera, rewards
from flightrl.env.config import make_config
from flightrl.env.observation import OBS_NAMES, hold_last_seen, observation
from flightrl.env.transitions import transitions_from_dataset
from flightrl.env.vector_env import GimbalTrackVectorEnv
from tests.factory import make_dataset

EPISODES = (25, 15)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    root = tmp_path_factory.getbasetemp() / "env_dataset_2ep"
    if not (root / "meta" / "flightrl.json").is_file():
        make_dataset(root, episodes=EPISODES, width=96, height=64, fps=10)
    return load_flight(root)


def test_each_episode_gives_frames_minus_one_transitions(flight):
    data = transitions_from_dataset(flight, reward_mode="4")
    m = sum(n - 1 for n in EPISODES)
    assert data["obs"].shape == data["next_obs"].shape == (m, len(OBS_NAMES))
    assert data["action"].shape == (m, 2) and data["reward"].shape == data["terminated"].shape == (m,)
    assert data["obs"].dtype == np.float32 and data["terminated"].dtype == bool
    np.testing.assert_array_equal(np.bincount(data["episode"]), [n - 1 for n in EPISODES])
    last = np.r_[np.flatnonzero(np.diff(data["episode"])), m - 1]
    assert np.all(data["truncated"][last] | data["terminated"][last])
    assert not data["truncated"][np.setdiff1d(np.arange(m), last)].any()
    # Within an episode, one transition's next observation is the next one's observation.
    same = data["episode"][1:] == data["episode"][:-1]
    np.testing.assert_array_equal(data["next_obs"][:-1][same], data["obs"][1:][same])


def test_observation_and_action_come_from_the_dataset_columns(flight):
    data = transitions_from_dataset(flight)
    cfg = make_config(flight)
    rows = flight.episode(0)
    state, box, action = flight.state[rows], flight.target[rows], flight.action[rows]
    n = len(state)
    expected_action = np.clip(action / flight.metadata.gimbal.max_rate_dps, -1, 1)
    np.testing.assert_allclose(data["action"][: n - 1], expected_action[:-1], rtol=1e-6)
    # next_obs carries the action just taken as its "previous command" (obs 9, 10).
    np.testing.assert_allclose(data["next_obs"][: n - 1, 9:11], expected_action[:-1], rtol=1e-6)
    visible = box[:, schema.TVIS] > 0
    held = hold_last_seen(box[:, :4], visible)
    t = 7  # a frame after a miss: the factory drops every 7th box, so frame 6 holds frame 5's box
    assert not visible[6] and visible[5]
    np.testing.assert_allclose(held[6], box[5, :4])
    rate = (state[t] - state[t - 1]) * flight.fps
    want = observation(2 * held[t, 0] - 1, 2 * held[t, 1] - 1, held[t, 2], held[t, 3], visible[t], state[t, 0],
                       state[t, 1], rate[0], rate[1], expected_action[t - 1, 0], expected_action[t - 1, 1],
                       pitch_limits_deg=cfg.pitch_limits_deg, max_rate_dps=cfg.max_rate_dps)
    np.testing.assert_allclose(data["obs"][t], want, atol=1e-5)
    assert data["obs"][6, 4] == 0.0 and data["obs"][5, 4] == 1.0


def test_rewards_follow_the_aim_error_of_the_recorded_gimbal(flight):
    meta = flight.metadata
    data = transitions_from_dataset(flight, reward_mode="4")
    rows = flight.episode(0)
    state, box = flight.state[rows].astype(np.float64), flight.target[rows]
    seen = np.flatnonzero(box[:, schema.TVIS] > 0)
    # Rebuild the aim error at two boxed frames independently, through camera.py.
    f = camera.focal_px(flight.width, meta.camera.hfov_deg)
    cam = np.array([0.0, 0.0, meta.altitude_m])
    i, j = seen[seen > 0][:2]
    dist = {}
    for k in (i - 1, i, j - 1, j):
        if box[k, schema.TVIS] == 0:
            continue
        ground, _ = camera.pixel_ray_to_ground(box[k, 0] * flight.width, box[k, 1] * flight.height, cam,
                                               state[k, 0], state[k, 1], f, flight.width, flight.height)
        aim, _ = camera.aim_point(cam, state[k, 0], state[k, 1])
        dist[k] = float(np.hypot(*(aim - ground)))
    checked = 0
    for k in (i, j):
        if k - 1 in dist:
            want = rewards.reward("4", engaged=dist[k] < 0.1, out_of_frame=False, dist=dist[k], prev_dist=dist[k - 1])
            assert data["reward"][k - 1] == pytest.approx(want, abs=1e-6)
            checked += 1
    assert checked >= 1
    # Every reward is a sum of mode 4's terms (per step, closer or farther, engage, out of frame).
    allowed = np.array([-0.1 + a + b + c for a in (0, 0.2, -0.2) for b in (0, 10) for c in (0, -10)])
    assert np.abs(data["reward"][:, None] - allowed).min(axis=1).max() < 1e-5


def test_recorded_path_replays_every_usable_episode_in_the_vector_env(flight):
    envs = GimbalTrackVectorEnv(16, flight, path="recorded", wind="none", terminate_on_out_of_frame=False)
    envs.reset(seed=0)
    horizons = envs._plan.horizon
    assert set(horizons.tolist()) == {n - 1 for n in EPISODES}
    ended = np.zeros(16, dtype=int)
    for _ in range(30):
        *_, truncated, _ = envs.step(np.zeros((16, 2), np.float32))
        ended += truncated
    assert np.all(ended >= 1)  # every env reached its recorded episode's end and started another
