"""The model-based tracker (flightrl.agents.tracker) and its search (flightrl.train.tracker_tuning).

The detection back on the ground is exactly the projected point; the Kalman filter learns a constant velocity
and coasts through misses; a population of trackers flies as the same trackers one by one; the search never
returns worse than the hand-set numbers, is cached, and `flightrl eval --controller kalman` flies it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flightrl.agents.tracker import KalmanTracker, TrackerGains, TrackerModel, detected_ground_point
from flightrl.cli import main
from flightrl.env.config import EnvConfig
from flightrl.env.detection import target_in_image
from flightrl.env.geometry import gimbal_pose
from flightrl.env.observation import observation
from flightrl.train import tracker_tuning as tt
from flightrl.train.evaluate import eval_env_config, rollout, summarize
from flightrl.train.tuning import TuningConfig

TINY = TuningConfig(episodes=2, episode_steps=60, budget=32, population=8)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from tests.factory import make_dataset

    return make_dataset(tmp_path_factory.mktemp("tracker") / "ds", fps=15)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return tmp_path / "cache"


def env_config(dataset, **overrides) -> EnvConfig:
    from flightrl.dataset.load import open_flight

    return eval_env_config(open_flight(dataset), EnvConfig(), **{"path": "circle", "wind": "continuous", **overrides})


def obs_of(tx, ty, cam, yaw, pitch, m: TrackerModel, visible=1.0) -> np.ndarray:
    """The observation a camera at ``cam`` (x, y) with this pose has of the ground point (tx, ty), no noise."""
    pose = gimbal_pose(yaw, pitch)
    u, v, _, _, _, _ = target_in_image(tx, ty, cam[:, 0], cam[:, 1], m.altitude_m, pose, 0.5, m.f_px, m.width,
                                       m.height)
    zero = np.zeros_like(yaw)
    return observation(2 * u / m.width - 1, 2 * v / m.height - 1, zero + 0.1, zero + 0.1, zero + visible, yaw, pitch,
                       zero, zero, zero, zero, pitch_limits_deg=m.pitch_limits_deg, max_rate_dps=m.max_rate_dps)


def test_the_detection_back_on_the_ground_is_the_target(dataset):
    m = TrackerModel.for_env(env_config(dataset))
    rng = np.random.default_rng(0)
    n = 50
    yaw, pitch = rng.uniform(-170, 170, n), rng.uniform(-80, -35, n)
    cam = rng.uniform(-0.3, 0.3, (n, 2))
    # points near where the camera looks, so that they are in the image
    reach = m.altitude_m / np.tan(np.radians(-pitch))
    tx = cam[:, 0] + reach * np.sin(np.radians(yaw)) + rng.uniform(-0.5, 0.5, n)
    ty = cam[:, 1] + reach * np.cos(np.radians(yaw)) + rng.uniform(-0.5, 0.5, n)
    ground, (yaw_seen, pitch_seen) = detected_ground_point(obs_of(tx, ty, cam, yaw, pitch, m), cam, m)
    assert np.allclose(ground, np.c_[tx, ty], atol=2e-3)  # float32 observation: mm on the ground
    assert np.allclose(yaw_seen, yaw, atol=1e-3) and np.allclose(pitch_seen, pitch, atol=1e-3)


def test_the_filter_learns_a_constant_velocity_and_coasts_through_misses(dataset):
    m = TrackerModel.for_env(env_config(dataset, wind="none"))
    tracker = KalmanTracker(TrackerGains(accel_noise=0.1, detection_noise_m=0.03), m, 1)
    z = np.zeros((1, 2))
    for k in range(200):  # a target at 0.8 m/s east, 0.3 m/s north, seen without noise
        tracker._filter(z + np.array([[0.8, 0.3]]) * k * m.dt, np.array([True]))
    assert np.allclose(tracker.vel, [[0.8, 0.3]], atol=1e-3)
    before = tracker.pos.copy()
    tracker._filter(z, np.array([False]))  # missed: the filter only predicts (the held detection is ignored)
    assert np.allclose(tracker.pos, before + tracker.vel * m.dt)


def test_a_population_flies_as_its_members_one_by_one(dataset):
    cfg = env_config(dataset, episode_steps=80)
    m = TrackerModel.for_env(cfg)
    members = [TrackerGains(), TrackerGains(accel_noise=2.0, detection_noise_m=0.1, aim_gain=0.8)]
    together = rollout(dataset, cfg, KalmanTracker(members, m, 2), episodes=2, seed=7)
    for i, gains in enumerate(members):
        alone = rollout(dataset, cfg, KalmanTracker(gains, m, 2), episodes=2, seed=7)
        assert np.allclose(together.aim_error_m[i], alone.aim_error_m[i])
    assert not np.allclose(together.aim_error_m[0], together.aim_error_m[1])


def test_a_saved_tracker_continues_exactly(dataset):
    cfg = env_config(dataset, episode_steps=60)
    m = TrackerModel.for_env(cfg)
    from flightrl.env.vector_env import GimbalTrackVectorEnv

    envs = GimbalTrackVectorEnv(3, dataset, config=cfg)
    obs, _ = envs.reset(seed=3)
    tracker = KalmanTracker(TrackerGains(), m, 3)
    for _ in range(20):
        obs, *_ = envs.step(tracker.act(obs))
    copy = KalmanTracker(TrackerGains(), m, 3)
    copy.load_state_dict(tracker.state_dict())
    for _ in range(10):
        a = tracker.act(obs)
        assert np.array_equal(a, copy.act(obs))
        obs, *_ = envs.step(a)


def test_the_search_is_never_worse_than_the_hand_set_numbers_and_is_cached(dataset, cache):
    cfg = env_config(dataset, path="square")
    first, path, cached = tt.tuned_tracker(dataset, cfg, TINY)
    assert not cached and path.is_file() and path.name.startswith("kalman-")
    assert first.total_error_m <= first.untuned_error_m and first.evaluations == 33
    again, _, cached = tt.tuned_tracker(dataset, cfg, TINY)
    assert cached and again.gains == first.gains
    from flightrl.dataset.load import open_flight
    from flightrl.train.tuning import cache_path

    assert cache_path(open_flight(dataset), cfg, TINY) != path  # the PID's search of the same conditions: its own file


@pytest.mark.slow
def test_eval_flies_the_tuned_tracker_beside_the_baselines(dataset, cache, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(tt, "TRACKER_BUDGET", 16)
    monkeypatch.setattr(tt, "tracker_search", lambda tuning=None: TuningConfig(episodes=2, episode_steps=60, budget=16,
                                                                               population=8))
    out = tmp_path / "eval.json"
    assert main(["eval", "--controller", "ibvs", "--controller", "kalman", "--dataset", str(dataset), "--path",
                 "circle", "--episodes", "3", "--json", str(out)]) == 0
    rows = {row["controller"]: row for row in json.loads(out.read_text())}
    assert rows["kalman"]["total_error_m"] < rows["ibvs"]["total_error_m"]
    assert "kalman gains tuned" in capsys.readouterr().out


@pytest.mark.slow
def test_the_tracker_beats_a_blind_one_under_wind(dataset):
    """Its drift observer is worth something: the same tracker told there is no jitter to read does worse."""
    import dataclasses

    cfg = env_config(dataset, wind="mixed")
    m = TrackerModel.for_env(cfg)
    blind = dataclasses.replace(m, drift=dataclasses.replace(m.drift, jitter_gain=0.0))
    seeing = summarize(rollout(dataset, cfg, KalmanTracker(TrackerGains(), m, 4), episodes=4, seed=0))
    not_seeing = summarize(rollout(dataset, cfg, KalmanTracker(TrackerGains(), blind, 4), episodes=4, seed=0))
    assert seeing["total_error_m"] < 0.95 * not_seeing["total_error_m"]


@pytest.mark.slow
def test_train_tunes_the_tracker_into_a_run_that_eval_flies(dataset, cache, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(tt, "tracker_search", lambda tuning=None: TINY)
    out = tmp_path / "kalman"
    assert main(["train", "--controller", "kalman", "--dataset", str(dataset), "--out", str(out), "--no-progress"]) == 0
    saved = json.loads((out / "pid.json").read_text())
    assert saved["controller"] == "kalman" and saved["evaluations"] == 33
    assert "tuned KALMAN gains" in capsys.readouterr().out
    assert main(["eval", "--policy", str(out), "--controller", "kalman", "--dataset", str(dataset), "--episodes", "2",
                 "--json", str(tmp_path / "e.json")]) == 0
    rows = json.loads((tmp_path / "e.json").read_text())
    # the run's tracker and eval's own (from the same cache) are one controller: the same error, episode for episode
    assert rows[0]["controller"] == "kalman:kalman" and rows[0]["per_episode"] == rows[1]["per_episode"]


def test_export_says_a_tuned_run_has_no_actor(dataset, cache, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(tt, "tracker_search", lambda tuning=None: TINY)
    out = tmp_path / "kalman"
    assert main(["train", "--controller", "kalman", "--dataset", str(dataset), "--out", str(out), "--no-progress"]) == 0
    assert main(["export", str(out), "--onnx", str(tmp_path / "a.onnx")]) == 2
    said = capsys.readouterr().err
    assert "tuned kalman run" in said and "KalmanTracker" in said and not (tmp_path / "a.onnx").exists()


def test_attached_each_env_flies_with_its_own_flights_altitude_and_camera(dataset):
    """A fleet's envs fly at different altitudes: the same image offset is twice as far on the ground from twice
    as high, and the attached tracker aims accordingly (`envs.params` holds each env's flight's numbers)."""
    from types import SimpleNamespace

    m = TrackerModel.for_env(env_config(dataset))
    obs = np.zeros((2, 11), np.float32)
    obs[:, 0], obs[:, 4], obs[:, 6] = 0.5, 1.0, 0.0  # a target right of centre, seen, mid pitch
    cam = np.zeros((2, 2))
    low, high = (detected_ground_point(obs, cam, m.flying(SimpleNamespace(altitude=a, f_px=m.f_px)))[0]
                 for a in (np.array([6.0, 6.0]), np.array([12.0, 12.0])))
    assert np.allclose(high, 2 * low)
    tracker = KalmanTracker(TrackerGains(), m, 2)
    tracker.attach(SimpleNamespace(params=SimpleNamespace(altitude=np.array([6.0, 12.0]), f_px=np.full(2, m.f_px))))
    tracker.act(obs)
    assert np.allclose(tracker.pos[1], 2 * tracker.pos[0])  # each env's filter started where its own flight sees it


@pytest.mark.slow
def test_a_tuned_tracker_run_records_its_episode_for_the_viewer(dataset, cache, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(tt, "tracker_search", lambda tuning=None: TINY)
    out, rrd = tmp_path / "kalman", tmp_path / "episode.rrd"
    assert main(["view", str(tmp_path / "missing")]) == 2  # nothing there yet
    assert main(["train", "--controller", "kalman", "--dataset", str(dataset), "--out", str(out), "--no-progress"]) == 0
    assert main(["view", str(out), "--out", str(tmp_path / "x.rrd")]) == 2
    assert "--rerun FILE.rrd" in capsys.readouterr().err  # a tuned run without an episode says how to get one
    import shutil

    shutil.rmtree(out)
    assert main(["train", "--controller", "kalman", "--dataset", str(dataset), "--out", str(out), "--no-progress",
                 "--rerun", str(rrd)]) == 0
    assert rrd.read_bytes()[:4] == b"RRF2"
    assert main(["view", str(out), "--out", str(tmp_path / "again.rrd")]) == 0  # kept in the run: the viewer shows it
