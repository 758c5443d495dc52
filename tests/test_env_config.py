"""EnvConfig: defaults from the dataset, JSON round trip, and clear errors for bad names and missing data."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from flightrl.env.config import EnvConfig, make_config
from flightrl.env.gimbal_env import GimbalTrackEnv
from flightrl.env.rewards import REWARD_MODES
from flightrl.env.target import PATHS
from flightrl.env.transitions import transitions_from_dataset
from flightrl.env.vector_env import GimbalTrackVectorEnv
from flightrl.env.wind import WIND_MODES
from flightrl.errors import ConfigError, DatasetError, FlightrlError


@pytest.fixture(scope="module")
def flight(env_flight):
    return env_flight


def without_boxes(flight):
    """The same real dataset as if its detector had never seen the target."""
    meta = flight.metadata
    stats = dataclasses.replace(meta.detector.stats, visible_frames=0, miss_rate=1.0)
    metadata = dataclasses.replace(meta, detector=dataclasses.replace(meta.detector, stats=stats))
    return dataclasses.replace(flight, target=np.zeros_like(flight.target), metadata=metadata)


def with_fixed_angles(flight):
    meta = flight.metadata
    gimbal = dataclasses.replace(meta.gimbal, angles_source="fixed", fixed_angles_deg=(0.0, -90.0))
    state = np.tile(np.array([[0.0, -90.0]], np.float32), (flight.num_frames, 1))
    return dataclasses.replace(flight, state=state, action=np.zeros_like(flight.action),
                               metadata=dataclasses.replace(meta, gimbal=gimbal))


def test_defaults_come_from_the_dataset_and_the_reward_mode(flight):
    meta = flight.metadata
    cfg = make_config(flight)
    assert (cfg.fps, cfg.width, cfg.height) == (flight.fps, flight.width, flight.height)
    assert (cfg.hfov_deg, cfg.altitude_m) == (meta.camera.hfov_deg, meta.altitude_m)
    assert cfg.pitch_limits_deg == (meta.gimbal.pitch_min_deg, meta.gimbal.pitch_max_deg)
    lap_s = 4 * math.sqrt(cfg.square_area_m2) / cfg.target_speed_mps
    assert cfg.episode_steps == round(lap_s * flight.fps)
    assert make_config(flight, reward_mode="3").terminate_on_engage is True
    assert make_config(flight, reward_mode="6").terminate_on_engage is False
    assert make_config(flight, reward_mode="6", terminate_on_engage=True).terminate_on_engage is True
    assert make_config(flight, altitude_m=5.0, fps=30.0).altitude_m == 5.0
    env = GimbalTrackEnv(flight, path="circle", config=EnvConfig(wind="none", reward_mode="5"), reward_mode="7")
    assert (env.config.path, env.config.wind, env.config.reward_mode) == ("circle", "none", "7")
    assert env.metadata["render_fps"] == flight.fps


def test_config_round_trips_through_json(flight):
    cfg = make_config(flight, reward_mode="table2", wind="mixed", path="figure8", pitch_limits_deg=(-100.0, 30.0))
    again = EnvConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg
    assert make_config(flight, again) == cfg
    with pytest.raises(ConfigError, match="unknown env config keys"):
        EnvConfig.from_dict({**cfg.to_dict(), "colour": "red"})


@pytest.mark.parametrize("kind,choices", [("reward_mode", REWARD_MODES), ("wind", WIND_MODES), ("path", PATHS)])
def test_unknown_names_raise_errors_listing_the_choices(flight, kind, choices):
    with pytest.raises(ConfigError) as err:
        GimbalTrackEnv(flight, **{kind: "hurricane"})
    assert "hurricane" in str(err.value)
    assert all(choice in err.value.fix for choice in choices)


def test_bad_options_and_numbers_are_config_errors(flight):
    with pytest.raises(ConfigError, match="unknown env option") as err:
        GimbalTrackVectorEnv(2, flight, wind_speed=3)
    assert "wind_force_n" in err.value.fix
    with pytest.raises(ConfigError, match="max_rate_dps"):
        make_config(flight, max_rate_dps=0.0)
    with pytest.raises(ConfigError, match="nominal_pitch_deg"):
        make_config(flight, nominal_pitch_deg=10.0)
    with pytest.raises(ConfigError, match="too stiff"):
        make_config(flight, hold_stiffness_n_per_m=5000.0)


def test_a_dataset_without_boxes_says_what_is_missing(flight):
    blind = without_boxes(flight)
    with pytest.raises(DatasetError, match="no detections") as err:
        GimbalTrackEnv(blind)
    assert "detection_noise=False" in err.value.fix
    env = GimbalTrackEnv(blind, detection_noise=False)  # a simulated path needs no recorded boxes
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    with pytest.raises(DatasetError, match="recorded.*boxed"):
        GimbalTrackEnv(blind, path="recorded", detection_noise=False)
    with pytest.raises(DatasetError, match="no episode has two frames"):
        transitions_from_dataset(blind)


def test_fixed_gimbal_angles_allow_simulated_and_recorded_paths_but_no_transitions(flight):
    fixed = with_fixed_angles(flight)
    for path in ("square", "recorded"):  # recorded: the boxes are reprojected through the fixed pose
        env = GimbalTrackEnv(fixed, path=path)
        obs, _ = env.reset(seed=0)
        env.step(np.zeros(2, np.float32))
    assert env.unwrapped.config.path == "recorded" and obs[6] == pytest.approx((-90 - (-20)) / 90)
    with pytest.raises(DatasetError, match="angles were not recorded") as err:
        transitions_from_dataset(fixed)
    assert "--gimbal-topic" in err.value.fix


def test_missing_dataset_and_bad_recorded_episode_are_flightrl_errors(tmp_path, flight):
    with pytest.raises(FlightrlError, match="not a LeRobot dataset"):
        GimbalTrackEnv(tmp_path / "nowhere")
    with pytest.raises(DatasetError, match="episode 5") as err:
        GimbalTrackEnv(flight, path="recorded", recorded_episode=5)
    assert "0" in err.value.fix
