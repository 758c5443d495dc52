"""`flightrl fidelity`: the gimbal model fit, the detector comparison, the report's JSON (SPEC §13), the side
file the env reads, and the disturbance measured through a real dataset (frames through the video codec)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from flightrl.cli import main
from flightrl.dataset.disturbance import SERIES_FILE, load_disturbance
from flightrl.dataset.load import load_flight
from flightrl.env.gimbal_env import GimbalTrackEnv
from flightrl.fidelity import detection, gimbal_id
from flightrl.fidelity.disturbance import gimbal_axes, held_ends
from tests.factory import make_dataset
from tests.shakefactory import known_shake, rotation


@pytest.mark.slow
def test_gimbal_fit_recovers_the_lag_that_made_the_log_and_says_the_default_does_not_fit():
    fps, n = 15.0, 600
    rng = np.random.default_rng(0)
    cmd = np.repeat(rng.uniform(-40, 40, (n // 15, 2)), 15, axis=0)  # a command held for a second at a time
    start = np.array([[5.0, -50.0], [5.0, -50.0]])
    log = gimbal_id.replay(cmd, start, fps, 0.15, 400.0, 120.0, (-110.0, 70.0))
    default = gimbal_id.GimbalModel(0.05, 1500.0, 120.0)
    out = gimbal_id.gimbal_replay(cmd, log, fps, default, (-110.0, 70.0))
    assert abs(out["fitted"]["model"]["tau_s"] - 0.15) < 0.02
    assert max(out["fitted"]["rms_deg"]) < 0.2 < max(out["rms_deg"]) and not out["default_fits"]
    same = gimbal_id.gimbal_replay(cmd, gimbal_id.replay(cmd, start, fps, 0.05, 1500.0, 120.0, (-110.0, 70.0)), fps,
                                   default, (-110.0, 70.0))
    assert same["default_fits"] and max(same["rms_deg"]) < 1e-9


def test_detection_stats_measure_miss_runs_and_white_jitter():
    assert detection.miss_runs(np.array([1, 0, 0, 1, 1, 0, 1, 0, 0, 0], bool)).tolist() == [2, 1, 3]
    rng = np.random.default_rng(1)
    smooth = np.stack([np.linspace(0.3, 0.7, 4000), 0.5 + 0.1 * np.sin(np.arange(4000) / 200)], -1)
    noisy = smooth + rng.normal(scale=0.004, size=smooth.shape)
    assert detection.centre_jitter(noisy, np.ones(4000, bool)) == pytest.approx(0.004, rel=0.05)


def test_camera_shift_is_the_image_motion_of_a_rotation():
    f, w, h = 300.0, 640, 360
    yaw, pitch, dyaw, dpitch = 10.0, -50.0, 0.4, -0.3
    # A box at some pixel; where does its bearing go when the camera turns by (dyaw, dpitch)?
    u, v = 420.0, 150.0
    ray_cam = np.array([(u - w / 2) / f, (v - h / 2) / f, 1.0])
    world = rotation(yaw, pitch) @ ray_cam
    seen = rotation(yaw + dyaw, pitch + dpitch).T @ world
    want = np.array([seen[0] / seen[2] * f + w / 2 - u, seen[1] / seen[2] * f + h / 2 - v]) / [w, h]
    q = rotation(yaw, pitch).T @ rotation(yaw + dyaw, pitch + dpitch)
    changes = gimbal_axes(cv2.Rodrigues(q)[0].ravel(), pitch + dpitch / 2)[None]
    target = np.array([[u / w, v / h, 0.1, 0.1, 0.9, 1.0]] * 2)
    got = detection.camera_shift(target, changes, np.array([pitch, pitch + dpitch]), f, w, h)[0]
    np.testing.assert_allclose(got, want, atol=2e-5)


def test_held_angles_at_the_ends_are_found():
    state = np.array([[1.0, 2.0]] * 4 + [[1.5, 2.0], [2.0, 2.1]] + [[2.5, 2.2]] * 5)
    assert held_ends(state).tolist() == [True] * 3 + [False] * 3 + [True] * 4
    assert not held_ends(np.zeros((6, 2))).any()  # fixed angles: nothing held


@pytest.fixture(scope="module")
def two_episodes(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("fidelity") / "ds", episodes=(40, 30), width=128, height=96)


@pytest.mark.slow
def test_fidelity_update_writes_the_side_file_and_the_spec_report(two_episodes, tmp_path):
    out, plots = tmp_path / "report.json", tmp_path / "plots"
    assert main(["fidelity", str(two_episodes), "--update", "--json", str(out), "--plots", str(plots),
                 "--seeds", "3"]) == 0
    report = json.loads(out.read_text())
    for part in (report, *report["episodes"]):  # SPEC §13, the dataset's and each episode's
        d = part["disturbance"]
        assert len(d["rms_dps"]) == 2 and len(d["dominant_hz"]) == 2
        bands = d["band_power"]
        assert len(bands["recorded"]) == len(bands["fitted"]) == 2
        assert len(bands["recorded"][0]) == len(bands["edges_hz"]) - 1
        g = part["gimbal_replay"]
        assert len(g["rms_deg"]) == len(g["p95_deg"]) == 2 and {"tau_s", "max_accel_dps2"} <= set(g["model"])
        assert {"recorded", "emulated"} <= set(part["detection"])
    assert [e["episode"] for e in report["episodes"]] == [0, 1]
    assert {p.name for p in plots.iterdir()} >= {"disturbance_ep0.png", "gimbal_ep1.png", "detection_ep0.png"}
    d = load_disturbance(two_episodes)
    assert (two_episodes / SERIES_FILE).is_file() and d.bounds.tolist() == [[0, 39], [39, 68]]
    # The env replays what the file holds, episode by episode.
    env = GimbalTrackEnv(two_episodes, wind="recorded", recorded_episode=1, episode_steps=10)
    env.reset(seed=0)
    applied = []
    for _ in range(10):
        env.step(np.zeros(2, np.float32))
        applied.append((env._state.jitter_yaw_dps, env._state.jitter_pitch_dps))
    np.testing.assert_array_equal(applied, d.series(1)[:10])
    # Without --update the stored measurement is used as it is.
    assert main(["fidelity", str(two_episodes), "--json", str(tmp_path / "again.json"), "--seeds", "3"]) == 0
    assert json.loads((tmp_path / "again.json").read_text())["disturbance"] == report["disturbance"]


@pytest.mark.slow
def test_disturbance_measured_through_a_dataset_of_warped_real_frames(tmp_path, shared_data):
    """The must-show end to end: frames through h264 into a dataset, `fidelity --update`, the stored series."""
    from flightrl.dataset.writer import DatasetWriter
    from tests.factory import make_metadata
    from tests.shakefactory import warped_recording
    from tests.test_disturbance import PHOTO, gimbal_motion

    photo = cv2.resize(cv2.cvtColor(cv2.imread(str(shared_data(f"real/auair_subset/images/{PHOTO}"))),
                                    cv2.COLOR_BGR2RGB), (640, 360), interpolation=cv2.INTER_AREA)
    fps, n = 15, 300
    shake = known_shake(n, fps, seed=4)
    rec = warped_recording(photo, gimbal_motion(n, fps), shake, hfov_deg=50.0)
    root = tmp_path / "warped"
    with DatasetWriter(root, fps=fps, height=180, width=320, task="track the pad") as writer:
        for k in range(n):
            writer.add_frame(rec.frames[k], rec.state[k].astype(np.float32), rec.target[k], np.zeros(2, np.float32))
        writer.end_episode()
        meta = make_metadata(320, 180, fps, [n], rec.target)
        meta.camera.hfov_deg = 50.0
        writer.commit(meta)
    assert main(["fidelity", str(root), "--update", "--json", str(tmp_path / "r.json"), "--seeds", "30"]) == 0
    report = json.loads((tmp_path / "r.json").read_text())
    truth = shake.frame_rates()
    np.testing.assert_allclose(report["disturbance"]["rms_dps"], np.sqrt(np.mean(truth ** 2, 0)), rtol=0.15)
    for axis in range(2):
        for want in shake.tones_hz[axis]:
            assert min(abs(f - want) for f in report["disturbance"]["dominant_hz"][axis]) < 0.1 * want
    # wind="fitted" holds the measured spectrum (30 seeds): its power within 10 %, within 20 % in each band that
    # carries a fifth of an axis' power, within 2× in the weak ones. (In a 20 s clip with one gust a weak band
    # also holds the gust's chance overlap with the noise, which independent draws do not repeat; the 20 %
    # per band over 10 seeds of a 90 s measurement is tests/test_env_wind_recorded.py's.)
    bands = report["disturbance"]["band_power"]
    ratio, share = np.array(bands["ratio"]), np.array(bands["share"])
    total = np.sum(bands["fitted"], 1) / np.sum(bands["recorded"], 1)
    assert np.all(np.abs(total - 1.0) < 0.1), total
    assert np.all(np.abs(ratio[share >= 0.2] - 1.0) < 0.2) and np.all(np.abs(np.log2(ratio)) < 1.0), (ratio, share)
    series = load_disturbance(root).series(0)
    assert np.sqrt(np.mean((series - truth) ** 2)) < 0.15 * np.sqrt(np.mean(truth ** 2))
    assert load_flight(root).num_frames == n


def centre_rotation_truth(truth, width: int, height: int, share: float) -> np.ndarray:
    """(n − 1, 2) the sample flight's true disturbance: the rotation that moves the ground seen in the central
    ``share`` of the image as the true camera motion (the drone's drift included) does, minus the logged
    angles' change (the renderer logs the camera's angles, shake included, so the drift is what is left)."""
    from flightrl.fidelity.disturbance import kabsch

    f = truth.f_px
    gx, gy = np.meshgrid(np.linspace(-0.5, 0.5, 5) * share * width / f, np.linspace(-0.5, 0.5, 5) * share * height / f)
    rays_cam = np.stack([gx.ravel(), gy.ravel(), np.ones(25)], -1)
    fps = 1.0 / np.median(np.diff(truth.t))
    out = []
    for k in range(len(truth.t) - 1):
        pose = [rotation(truth.gimbal_yaw_deg[j], truth.gimbal_pitch_deg[j]) for j in (k, k + 1)]
        rays = rays_cam @ pose[0].T
        ground = truth.drone_xyz[k] + rays * (-truth.drone_xyz[k, 2] / rays[:, 2:3])
        seen = [(ground - truth.drone_xyz[j]) @ pose[i] for i, j in enumerate((k, k + 1))]
        r = kabsch(*(s / np.linalg.norm(s, axis=1, keepdims=True) for s in seen))
        change = gimbal_axes(cv2.Rodrigues(r.T)[0].ravel(), 0.5 * sum(truth.gimbal_pitch_deg[k:k + 2]))[:2]
        logged = np.array([truth.gimbal_yaw_deg[k + 1] - truth.gimbal_yaw_deg[k],
                           truth.gimbal_pitch_deg[k + 1] - truth.gimbal_pitch_deg[k]])
        out.append((change - logged) * fps)
    return np.array(out)


@pytest.mark.slow
def test_the_sample_flights_drift_is_its_measured_disturbance(tmp_path):
    """The renderer logs the camera's true angles (shake included) but not the drone's drift: the disturbance
    measured from its frames (JPEG, ingest, h264) is the drift's motion of the image, which the truth knows."""
    from flightrl.fidelity.disturbance import FlowSettings
    from flightrl.sample_flight import SampleTruth, sample_flight_path

    bag = sample_flight_path(tmp_path / "cache", seconds=10, fps=15, width=320, height=160)
    ds = tmp_path / "ds"
    assert main(["ingest", str(bag), "--out", str(ds), "--no-progress"]) == 0
    assert main(["fidelity", str(ds), "--update", "--seeds", "2"]) == 0
    measured = load_disturbance(ds).series(0)
    truth = centre_rotation_truth(SampleTruth.load(bag), 320, 160, FlowSettings().centre_share)
    rms = np.sqrt(np.mean(truth ** 2, 0))
    np.testing.assert_allclose(np.sqrt(np.mean(measured ** 2, 0)), rms, rtol=0.15)
    assert all(np.corrcoef(measured[:, j], truth[:, j])[0, 1] > 0.9 for j in range(2))


