"""Checkpoints: a killed and resumed run ends bit-identical to an uninterrupted one; crashes and
mismatches are reported, never half-loaded. Policies (best/): written whole or not at all, read back
exactly, the latest checkpoint when a run has none, a CheckpointError when damaged."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from flightrl.agents.buffers import ReplayBuffer
from flightrl.agents.config import cleanrl_ddpg
from flightrl.agents.ddpg import DDPGAgent
from flightrl.errors import CheckpointError
from flightrl.train.checkpoint import (
    latest_checkpoint,
    load_checkpoint,
    load_policy,
    save_checkpoint,
    save_policy,
)
from tests.test_ddpg import Loop, PointingTask, train_steps

# OU noise, TD3 smoothing and twin critics: every kind of saved randomness and state is exercised.
RESUME_CONFIG = cleanrl_ddpg(hidden=(32, 32), noise="ou", policy_noise=0.2, twin_critics=True, critic_layernorm=True,
                             seed=3)
RESUME_LOOP = Loop(learning_starts=64, batch_size=32, n_step=2, utd_ratio=2)
NUM_ENVS, HALF = 4, 40


def fresh_run():
    agent = DDPGAgent(1, 1, RESUME_CONFIG)
    env = PointingTask(NUM_ENVS, seed=11)
    buffer = ReplayBuffer(1000, 1, 1, num_envs=NUM_ENVS, n_step=RESUME_LOOP.n_step, gamma=RESUME_LOOP.gamma,
                          seed=5)
    return agent, env, buffer


def everything(agent: DDPGAgent) -> list[torch.Tensor]:
    """Every parameter, target parameter and optimizer moment."""
    tensors = [p.detach() for p in agent._online_params + agent._target_params]
    for optimizer in (agent.actor_optimizer, agent.critic_optimizer):
        for state in optimizer.state_dict()["state"].values():
            tensors += [state["exp_avg"], state["exp_avg_sq"], state["step"]]
    return tensors


@pytest.mark.slow
def test_killed_and_resumed_run_ends_with_the_same_weights(tmp_path):
    agent, env, buffer = fresh_run()
    train_steps(agent, env, buffer, 0, 2 * HALF, RESUME_LOOP)

    first, env1, buffer1 = fresh_run()
    train_steps(first, env1, buffer1, 0, HALF, RESUME_LOOP)
    save_checkpoint(tmp_path, first, {"online": buffer1}, rngs={"env": env1.state()}, counters={"step": HALF},
                    config={"note": "pointing task"})
    del first, env1, buffer1  # the process dies here

    ckpt = load_checkpoint(tmp_path, obs_dim=1, act_dim=1)
    assert ckpt.step == HALF and ckpt.counters == {"step": HALF} and ckpt.config == {"note": "pointing task"}
    env2 = PointingTask(NUM_ENVS, seed=999)  # a new env whose state comes from the checkpoint
    env2.load(ckpt.rngs["env"])
    train_steps(ckpt.agent, env2, ckpt.buffers["online"], HALF, 2 * HALF, RESUME_LOOP)

    assert ckpt.agent.counters == agent.counters and agent.counters.updates > 100
    pairs = list(zip(everything(agent), everything(ckpt.agent), strict=True))
    assert len(pairs) > 30
    for uninterrupted, resumed in pairs:
        assert torch.equal(uninterrupted, resumed)


@pytest.mark.slow
def test_torch_global_rng_is_restored(tmp_path):
    torch.manual_seed(0)
    save_checkpoint(tmp_path, DDPGAgent(2, 1, cleanrl_ddpg(hidden=(8, 8))), step=1)
    expected = torch.rand(2)
    torch.rand(5)  # the run goes on, then dies
    load_checkpoint(tmp_path)
    assert torch.equal(torch.rand(2), expected)


@pytest.mark.slow
def test_caller_rngs_restore_their_sequences(tmp_path):
    agent = DDPGAgent(2, 1, cleanrl_ddpg(hidden=(8, 8)))
    numpy_rng, torch_rng = np.random.default_rng(1), torch.Generator().manual_seed(2)
    save_checkpoint(tmp_path, agent, rngs={"np": numpy_rng, "torch": torch_rng, "env": {"seed": 4}}, step=1)
    rngs = load_checkpoint(tmp_path).rngs
    np.testing.assert_array_equal(rngs["np"].normal(size=3), numpy_rng.normal(size=3))
    assert torch.equal(torch.rand(3, generator=rngs["torch"]), torch.rand(3, generator=torch_rng))
    assert rngs["env"] == {"seed": 4}


@pytest.mark.slow
def test_a_crash_while_saving_leaves_the_previous_checkpoint_latest(tmp_path):
    agent, _, buffer = fresh_run()
    buffer.add_batch(np.zeros((NUM_ENVS, 1)), np.zeros((NUM_ENVS, 1)), np.ones(NUM_ENVS), np.zeros((NUM_ENVS, 1)),
                     np.zeros(NUM_ENVS, bool), np.zeros(NUM_ENVS, bool))
    save_checkpoint(tmp_path, agent, {"online": buffer}, step=10)

    class Broken(ReplayBuffer):
        def save(self, path):  # the disk fills up halfway through a checkpoint
            raise OSError("No space left on device")

    broken = Broken(8, 1, 1)
    with pytest.raises(OSError, match="No space"):
        save_checkpoint(tmp_path, agent, {"online": broken}, step=20)
    assert latest_checkpoint(tmp_path).name == "step-10"
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["latest", "step-10"]
    assert len(load_checkpoint(tmp_path).buffers["online"]) == NUM_ENVS


def test_old_checkpoints_are_pruned_to_keep_last(tmp_path):
    agent = DDPGAgent(2, 1, cleanrl_ddpg(hidden=(8, 8)))
    for step in (1, 2, 3, 4):
        save_checkpoint(tmp_path, agent, step=step, keep_last=2)
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["latest", "step-3", "step-4"]
    assert latest_checkpoint(tmp_path).name == "step-4"


def test_checkpoint_of_another_config_is_refused_saying_what_differs(tmp_path):
    save_checkpoint(tmp_path, DDPGAgent(1, 1, cleanrl_ddpg(hidden=(8, 8))), step=1)
    with pytest.raises(CheckpointError, match=r"obs_dim 1 saved, 11 here.*act_dim 1 saved, 2 here.*hidden \[8, 8\]"):
        load_checkpoint(tmp_path, DDPGAgent(11, 2, cleanrl_ddpg(hidden=(16, 16))))
    with pytest.raises(CheckpointError, match="obs_dim 1 saved, 11 expected"):
        load_checkpoint(tmp_path, obs_dim=11)


def test_missing_run_folder_or_checkpoint_is_a_checkpoint_error(tmp_path):
    with pytest.raises(CheckpointError, match="run folder not found"):
        load_checkpoint(tmp_path / "nope")
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path)


# ---- policies: RUN_DIR/best/ ---------------------------------------------------------------------------


def two_agents():
    """Two agents of the same shape with different weights (seeds), as a run's best and latest."""
    config = cleanrl_ddpg(hidden=(8, 8))
    return DDPGAgent(3, 2, cleanrl_ddpg(hidden=(8, 8), seed=1)), DDPGAgent(3, 2, config)


