"""Sync on constructed records: every expected value here is worked out by hand from the inputs."""

from __future__ import annotations

import numpy as np
import pytest

from flightrl.errors import SourceError
from flightrl.ingest.records import CommandRecord, DetectionRecord, GimbalRecord
from flightrl.ingest.sync import (
    SyncConfig,
    finite_difference_rates,
    format_report,
    interpolate_angles,
    split_episodes,
    stale_notes,
    synchronize,
)


def test_default_fps_is_the_rounded_camera_rate_and_tolerance_half_a_period():
    frames = np.arange(300) / 29.97
    result = synchronize(frames)
    assert result.fps == 30
    assert result.tolerance_s == pytest.approx(0.5 / 29.97)
    assert result.gap_s == pytest.approx(1.0)  # 5 periods is less than a second
    assert result.num_episodes == 1


def test_each_tick_takes_the_nearest_frame():
    # 10 Hz camera with jitter, resampled at 5 fps: ticks at 0, 0.2, 0.4, 0.6 from the first frame.
    frames = np.array([0.0, 0.09, 0.21, 0.28, 0.41, 0.52, 0.58])
    result = synchronize(frames, config=SyncConfig(fps=5, tolerance_s=0.05))
    np.testing.assert_allclose(result.tick_time, [0.0, 0.2, 0.4])
    assert result.frame_index.tolist() == [0, 2, 4]  # 0.21 beats 0.28 for the 0.2 tick
    # The clock ends at the last frame (0.58): no tick at 0.6 even though 0.58 is near it.
    assert result.streams["image"].dt_max_s == pytest.approx(0.01)


def test_out_of_order_stamps_map_back_to_source_order():
    frames = np.array([0.0, 0.2, 0.1, 0.3])  # source yields the 0.2 frame before the 0.1 frame
    result = synchronize(frames, config=SyncConfig(fps=10))
    assert result.frame_index.tolist() == [0, 2, 1, 3]
    np.testing.assert_allclose(result.frame_time, [0.0, 0.1, 0.2, 0.3])


def test_ticks_without_a_frame_within_tolerance_are_dropped():
    # 10 Hz, frames 4 and 5 missing (a 0.3 s hole, below the gap that would split the episode).
    frames = np.array([0.0, 0.1, 0.2, 0.3, 0.6, 0.7])
    result = synchronize(frames, config=SyncConfig(fps=10))
    np.testing.assert_allclose(result.tick_time, [0.0, 0.1, 0.2, 0.3, 0.6, 0.7])
    assert result.num_episodes == 1
    assert result.streams["image"].missing == 2  # the ticks at 0.4 and 0.5
    assert result.streams["image"].matched == 6
    assert result.streams["image"].match_rate == pytest.approx(6 / 8)


def test_a_camera_gap_longer_than_gap_s_starts_a_new_episode():
    frames = np.concatenate([np.arange(10) / 10, 5.0 + np.arange(5) / 10])
    result = synchronize(frames, config=SyncConfig(fps=10))
    assert result.episode.tolist() == [0] * 10 + [1] * 5
    # The second episode's clock starts at its own first frame.
    assert result.tick_time[10] == pytest.approx(5.0)
    assert [s.stop - s.start for s in result.episode_slices()] == [10, 5]
    assert split_episodes(np.array([0.0, 0.5, 2.0, 2.5]), gap_s=1.0).tolist() == [0, 0, 1, 1]


def test_yaw_is_interpolated_across_the_wrap():
    t = np.array([0.0, 1.0])
    angles = interpolate_angles(t, np.array([179.0, -179.0]), np.array([-30.0, -50.0]), np.array([0.5, 0.25]))
    np.testing.assert_allclose(angles, [[180.0, -40.0], [179.5, -35.0]])
    frames = np.arange(11) / 10
    gimbal = [GimbalRecord(t=0.0, yaw_deg=179.0, pitch_deg=-30.0), GimbalRecord(t=1.0, yaw_deg=-179.0, pitch_deg=-50.0)]
    result = synchronize(frames, gimbal=gimbal, config=SyncConfig(fps=10))
    np.testing.assert_allclose(result.angles[:, 0], 179.0 + 2.0 * frames)  # unwrapped: 179 … 181
    np.testing.assert_allclose(result.angles[:, 1], -30.0 - 20.0 * frames)


def test_detections_same_frame_nearest_within_tolerance_or_none():
    frames = np.arange(5) / 10  # tolerance 0.05 s
    detections = [
        DetectionRecord(t=0.0004),  # same frame as 0.0 (within 1 ms)
        DetectionRecord(t=0.13),    # 0.03 from frame 0.1: within tolerance
        DetectionRecord(t=0.27),    # 0.07 from 0.2 and 0.03 from 0.3: goes to 0.3
        DetectionRecord(t=0.46),    # 0.06 from 0.4 and 0.04 from 0.5 (past the last frame): none for 0.4
    ]
    result = synchronize(frames, detections=detections, config=SyncConfig(fps=10))
    assert result.detection_index.tolist() == [0, 1, -1, 2, -1]
    s = result.streams["detections"]
    assert (s.messages, s.matched, s.missing) == (4, 3, 2)
    assert s.dt_max_s == pytest.approx(0.03)


