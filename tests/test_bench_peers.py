"""tools/bench_peers.py: d3rlpy learns from exactly the transitions flightrl's offline learners do, and flightrl's
variants change the fields they name.

The d3rlpy tests run only where d3rlpy is installed (the peers are optional: tools/bench_peers.py says how)."""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest

needs_d3rlpy = pytest.mark.skipif(importlib.util.find_spec("d3rlpy") is None, reason="d3rlpy is not installed")

REPO = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("bench_peers", REPO / "tools" / "bench_peers.py")
peers = importlib.util.module_from_spec(spec)
spec.loader.exec_module(peers)


@needs_d3rlpy
def test_the_mdp_dataset_holds_flightrls_transitions(tmp_path):
    from flightrl.dataset.load import open_flight
    from flightrl.env.observation import OBS_NAMES
    from flightrl.env.policy_input import policy_input_dim
    from flightrl.train.config import TrainConfig
    from flightrl.train.loop import offline_buffer
    from tests.factory import make_dataset

    flight = open_flight(make_dataset(tmp_path / "ds", episodes=(30, 20)))
    cfg = TrainConfig(dataset=str(flight.root), out="unused")
    ours = offline_buffer(flight, dataclasses.replace(cfg, n_step=1), policy_input_dim(len(OBS_NAMES), True))
    assert_same_transitions(peers.offline_dataset(flight, cfg), ours)


@needs_d3rlpy
def test_an_episode_that_ended_keeps_its_terminal_transition():
    """The recording has no terminal step (no engage or frame exit ends it); a hand-built buffer does."""
    from flightrl.agents.buffers import ReplayBuffer

    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(16, 3, 2)
    obs = rng.normal(size=(9, 3)).astype(np.float32)
    terminated, truncated = np.zeros(8, bool), np.zeros(8, bool)
    terminated[4], truncated[7] = True, True  # an episode that ended at its 5th step, then one cut short
    nxt = obs[1:].copy()
    nxt[4] = rng.normal(size=3)  # what the ended episode's last step saw: never bootstrapped from
    buffer.extend(obs[:8], rng.uniform(-1, 1, (8, 2)).astype(np.float32), rng.normal(size=8).astype(np.float32),
                  nxt, terminated, truncated)
    data = peers.mdp_dataset(buffer)
    assert [ep.terminated for ep in data.episodes] == [True, False]
    assert_same_transitions(data, buffer)


def test_a_variant_changes_the_loop_and_agent_fields_it_names():
    import argparse

    variants = peers.flightrl_variants(["default", "n_step=1,critic_layernorm=false", "utd_ratio=4"],
                                       argparse.ArgumentParser())
    assert variants == {"": ({}, {}), " n_step=1,critic_layernorm=false": ({"n_step": 1}, {"critic_layernorm": False}),
                        " utd_ratio=4": ({"utd_ratio": 4}, {})}


def test_a_variant_with_an_unknown_field_is_refused_by_name(capsys):
    import argparse

    with pytest.raises(SystemExit):
        peers.flightrl_variants(["n_steps=1"], argparse.ArgumentParser())
    assert "--flightrl 'n_steps=1'" in capsys.readouterr().err


def test_every_learner_trains_in_the_env_a_flightrl_run_saves(tmp_path):
    """The peers are tested in `resolved_env`, which must be the env flightrl's own run trained and saved."""
    import argparse

    from flightrl.dataset.load import open_flight
    from flightrl.train.controllers import run_env_config
    from flightrl.train.run_dir import read_config
    from tests.factory import make_dataset

    flight = open_flight(make_dataset(tmp_path / "ds", episodes=(30, 20)))
    args = argparse.Namespace(dataset=flight.root, policy_memory=True, env_set={"response_tau_s": 0.15})
    run, _ = peers.flightrl_run(args, tmp_path, 0, "td3bc", {}, offline_only=True, steps=20, eval_every=20,
                                checkpoint_every=20, n_step=1)
    assert read_config(run)["n_step"] == 1
    env = peers.resolved_env(args, flight)
    assert env.response_tau_s == 0.15
    assert run_env_config(read_config(run)) == env


def assert_same_transitions(data, ours) -> None:
    """d3rlpy's transitions, episode by episode, equal the flightrl buffer's rows."""
    n = len(ours)
    assert data.transition_count == n
    obs, next_obs, action, reward, terminal = [], [], [], [], []
    for ep in data.episodes:
        steps = ep.transition_count
        obs.append(ep.observations[:steps])
        # a terminated episode's last transition has no next observation (zeros, never bootstrapped from)
        following = ep.observations[1:steps + 1]
        next_obs.append(np.concatenate([following, np.zeros((steps - len(following), following.shape[1]))]))
        action.append(ep.actions[:steps])
        reward.append(ep.rewards[:steps, 0])
        terminal.append(np.arange(steps) == steps - 1 if ep.terminated else np.zeros(steps, bool))
    obs, next_obs, action, reward, terminal = map(np.concatenate, (obs, next_obs, action, reward, terminal))
    np.testing.assert_array_equal(obs, ours.obs[:n, 0])
    np.testing.assert_array_equal(action, ours.action[:n, 0])
    np.testing.assert_array_equal(reward, ours.reward[:n, 0])
    np.testing.assert_array_equal(terminal, ours.terminated[:n, 0])
    live = ~ours.terminated[:n, 0]
    np.testing.assert_array_equal(next_obs[live], ours.next_obs[:n, 0][live])
