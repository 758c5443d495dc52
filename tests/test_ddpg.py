"""DDPG agent: it learns a 1-D pointing task, refuses broken batches, and its parts do their job."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace

import numpy as np
import pytest
import torch

from flightrl.agents.buffers import Batch, ReplayBuffer
from flightrl.agents.config import AgentConfig, cleanrl_ddpg
from flightrl.agents.ddpg import (
    DDPGAgent,
    NonFiniteBatchError,
    OrnsteinUhlenbeckNoise,
    q_filtered_bc,
)
from flightrl.agents.networks import Critic, EnsembleLayerNorm
from flightrl.errors import CheckpointError, ConfigError


class PointingTask:
    """N copies of the smallest tracking problem: obs = target offset x, the action moves the aim
    by 0.5·a, reward = −|x| after the move. Optimal: cancel the offset (a = −2x, clipped)."""

    def __init__(self, num_envs: int, seed: int, horizon: int = 10):
        self.num_envs, self.horizon = num_envs, horizon
        self.rng = np.random.default_rng(seed)
        self.x = self.rng.uniform(-1, 1, num_envs)
        self.t = np.zeros(num_envs, int)

    def obs(self) -> np.ndarray:
        return self.x[:, None].astype(np.float32)

    def step(self, action: np.ndarray):
        """(next_obs, reward, terminated, truncated); envs past the horizon restart."""
        self.x = np.clip(self.x + 0.5 * action[:, 0], -2, 2)
        self.t += 1
        next_obs, reward = self.obs(), -np.abs(self.x)
        truncated = self.t >= self.horizon
        self.x = np.where(truncated, self.rng.uniform(-1, 1, self.num_envs), self.x)
        self.t = np.where(truncated, 0, self.t)
        return next_obs, reward, np.zeros(self.num_envs, bool), truncated

    def state(self) -> dict:
        return {"x": self.x.tolist(), "t": self.t.tolist(), "rng": self.rng.bit_generator.state}

    def load(self, state: dict) -> None:
        self.x, self.t = np.array(state["x"]), np.array(state["t"])
        self.rng.bit_generator.state = state["rng"]


@dataclass(frozen=True)
class Loop:
    """What `train_steps` reads: the loop's share of a `TrainConfig` (defaults: CleanRL's, one update per step)."""

    learning_starts: int
    batch_size: int
    gamma: float = 0.99
    n_step: int = 1
    utd_ratio: int = 1


POINTING_CONFIG = cleanrl_ddpg(hidden=(64, 64), policy_delay=1, actor_lr=1e-3, critic_lr=1e-3, noise_sigma=0.2, seed=0)
POINTING_LOOP = Loop(learning_starts=256, batch_size=128, gamma=0.9, utd_ratio=4)


def train_steps(agent: DDPGAgent, env: PointingTask, buffer: ReplayBuffer, start: int, stop: int, cfg: Loop) -> None:
    """The training loop of `flightrl.agents.ddpg`'s docstring, on the pointing task."""
    for step in range(start, stop):
        obs = env.obs()
        warming = step * env.num_envs < cfg.learning_starts
        action = agent.random_action(env.num_envs) if warming else agent.act(obs, explore=True)
        next_obs, reward, terminated, truncated = env.step(action)
        buffer.add_batch(obs, action, reward, next_obs, terminated, truncated)
        agent.reset_noise(terminated | truncated)
        if not warming:
            for _ in range(cfg.utd_ratio):
                agent.update(buffer.sample(cfg.batch_size))


def mean_offset(agent: DDPGAgent, steps: int = 5) -> float:
    """Mean |offset| over `steps` greedy moves from 101 evenly spread starts."""
    x = np.linspace(-1, 1, 101)
    total = 0.0
    for _ in range(steps):
        x = np.clip(x + 0.5 * agent.act(x[:, None].astype(np.float32))[:, 0], -2, 2)
        total += np.abs(x).mean()
    return total / steps


