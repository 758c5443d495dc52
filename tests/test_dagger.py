"""DAgger from the full-state oracle (flightrl.agents.dagger, flightrl.train.dagger): the update regresses the
actor on the labels and nothing else; the teacher's labels are the oracle's command (with a residual base, the
correction that makes the base fly it); a run stores the labels, not what it flew; the student learns to act
like the oracle from the observation alone, resumes exactly, and loads as any policy."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flightrl.agents.buffers import Batch
from flightrl.agents.config import AgentConfig
from flightrl.agents.dagger import DAggerAgent
from flightrl.agents.oracle import FullStateOracle
from flightrl.agents.pid import PIDController, PIDGains
from flightrl.env.config import make_config
from flightrl.env.vector_env import GimbalTrackVectorEnv
from flightrl.errors import ConfigError
from flightrl.train import dagger
from flightrl.train.residual import ResidualVectorEnv, combine
from flightrl.train.train import train
from tests.test_train import actor_weights, killed_then_resumed, same_weights, small_config

GAINS = PIDGains(kp=(3.0, 1.5), ki=(1.0, 0.5), kd=(0.02, 0.01), servo_tau_s=0.05)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from tests.factory import make_dataset

    return make_dataset(tmp_path_factory.mktemp("dagger") / "ds")


def batch(obs, labels) -> Batch:
    n = len(obs)
    return Batch(obs.astype(np.float32), labels.astype(np.float32), np.zeros(n, np.float32), obs.astype(np.float32),
                 np.ones(n, np.float32))


def test_the_update_regresses_the_actor_on_the_labels_alone():
    rng = np.random.default_rng(0)
    weights = rng.normal(size=(6, 2)) * 0.3
    obs = rng.uniform(-1, 1, (512, 6))
    labels = np.tanh(obs @ weights)
    agent = DAggerAgent(6, 2, AgentConfig(hidden=(32, 32), actor_lr=3e-3))
    before = float(np.mean((agent.act(obs) - labels) ** 2))
    for _ in range(300):
        loss = agent.update(batch(obs, labels))
    after = float(np.mean((agent.act(obs) - labels) ** 2))
    assert after < before / 10
    assert float(loss["bc_loss"]) == pytest.approx(after, rel=0.2)
    assert agent.counters.updates == agent.counters.actor_updates == 300
    assert "critic" not in agent.state_dict()  # no critic is trained, saved or transferred


def test_the_labels_are_the_oracles_command(env_flight):
    cfg = make_config(env_flight, episode_steps=30, wind="continuous", path="circle")
    envs = GimbalTrackVectorEnv(3, env_flight, config=cfg)
    teacher = dagger.OracleTeacher(envs)
    oracle = FullStateOracle()
    oracle.attach(envs)
    envs.reset(seed=3)
    for _ in range(20):
        labels = teacher.labels()
        np.testing.assert_array_equal(labels, oracle.act(None))
        envs.step(labels)


def test_with_a_residual_base_the_labels_make_the_base_fly_the_oracle(env_flight):
    cfg = make_config(env_flight, episode_steps=30, wind="mixed", path="circle")
    envs = ResidualVectorEnv(GimbalTrackVectorEnv(3, env_flight, config=cfg), PIDController(GAINS, cfg.dt, 3), 0.5)
    twin = ResidualVectorEnv(GimbalTrackVectorEnv(3, env_flight, config=cfg), PIDController(GAINS, cfg.dt, 3), 0.5)
    teacher = dagger.OracleTeacher(envs)
    oracle = FullStateOracle()
    oracle.attach(envs.envs)
    envs.reset(seed=5)
    twin.reset(seed=5)
    reached = 0
    for _ in range(25):
        labels = teacher.labels()
        flown = combine(envs.base_action(), labels, envs.scale)
        inside = np.abs(labels) < 1.0  # where the residual's range does not clip it, base + scale·label = oracle
        np.testing.assert_allclose(flown[inside], oracle.act(None)[inside], atol=1e-5)
        reached += int(inside.sum())
        # reading the base's command for the labels does not step the base: the run flies as one that never asked
        obs, *_ = envs.step(labels)
        obs_twin, *_ = twin.step(labels)
        np.testing.assert_array_equal(obs, obs_twin)
    assert reached > 100


def test_a_run_stores_the_teachers_labels_not_what_it_flew(dataset, tmp_path, monkeypatch):
    given = []
    labels_of = dagger.OracleTeacher.labels

    def spy(self):
        given.append(labels_of(self))
        return given[-1]

    monkeypatch.setattr(dagger.OracleTeacher, "labels", spy)
    cfg = small_config(dataset, tmp_path / "run", algo="dagger", steps=120, learning_starts=40, offline_ratio=0.5)
    train(cfg, progress=False)
    from flightrl.train.checkpoint import load_checkpoint

    ckpt = load_checkpoint(tmp_path / "run", restore_torch_rng=False)
    assert "offline" not in ckpt.buffers  # the recording's actions are another pilot's: never mixed in
    online = ckpt.buffers["online"]
    stored = online.action[: len(given)]
    np.testing.assert_array_equal(stored, np.stack(given))
    # after the warm-up the student flies, so what it flew is not what it stored
    assert not np.allclose(ckpt.agent.act(online.obs[len(given) - 1]), stored[-1], atol=1e-3)


@pytest.mark.slow
def test_the_student_learns_to_act_like_the_oracle_from_the_observation(dataset, tmp_path):
    from flightrl.dataset.load import open_flight
    from flightrl.env.policy_input import PolicyInput
    from flightrl.train.checkpoint import load_policy

    cfg = small_config(dataset, tmp_path / "run", algo="dagger", steps=3000, learning_starts=200, eval_every=3000,
                       agent=AgentConfig(hidden=(64, 64), actor_lr=1e-3))
    train(cfg, progress=False)
    flight = open_flight(dataset)
    env_config = make_config(flight, cfg.env)
    envs = GimbalTrackVectorEnv(4, flight, config=env_config)  # seeds the run never trained on
    oracle = FullStateOracle()
    oracle.attach(envs)
    inputs = PolicyInput(cfg.obs_delta)
    obs, _ = envs.reset(seed=777)
    x, wanted = [inputs.start(obs)], []
    for _ in range(60):
        wanted.append(oracle.act(None))
        obs, _, term, trunc, _ = envs.step(wanted[-1])
        x.append(inputs.advance(obs, term | trunc))
    x, wanted = np.concatenate(x[:-1]), np.concatenate(wanted)
    student = load_policy(tmp_path / "run", "latest").agent
    untrained = DAggerAgent(student.obs_dim, 2, dataclasses.replace(cfg.agent, seed=1))
    err = float(np.mean((student.act(x) - wanted) ** 2))
    assert err < 0.25 * float(np.mean((untrained.act(x) - wanted) ** 2))


def test_a_dagger_run_resumes_exactly(dataset, tmp_path):
    cfg = small_config(dataset, tmp_path / "straight", algo="dagger")
    train(cfg, progress=False)
    resumed = dataclasses.replace(cfg, out=str(tmp_path / "resumed"))
    killed_then_resumed(resumed, "env_step", 120)
    assert same_weights(actor_weights(tmp_path / "straight"), actor_weights(tmp_path / "resumed"))


def test_a_student_continues_as_ddpg_with_a_fresh_critic_and_as_a_student_again():
    from flightrl.agents.ddpg import DDPGAgent

    config = AgentConfig(hidden=(16, 16))
    student = DAggerAgent(5, 2, dataclasses.replace(config, seed=3))
    ddpg = DDPGAgent(5, 2, config)
    critic = {k: v.clone() for k, v in ddpg.critic.state_dict().items()}
    ddpg.init_from(student)  # DAgger, then RL: the student's actor, a critic of its own
    assert same_weights(ddpg.actor.state_dict(), student.actor.state_dict())
    assert same_weights(ddpg.critic.state_dict(), critic)
    again = DAggerAgent(5, 2, config)
    again.init_from(ddpg)
    assert same_weights(again.actor.state_dict(), student.actor.state_dict())


@pytest.mark.parametrize("changes", [{"offline_only": True}, {"finetune": True, "init": "some_run"}])
def test_dagger_needs_the_env_for_its_teacher(dataset, tmp_path, changes):
    with pytest.raises(ConfigError, match="dagger"):
        small_config(dataset, tmp_path / "run", algo="dagger", **changes).check()
