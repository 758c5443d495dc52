"""Wind ``recorded`` and ``fitted`` (the dataset's measured camera disturbance) and path ``fitted``.

``recorded`` must replay the measured series exactly (looped past its end); ``fitted`` must hold the
fitted spectrum in every band (within 20 %, mean of 10 seeds); both must be the same in the single
and the vector env, and must leave the paper's winds untouched.
"""

from __future__ import annotations

import shutil

import gymnasium
import numpy as np
import pytest

import flightrl  # noqa: F401  (registers flightrl/GimbalTrack-v0)
from flightrl.dataset.disturbance import (
    MODEL_FILE,
    Disturbance,
    EpisodeDisturbance,
    load_disturbance,
    save_disturbance,
)
from flightrl.dataset.load import load_flight
from flightrl.env import noise, target
from flightrl.env.config import make_config
from flightrl.env.gimbal_env import GimbalTrackEnv
from flightrl.env.sim import World
from flightrl.env.spectral import periodogram
from flightrl.env.vector_env import GimbalTrackVectorEnv
from flightrl.errors import DatasetError
from flightrl.fidelity.spectrum import band_powers, fit_axis
from tests.shakefactory import known_shake


def measured(flight, fps: float) -> Disturbance:
    """A disturbance file for ``flight``: its episodes' rows of a known shake, and the model fitted to 90 s of it."""
    shake = known_shake(900, fps, seed=5)
    rows = [n - 1 for n in (stop - start for start, stop in flight.episode_bounds)]
    bounds = np.stack([np.cumsum([0] + rows[:-1]), np.cumsum(rows)], 1)
    series = np.concatenate([shake.rate_dps[:r] for r in rows])
    yaw, pitch = (fit_axis(shake.rate_dps[:, j], fps) for j in range(2))
    episodes = [EpisodeDisturbance(ep, r, 1.0, yaw, pitch) for ep, r in enumerate(rows)]
    return Disturbance(fps=fps, rate_dps=series, roll_dps=np.zeros(len(series)), valid=np.ones(len(series), bool),
                       bounds=bounds, episodes=episodes, method={"test": "known shake"})


