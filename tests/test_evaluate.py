"""flightrl eval: identical worlds for every controller, the SPEC §9 JSON, reproducibility, plots."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from flightrl.agents.config import AgentConfig
from flightrl.agents.pid import PIDGains
from flightrl.cli import main
from flightrl.env.config import EnvConfig
from flightrl.env.policy_input import ERROR_RATE_GAIN, with_delta
from flightrl.train import controllers as ctl
from flightrl.train import evaluate as ev
from flightrl.train.config import TrainConfig
from flightrl.train.train import train
from tests.factory import make_dataset

SPEC_KEYS = {"controller", "wind", "path", "episodes", "steps", "x_total_error_m", "y_total_error_m",
             "total_error_m", "mean_pixel_error", "engaged_fraction", "out_of_frame_events", "control_effort"}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("eval") / "ds")


@pytest.fixture(scope="module")
def flight(dataset):
    from flightrl.dataset.load import load_flight

    return load_flight(dataset)


@pytest.fixture(scope="module")
def ddpg_run(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("evalruns") / "policy"
    env = EnvConfig(path="random", episode_steps=40)
    train(TrainConfig(dataset=str(dataset), out=str(out), steps=120, num_envs=2, eval_every=0, eval_episodes=1,
                      checkpoint_every=120, batch_size=32, learning_starts=40, env=env,
                      agent=AgentConfig(hidden=(16, 16))), progress=False)
    return out


def square_config(flight, **overrides):
    return ev.eval_env_config(flight, EnvConfig(), wind="mixed", path="square", episode_steps=60, **overrides)


def test_identical_seeds_give_every_controller_the_same_disturbances(flight):
    cfg = square_config(flight)
    pid = ev.rollout(flight, cfg, ctl.make_controller("pid", cfg, 3, gains=PIDGains()), episodes=3, seed=5)
    ibvs = ev.rollout(flight, cfg, ctl.make_controller("ibvs", cfg, 3), episodes=3, seed=5)
    assert np.array_equal(pid.wind_force, ibvs.wind_force)
    assert np.array_equal(pid.target_xy, ibvs.target_xy)
    assert not np.array_equal(pid.aim_xy, ibvs.aim_xy)  # the controllers did differ
    other = ev.rollout(flight, cfg, ctl.make_controller("ibvs", cfg, 3), episodes=3, seed=6)
    assert not np.array_equal(other.wind_force, ibvs.wind_force)
    # The whole path is one episode: nothing ended it early.
    assert pid.steps == 60 and not np.isnan(pid.pixel_error).any()


def test_summary_is_the_mean_of_episodes_with_a_t_interval(flight):
    cfg = square_config(flight)
    r = ev.rollout(flight, cfg, ctl.make_controller("ibvs", cfg, 4), episodes=4, seed=0)
    out = ev.summarize(r, controller="ibvs", wind=cfg.wind, path=cfg.path)
    per = np.array(out["per_episode"]["total_error_m"])
    assert out["total_error_m"] == pytest.approx(per.mean())
    assert out["total_error_m"] == pytest.approx(out["x_total_error_m"] + out["y_total_error_m"])
    assert per.sum() == pytest.approx(np.abs(r.aim_error_m).sum())
    assert out["total_error_m_ci95"] == pytest.approx(3.182 * per.std(ddof=1) / 2.0)  # t(0.975, 3)
    assert ev.ci95_half_width(np.array([1.0])) == 0.0


@pytest.mark.slow
def test_policy_history_restarts_with_each_episode(ddpg_run, flight):
    cfg = square_config(flight)
    ctrl = ctl.load_run_controller(ddpg_run, 2, cfg)
    obs = np.zeros((2, 11), np.float32)
    obs[:, 0] = 0.02
    ctrl.act(obs)
    assert np.allclose(ctrl.history.peek(obs)[:, -2:], 0.0)  # no change yet
    moved = obs.copy()
    moved[:, 0] = 0.03
    ctrl.reset(np.array([True, False]))
    ctrl.act(moved)
    x = with_delta(moved, np.where([[True], [False]], moved, obs))
    assert x[0, -2] == 0.0 and x[1, -2] == pytest.approx(ERROR_RATE_GAIN * 0.01)


@pytest.mark.slow
def test_cli_json_has_the_spec_keys_and_reproduces_exactly(dataset, ddpg_run, tmp_path, capsys):
    args = ["eval", "--policy", str(ddpg_run), "--controller", "ibvs", "--dataset", str(dataset), "--episodes", "2",
            "--episode-steps", "30", "--wind", "continuous", "--path", "square", "--path", "circle", "--seed", "3"]
    assert main([*args, "--json", str(tmp_path / "a.json"), "--plots", str(tmp_path / "plots")]) == 0
    table = capsys.readouterr().out
    assert "ddpg:policy" in table and "ibvs" in table and "total (m)" in table
    first = json.loads((tmp_path / "a.json").read_text())
    assert len(first) == 4  # 2 controllers × 2 paths
    for obj in first:
        assert set(obj) >= SPEC_KEYS
        assert obj["episodes"] == 2 and obj["steps"] == 30
        assert all(f"{k}_ci95" in obj for k in ev.METRIC_KEYS)
    assert {(o["controller"], o["path"]) for o in first} == {
        ("ddpg:policy", "square"), ("ddpg:policy", "circle"), ("ibvs", "square"), ("ibvs", "circle")}
    # Re-evaluating the saved policy gives the same numbers, bit for bit.
    assert main([*args, "--json", str(tmp_path / "b.json")]) == 0
    assert json.loads((tmp_path / "b.json").read_text()) == first


@pytest.fixture
def run_with_an_earlier_best(ddpg_run, tmp_path):
    """A copy of ddpg_run whose best/ holds other weights than its latest checkpoint (as after a run that got
    worse late): the latest actor with its weights shifted, saved as the best of env step 60."""
    from flightrl.train.checkpoint import load_policy, save_policy

    run = tmp_path / "run"
    shutil.copytree(ddpg_run, run)
    agent = load_policy(run, "latest").agent
    with torch.no_grad():
        for p in agent.actor.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=torch.Generator().manual_seed(0)))
    save_policy(run, agent, {"env_step": 60, "total_error_m": 1.0})
    return run


def test_a_finished_run_is_evaluated_with_its_best_policy(ddpg_run, flight):
    controller = ctl.load_run_controller(ddpg_run, 1, square_config(flight))
    assert controller.source == {"checkpoint": "best", "checkpoint_step": 120}  # eval_every=0: the end's
    latest = ctl.load_run_controller(ddpg_run, 1, square_config(flight), checkpoint="latest")
    assert latest.source == {"checkpoint": "latest", "checkpoint_step": 120}


def test_cli_eval_uses_best_by_default_and_latest_on_request(run_with_an_earlier_best, dataset, tmp_path, capsys):
    args = ["eval", "--policy", str(run_with_an_earlier_best), "--dataset", str(dataset), "--episodes", "2",
            "--episode-steps", "30", "--seed", "3"]

    def evaluated(*flags):
        assert main([*args, *flags, "--json", str(tmp_path / "r.json")]) == 0
        (row,) = json.loads((tmp_path / "r.json").read_text())
        return row, capsys.readouterr().out

    best, table = evaluated()
    assert (best["checkpoint"], best["checkpoint_step"]) == ("best", 60)
    assert "ddpg:run: best policy, env step 60" in table
    latest, table = evaluated("--checkpoint", "latest")
    assert (latest["checkpoint"], latest["checkpoint_step"]) == ("latest", 120)
    assert "ddpg:run: latest policy, env step 120" in table
    assert best["per_episode"]["total_error_m"] != latest["per_episode"]["total_error_m"]  # other weights flew
    # A run without best/ (older runs, or killed before its first validation) is evaluated with its latest.
    shutil.rmtree(run_with_an_earlier_best / "best")
    fallback, _ = evaluated()
    assert fallback == latest


def test_cli_eval_with_a_damaged_best_names_the_folder_and_the_fix(run_with_an_earlier_best, dataset, capsys):
    (run_with_an_earlier_best / "best" / "state.json").write_text("{not json")
    args = ["eval", "--policy", str(run_with_an_earlier_best), "--dataset", str(dataset), "--episodes", "1",
            "--episode-steps", "10"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert str(run_with_an_earlier_best / "best") in err and "--checkpoint latest" in err
    assert main([*args, "--checkpoint", "latest"]) == 0


@pytest.mark.slow
def test_cli_plots_are_png_files(tmp_path, dataset, ddpg_run):
    assert main(["eval", "--policy", str(ddpg_run), "--controller", "ibvs", "--dataset", str(dataset),
                 "--episodes", "1", "--episode-steps", "20", "--plots", str(tmp_path)]) == 0
    for name in ("response_continuous_square.png", "errors_continuous_square.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_cli_bad_input_is_exit_2(dataset, tmp_path, capsys):
    assert main(["eval", "--dataset", str(dataset)]) == 2
    assert "nothing to evaluate" in capsys.readouterr().err
    assert main(["eval", "--policy", str(tmp_path / "missing"), "--dataset", str(dataset)]) == 2
    assert "run folder not found" in capsys.readouterr().err
    (tmp_path / "not_a_run").mkdir()
    assert main(["eval", "--policy", str(tmp_path / "not_a_run"), "--dataset", str(dataset)]) == 2
    assert "config.json" in capsys.readouterr().err
    assert main(["eval", "--controller", "ibvs", "--dataset", str(dataset), "--path", "spiral"]) == 2
    assert "unknown path" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_tuned_pid_baselines_are_tuned_once_then_cached(dataset, tmp_path, monkeypatch, capsys):
    """`--controller pid --controller pid-ff --controller pid-legacy`: each tuned on the training conditions (a tiny
    search here), cached, and evaluated on the same seeds; pid-ff's gains carry feed-forward."""
    from flightrl.train import tuning

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    real = tuning.baseline_search

    def tiny(kind):
        search, feedforward = real(kind)
        small = {"episodes": 2, "episode_steps": 30, "budget": 16, "population": 8, "random_samples": 2,
                 "refine_rounds": 0}
        return tuning.TuningConfig(**{**search.to_dict(), **small}), feedforward

    monkeypatch.setattr(tuning, "baseline_search", tiny)
    args = ["eval", "--controller", "pid", "--controller", "pid-ff", "--controller", "pid-legacy", "--dataset",
            str(dataset), "--episodes", "2", "--episode-steps", "20", "--json", str(tmp_path / "eval.json")]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert out.count("gains tuned") == 3 and "cma with feed-forward: 33 candidates" in out
    assert "random-refine" in out
    rows = json.loads((tmp_path / "eval.json").read_text())
    assert [r["controller"] for r in rows] == ["pid", "pid-ff", "pid-legacy"]
    assert main(args) == 0
    assert capsys.readouterr().out.count("gains from the cache") == 3
    assert json.loads((tmp_path / "eval.json").read_text()) == rows


