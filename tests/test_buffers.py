"""Replay buffer: termination vs truncation, n-step returns, vector-env streams, mixing, saving."""

from __future__ import annotations

import numpy as np
import pytest

from flightrl.agents.buffers import Batch, MixedSampler, ReplayBuffer
from flightrl.errors import CheckpointError, ConfigError

GAMMA = 0.9


def stream(rewards, terminated=(), truncated=(), n_step=1, capacity=100):
    """A single-stream buffer whose obs at step t is [t], next_obs [t + 1], reward rewards[t]."""
    k = len(rewards)
    buf = ReplayBuffer(capacity, 1, 1, n_step=n_step, gamma=GAMMA, seed=0)
    t = np.arange(k, dtype=np.float32)[:, None]
    buf.extend(t, -t, np.asarray(rewards, np.float32), t + 1,
               np.isin(np.arange(k), terminated), np.isin(np.arange(k), truncated))
    return buf


def at(buf, *rows):
    rows = np.asarray(rows)
    return buf.gather(rows, np.zeros_like(rows))


def test_termination_stops_bootstrap_truncation_keeps_it():
    buf = stream([1.0, 2.0, 3.0], terminated=[1], truncated=[2])
    batch = at(buf, 0, 1, 2)
    np.testing.assert_allclose(batch.reward, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(batch.discount, [GAMMA, 0.0, GAMMA])  # no bootstrap only after termination
    np.testing.assert_array_equal(batch.next_obs[:, 0], [1, 2, 3])
    np.testing.assert_array_equal(batch.action[:, 0], [0, -1, -2])


def test_n_step_returns_sum_discounted_rewards_and_stop_at_episode_ends():
    g = GAMMA
    buf = stream([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], truncated=[1], terminated=[5], n_step=3)
    batch = at(buf, 0, 2, 3, 5)
    # t=0: the episode is truncated at step 1, so only two rewards, bootstrapping from next_obs[1].
    # t=2: three full steps; t=3: three steps, the last one terminates; t=5: terminates at once.
    np.testing.assert_allclose(batch.reward, [1 + g * 2, 3 + g * 4 + g * g * 5, 4 + g * 5 + g * g * 6, 6],
                               rtol=1e-6)
    np.testing.assert_allclose(batch.discount, [g**2, g**3, 0.0, 0.0], rtol=1e-6)
    np.testing.assert_array_equal(batch.next_obs[:, 0], [2, 5, 6, 6])


def test_n_step_never_reads_rows_not_written_yet():
    buf = stream([1.0, 1.0, 1.0], n_step=5)
    batch = at(buf, 1, 2)  # only 2 and 1 transitions are known from these rows
    np.testing.assert_allclose(batch.reward, [1 + GAMMA, 1])
    np.testing.assert_allclose(batch.discount, [GAMMA**2, GAMMA], rtol=1e-6)
    np.testing.assert_array_equal(batch.next_obs[:, 0], [3, 3])


def test_ring_buffer_overwrites_oldest_and_n_step_stops_at_newest():
    buf = stream(np.arange(7, dtype=np.float32), n_step=2, capacity=4)  # rows hold steps 3, 4, 5, 6
    assert len(buf) == 4 and buf.full
    batch = buf.gather(np.arange(4), np.zeros(4, int))
    np.testing.assert_array_equal(np.sort(batch.obs[:, 0]), [3, 4, 5, 6])
    newest = int(np.argmax(batch.obs[:, 0]))
    assert batch.reward[newest] == 6 and batch.discount[newest] == pytest.approx(GAMMA)  # no wrap into step 3
    oldest = int(np.argmin(batch.obs[:, 0]))
    assert batch.reward[oldest] == pytest.approx(3 + GAMMA * 4)


def test_vector_env_streams_stay_apart_in_n_step_returns():
    envs = 3
    buf = ReplayBuffer(30, 2, 1, num_envs=envs, n_step=2, gamma=GAMMA)
    for t in range(4):
        env_id = np.arange(envs, dtype=np.float32)
        obs = np.stack([env_id, np.full(envs, t)], axis=1)
        buf.add_batch(obs, np.zeros((envs, 1)), 10.0 * env_id + t, obs + [0, 1],
                      np.zeros(envs, bool), np.array([False, t == 0, False]))
    assert len(buf) == 12
    batch = buf.gather(np.array([0, 0, 0]), np.array([0, 1, 2]))
    # Env 1 was truncated at t=0; envs 0 and 2 sum their own t=0 and t=1 rewards.
    np.testing.assert_allclose(batch.reward, [0 + GAMMA * 1, 10, 20 + GAMMA * 21], rtol=1e-6)
    np.testing.assert_array_equal(batch.next_obs[:, 0], [0, 1, 2])  # each from its own env
    sampled = buf.sample(64)
    assert sampled.obs.shape == (64, 2) and sampled.discount.shape == (64,)


def test_add_writes_single_transitions_and_refuses_vector_buffers():
    buf = ReplayBuffer(10, 2, 1, gamma=GAMMA)
    buf.add(np.ones(2), np.array([0.5]), 1.5, np.zeros(2), True, False)
    batch = buf.sample(4)
    np.testing.assert_allclose(batch.reward, 1.5)
    np.testing.assert_allclose(batch.discount, 0.0)
    with pytest.raises(ConfigError, match="add_batch"):
        ReplayBuffer(10, 2, 1, num_envs=2).add(np.ones(2), np.zeros(1), 0.0, np.ones(2), False, False)
    with pytest.raises(ConfigError, match="empty"):
        ReplayBuffer(10, 2, 1).sample(3)


def labelled(label: float, size: int = 50, seed: int = 0) -> ReplayBuffer:
    buf = ReplayBuffer(size, 1, 1, seed=seed)
    buf.extend(np.zeros((size, 1)), np.zeros((size, 1)), np.full(size, label), np.zeros((size, 1)),
               np.zeros(size, bool), np.zeros(size, bool))
    return buf


@pytest.mark.parametrize(("ratio", "batch_size"), [(0.5, 256), (0.3, 100), (0.25, 7), (1.0, 32), (0.0, 32)])
def test_mixed_sampler_draws_exact_proportions(ratio, batch_size):
    sampler = MixedSampler(labelled(1.0), labelled(0.0, seed=1), ratio)
    for _ in range(3):
        batch = sampler.sample(batch_size)
        assert len(batch) == batch_size
        assert int(batch.reward.sum()) == round(ratio * batch_size)  # offline rows carry reward 1
        assert batch.n_offline == round(ratio * batch_size)  # they come first, and the batch says how many
        assert batch.reward[:batch.n_offline].all() and not batch.reward[batch.n_offline:].any()


def test_mixed_sampler_decays_linearly_to_online_only():
    sampler = MixedSampler(labelled(1.0), labelled(0.0, seed=1), 0.5, decay_steps=1000)
    counts = [int(sampler.sample(200, step).reward.sum()) for step in (0, 500, 750, 1000, 5000)]
    assert counts == [100, 50, 25, 0, 0]


def test_mixed_sampler_without_offline_data_or_online_yet():
    assert int(MixedSampler(None, labelled(0.0), 0.5).sample(40).reward.sum()) == 0
    empty_online = ReplayBuffer(10, 1, 1)
    assert int(MixedSampler(labelled(1.0), empty_online, 0.5).sample(40).reward.sum()) == 40
    with pytest.raises(ConfigError, match="offline_ratio"):
        MixedSampler(None, empty_online, 1.5)


def test_save_and_load_continue_sampling_identically(tmp_path):
    buf = ReplayBuffer(64, 3, 2, num_envs=2, n_step=3, gamma=GAMMA, seed=7)
    rng = np.random.default_rng(0)
    for _ in range(40):  # wraps around
        buf.add_batch(rng.normal(size=(2, 3)), rng.normal(size=(2, 2)), rng.normal(size=2), rng.normal(size=(2, 3)),
                      rng.random(2) < 0.1, rng.random(2) < 0.1)
    buf.sample(5)  # move the RNG
    path = buf.save(tmp_path / "online.npz")
    loaded = ReplayBuffer.load(path)
    assert (loaded.pos, loaded.full, len(loaded)) == (buf.pos, buf.full, len(buf))
    for _ in range(3):
        a, b = buf.sample(32), loaded.sample(32)
        for name in Batch.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    with pytest.raises(CheckpointError):
        ReplayBuffer.load(tmp_path / "missing.npz")


def test_autoreset_slots_marked_invalid_are_never_sampled():
    envs = 2
    buf = ReplayBuffer(40, 1, 1, num_envs=envs, n_step=3, gamma=GAMMA, seed=0)
    for t in range(10):
        # Env 0 ends its episode at t=4; gymnasium spends its t=5 step on the reset (reward -100 here).
        reset_step = np.array([t == 5, False])
        buf.add_batch(np.full((envs, 1), t), np.zeros((envs, 1)), np.where(reset_step, -100.0, 1.0),
                      np.full((envs, 1), t + 1), np.array([t == 4, False]), np.zeros(envs, bool), valid=~reset_step)
    batch = buf.sample(2000)
    assert batch.reward.min() > 0  # neither sampled nor summed into an n-step return
    assert len(buf) == 20 and not buf.valid[5, 0]


def test_samples_are_contiguous_float32_so_the_agent_takes_them_without_a_copy():
    online = ReplayBuffer(64, 3, 2, num_envs=2, n_step=3, gamma=GAMMA, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(10):  # float64 in: the buffer stores float32
        online.add_batch(rng.normal(size=(2, 3)), rng.normal(size=(2, 2)), rng.normal(size=2),
                         rng.normal(size=(2, 3)), np.zeros(2, bool), np.zeros(2, bool))
    offline = ReplayBuffer(64, 3, 2)
    offline.extend(rng.normal(size=(20, 3)), rng.normal(size=(20, 2)), rng.normal(size=20), rng.normal(size=(20, 3)),
                   np.zeros(20, bool), np.ones(20, bool))
    for batch in (online.sample(16), MixedSampler(offline, online, 0.5).sample(16)):
        for name in ("obs", "action", "reward", "next_obs", "discount"):
            values = getattr(batch, name)
            assert values.dtype == np.float32 and values.flags.c_contiguous, name
            # What DDPGAgent.update does to each field: with such arrays, no copy.
            assert np.ascontiguousarray(values, dtype=np.float32) is values, name