def test_commands_in_effect_mid_step_within_their_tolerance():
    frames = np.arange(7) / 10
    commands = [CommandRecord(t=0.05, yaw_rate_dps=10.0, pitch_rate_dps=-1.0),
                CommandRecord(t=0.26, yaw_rate_dps=20.0, pitch_rate_dps=-2.0)]
    result = synchronize(frames, commands=commands, config=SyncConfig(fps=10, command_tolerance_s=0.1))
    # Each frame t takes the latest command at or before t + 0.05 (the middle of its step), if at most 0.1 s
    # old: 0.0 and 0.1 the first (ages 0, 0.1); 0.2 none yet of the second (0.26 > 0.25) and the first is 0.2
    # old: stale; 0.3 the second (age 0.09); 0.4 on stale; nothing is missing (a command exists before each).
    assert result.command_valid.tolist() == [True, True, False, True, False, False, False]
    np.testing.assert_allclose(result.command[:, 0], [10, 10, 0, 20, 0, 0, 0])
    s = result.streams["command"]
    assert (s.matched, s.stale, s.missing) == (3, 4, 0)


def test_each_frame_gets_the_command_that_answers_it():
    """An onboard tracker sees frame k and commands 0.3 of a frame later: row k's action is that command,
    not the answer to frame k − 1 (the one still in effect at frame k's instant)."""
    fps = 15
    frames = np.arange(20) / fps
    commands = [CommandRecord(t=t + 0.3 / fps, yaw_rate_dps=float(k), pitch_rate_dps=-float(k))
                for k, t in enumerate(frames)]
    result = synchronize(frames, commands=commands, config=SyncConfig(fps=fps))
    assert result.command_valid.all()
    np.testing.assert_array_equal(result.command[:, 0], np.arange(20))


def test_report_numbers_for_a_constructed_case():
    frames = np.arange(10) / 10  # 10 frames, 10 Hz, no jitter
    # Gimbal at 5 Hz, 0.02 s late: each frame's nearest sample is 0.02 or 0.08 away (tolerance 0.05).
    gimbal = [GimbalRecord(t=0.02 + 0.2 * k, yaw_deg=float(k), pitch_deg=-90.0) for k in range(5)]
    result = synchronize(frames, gimbal=gimbal, config=SyncConfig(fps=10))
    s = result.streams["gimbal"]
    assert s.messages == 5
    # Frames at 0.0, 0.2, ..., 0.8 are 0.02 from a sample; 0.1, 0.3, 0.5, 0.7 are 0.08 (stale,
    # interpolated); 0.9 is after the last sample (0.82) by 0.08: held, so missing.
    assert (s.matched, s.stale, s.missing) == (5, 4, 1)
    assert s.match_rate == pytest.approx(0.5)
    assert s.dt_median_s == pytest.approx(0.05)
    assert s.dt_max_s == pytest.approx(0.08)
    assert s.dt_p95_s == pytest.approx(0.08)
    image = result.streams["image"]
    assert (image.messages, image.matched, image.missing, image.dt_max_s) == (10, 10, 0, 0.0)
    table = format_report(result.streams, {"image": "/cam", "gimbal": "/gimbal"})
    assert "/gimbal" in table and "50.0%" in table


def test_finite_difference_rates_stay_inside_each_episode():
    tick = np.array([0.0, 0.1, 0.2, 5.0, 5.1])
    angles = np.array([[0.0, 0.0], [1.0, -2.0], [2.0, -4.0], [100.0, 0.0], [100.5, 0.0]])
    rates = finite_difference_rates(tick, angles, np.array([0, 0, 0, 1, 1]))
    np.testing.assert_allclose(rates, [[10, -20], [10, -20], [10, -20], [5, 0], [5, 0]])


def test_no_frames_or_no_usable_rate_is_a_clear_error():
    with pytest.raises(SourceError, match="no camera frames"):
        synchronize([])
    with pytest.raises(SourceError, match="--fps"):
        synchronize([1.0])  # one frame: no rate to measure


def test_a_sparse_gimbal_log_is_said_and_a_dense_one_is_not():
    """Two telemetry rows 2 s apart still cover a 2 s video (found by the long fuzz tier, csv #295): every frame
    in between is interpolated across the gap, and ingest says so."""
    frames = np.arange(21) / 10
    sparse = [GimbalRecord(t=0.0, yaw_deg=105.0, pitch_deg=-30.0), GimbalRecord(t=2.0, yaw_deg=105.5, pitch_deg=-30.0)]
    notes = stale_notes(synchronize(frames, gimbal=sparse, config=SyncConfig(fps=10)).streams)
    assert len(notes) == 1 and notes[0].startswith("gimbal: 19 of 21 frames") and "interpolated" in notes[0]
    dense = [GimbalRecord(t=float(t), yaw_deg=105.0, pitch_deg=-30.0) for t in frames]
    assert stale_notes(synchronize(frames, gimbal=dense, config=SyncConfig(fps=10)).streams) == []