@pytest.fixture
def one_thread():
    """Small networks run fastest on one thread (and the test machine is shared)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.slow
def test_ddpg_learns_the_pointing_task_to_near_optimal(one_thread):
    agent = DDPGAgent(1, 1, POINTING_CONFIG)
    env = PointingTask(8, seed=0)
    buffer = ReplayBuffer(20_000, 1, 1, num_envs=8, n_step=POINTING_LOOP.n_step, gamma=POINTING_LOOP.gamma)
    before = mean_offset(agent)
    train_steps(agent, env, buffer, 0, 300, POINTING_LOOP)  # ~1100 updates
    # Optimal: first move leaves max(0, |x|-0.5) (mean 0.125 over the starts), then 0: 0.025 per step.
    # Doing nothing scores 0.5.
    after = mean_offset(agent)
    assert after < 0.04, (before, after)
    assert agent.counters.updates == agent.counters.actor_updates > 1000


def small_batch(rng, n=32, obs_dim=3, act_dim=2) -> Batch:
    return Batch(obs=rng.normal(size=(n, obs_dim)).astype(np.float32),
                 action=rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
                 reward=rng.normal(size=n).astype(np.float32),
                 next_obs=rng.normal(size=(n, obs_dim)).astype(np.float32),
                 discount=np.full(n, 0.99, np.float32))


def parameters(agent: DDPGAgent) -> list[torch.Tensor]:
    return [p.detach().clone() for p in agent._online_params + agent._target_params]


@pytest.mark.parametrize(("field", "value", "expected"), [("reward", np.nan, "reward: 3 NaN"),
                                                          ("obs", np.inf, "obs: 0 NaN, 3 Inf"),
                                                          ("action", -np.inf, "action: 0 NaN, 3 Inf")])
def test_non_finite_batch_is_refused_before_any_optimizer_step(field, value, expected):
    agent = DDPGAgent(3, 2, cleanrl_ddpg(hidden=(16, 16), policy_delay=1))
    rng = np.random.default_rng(0)
    agent.update(small_batch(rng))
    before, steps_before = parameters(agent), agent.critic_optimizer.state_dict()["state"][0]["step"].clone()
    batch = small_batch(rng)
    getattr(batch, field).reshape(-1)[[0, 5, 7]] = value
    with pytest.raises(NonFiniteBatchError, match=expected):
        agent.update(batch)
    for a, b in zip(before, parameters(agent), strict=True):
        assert torch.equal(a, b)
    assert agent.critic_optimizer.state_dict()["state"][0]["step"] == steps_before
    assert agent.counters.updates == 1


def test_act_is_batched_bounded_and_deterministic_without_exploration():
    agent = DDPGAgent(3, 2, cleanrl_ddpg(hidden=(16, 16), noise_sigma=5.0), action_low=-2.0, action_high=2.0)
    obs = np.random.default_rng(0).normal(size=(10, 3)).astype(np.float32)
    greedy = agent.act(obs)
    assert greedy.shape == (10, 2) and greedy.dtype == np.float32
    np.testing.assert_array_equal(agent.act(obs), greedy)
    np.testing.assert_allclose(agent.act(obs[0]), greedy[0], atol=1e-6)  # one row: other matmul rounding
    noisy = agent.act(obs, explore=True)
    assert np.all(np.abs(noisy) <= 2.0) and not np.allclose(noisy, greedy)
    assert np.abs(noisy).max() == 2.0  # σ = 5 action scales: some actions hit the bounds and are clipped


def test_soft_update_moves_targets_tau_of_the_way():
    agent = DDPGAgent(3, 2, cleanrl_ddpg(hidden=(16, 16), tau=0.25))
    with torch.no_grad():
        for p in agent._online_params:
            p.add_(1.0)
    before = [t.clone() for t in agent._target_params]
    agent.soft_update_targets()
    for old, new, online in zip(before, agent._target_params, agent._online_params, strict=True):
        torch.testing.assert_close(new, old + 0.25 * (online - old))


def test_td3_twin_critics_layernorm_and_smoothing_update():
    cfg = cleanrl_ddpg(hidden=(32, 32), twin_critics=True, critic_layernorm=True, policy_noise=0.2, policy_delay=2)
    agent = DDPGAgent(3, 2, cfg)
    rng = np.random.default_rng(1)
    q = agent.critic(torch.zeros(5, 3), torch.zeros(5, 2))
    assert q.shape == (2, 5) and not torch.equal(q[0], q[1])  # two independent heads
    torch.testing.assert_close(agent.critic(torch.zeros(5, 3), torch.zeros(5, 2), heads=1), q[:1])
    actor_before = [p.detach().clone() for p in agent.actor.parameters()]
    first = agent.update(small_batch(rng))
    assert "actor_loss" not in first  # delayed: the actor waits for the second critic update
    assert all(torch.equal(a, b) for a, b in zip(actor_before, agent.actor.parameters(), strict=True))
    second = agent.update(small_batch(rng))
    assert torch.isfinite(second["actor_loss"]) and agent.counters.actor_updates == 1
    assert not all(torch.equal(a, b) for a, b in zip(actor_before, agent.actor.parameters(), strict=True))


@pytest.mark.slow
def test_behaviour_cloning_warm_start_imitates_the_offline_actions():
    agent = DDPGAgent(1, 1, cleanrl_ddpg(hidden=(32, 32), bc_warmstart_steps=400, actor_lr=3e-3, policy_delay=4))
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (2000, 1)).astype(np.float32)
    pilot = np.clip(-2 * obs, -1, 1)  # the pilot's (optimal) answer on the pointing task
    offline = ReplayBuffer(2000, 1, 1)
    offline.extend(obs, pilot, -np.abs(obs[:, 0]), obs, np.zeros(2000, bool), np.ones(2000, bool))
    while agent.in_warmstart:
        metrics = agent.update(offline.sample(128))
        assert "bc_loss" in metrics  # every warm-start update trains the actor, whatever policy_delay
    assert agent.counters.actor_updates == 400
    test = np.linspace(-0.9, 0.9, 19, dtype=np.float32)[:, None]
    np.testing.assert_allclose(agent.act(test), np.clip(-2 * test, -1, 1), atol=0.1)
    assert "bc_loss" not in agent.update(offline.sample(128))  # warm start over: plain DDPG


def test_critic_only_updates_hold_the_actor_and_move_the_critics_target():
    agent = DDPGAgent(3, 2, AgentConfig(hidden=(16, 16), critic_only_updates=6, policy_delay=2))
    rng = np.random.default_rng(0)
    actor, actor_target = ([p.detach().clone() for p in net.parameters()] for net in (agent.actor, agent.actor_target))
    critic_target = [p.detach().clone() for p in agent.critic_target.parameters()]
    for _ in range(6):
        assert "actor_loss" not in agent.update(small_batch(rng))
    assert all(torch.equal(a, b) for a, b in zip(actor, agent.actor.parameters(), strict=True))
    assert all(torch.equal(a, b) for a, b in zip(actor_target, agent.actor_target.parameters(), strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(critic_target, agent.critic_target.parameters(), strict=True))
    assert agent.counters.actor_updates == 0
    agent.update(small_batch(rng))  # update 7: odd, no actor step (policy_delay 2)
    assert "actor_loss" in agent.update(small_batch(rng))  # update 8: the actor learns from here on
    assert not all(torch.equal(a, b) for a, b in zip(actor, agent.actor.parameters(), strict=True))


def test_q_filter_keeps_only_rows_where_the_recorded_action_is_valued_higher():
    pi = torch.tensor([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]])
    recorded = torch.tensor([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    loss, kept = q_filtered_bc(pi, recorded, q_recorded=torch.tensor([2.0, 0.0, 5.0]), q_pi=torch.tensor([1.0, 1.0, 1.0]))
    # Row 0 kept (squared distance 1), row 1 dropped (the actor is valued higher), row 2 kept (distance 0).
    torch.testing.assert_close(loss, torch.tensor(1.0 / 3))
    torch.testing.assert_close(kept, torch.tensor(2.0 / 3))


def test_q_filtered_bc_pulls_the_actor_only_towards_preferred_recorded_actions():
    cfg = cleanrl_ddpg(hidden=(16, 16), policy_delay=1)
    plain, cloning = DDPGAgent(3, 2, cfg), DDPGAgent(3, 2, replace(cfg, bc_weight=100.0))
    rng = np.random.default_rng(0)
    batch = replace(small_batch(rng), n_offline=32)  # all rows recorded
    # Recorded actions equal to the actor's own: never valued higher, so nothing to imitate.
    batch.action[:] = plain.act(batch.obs)
    metrics = cloning.update(batch)
    plain.update(batch)
    assert float(metrics["bc_accepted"]) == 0.0 and float(metrics["bc_loss"]) == 0.0
    for a, b in zip(parameters(plain), parameters(cloning), strict=True):
        assert torch.equal(a, b)
    # Other recorded actions: the critic prefers some, and one step moves the actor towards those
    # (a large weight, so that imitation, not the critic, sets the step's direction).
    batch = replace(small_batch(rng), n_offline=32)
    obs, recorded = torch.from_numpy(batch.obs), torch.from_numpy(batch.action)
    with torch.no_grad():
        preferred = cloning.critic(obs, recorded, heads=1)[0] > cloning.critic(obs, cloning.actor(obs), heads=1)[0]
    assert 0 < int(preferred.sum()) < 32  # the filter has something to keep and something to drop

    def distance(agent):
        rows = preferred.numpy()
        return float(np.abs(agent.act(batch.obs)[rows] - batch.action[rows]).mean())

    before = distance(cloning)
    metrics = cloning.update(batch)
    plain.update(batch)
    assert 0.0 < float(metrics["bc_accepted"]) < 1.0  # (the filter uses the critic after its step)
    assert distance(cloning) < before and distance(cloning) < distance(plain)
    assert "bc_loss" not in cloning.update(replace(batch, n_offline=0))  # no recorded rows: plain DDPG


def test_ou_noise_is_correlated_and_resets_per_env():
    noise = OrnsteinUhlenbeckNoise(sigma=0.2, theta=0.05, act_dim=1)
    rng = np.random.default_rng(0)
    samples = np.array([noise.sample(rng, 2) for _ in range(2000)])[:, 0, 0]
    lag1 = np.corrcoef(samples[:-1], samples[1:])[0, 1]
    assert lag1 > 0.8  # white noise would give ≈ 0
    noise.reset(np.array([True, False]))
    assert noise.x[0, 0] == 0.0 and noise.x[1, 0] != 0.0


def test_config_round_trips_through_json_and_rejects_unknown_keys():
    cfg = cleanrl_ddpg(hidden=(64, 32), twin_critics=True, noise="ou")
    assert AgentConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ConfigError, match="lerning_rate"):
        AgentConfig.from_dict({"lerning_rate": 1e-3})
    with pytest.raises(ConfigError, match="noise"):
        AgentConfig(noise="pink")


# A version-1 run's "ddpg" config as `flightrl train` saved it before the split (its `default_ddpg()`):
# the agent's settings and the loop's together.
V1_DDPG_CONFIG = {
    "gamma": 0.95, "tau": 0.005, "actor_lr": 3e-4, "critic_lr": 3e-4, "batch_size": 256, "hidden": [128, 128],
    "buffer_size": 1_000_000, "learning_starts": 2_000, "noise": "gaussian", "noise_sigma": 0.05, "ou_theta": 0.15,
    "policy_noise": 0.1, "noise_clip": 0.5, "policy_delay": 2, "twin_critics": True, "critic_layernorm": True,
    "n_step": 3, "utd_ratio": 2, "offline_ratio": 0.5, "offline_ratio_decay_steps": 5_000, "bc_warmstart_steps": 0,
    "bc_weight": 1.0, "seed": 4, "device": "cpu",
}


def test_a_version_1_ddpg_config_loads_without_its_loop_keys_and_an_unknown_key_is_still_refused():
    assert AgentConfig.from_dict(json.loads(json.dumps(V1_DDPG_CONFIG))) == AgentConfig(seed=4, critic_layernorm=True)
    with pytest.raises(ConfigError, match="lerning_rate") as err:
        AgentConfig.from_dict({**V1_DDPG_CONFIG, "lerning_rate": 1e-3})
    assert "gamma" not in str(err.value)  # only the unknown key is named, not the loop's


def test_state_dict_restores_and_refuses_another_architecture():
    cfg = cleanrl_ddpg(hidden=(16, 16), noise="ou", policy_delay=1)
    agent = DDPGAgent(3, 2, cfg)
    rng = np.random.default_rng(0)
    for _ in range(3):
        agent.update(small_batch(rng))
    agent.act(np.zeros((4, 3)), explore=True)
    clone = DDPGAgent.from_state_dict(agent.state_dict())
    batch = small_batch(rng)
    obs = np.ones((4, 3), np.float32)
    np.testing.assert_array_equal(clone.act(obs, explore=True), agent.act(obs, explore=True))
    clone.update(batch), agent.update(batch)
    for a, b in zip(parameters(agent), parameters(clone), strict=True):
        assert torch.equal(a, b)
    other = DDPGAgent(4, 2, cleanrl_ddpg(hidden=(32, 16)))
    with pytest.raises(CheckpointError, match=r"obs_dim 3 saved, 4 here.*hidden \[16, 16\] saved, \[32, 16\] here"):
        other.load_state_dict(agent.state_dict())


def test_init_from_copies_networks_but_starts_learning_afresh():
    rng = np.random.default_rng(0)
    trained = DDPGAgent(3, 2, cleanrl_ddpg(hidden=(16, 16), policy_delay=1))
    for _ in range(3):
        trained.update(small_batch(rng))
    fresh = DDPGAgent(3, 2, cleanrl_ddpg(hidden=(16, 16), policy_delay=1, seed=1, actor_lr=1e-4))
    fresh.init_from(trained)
    for a, b in zip(parameters(trained), parameters(fresh), strict=True):
        assert torch.equal(a, b)
    assert fresh.counters.updates == 0 and not fresh.critic_optimizer.state
    with pytest.raises(CheckpointError, match="hidden"):
        DDPGAgent(3, 2, cleanrl_ddpg(hidden=(8, 8))).init_from(trained)


def test_ensemble_layernorm_normalises_each_member_with_its_own_gain_and_offset():
    torch.manual_seed(0)
    norm = EnsembleLayerNorm(3, 5)
    with torch.no_grad():
        norm.weight.normal_()
        norm.bias.normal_()
    x = torch.randn(3, 4, 5, requires_grad=True)
    y = norm(x)
    # The textbook formula, member by member: (x - mean) / sqrt(var + eps) * gain + offset.
    mean, var = x.mean(-1, keepdim=True), x.var(-1, unbiased=False, keepdim=True)
    expected = (x - mean) / torch.sqrt(var + 1e-5) * norm.weight + norm.bias
    torch.testing.assert_close(y, expected)
    grads = torch.autograd.grad((y * torch.arange(60.0).view(3, 4, 5)).sum(), [x, norm.weight, norm.bias])
    expected_grads = torch.autograd.grad((expected * torch.arange(60.0).view(3, 4, 5)).sum(),
                                         [x, norm.weight, norm.bias])
    for got, want in zip(grads, expected_grads, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(norm(x[:1], first=1), y[:1])  # the first member alone (TD3's Q1)


def test_critic_q1_alone_gets_the_same_values_and_actor_gradient_as_both_heads():
    critic = Critic(3, 2, (16, 16), num_q=2, layernorm=True)
    obs = torch.randn(6, 3)
    action = torch.randn(6, 2, requires_grad=True)
    both = critic(obs, action)
    (grad_both,) = torch.autograd.grad(both[0].sum(), action)
    q1 = critic(obs, action, heads=1)
    (grad_q1,) = torch.autograd.grad(q1.sum(), action)
    torch.testing.assert_close(q1, both[:1])
    torch.testing.assert_close(grad_q1, grad_both)
