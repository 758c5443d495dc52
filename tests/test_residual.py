"""Residual RL (flightrl.train.residual): a zero residual flies the baseline exactly, recorded actions become
the residuals that reproduce them, and a --residual run trains, validates, resumes exactly and evaluates as
baseline + correction."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flightrl.agents.pid import PIDController, PIDGains
from flightrl.env.config import make_config
from flightrl.env.vector_env import GimbalTrackVectorEnv
from flightrl.errors import ConfigError
from flightrl.train.config import TrainConfig
from flightrl.train.residual import Baseline, ResidualController, ResidualVectorEnv, combine, residual_actions
from flightrl.train.train import train
from flightrl.train.tuning import TuningConfig
from tests.test_train import actor_weights, killed_then_resumed, read_metrics, same_weights, small_config

GAINS = PIDGains(kp=(3.0, 1.5), ki=(1.0, 0.5), kd=(0.02, 0.01), k_rate=(-0.8, -0.6), k_command=(0.7, 0.5),
                 servo_tau_s=0.05)
TINY_SEARCH = TuningConfig(budget=16, population=8, episodes=2, episode_steps=30)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from tests.factory import make_dataset

    return make_dataset(tmp_path_factory.mktemp("residual") / "ds")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """The tuned-gains cache of this test alone (flightrl.train.tuning.cache_path reads XDG_CACHE_HOME)."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return tmp_path / "cache"


class ZeroPolicy:
    def reset(self, mask=None):
        pass

    def act(self, obs):
        return np.zeros((len(np.atleast_2d(obs)), 2), np.float32)


def test_combine_adds_the_scaled_residual_and_clips():
    out = combine(np.array([[0.5, -0.9]]), np.array([[1.0, -1.0]]), 0.3)
    np.testing.assert_allclose(out, [[0.8, -1.0]], atol=1e-6)


def test_a_zero_residual_flies_the_baseline_exactly_through_episode_ends(env_flight):
    cfg = make_config(env_flight, episode_steps=25, wind="continuous", path="circle")
    plain, wrapped = GimbalTrackVectorEnv(3, env_flight, config=cfg), GimbalTrackVectorEnv(3, env_flight, config=cfg)
    pid = PIDController(GAINS, cfg.dt, 3)
    residual = ResidualVectorEnv(wrapped, PIDController(GAINS, cfg.dt, 3), scale=0.3)
    obs, _ = plain.reset(seed=7)
    obs_r, _ = residual.reset(seed=7)
    ends = 0
    for _ in range(60):  # over two episode ends: the base's memory is reset with each autoreset
        obs, reward, term, trunc, _ = plain.step(pid.act(obs))
        pid.reset(term | trunc)
        obs_r, reward_r, term_r, trunc_r, _ = residual.step(np.zeros((3, 2), np.float32))
        np.testing.assert_array_equal(obs, obs_r)
        np.testing.assert_array_equal(reward, reward_r)
        ends += int((term | trunc).sum())
    assert ends >= 3


def test_state_dict_resumes_the_base_and_the_env_exactly(env_flight):
    cfg = make_config(env_flight, episode_steps=40, wind="mixed", path="square")
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (30, 2, 2)).astype(np.float32)

    def make():
        return ResidualVectorEnv(GimbalTrackVectorEnv(2, env_flight, config=cfg), PIDController(GAINS, cfg.dt, 2), 0.5)

    a = make()
    a.reset(seed=3)
    for act in actions[:10]:
        a.step(act)
    snapshot = a.state_dict()
    first = [a.step(act)[0] for act in actions[10:]]
    b = make()
    b.reset(seed=99)  # another start, then the snapshot
    b.load_state_dict(snapshot)
    for act, expected in zip(actions[10:], first, strict=True):
        np.testing.assert_array_equal(b.step(act)[0], expected)


def test_recorded_actions_become_the_residuals_that_reproduce_them():
    rng = np.random.default_rng(1)
    obs = rng.uniform(-0.3, 0.3, (40, 11)).astype(np.float32)
    obs[:, 4] = 1.0
    episode = np.repeat([0, 1], 20)
    base = PIDController(GAINS, 1 / 30, 1)
    base_actions = []
    for i in range(40):
        if i in (0, 20):
            base.reset()
        base_actions.append(base.act(obs[i : i + 1])[0])
    recorded = np.clip(np.array(base_actions) + rng.uniform(-0.2, 0.2, (40, 2)), -1, 1)
    residual = residual_actions(obs, recorded, episode, PIDController(GAINS, 1 / 30, 1), scale=0.5)
    inside = np.abs(recorded - np.array(base_actions)) < 0.5  # within the scale: exact after the clip too
    np.testing.assert_allclose((np.array(base_actions) + 0.5 * residual)[inside], recorded[inside], atol=1e-5)
    # the base restarts with the second episode: read as one episode, the residuals there differ
    as_one = residual_actions(obs, recorded, np.zeros(40, int), PIDController(GAINS, 1 / 30, 1), scale=0.5)
    np.testing.assert_array_equal(as_one[:20], residual[:20])
    assert not np.allclose(as_one[20:], residual[20:])


def test_residual_controller_with_a_zero_policy_scores_as_the_pid(env_flight):
    from flightrl.train.evaluate import evaluate

    cfg = make_config(env_flight, episode_steps=60, wind="continuous", path="square")
    controllers = {"pid": PIDController(GAINS, cfg.dt, 3),
                   "res": ResidualController(ZeroPolicy(), Baseline("pid", GAINS), cfg, 0.3)}
    results, _ = evaluate(env_flight, cfg, controllers, episodes=3, seed=5)
    assert results[0]["total_error_m"] == results[1]["total_error_m"]