def test_reproduce_tests_the_recorded_and_fitted_winds_where_the_dataset_has_them(tmp_path):
    from flightrl.dataset.disturbance import MODEL_FILE
    from flightrl.train import reproduce as rp

    assert rp.generalisation_tests(tmp_path) == rp.GENERALISATION  # no measured disturbance
    (tmp_path / MODEL_FILE).parent.mkdir()
    (tmp_path / MODEL_FILE).write_text("{}")
    assert rp.generalisation_tests(tmp_path) == rp.GENERALISATION + rp.FIDELITY_TESTS
    row = {"wind": "fitted", "path": "square", "controller": "PID", **{k: 1.0 for k in rp.TABLE_COLUMNS[3:11]}}
    rows = {"pid": [row]}  # no paper numbers for a wind the paper never had
    assert rp.table_rows(rows, "fitted", "square", range(1, 13))[0]["paper_total_error"] is None


@pytest.mark.slow
def test_frames_without_texture_to_track_are_a_one_line_error_not_a_traceback(tmp_path, capsys):
    """Flat synthetic frames give optical flow nothing to track: no disturbance is measured (found with a
    bagfactory flight: numpy's pad raised on the empty series)."""
    from tests import bagfactory

    bag = bagfactory.WRITERS["ros1"](tmp_path / "f.bag", bagfactory.make_flight(40, width=160, height=120)).path
    out = tmp_path / "ds"
    assert main(["ingest", str(bag), "--out", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["fidelity", str(out)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "episode 0" in err[0] and "too few to fit a model" in err[0]
    assert not (out / SERIES_FILE).exists()