def actor_equal(a: DDPGAgent, b: DDPGAgent) -> bool:
    sa, sb = a.actor.state_dict(), b.actor.state_dict()
    return all(torch.equal(sa[k], sb[k]) for k in sa)


def test_a_policy_reads_back_with_its_meta_and_best_is_preferred_to_latest(tmp_path):
    best, latest = two_agents()
    assert not actor_equal(best, latest)
    save_checkpoint(tmp_path, latest, step=200)
    meta = {"env_step": 120, "total_error_m": 12.5, "validation": {"seeds": [7, 8]}}
    save_policy(tmp_path, best, meta)
    policy = load_policy(tmp_path)  # best by default
    assert (policy.which, policy.step, policy.meta, policy.path) == ("best", 120, meta, tmp_path / "best")
    assert actor_equal(policy.agent, best)
    obs = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    np.testing.assert_array_equal(policy.agent.act(obs), best.act(obs))
    other = load_policy(tmp_path, "latest")
    assert (other.which, other.step) == ("latest", 200) and actor_equal(other.agent, latest)
    # A newer best replaces the old one whole.
    save_policy(tmp_path, latest, {**meta, "env_step": 160})
    assert load_policy(tmp_path).step == 160 and actor_equal(load_policy(tmp_path).agent, latest)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["best", "checkpoints"]


def test_a_run_without_best_gives_the_latest_checkpoint(tmp_path):
    _, latest = two_agents()
    save_checkpoint(tmp_path, latest, step=40)
    policy = load_policy(tmp_path, "best")
    assert (policy.which, policy.step, policy.meta) == ("latest", 40, {})
    assert actor_equal(policy.agent, latest)
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_policy(tmp_path / "empty")  # neither best/ nor a checkpoint


def test_a_crash_while_writing_best_leaves_the_previous_best(tmp_path):
    best, other = two_agents()
    save_policy(tmp_path, best, {"env_step": 40})
    with pytest.raises(TypeError):  # meta that cannot be written: the crash comes after the tensors
        save_policy(tmp_path, other, {"env_step": 80, "bad": object()})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["best"]
    assert load_policy(tmp_path).step == 40 and actor_equal(load_policy(tmp_path).agent, best)


def test_a_crash_between_the_renames_keeps_the_previous_best_readable(tmp_path):
    best, _ = two_agents()
    save_policy(tmp_path, best, {"env_step": 40})
    os.replace(tmp_path / "best", tmp_path / "best.old")  # save_policy's first rename, then the process died
    policy = load_policy(tmp_path)
    assert (policy.which, policy.step) == ("best", 40) and actor_equal(policy.agent, best)


@pytest.mark.parametrize("damage", ["truncated tensors", "no state", "not a policy"])
def test_a_damaged_best_is_a_checkpoint_error_naming_the_folder_and_the_fix(tmp_path, damage):
    best, latest = two_agents()
    save_checkpoint(tmp_path, latest, step=40)
    folder = save_policy(tmp_path, best, {"env_step": 20})
    if damage == "truncated tensors":
        data = (folder / "model.safetensors").read_bytes()
        (folder / "model.safetensors").write_bytes(data[: len(data) // 2])
    elif damage == "no state":
        (folder / "state.json").unlink()
    else:
        (folder / "state.json").write_text('{"agent": {}, "step": 1}')
    with pytest.raises(CheckpointError) as err:
        load_policy(tmp_path)
    assert err.value.where == str(folder) and "--checkpoint latest" in err.value.fix
    assert load_policy(tmp_path, "latest").step == 40  # the latest checkpoint is still there


def test_an_unknown_policy_choice_lists_the_choices(tmp_path):
    with pytest.raises(CheckpointError, match="unknown checkpoint 'newest'") as err:
        load_policy(tmp_path, "newest")
    assert "best, latest" in err.value.fix
