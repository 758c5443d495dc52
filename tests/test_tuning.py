"""The PID gain search: CMA-ES itself, the population scorer, reproducibility, seed hygiene, pid-ff runs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flightrl.agents.pid import PIDController, PIDGains
from flightrl.errors import ConfigError
from flightrl.train import tuning as tn

TINY = tn.TuningConfig(episodes=2, episode_steps=60, budget=48, population=8)


@pytest.fixture(scope="module")
def dataset(env_dataset_dir):
    return env_dataset_dir  # conftest's small dataset, shared by the session


@pytest.fixture(scope="module")
def flight(env_flight):
    return env_flight


@pytest.fixture(scope="module")
def train_env(flight):
    from flightrl.env.config import EnvConfig, make_config

    return make_config(flight, EnvConfig(path="square", wind="continuous"))


def test_cmaes_minimises_an_ill_conditioned_quadratic():
    """The optimiser alone: a rotated ellipsoid (condition 10⁴) in 6 dimensions, solved to 1e-4."""
    rng = np.random.default_rng(3)
    rotation, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    scales = np.logspace(0, 2, 6)
    target = np.full(6, 0.3)

    def f(x):
        return np.sum(((x - target) @ rotation * scales) ** 2, axis=1)

    es = tn.CMAES(np.full(6, 0.5), 0.2, popsize=12, seed=0)
    for _ in range(300):
        points = es.ask()
        es.tell(points, f(points))
    assert np.abs(es.mean - target).max() < 1e-4


def test_population_scorer_equals_one_rollout_per_candidate(flight, train_env):
    """A whole population in one vector env scores each candidate as its own `rollout` on the same seeds does."""
    from flightrl.train.evaluate import rollout

    tuning = tn.TuningConfig(episodes=3, episode_steps=50)
    cfg = tn.scoring_config(flight, train_env, tuning)
    candidates = [PIDGains(), PIDGains(kp=(3.0, 2.0), ki=(0.5, 0.2)), PIDGains(k_rate=(-0.5, -0.5), k_command=(0.4, 0.4),
                                                                               servo_tau_s=0.05)]
    together = tn.PopulationScorer(flight, cfg, tuning)(candidates)
    for gains, error in zip(candidates, together, strict=True):
        r = rollout(flight, cfg, PIDController(gains, cfg.dt, 3), episodes=3, seed=tuning.seed)
        assert error == pytest.approx(np.abs(r.aim_error_m).sum() / 3, rel=1e-12)


def test_gains_at_maps_the_box_onto_the_ranges():
    space = tn.SPACE + tn.FEEDFORWARD_SPACE
    low, centre = tn.gains_at(np.zeros(len(space)), space), tn.gains_at(np.full(len(space), 0.5), space)
    assert low.ki == (0.0, 0.0) and low.kd == (0.0, 0.0)  # the low end switches I and D off
    assert low.kp == (0.05, 0.05) and low.k_rate == (-2.0, -2.0)
    assert centre.kp == pytest.approx((1.0, 1.0)) and centre.k_command == (0.0, 0.0)
    assert centre.derivative_tau_s == pytest.approx(PIDGains().derivative_tau_s)
    u = np.linspace(0.1, 0.9, len(space))
    g = tn.gains_at(u, space)
    assert [c.unit(c.of(g)) for c in space] == pytest.approx(u)


@pytest.mark.slow
def test_cma_beats_the_hand_set_gains_and_is_reproducible(flight, train_env):
    first = tn.tune_pid(flight, train_env, TINY)
    assert first.method == "cma" and first.evaluations == TINY.planned_evaluations() == 1 + 48
    assert first.total_error_m < first.untuned_error_m
    again = tn.tune_pid(flight, train_env, TINY)
    assert again.gains == first.gains and again.history == first.history
    other = tn.tune_pid(flight, train_env, tn.TuningConfig(**{**TINY.to_dict(), "search_seed": 1}))
    assert other.history != first.history


@pytest.mark.slow
def test_pid_ff_starts_from_the_tuned_pid_and_is_never_worse(flight, train_env):
    pid = tn.tune_pid(flight, train_env, TINY)
    ff = tn.tune_pid(flight, train_env, TINY, feedforward=True)
    assert ff.feedforward and ff.evaluations == TINY.planned_evaluations(feedforward=True) == 1 + 2 * 48
    assert [h["stage"] for h in ff.history[:49]] == [h["stage"] for h in pid.history]  # the PID's run first
    assert ff.total_error_m <= pid.total_error_m
    assert ff.gains.servo_tau_s == train_env.response_tau_s or not ff.gains.has_feedforward
    assert "feed-forward" in ff.summary() and "candidates" in ff.summary()


@pytest.mark.slow
def test_pid_ff_after_pid_runs_the_pid_stage_once_and_finds_the_same_gains(flight, train_env, tmp_path, monkeypatch):
    scored = []
    scorer = tn.PopulationScorer.__call__

    def counted(self, candidates):
        scored.append(len(candidates))
        return scorer(self, candidates)

    fresh = tn.tune_pid(flight, train_env, TINY, feedforward=True)  # from scratch, both stages
    monkeypatch.setattr(tn.PopulationScorer, "__call__", counted)
    pid, _, cached = tn.tuned_gains(flight, train_env, TINY, cache_dir=tmp_path)
    assert not cached and sum(scored) == 1 + 48
    scored.clear()
    ff, path, cached = tn.tuned_gains(flight, train_env, TINY, cache_dir=tmp_path, feedforward=True)
    assert not cached and sum(scored) == 48  # the feed-forward stage only: the PID stage came from the cache
    assert ff.gains == fresh.gains and ff.total_error_m == fresh.total_error_m and ff.history == fresh.history
    assert ff.evaluations == fresh.evaluations == 1 + 2 * 48 and ff.untuned_error_m == pid.untuned_error_m
    scored.clear()
    assert tn.tuned_gains(flight, train_env, TINY, cache_dir=tmp_path, feedforward=True)[0].gains == ff.gains
    assert scored == []  # and a second PID+FF request is the cache's


@pytest.mark.slow
def test_the_legacy_search_is_kept(flight, train_env):
    legacy = tn.TuningConfig(method="random-refine", episodes=2, episode_steps=40, random_samples=4, refine_rounds=1)
    result = tn.tune_pid(flight, train_env, legacy)
    assert result.method == "random-refine" and result.evaluations == len(result.history) <= 1 + 4 + 12
    assert result.total_error_m <= result.untuned_error_m
    with pytest.raises(ConfigError, match="CMA-ES only"):
        tn.tune_pid(flight, train_env, legacy, feedforward=True)
    search, feedforward = tn.baseline_search("pid-legacy")
    assert search.method == "random-refine" and search.episode_steps == 300 and not feedforward


@pytest.mark.slow
def test_tuning_never_scores_test_or_validation_seeds(flight, train_env, monkeypatch):
    from flightrl.cli.eval import add_arguments
    from flightrl.env.vector_env import GimbalTrackVectorEnv
    from flightrl.train.config import TrainConfig
    from flightrl.train.reproduce import BUDGETS, TEST_SEED

    seen: list[int] = []
    reset = GimbalTrackVectorEnv.reset

    def recording_reset(self, *, seed=None, options=None):
        seen.extend([seed + i for i in range(self.num_envs)] if isinstance(seed, int) else list(seed))
        return reset(self, seed=seed, options=options)

    monkeypatch.setattr(GimbalTrackVectorEnv, "reset", recording_reset)
    tn.tune_pid(flight, train_env, TINY, feedforward=True)
    tn.tune_pid(flight, train_env, tn.TuningConfig(method="random-refine", episodes=2, episode_steps=30,
                                                   random_samples=2, refine_rounds=0))
    assert set(seen) == set(range(TINY.seed, TINY.seed + TINY.episodes))

    # The reserved ranges hold the seeds eval, reproduce and training validation really use.
    import argparse

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    eval_seed = parser.get_default("seed")
    validation = TrainConfig()
    reserved = tn.RESERVED_SEEDS.values()
    used = [(eval_seed, eval_seed + 100), (TEST_SEED, TEST_SEED + max(b.test_episodes for b in BUDGETS.values())),
            (validation.eval_seed, validation.eval_seed + validation.eval_episodes)]
    for lo, hi in used:
        assert any(r_lo <= lo and hi <= r_hi for r_lo, r_hi in reserved)
    tn.check_tuning(tn.TuningConfig())  # the default tuning seeds are clear of them
    for seed in (0, TEST_SEED - 5, validation.eval_seed):
        with pytest.raises(ConfigError, match="overlap"):
            tn.check_tuning(tn.TuningConfig(seed=seed))


@pytest.mark.slow
def test_pid_ff_run_folder_round_trip(dataset, flight, train_env, tmp_path, capsys, monkeypatch):
    """`flightrl train --controller pid-ff` writes pid.json that says so; eval loads it with its feed-forward."""
    from flightrl.cli import main
    from flightrl.train.controllers import load_run_controller

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # train shares eval's tuning cache: this test's own

    out = tmp_path / "pidff"
    code = main(["train", "--dataset", str(dataset), "--out", str(out), "--controller", "pid-ff", "--no-progress",
                 "--tuning-episodes", "2", "--tuning-episode-steps", "40", "--tuning-budget", "16",
                 "--tuning-population", "8"])
    assert code == 0 and "candidates" in capsys.readouterr().out
    saved = json.loads((out / "pid.json").read_text())
    assert saved["controller"] == "pid-ff" and saved["feedforward"] and saved["evaluations"] == 1 + 2 * 16
    assert saved["wall_s"] > 0 and {"k_rate", "k_command", "servo_tau_s"} <= set(saved["gains"])
    controller = load_run_controller(out, 2, train_env)
    assert isinstance(controller, PIDController) and controller.gains == PIDGains.from_dict(saved["gains"])
    code = main(["eval", "--policy", str(out), "--dataset", str(dataset), "--episodes", "2", "--episode-steps", "20"])
    assert code == 0 and "pid-ff:pidff" in capsys.readouterr().out
    again = tmp_path / "again"  # the same search again: taken from the cache, the same gains
    assert main(["train", "--dataset", str(dataset), "--out", str(again), "--controller", "pid-ff", "--no-progress",
                 "--tuning-episodes", "2", "--tuning-episode-steps", "40", "--tuning-budget", "16",
                 "--tuning-population", "8"]) == 0
    assert "taken from" in capsys.readouterr().out
    assert json.loads((again / "pid.json").read_text())["gains"] == saved["gains"]


def test_an_old_pid_json_still_loads(tmp_path):
    """pid.json written before feed-forward and CMA-ES: the gains load with no feed-forward."""
    old = {"gains": {"kp": [2.0, 1.0], "ki": [0.1, 0.0], "kd": [0.01, 0.02], "derivative_tau_s": 0.05,
                     "output_limit": 1.0}, "total_error_m": 90.0, "untuned_error_m": 200.0, "evaluations": 81}
    (tmp_path / "pid.json").write_text(json.dumps(old))
    result = tn.load_tuning(tmp_path / "pid.json")
    assert result.method == "random-refine" and not result.gains.has_feedforward and result.gains.kp == (2.0, 1.0)