def test_cli_gimbal_lag_tests_on_a_gimbal_other_than_the_models(dataset, tmp_path):
    """``--gimbal-lag`` at the model's own lag changes nothing; on a much slower gimbal the proportional IBVS law
    (which models no lag) tracks worse; the rows say which lag they flew."""
    from flightrl.dataset.load import open_flight
    from flightrl.env.config import make_config

    def rows(*flags):
        out = tmp_path / f"rows{len(list(tmp_path.glob('rows*')))}.json"
        assert main(["eval", "--controller", "ibvs", "--controller", "oracle", "--dataset", str(dataset), "--episodes",
                     "2", "--path", "circle", "--episode-steps", "80", "--json", str(out), *flags]) == 0
        return {r["controller"]: r for r in json.loads(out.read_text())}

    tau = make_config(open_flight(dataset)).response_tau_s
    plain = rows()
    same = rows("--gimbal-lag", str(tau))
    assert {k: r["total_error_m"] for k, r in same.items()} == {k: r["total_error_m"] for k, r in plain.items()}
    slow = rows("--gimbal-lag", str(6 * tau))
    assert slow["ibvs"]["total_error_m"] > 1.05 * plain["ibvs"]["total_error_m"]
    assert slow["ibvs"]["gimbal_lag_s"] == 6 * tau and "gimbal_lag_s" not in plain["ibvs"]