def test_residual_settings_are_checked():
    base = TrainConfig(dataset="d", out="o", residual="pid-ff")
    with pytest.raises(ConfigError, match="--residual"):
        TrainConfig(dataset="d", out="o", residual="lqr").check()
    with pytest.raises(ConfigError, match="--residual"):
        TrainConfig(dataset="d", out="o", residual="pid", offline_only=True).check()
    with pytest.raises(ConfigError, match="residual_scale|--residual-scale"):
        TrainConfig(dataset="d", out="o", residual="pid", residual_scale=0.0).check()
    base.check()


@pytest.mark.slow
def test_a_residual_run_starts_at_the_baseline_resumes_exactly_and_evaluates(dataset, tmp_path, cache, capsys):
    from flightrl.cli import main
    from flightrl.dataset.load import open_flight
    from flightrl.train.config import resolve
    from flightrl.train.evaluate import evaluate

    def config(out, **kw):
        return small_config(dataset, out, residual="pid-ff", tuning=TINY_SEARCH, learning_starts=120, **kw)

    full = tmp_path / "full"
    result = train(config(full), progress=False)
    saved = json.loads((full / "pid.json").read_text())
    assert saved["controller"] == "pid-ff" and len(saved["gains"]["k_rate"]) == len(saved["gains"]["k_command"]) == 2
    # tuned once, cached for eval's --controller pid-ff: the same gains (and the PID stage it started from, cached too)
    cached = {json.loads(path.read_text())["feedforward"]: path for path in cache.rglob("pid-*.json")}
    assert sorted(cached) == [False, True]
    assert json.loads(cached[True].read_text())["gains"] == saved["gains"]
    # Before learning starts the actor outputs 0: the run flies the baseline.
    gains = PIDGains.from_dict(saved["gains"])
    cfg = resolve(config(full), open_flight(dataset))
    from flightrl.train.evaluate import eval_env_config

    flight = open_flight(dataset)
    val = eval_env_config(flight, cfg.env)
    base_score = evaluate(flight, val, {"pid": PIDController(gains, val.dt, 2)}, episodes=2, seed=cfg.eval_seed)[0][0]
    rows = read_metrics(full)
    first = next(r for r in rows if r["eval_total_error_m"])
    # validated before any step: the zero residual's score is the baseline's, and best/ is never worse than it
    assert int(first["env_step"]) == 0 and float(first["eval_total_error_m"]) == pytest.approx(base_score["total_error_m"])
    assert result.best_eval["total_error_m"] <= base_score["total_error_m"]
    assert result.env_steps == 240

    # Killed between checkpoints, resumed: the same weights as the uninterrupted run (the base's memory is saved).
    out = tmp_path / "killed"
    killed_then_resumed(config(out), "env_step", 200)
    assert same_weights(actor_weights(out), actor_weights(full))

    # flightrl eval flies it as baseline + correction, and export says what onboard needs beside the actor.
    code = main(["eval", "--policy", str(full), "--dataset", str(dataset), "--episodes", "2", "--episode-steps", "20"])
    assert code == 0 and "ddpg:full" in capsys.readouterr().out
    assert main(["export", str(full), "--onnx", str(tmp_path / "a.onnx")]) == 0
    assert "residual policy" in capsys.readouterr().out


@pytest.mark.slow
def test_a_residual_run_on_the_tracker_starts_at_it_resumes_exactly_and_evaluates(dataset, tmp_path, cache,
                                                                                   monkeypatch, capsys):
    from flightrl.agents.tracker import KalmanTracker, TrackerGains, TrackerModel
    from flightrl.cli import main
    from flightrl.dataset.load import open_flight
    from flightrl.train import tracker_tuning
    from flightrl.train.config import resolve
    from flightrl.train.evaluate import eval_env_config, evaluate

    monkeypatch.setattr(tracker_tuning, "tracker_search", lambda tuning=None: TINY_SEARCH)

    def config(out, **kw):
        return small_config(dataset, out, residual="kalman", learning_starts=120, **kw)

    full = tmp_path / "full"
    result = train(config(full), progress=False)
    saved = json.loads((full / "pid.json").read_text())
    assert saved["controller"] == "kalman" and [p.name for p in cache.rglob("kalman-*.json")]
    flight = open_flight(dataset)
    val = eval_env_config(flight, resolve(config(full), flight).env)
    tracker = KalmanTracker(TrackerGains.from_dict(saved["gains"]), TrackerModel.for_env(val), 2)
    base_score = evaluate(flight, val, {"kalman": tracker}, episodes=2, seed=config(full).eval_seed)[0][0]
    first = next(r for r in read_metrics(full) if r["eval_total_error_m"])
    assert int(first["env_step"]) == 0 and float(first["eval_total_error_m"]) == pytest.approx(base_score["total_error_m"])
    assert result.best_eval["total_error_m"] <= base_score["total_error_m"]

    out = tmp_path / "killed"
    killed_then_resumed(config(out), "env_step", 200)  # the tracker's filter and drift observer are in the snapshot
    assert same_weights(actor_weights(out), actor_weights(full))
    code = main(["eval", "--policy", str(full), "--dataset", str(dataset), "--episodes", "2", "--episode-steps", "20"])
    assert code == 0 and "ddpg:full" in capsys.readouterr().out
