"""Cal-QL (flightrl.agents.calql): the recorded rows' Monte Carlo returns are the discounted sums to each episode's
end; the conservative gap is the importance-sampled logsumexp the paper writes; the calibration bound raises only
the policy samples' Q of recorded rows; ``--algo calql`` trains offline, resumes exactly and finetunes."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
import torch

from flightrl.agents.buffers import Batch, MixedSampler, ReplayBuffer
from flightrl.agents.calql import CalQLAgent, conservative_gap, gaussian_log_density
from flightrl.agents.config import AgentConfig
from flightrl.cli import main
from flightrl.train.train import train
from tests.test_offline import offline_config, one_thread  # noqa: F401 - one_thread: autouse fixture
from tests.test_train import actor_weights, best_policy, killed_then_resumed, same_weights, small_config


def stream(rewards, ends, gamma=0.5, capacity=None, obs_dim=3) -> ReplayBuffer:
    k = len(rewards)
    buf = ReplayBuffer(capacity or k, obs_dim, 2, gamma=gamma)
    truncated = np.zeros(k, bool)
    truncated[list(ends)] = True
    buf.extend(np.zeros((k, obs_dim)), np.zeros((k, 2)), np.asarray(rewards, np.float32), np.zeros((k, obs_dim)),
               np.zeros(k, bool), truncated)
    return buf


def test_returns_to_go_are_discounted_sums_to_each_episode_end():
    buf = stream([1, 2, 4, 8, 16], ends=[2, 4])  # episodes [1, 2, 4] and [8, 16], γ 0.5
    assert buf.returns_to_go[:, 0].tolist() == [1 + 0.5 * 2 + 0.25 * 4, 2 + 0.5 * 4, 4, 8 + 0.5 * 16, 16]
    # a ring that has wrapped: the oldest row sits at pos, and the sums still run in time order
    ring = stream([1, 1, 1], ends=[2], capacity=3)
    ring.extend(np.zeros((2, 3)), np.zeros((2, 2)), np.array([2.0, 4.0], np.float32), np.zeros((2, 3)),
                np.zeros(2, bool), np.array([False, True]))
    assert ring.pos == 2 and ring.returns_to_go[:, 0].tolist() == [2 + 0.5 * 4, 4, 1]
    batch = MixedSampler(buf, ReplayBuffer(1, 3, 2), 1.0, returns=True).sample(64)
    assert batch.n_offline == 64 and set(batch.return_to_go.tolist()) <= set(buf.returns_to_go[:, 0].tolist())
    assert MixedSampler(buf, ReplayBuffer(1, 3, 2), 1.0).sample(8).return_to_go is None  # only when asked


def test_online_returns_appear_when_each_envs_episode_ends_and_survive_a_save(tmp_path):
    online = ReplayBuffer(12, 3, 2, num_envs=2, gamma=0.5)
    zeros = np.zeros((2, 3))
    for t, (r, done) in enumerate([((1, 10), (False, False)), ((2, 20), (True, False)), ((4, 40), (False, True))]):
        online.add_batch(zeros, np.zeros((2, 2)), np.array(r, np.float32), zeros, np.zeros(2, bool), np.array(done))
        if t == 0:
            assert np.isnan(online.returns_to_go[:1]).all()  # both episodes still running: no return yet
    g = online.returns_to_go
    assert g[:2, 0].tolist() == [1 + 0.5 * 2, 2] and np.isnan(g[2, 0])  # env 0: ended at t=1, a new one runs
    assert g[:3, 1].tolist() == [10 + 0.5 * 20 + 0.25 * 40, 20 + 0.5 * 40, 40]  # env 1: ended at t=2
    loaded = ReplayBuffer.load(online.save(tmp_path / "b.npz"))
    assert np.array_equal(loaded.returns_to_go, g, equal_nan=True)
    assert np.array_equal(loaded.episode_start, online.episode_start)
    online.sample(4)  # plain sampling is unchanged
    mixed = MixedSampler(stream([1, 1], ends=[1], obs_dim=3), online, 0.5, returns=True).sample(8)
    assert mixed.n_offline == 4 and mixed.return_to_go.shape == (8,)


def test_conservative_gap_is_the_importance_sampled_logsumexp():
    q_data = torch.tensor([[1.0, -2.0]])
    q_samples = torch.tensor([[[0.0, 1.0, 3.0], [2.0, 2.0, 2.0]]])
    log_density = torch.tensor([[0.0, math.log(2.0), -1.0], [0.5, 0.5, 0.5]])
    expected = [math.log((math.exp(0.0) + math.exp(1.0) / 2 + math.exp(4.0)) / 3) - 1.0, (2.0 - 0.5) + 2.0]
    assert conservative_gap(q_data, q_samples, log_density)[0].tolist() == pytest.approx(expected)
    x, mean = torch.tensor([[0.3, -0.1]]), torch.tensor([[0.1, 0.1]])
    by_hand = sum(-0.5 * ((a - m) / 0.2) ** 2 - math.log(0.2 * math.sqrt(2 * math.pi)) for a, m in ((0.3, 0.1), (-0.1, 0.1)))
    assert gaussian_log_density(x, mean, 0.2).item() == pytest.approx(by_hand)


def penalty_with(agent: CalQLAgent, batch: Batch) -> float:
    """The conservative term on ``batch`` from a copy of ``agent`` (the same sampled actions every call)."""
    twin = copy.deepcopy(agent)
    obs, _, _, next_obs, _ = twin.tensors(batch)
    with torch.no_grad():
        return float(twin.critic_penalty(obs, next_obs, twin.critic(obs, torch.as_tensor(batch.action)), batch, {}))


def test_the_bound_raises_only_policy_samples_of_rows_with_a_return():
    rng = np.random.default_rng(0)
    b = 32
    batch = Batch(obs=rng.normal(size=(b, 5)).astype(np.float32), action=rng.uniform(-1, 1, (b, 2)).astype(np.float32),
                  reward=np.zeros(b, np.float32), next_obs=rng.normal(size=(b, 5)).astype(np.float32),
                  discount=np.full(b, 0.9, np.float32), n_offline=16)
    agent = CalQLAgent(5, 2, AgentConfig(hidden=(16, 16), cql_alpha=1.0))
    plain = penalty_with(agent, batch)  # no returns: CQL
    low = penalty_with(agent, Batch(**{**batch.__dict__, "return_to_go": np.full(b, -1e3, np.float32)}))
    assert low == pytest.approx(plain)  # a bound below every Q changes nothing
    high = penalty_with(agent, Batch(**{**batch.__dict__, "return_to_go": np.full(b, 50.0, np.float32)}))
    # the policy samples (2N of 3N) now count 50: logsumexp ≈ 50 + log(2N/3N) − their density
    assert high > plain + 20
    unbounded = CalQLAgent(5, 2, AgentConfig(hidden=(16, 16), cql_alpha=1.0, calql_bound=False))
    assert penalty_with(unbounded, Batch(**{**batch.__dict__, "return_to_go": np.full(b, 50.0, np.float32)})) == \
        pytest.approx(penalty_with(unbounded, batch))  # calql_bound off: plain CQL whatever the returns
    running = Batch(**{**batch.__dict__, "return_to_go": np.full(b, np.nan, np.float32)})
    assert penalty_with(agent, running) == pytest.approx(plain)  # rows whose episode still runs have no bound
    half = np.where(np.arange(b) < 16, 50.0, np.nan).astype(np.float32)
    assert plain < penalty_with(agent, Batch(**{**batch.__dict__, "return_to_go": half})) < high


def test_the_conservative_term_pushes_unseen_actions_below_the_recorded_ones():
    # One state, one recorded action (0.5, 0.5), reward 1 per step for ever (γ 0.5: Q = 2 for every action, as far
    # as the TD term knows). With the conservative term the critic ranks the recorded action above the rest.
    k = 64
    buf = ReplayBuffer(k, 3, 2, gamma=0.5)
    buf.extend(np.ones((k, 3)), np.full((k, 2), 0.5), np.ones(k, np.float32), np.ones((k, 3)), np.zeros(k, bool),
               np.arange(k) == k - 1)
    agent = CalQLAgent(3, 2, AgentConfig(hidden=(32, 32), cql_alpha=1.0, critic_lr=1e-3, actor_lr=1e-4))
    sampler = MixedSampler(buf, ReplayBuffer(1, 3, 2), 1.0, returns=True)
    for _ in range(400):
        agent.update(sampler.sample(64))
    with torch.no_grad():
        s = torch.ones(3, 3)
        q = agent.critic(s, torch.tensor([[0.5, 0.5], [-0.8, 0.7], [0.9, -0.9]]))[0]
    assert q[0] > q[1] + 0.2 and q[0] > q[2] + 0.2


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from tests.factory import make_dataset

    return make_dataset(tmp_path_factory.mktemp("calql") / "ds")


def test_an_offline_calql_run_logs_its_gap_and_eval_takes_it(dataset, tmp_path):
    out = tmp_path / "calql"
    code = main(["train", "--dataset", str(dataset), "--out", str(out), "--algo", "calql", "--offline-only",
                 "--steps", "20", "--eval-every", "10", "--eval-episodes", "1", "--hidden", "8", "8",
                 "--batch-size", "16", "--cql-alpha", "2", "--no-progress"])
    assert code == 0
    saved = json.loads((out / "config.json").read_text())
    assert (saved["algo"], saved["agent"]["cql_alpha"]) == ("calql", 2.0)
    assert isinstance(best_policy(out).agent, CalQLAgent)
    with open(out / "metrics.csv") as f:
        header, *rows = f.read().splitlines()
    gap = header.split(",").index("cql_gap")
    assert all(row.split(",")[gap] != "" for row in rows)
    assert main(["eval", "--policy", str(out), "--dataset", str(dataset), "--episodes", "1", "--episode-steps", "10"]) == 0


@pytest.mark.slow
def test_a_killed_calql_run_resumes_to_the_same_weights_and_finetunes(dataset, tmp_path):
    full = tmp_path / "full"
    train(offline_config(dataset, full, algo="calql"), progress=False)
    out = tmp_path / "killed"
    killed_then_resumed(offline_config(dataset, out, algo="calql"), "step", 50)
    assert same_weights(actor_weights(out), actor_weights(full))
    tuned = tmp_path / "finetuned"
    result = train(small_config(dataset, tuned, algo="calql", finetune=True, init=str(full), steps=80), progress=False)
    assert result.env_steps == 80 and isinstance(best_policy(tuned).agent, CalQLAgent)
