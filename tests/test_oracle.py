"""The full-state oracle (flightrl.agents.oracle) and the drift observer (flightrl.env.policy_input.DriftSpec).

The oracle reads the replay world's true state: with no wind it aims the camera exactly at the target one step
ahead (nothing is left unknown), under wind it keeps only the error of the wind's next draw and beats the
observation's controllers. The drift observer recovers, from the observation alone, the airframe's drift that
the oracle reads from the state."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flightrl.agents.oracle import FullStateOracle
from flightrl.agents.pid import PIDController, PIDGains
from flightrl.cli import main
from flightrl.env.config import EnvConfig
from flightrl.env.policy_input import DriftSpec, PolicyInput
from flightrl.env.vector_env import GimbalTrackVectorEnv
from flightrl.errors import ConfigError
from flightrl.train.evaluate import eval_env_config, rollout


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from tests.factory import make_dataset

    return make_dataset(tmp_path_factory.mktemp("oracle") / "ds", fps=15)


def config(dataset, **overrides) -> EnvConfig:
    from flightrl.dataset.load import open_flight

    return eval_env_config(open_flight(dataset), EnvConfig(), **{"path": "circle", "response_tau_s": 0.15,
                                                                 **overrides})


@pytest.mark.slow
def test_without_wind_the_oracle_aims_at_the_target_itself(dataset):
    r = rollout(dataset, config(dataset, wind="none"), FullStateOracle(), episodes=3, seed=0)
    settled = np.hypot(*np.moveaxis(r.aim_error_m[:, 30:], -1, 0))  # after turning from the nominal pose
    assert settled.max() < 1e-3
    windy = rollout(dataset, config(dataset, wind="continuous"), FullStateOracle(), episodes=3, seed=0)
    assert np.abs(windy.aim_error_m[:, 30:]).mean() > 10 * np.abs(r.aim_error_m[:, 30:]).mean()


@pytest.mark.slow
def test_the_oracle_beats_the_observation_controllers_on_the_same_seeds(dataset, tmp_path, capsys):
    out = tmp_path / "eval.json"
    code = main(["eval", "--controller", "ibvs", "--controller", "oracle", "--dataset", str(dataset), "--path",
                 "circle", "--wind", "continuous", "--episodes", "3", "--json", str(out)])
    assert code == 0
    rows = {row["controller"]: row for row in json.loads(out.read_text())}
    assert rows["oracle"]["total_error_m"] < 0.8 * rows["ibvs"]["total_error_m"]
    assert rows["oracle"]["privileged"] == "true state"
    assert "oracle: a bound, not a controller: it reads the replay world's true state" in capsys.readouterr().out


def test_the_oracle_needs_the_env():
    with pytest.raises(ConfigError, match="true state"):
        FullStateOracle().act(np.zeros((1, 11), np.float32))


def test_an_env_shows_no_privileged_state_before_reset(dataset):
    with pytest.raises(ConfigError, match="reset"):
        GimbalTrackVectorEnv(2, dataset, config=config(dataset)).privileged()


@pytest.mark.parametrize("wind", ["continuous", "mixed"])
def test_the_drift_observer_recovers_the_airframes_drift_from_the_observation(dataset, wind):
    cfg = config(dataset, wind=wind, path="square", response_tau_s=0.05)  # a fast servo: its acceleration limit binds
    envs = GimbalTrackVectorEnv(4, dataset, config=cfg)
    obs, _ = envs.reset(seed=0)
    inputs = PolicyInput(True, drift=DriftSpec.for_env(cfg))
    inputs.start(obs)
    pid = PIDController(PIDGains(), cfg.dt, 4)
    estimate, truth = [], []
    for t in range(300):
        # tracking, then large reversals: the servo's acceleration limit binds and the pitch reaches its stops
        reversal = np.where((t // 6) % 2 == 0, 0.8, -0.8)  # below full scale: the measured rate is not clipped
        obs, *_ = envs.step(pid.act(obs) if t < 150 else np.full((4, 2), reversal))
        inputs.advance(obs, np.zeros(4, bool))
        s = envs.privileged().state
        estimate.append(inputs.drift[:, 2:].copy())
        truth.append(np.stack([s.dx, s.vx, s.dy, s.vy], -1))
    estimate, truth = np.array(estimate), np.array(truth)
    rms = np.sqrt(((estimate - truth) ** 2).mean(axis=(0, 1)))
    assert (rms < 0.05 * truth.std(axis=(0, 1))).all(), rms / truth.std(axis=(0, 1))


def test_wind_from_the_recording_pushes_no_airframe(dataset):
    cfg = config(dataset)
    cfg.wind = "recorded"
    spec = DriftSpec.for_env(cfg)
    assert spec.jitter_gain == 0.0
    obs = np.random.default_rng(0).uniform(-0.5, 0.5, (3, 11)).astype(np.float32)
    inputs = PolicyInput(False, drift=spec)
    x = inputs.start(obs)
    assert x.shape == (3, 15) and np.all(x[:, -4:] == 0.0)


@pytest.fixture
def bench(tmp_path, monkeypatch):
    """tools/bench_bounds.py as a module, its searches tiny and its tuning cache this test's own."""
    import importlib.util
    from pathlib import Path

    from flightrl.train import tracker_tuning, tuning

    tiny = tuning.TuningConfig(episodes=2, episode_steps=40, budget=16, population=8)
    monkeypatch.setattr(tracker_tuning, "tracker_search", lambda t=None: tiny)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    spec = importlib.util.spec_from_file_location("bench_bounds", Path(__file__).parents[1] / "tools" / "bench_bounds.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    monkeypatch.setattr(bench, "tuned_tracker", lambda flight, env: tracker_tuning.tuned_tracker(flight, env, tiny))
    monkeypatch.setattr(bench, "baseline_search", lambda kind: (tiny, True))
    return bench


@pytest.mark.slow
def test_bench_bounds_prints_every_controller_and_draws_them(dataset, tmp_path, capsys, bench):
    out, png = tmp_path / "bounds.json", tmp_path / "bounds.png"
    assert bench.main(["--dataset", str(dataset), "--path", "circle", "--episodes", "2", "--json", str(out),
                       "--plot", str(png)]) == 0
    rows = {r["controller"]: r for r in json.loads(out.read_text())}
    assert set(rows) == {"pid-ff", "kalman", "kalman, no drift", "oracle", "oracle, no drift"}
    assert rows["oracle"]["total_error_m"] < rows["oracle, no drift"]["total_error_m"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "× pid-ff 1.000" in capsys.readouterr().out


@pytest.mark.slow
def test_bench_bounds_tests_on_a_gimbal_slower_than_the_controllers_model(dataset, tmp_path, bench):
    """``--true-lag`` at the model's own lag changes nothing; a slower gimbal than the feed-forward expects costs
    PID+FF, while the oracle, which reads the true lag, stays ahead of it."""
    from flightrl.dataset.load import open_flight
    from flightrl.env.config import make_config

    tau = make_config(open_flight(dataset)).response_tau_s

    def rows(*flags):
        out = tmp_path / f"rows{len(list(tmp_path.glob('rows*')))}.json"
        assert bench.main(["--dataset", str(dataset), "--path", "circle", "--episodes", "2", "--json", str(out),
                           *flags]) == 0
        return {r["controller"]: r["total_error_m"] for r in json.loads(out.read_text())}

    plain = rows()
    assert rows("--true-lag", str(tau)) == plain
    slow = rows("--true-lag", str(4 * tau))
    assert slow["pid-ff"] > plain["pid-ff"] * 1.05
    assert slow["oracle"] < slow["pid-ff"]
    with pytest.raises(SystemExit):  # an identified lag retunes the baselines; a policy keeps its run's model
        bench.main(["--dataset", str(dataset), "--model-lag", "0.1", "--policy", str(tmp_path)])


@pytest.mark.slow
def test_bench_bounds_tunes_the_baselines_on_the_training_path_it_is_given(dataset, tmp_path, bench, monkeypatch):
    """``--train-path`` is the path (or mix) the baselines are tuned on; the test paths stay as asked."""
    tuned_on, tune = [], bench.tuned
    monkeypatch.setattr(bench, "tuned", lambda flight, env: tuned_on.append(env.path) or tune(flight, env))

    def rows(*flags):
        out = tmp_path / f"rows{len(tuned_on)}.json"
        assert bench.main(["--dataset", str(dataset), "--path", "circle", "--episodes", "2", "--json", str(out),
                           *flags]) == 0
        return {r["controller"]: r for r in json.loads(out.read_text())}

    square, mix = rows(), rows("--train-path", "square,figure8")
    assert tuned_on == ["square", "square,figure8"]
    assert {r["path"] for r in (*square.values(), *mix.values())} == {"circle"}
    assert mix["oracle"]["total_error_m"] == square["oracle"]["total_error_m"]  # it reads the world, not a tuning
    assert mix["pid-ff"]["total_error_m"] != square["pid-ff"]["total_error_m"]
