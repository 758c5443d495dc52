"""Offline RL (issue 16 item 3): TD3+BC's and IQL's losses are the papers' formulas; ``--offline-only`` learns from the
recording without a training env step, writes best/ that eval takes and resumes bit-exactly; ``--finetune`` continues
such a run online."""

from __future__ import annotations

import copy
import dataclasses
import json
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from flightrl.agents.buffers import Batch
from flightrl.agents.config import ALGOS, AgentConfig
from flightrl.agents.ddpg import DDPGAgent
from flightrl.agents.iql import IQLAgent, awr_weights, expectile_loss
from flightrl.agents.registry import AGENTS, agent_from_state
from flightrl.agents.td3bc import TD3BCAgent, td3bc_actor_loss
from flightrl.cli import main
from flightrl.errors import CheckpointError, ConfigError
from flightrl.train.config import TrainConfig
from flightrl.train.train import train
from tests.test_train import actor_weights, best_policy, read_metrics, same_weights, small_config

TINY = AgentConfig(hidden=(16, 16), seed=4)


@pytest.fixture(autouse=True)
def one_thread():
    """Small networks run fastest on one thread (and the test machine is shared)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def hand_batch(b: int = 8, obs_dim: int = 3, seed: int = 0, n_offline: int | None = None) -> Batch:
    rng = np.random.default_rng(seed)
    discount = np.where(rng.random(b) < 0.25, 0.0, 0.9).astype(np.float32)  # some terminations
    return Batch(obs=rng.normal(size=(b, obs_dim)).astype(np.float32),
                 action=rng.uniform(-1, 1, size=(b, 2)).astype(np.float32),
                 reward=rng.normal(size=b).astype(np.float32),
                 next_obs=rng.normal(size=(b, obs_dim)).astype(np.float32), discount=discount,
                 n_offline=b if n_offline is None else n_offline)


def test_every_algo_has_an_agent_and_its_state_names_it():
    assert tuple(AGENTS) == ALGOS
    for kind, cls in AGENTS.items():
        state = cls(3, 2, TINY).state_dict()
        assert state["kind"] == kind and type(agent_from_state(state)) is cls
    legacy = DDPGAgent(3, 2, TINY).state_dict()
    del legacy["kind"]  # a policy saved before the offline algorithms
    assert type(agent_from_state(legacy)) is DDPGAgent


# ---- TD3+BC ----------------------------------------------------------------------------------------------------


def test_td3bc_actor_loss_by_hand():
    q_pi = torch.tensor([1.0, -3.0])  # mean |Q| = 2, so λ = 2.5 / 2
    pi = torch.tensor([[0.5, 0.0], [0.0, 0.0]])
    recorded = torch.tensor([[0.0, 1.0], [1.0, 1.0]])
    loss, rl, bc = td3bc_actor_loss(q_pi, pi, recorded, 2, alpha=2.5)
    assert rl.item() == pytest.approx(-1.25 * (-1.0))  # −λ · mean Q
    assert bc.item() == pytest.approx((0.25 + 1 + 1 + 1) / 4)  # the mean squared error over rows and components
    assert loss.item() == pytest.approx(1.25 + 3.25 / 4)
    # online rows (after the first k) add nothing to the cloning term: it fades with the recorded share
    _, _, first_only = td3bc_actor_loss(q_pi, pi, recorded, 1, alpha=2.5)
    assert first_only.item() == pytest.approx(1.25 / 4)


def test_td3bc_agent_uses_the_formula_on_its_own_networks():
    agent, batch = TD3BCAgent(3, 2, TINY), hand_batch()
    obs, action = torch.from_numpy(batch.obs), torch.from_numpy(batch.action)
    pi = agent.actor(obs)
    q_pi = agent.critic(obs, pi, heads=1)[0]
    expected = -2.5 / q_pi.abs().mean() * q_pi.mean() + F.mse_loss(pi, action)  # the paper's code
    got = agent.actor_objective(obs, action, pi, len(batch), {})
    assert got.item() == pytest.approx(expected.item(), rel=1e-6)


@pytest.mark.slow
def test_td3bc_with_the_rl_term_off_clones_the_recorded_actions():
    agent = TD3BCAgent(3, 2, dataclasses.replace(TINY, td3bc_alpha=0.0, actor_lr=3e-3, policy_delay=1))
    batch = hand_batch(16)
    start = np.abs(agent.act(batch.obs) - batch.action).mean()
    for _ in range(600):
        agent.update(batch)
    error = np.abs(agent.act(batch.obs) - batch.action).mean()
    assert error < 0.05 < start / 5


# ---- IQL -------------------------------------------------------------------------------------------------------


def test_expectile_and_advantage_weights_by_hand():
    u = torch.tensor([1.0, -2.0])
    assert expectile_loss(u, 0.7).item() == pytest.approx((0.7 * 1 + 0.3 * 4) / 2)
    assert expectile_loss(u, 0.5).item() == pytest.approx(0.5 * (1 + 4) / 2)  # τ = 0.5: half the squared error
    weights = awr_weights(torch.tensor([0.0, 0.5, 10.0]), beta=3.0, max_weight=100.0)
    assert weights.tolist() == pytest.approx([1.0, np.exp(1.5), 100.0])


def test_an_iql_update_is_the_papers_four_steps():
    agent, batch = IQLAgent(3, 2, TINY), hand_batch()
    cfg = agent.config
    before = {name: copy.deepcopy(getattr(agent, name)) for name in ("actor", "critic", "critic_target", "value")}
    obs, action, reward, next_obs, discount = (torch.from_numpy(getattr(batch, k)) for k in Batch.ARRAYS)
    metrics = agent.update(batch)
    with torch.no_grad():
        q_bar = before["critic_target"](obs, action).amin(dim=0)
        u = q_bar - before["value"](obs)
        value_loss = (torch.where(u < 0, 1 - cfg.iql_expectile, cfg.iql_expectile) * u**2).mean()
        # the actor and critic see V after its step (the authors' order)
        w = torch.exp(cfg.iql_beta * (q_bar - agent.value(obs))).clamp(max=cfg.iql_max_weight)
        actor_loss = (w * ((before["actor"](obs) - action) ** 2).sum(-1)).mean()
        target = reward + discount * agent.value(next_obs)
        critic_loss = ((before["critic"](obs, action) - target) ** 2).mean(dim=1).sum()
    for name, value in (("value_loss", value_loss), ("actor_loss", actor_loss), ("critic_loss", critic_loss)):
        assert metrics[name].item() == pytest.approx(value.item(), rel=1e-5), name
    # the target critic moved τ of the way to the new critic; the actor changed; IQL has no actor target
    for old, new, online in zip(before["critic_target"].parameters(), agent.critic_target.parameters(),
                                agent.critic.parameters(), strict=True):
        assert torch.allclose(new, old + cfg.tau * (online - old), atol=1e-7)
    assert not same_weights(agent.actor.state_dict(), before["actor"].state_dict())
    assert not hasattr(agent, "actor_target") and agent.counters.updates == 1


def test_init_across_algorithms():
    iql = IQLAgent(3, 2, TINY)
    iql.update(hand_batch())
    td3 = DDPGAgent(3, 2, dataclasses.replace(TINY, seed=9))
    td3.init_from(iql)  # offline IQL continued by TD3: its actor target starts as the IQL actor
    assert same_weights(td3.actor_target.state_dict(), iql.actor.state_dict())
    assert same_weights(td3.critic_target.state_dict(), iql.critic_target.state_dict())
    with pytest.raises(CheckpointError, match="no value network"):
        IQLAgent(3, 2, TINY).init_from(td3)
    with pytest.raises(CheckpointError, match="algorithm td3bc saved, ddpg here"):
        DDPGAgent(3, 2, TINY).load_state_dict(TD3BCAgent(3, 2, TINY).state_dict())


def test_the_critics_layernorm_is_the_algorithms_own_unless_asked():
    # auto: TD3+BC's critic has none (it matched d3rlpy's from expert recordings without), every other keeps it
    for kind, cls in AGENTS.items():
        auto, forced = cls(3, 2, TINY), cls(3, 2, dataclasses.replace(TINY, critic_layernorm=kind == "td3bc"))
        assert auto.config.critic_layernorm is (kind != "td3bc"), kind
        assert forced.config.critic_layernorm is (kind == "td3bc")
        # the saved state holds the answer, and the critic is built as it says
        assert auto.state_dict()["config"]["critic_layernorm"] is (kind != "td3bc")
        assert (auto.critic.norms is None) is (kind == "td3bc") and (forced.critic.norms is None) is (kind != "td3bc")
    # cloning (TD3+BC at α 0) keeps it: its actor never reads the critic, which is there to be finetuned from
    assert TD3BCAgent(3, 2, dataclasses.replace(TINY, td3bc_alpha=0.0)).critic.norms is not None


# ---- offline-only and finetune runs ------------------------------------------------------------------------------


def offline_config(dataset, out, algo="iql", **changes) -> TrainConfig:
    """60 updates on the recording, validated every 20 and checkpointed every 40."""
    return small_config(dataset, out, algo=algo, offline_only=True, steps=60, eval_every=20, checkpoint_every=40,
                        **changes)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from tests.factory import make_dataset

    return make_dataset(tmp_path_factory.mktemp("offline") / "ds")


@pytest.fixture(scope="module")
def offline_run(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("offline_runs") / "iql"
    return out, train(offline_config(dataset, out), progress=False)


@pytest.mark.slow
def test_an_offline_run_takes_no_env_step_outside_validation(dataset, tmp_path, monkeypatch):
    from flightrl.env.vector_env import GimbalTrackVectorEnv
    from flightrl.train.loop import TrainingRun

    steps = {"training": 0, "validation": 0}
    phase = ["training"]
    env_step, validate = GimbalTrackVectorEnv.step, TrainingRun.validate

    def counted_step(self, action):
        steps[phase[0]] += 1
        return env_step(self, action)

    def counted_validate(self):
        phase[0] = "validation"
        try:
            return validate(self)
        finally:
            phase[0] = "training"

    monkeypatch.setattr(GimbalTrackVectorEnv, "step", counted_step)
    monkeypatch.setattr(TrainingRun, "validate", counted_validate)
    result = train(offline_config(dataset, tmp_path / "count", algo="td3bc"), progress=False)
    assert steps["training"] == 0 and steps["validation"] > 0
    assert result.env_steps == 0 and result.updates == 60


def test_an_offline_run_writes_best_that_eval_accepts(dataset, offline_run, capsys):
    out, result = offline_run
    rows = read_metrics(out)
    assert {r["env_step"] for r in rows} == {"0"} and int(rows[-1]["updates"]) == 60
    assert [r["eval_total_error_m"] != "" for r in rows if int(r["updates"]) % 20 == 0] == [True] * 3
    assert all(r["value_loss"] != "" for r in rows)  # IQL's own loss is logged
    best = best_policy(out)
    assert isinstance(best.agent, IQLAgent) and best.meta["env_step"] == 0 and best.meta["updates"] in (20, 40, 60)
    assert (out / "checkpoints" / "latest").read_text().strip() == "step-60"  # named by updates
    assert result.best_eval["folder"] == str(out / "best")
    code = main(["eval", "--policy", str(out), "--dataset", str(dataset), "--episodes", "2", "--episode-steps", "20",
                 "--json", str(out / "eval.json")])
    assert code == 0
    evaluated = json.loads((out / "eval.json").read_text())
    assert evaluated[0]["checkpoint"] == "best" and math.isfinite(evaluated[0]["total_error_m"])
    assert evaluated[0]["controller"] == "iql:iql"  # named by its algorithm
    # ... and export takes it: the numpy actor acts as the IQL actor does
    from flightrl.train.export import NumpyPolicy, export_numpy

    obs = np.random.default_rng(0).normal(size=(5, best.agent.obs_dim)).astype(np.float32)
    exported = NumpyPolicy.load(export_numpy(out, out / "actor.npz"))
    assert np.allclose(exported.act(obs), best.agent.act(obs), atol=1e-5)


@pytest.mark.slow
def test_cli_offline_flags_reach_the_config(dataset, tmp_path):
    out = tmp_path / "cli"
    code = main(["train", "--dataset", str(dataset), "--out", str(out), "--algo", "td3bc", "--offline-only",
                 "--steps", "10", "--eval-every", "5", "--eval-episodes", "1", "--hidden", "8", "8", "--batch-size", "16",
                 "--td3bc-alpha", "1.5", "--no-progress"])
    assert code == 0
    saved = TrainConfig.from_dict(json.loads((out / "config.json").read_text()))
    assert (saved.algo, saved.offline_only, saved.agent.td3bc_alpha) == ("td3bc", True, 1.5)
    assert isinstance(best_policy(out).agent, TD3BCAgent)


def test_finetune_needs_an_offline_run_and_excludes_offline_only(dataset, tmp_path):
    with pytest.raises(ConfigError, match="--init OFFLINE_RUN"):
        train(small_config(dataset, tmp_path / "a", algo="iql", finetune=True), progress=False)
    with pytest.raises(ConfigError, match="exclude each other"):
        train(offline_config(dataset, tmp_path / "b", finetune=True, init="X"), progress=False)


@pytest.mark.slow
def test_finetune_continues_the_offline_run_online(dataset, offline_run, tmp_path, monkeypatch):
    source, _ = offline_run
    monkeypatch.setattr(DDPGAgent, "random_action", lambda *a: pytest.fail("WSRL: the warm-up acts with the policy"))
    offline_best = best_policy(source).agent
    seen = {}

    def first_step(state):
        if "value" not in seen:  # before any update (learning starts late): the offline networks, all of them
            seen["value"] = copy.deepcopy(state["agent"].value.state_dict())
            seen["actor"] = copy.deepcopy(state["agent"].actor.state_dict())

    out = tmp_path / "finetune"
    result = train(small_config(dataset, out, algo="iql", finetune=True, init=str(source), steps=80, learning_starts=60,
                                offline_ratio=0.5), progress=False, callback=first_step)
    assert same_weights(seen["value"], offline_best.value.state_dict())
    assert same_weights(seen["actor"], offline_best.actor.state_dict())
    assert result.env_steps == 80 and result.updates > 0  # it stepped the env and learned online
    assert not same_weights(actor_weights(out), offline_best.actor.state_dict())


@pytest.mark.slow
def test_a_finetune_keeps_the_offline_runs_critic_layers_and_resume_keeps_its_own(dataset, tmp_path):
    source = tmp_path / "td3bc"
    train(offline_config(dataset, source, algo="td3bc"), progress=False)
    assert TrainConfig.from_dict(json.loads((source / "config.json").read_text())).agent.critic_layernorm is False
    # DDPG's own default is a LayerNorm, but the networks it continues have none: it takes the offline run's
    out = tmp_path / "finetune"
    train(small_config(dataset, out, algo="ddpg", finetune=True, init=str(source), steps=80, learning_starts=60),
          progress=False)
    assert TrainConfig.from_dict(json.loads((out / "config.json").read_text())).agent.critic_layernorm is False
    assert best_policy(out).agent.critic.norms is None
    # asked for, a LayerNorm is kept whatever the algorithm; and --resume with auto takes the run's own (a TD3+BC
    # run made before auto, with the LayerNorm then every critic's, resumes as it was made)
    older = tmp_path / "older"
    train(offline_config(dataset, older, algo="td3bc", agent=AgentConfig(hidden=(16, 16), critic_layernorm=True)),
          progress=False)
    assert best_policy(older).agent.critic.norms is not None
    result = train(dataclasses.replace(offline_config(dataset, older, algo="td3bc"), steps=80), resume=True,
                   progress=False)
    assert result.updates == 80 and best_policy(older).agent.critic.norms is not None


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["iql", "td3bc"])
def test_resume_of_a_killed_offline_run_ends_with_the_same_weights(dataset, tmp_path, algo):
    full = tmp_path / "full"
    train(offline_config(dataset, full, algo=algo), progress=False)

    class Killed(Exception):
        pass

    def kill_at_50(state):  # between the checkpoints at updates 40 and 60
        if state["step"] >= 50:
            raise Killed

    out = tmp_path / "killed"
    with pytest.raises(Killed):
        train(offline_config(dataset, out, algo=algo), progress=False, callback=kill_at_50)
    assert (out / "checkpoints" / "latest").read_text().strip() == "step-40"
    train(offline_config(dataset, out, algo=algo), resume=True, progress=False)
    from flightrl.train.checkpoint import load_checkpoint

    resumed, uninterrupted = (load_checkpoint(d, restore_torch_rng=False).agent.state_dict() for d in (out, full))
    for name in type(best_policy(full).agent).NETWORKS:
        assert same_weights(resumed[name], uninterrupted[name]), name
    assert best_policy(out).meta == best_policy(full).meta
    steps = [int(r["updates"]) for r in read_metrics(out)]
    assert steps == sorted(set(steps))  # the rows of the updates run twice appear once


@pytest.mark.slow
def test_a_run_saved_before_the_offline_settings_resumes(dataset, tmp_path):
    out = tmp_path / "older"
    train(small_config(dataset, out, steps=40), progress=False)
    saved = json.loads((out / "config.json").read_text())
    for key in ("algo", "offline_only", "finetune"):
        del saved[key]
    for key in ("td3bc_alpha", "iql_expectile", "iql_beta", "iql_max_weight"):
        del saved["agent"][key]
    (out / "config.json").write_text(json.dumps(saved))
    result = train(small_config(dataset, out, steps=80), resume=True, progress=False)
    assert result.env_steps == 80