@pytest.fixture(scope="module")
def dataset(env_dataset_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("wind_recorded") / "ds"
    shutil.copytree(env_dataset_dir, root)
    flight = load_flight(root)
    save_disturbance(root, measured(flight, flight.fps))
    return root


@pytest.fixture(scope="module")
def flight(dataset):
    return load_flight(dataset)


def jitter_series(env, steps: int, action=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """The camera disturbance the sim applied at steps 1 … steps, and the yaw/pitch angles after each."""
    jitter, angles = [], []
    for _ in range(steps):
        env.step(np.asarray(action, np.float32))
        s = env.unwrapped._state
        jitter.append((s.jitter_yaw_dps, s.jitter_pitch_dps))
        angles.append((s.yaw, s.pitch))
    return np.array(jitter), np.array(angles)


def test_the_side_file_round_trips_and_a_changed_series_is_refused(dataset, flight):
    d = load_disturbance(dataset)
    assert d.fps == flight.fps and d.series(0).shape == (flight.num_frames - 1, 2)
    assert d.episodes[0].yaw.tone_hz and d.episodes[0].yaw.band_power
    broken = measured(flight, flight.fps)
    broken.rate_dps = broken.rate_dps + 1.0
    other = dataset.parent / "other"
    shutil.copytree(dataset, other)
    save_disturbance(other, broken)
    (other / MODEL_FILE).write_text((dataset / MODEL_FILE).read_text())  # a model of another series
    with pytest.raises(DatasetError, match="not the one its model describes"):
        load_disturbance(other)


def test_recorded_wind_replays_the_measured_series_exactly_and_loops(flight):
    env = gymnasium.make("flightrl/GimbalTrack-v0", dataset=flight, wind="recorded", path="square", episode_steps=100,
                         terminate_on_out_of_frame=False)
    env.reset(seed=0)
    series = load_disturbance(flight.root).series(0)
    jitter, angles = jitter_series(env, 100)
    want = series[np.arange(100) % len(series)]  # step t replays row t − 1, looped after 39 rows
    np.testing.assert_array_equal(jitter, want)
    # With the servo at rest the gimbal turns by the disturbance alone; the airframe does not drift.
    dt = env.unwrapped.config.dt
    steps = np.diff(np.vstack([[0.0, -60.0], angles]), axis=0)
    np.testing.assert_allclose(steps, want * dt, rtol=1e-9, atol=1e-12)
    info = env.unwrapped._info()
    assert not info["wind_force"].any() and info["drone_pos"][:2].tolist() == [0.0, 0.0]


def test_disturbance_scale_scales_it(flight):
    env = GimbalTrackEnv(flight, wind="recorded", episode_steps=20, disturbance_scale=0.5)
    env.reset(seed=1)
    jitter, _ = jitter_series(env, 20)
    np.testing.assert_array_equal(jitter, 0.5 * load_disturbance(flight.root).series(0)[:20])


@pytest.mark.parametrize("wind,path", [("recorded", "square"), ("fitted", "circle"), ("fitted", "recorded"),
                                       ("continuous", "fitted")])
def test_vector_env_equals_single_envs(flight, wind, path):
    n, steps = 3, 60
    vec = GimbalTrackVectorEnv(n, flight, wind=wind, path=path, episode_steps=25)
    singles = [GimbalTrackEnv(flight, wind=wind, path=path, episode_steps=25) for _ in range(n)]
    obs = vec.reset(seed=7)[0]
    want = np.stack([e.reset(seed=7 + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_array_equal(obs, want)
    rng = np.random.default_rng(0)
    for _ in range(steps):
        actions = rng.uniform(-0.3, 0.3, (n, 2)).astype(np.float32)
        obs, reward, term, trunc, _ = vec.step(actions)
        for i, e in enumerate(singles):
            o, r, te, tr, _ = e.step(actions[i])
            if te or tr:
                o, _ = e.reset()
            np.testing.assert_array_equal(obs[i], o)
            assert reward[i] == r and term[i] == te and trunc[i] == tr


@pytest.mark.slow
def test_fitted_wind_holds_the_fitted_spectrum_in_every_band_over_10_seeds(flight):
    steps = 1200
    env = GimbalTrackEnv(flight, wind="fitted", path="square", episode_steps=steps, terminate_on_out_of_frame=False)
    model = load_disturbance(flight.root).episodes[0]
    powers, draws = [], []
    for seed in range(10):
        env.reset(seed=seed)
        jitter, _ = jitter_series(env, steps)
        draws.append(jitter)
        freq, psd = periodogram(jitter.T, flight.fps)
        powers.append(band_powers(freq, psd, model.yaw.band_edges_hz))
    ratio = np.mean(powers, 0) / np.array([model.yaw.band_power, model.pitch.band_power])
    assert np.all(np.abs(ratio - 1.0) < 0.2), ratio
    assert not np.allclose(draws[0], draws[1])  # new series per seed
    env.reset(seed=3)
    np.testing.assert_array_equal(jitter_series(env, steps)[0], draws[3])  # the same seed, the same series
    for axis, m in enumerate((model.yaw, model.pitch)):
        pooled = np.concatenate([d[:, axis] for d in draws])
        assert np.sqrt(np.mean(pooled ** 2)) == pytest.approx(m.rms_dps, rel=0.15)


def test_paper_winds_carry_no_camera_disturbance(flight):
    key, t = np.uint64(11), np.arange(200)
    for wind in ("none", "single", "continuous", "mixed"):
        w = World(make_config(flight, wind=wind), flight)
        inputs = w.step_inputs(key, w.plan(key), t)
        assert not w.params.camera_disturbance and not inputs.dist_yaw.any() and not inputs.dist_pitch.any()


def test_a_dataset_without_a_measured_disturbance_says_how_to_measure_it(env_flight):
    with pytest.raises(DatasetError, match="measured disturbance") as err:
        GimbalTrackEnv(env_flight, wind="fitted")
    assert "flightrl fidelity" in err.value.fix


def test_fitted_path_draws_new_tracks_with_the_recorded_spectrum(flight):
    meta = flight.metadata
    tracks = target.recorded_tracks(flight, altitude_m=meta.altitude_m, hfov_deg=meta.camera.hfov_deg)
    recorded = target.lowpass(tracks[0].xy, flight.fps)
    w = World(make_config(flight, path="fitted", episode_steps=400), flight)
    keys = noise.key_from_rng(np.random.default_rng(2), 10)
    t = np.arange(401)
    paths = np.stack([np.stack(w.target_xy(None, t, k), -1) for k in keys])  # (seeds, steps, 2)
    assert not np.allclose(paths[0], paths[1])
    np.testing.assert_array_equal(paths[4], np.stack(w.target_xy(None, t, keys[4]), -1))
    velocity = np.diff(paths, axis=1) * flight.fps
    want = np.diff(recorded, axis=0) * flight.fps  # the recorded target's speed, low-passed like the fit
    np.testing.assert_allclose(np.sqrt(np.mean(velocity ** 2, (0, 1))), np.sqrt(np.mean(want ** 2, 0)), rtol=0.2)
    assert np.abs(paths - np.array(w.center)).max() < 10.0  # it wanders around the aim point, never away
