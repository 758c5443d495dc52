"""The one-target tracker on constructed box sequences, and the detection statistics."""

from __future__ import annotations

import numpy as np
import pytest

from flightrl.dataset import schema
from flightrl.ingest.detect import TargetTracker, detection_stats
from flightrl.ingest.detect.stats import run_lengths
from flightrl.ingest.detect.tracker import target_rows, track_boxes
from flightrl.ingest.records import Box

SIZE = (960, 480)


def moving_target(n: int, *, start=(200.0, 240.0), velocity=(6.0, 1.5), size=(60.0, 50.0), cls="pad"):
    return [
        Box(start[0] + velocity[0] * i, start[1] + velocity[1] * i, *size, confidence=0.8, class_id=cls)
        for i in range(n)
    ]


def test_keeps_identity_across_a_gap_of_ten_missed_frames():
    truth = moving_target(40)
    # A decoy elsewhere all along; the target itself is missed on frames 15..24.
    decoy = [Box(800.0, 100.0, 60.0, 50.0, confidence=0.7, class_id="pad")] * 40
    frames = [[t, d] if not 15 <= i < 25 else [d] for i, (t, d) in enumerate(zip(truth, decoy, strict=True))]
    out = track_boxes(frames, SIZE, TargetTracker(max_missed=30))
    assert all(out[i] is None for i in range(15, 25))  # None while lost, never the decoy
    assert all(out[i] == truth[i] for i in [*range(15), *range(25, 40)])


def test_a_gap_longer_than_max_missed_acquires_a_new_target():
    truth = moving_target(30)
    other = Box(800.0, 100.0, 60.0, 50.0, confidence=0.9, class_id="pad")
    frames = [[t] for t in truth[:10]] + [[] for _ in range(6)] + [[other]] * 5
    out = track_boxes(frames, SIZE, TargetTracker(max_missed=5))
    assert out[:10] == truth[:10] and out[10:16] == [None] * 6
    assert out[16:] == [other] * 5  # the old target is gone: the next box starts a new one
    # With a longer tolerance the same far-away box is not taken for the old target.
    out = track_boxes(frames, SIZE, TargetTracker(max_missed=30))
    assert out[16:] == [None] * 5


def test_smaller_more_confident_distractor_does_not_steal_the_identity():
    truth = moving_target(30)
    frames = []
    for i, t in enumerate(truth):
        boxes = [t]
        if i >= 5:  # a smaller, more confident box appears close by, then crosses the target
            boxes.insert(
                0, Box(t.cx + 80 - 8 * (i - 5), t.cy + 10, 35.0, 30.0, confidence=0.99, class_id="pad")
            )
        frames.append(boxes)
    out = track_boxes(frames, SIZE)
    assert out == truth


def test_prediction_beats_a_same_size_box_at_the_old_position():
    # The target moves fast; a same-size decoy sits where the target was 3 frames ago.
    truth = moving_target(20, velocity=(25.0, 0.0))
    frames = [[t] for t in truth[:8]]
    for t in truth[8:]:
        frames.append([Box(truth[5].cx, truth[5].cy, t.w, t.h, confidence=0.95, class_id="pad"), t])
    assert track_boxes(frames, SIZE) == truth


def test_target_class_is_chosen_over_a_more_confident_other_class():
    person = moving_target(10, start=(500.0, 200.0), cls="person")
    pad = moving_target(10, cls="pad")
    frames = [[Box(p.cx, p.cy, p.w, p.h, 0.95, p.class_id), q] for p, q in zip(person, pad, strict=True)]
    assert track_boxes(frames, SIZE, TargetTracker(target_class="pad")) == pad
    assert track_boxes(frames, SIZE, TargetTracker()) == [
        Box(p.cx, p.cy, p.w, p.h, 0.95, "person") for p in person
    ]
    # Without any box of the class, nothing is tracked.
    assert track_boxes([[b] for b in person], SIZE, TargetTracker(target_class="pad")) == [None] * 10


def test_a_one_frame_false_detection_at_the_start_is_replaced():
    truth = moving_target(20)
    ghost = Box(850.0, 60.0, 30.0, 30.0, confidence=0.3, class_id="pad")
    frames = [[ghost]] + [[t] for t in truth[1:]]
    out = track_boxes(frames, SIZE)
    assert out[0] == ghost  # online, the first frame cannot know better
    assert out[1:] == truth[1:]  # but the unconfirmed pick gives way at its first miss
    # Once confirmed, the identity holds: the same far box later is not taken.
    frames = [[t] for t in truth[:10]] + [[ghost]] * 5
    assert track_boxes(frames, SIZE)[10:] == [None] * 5


def test_reset_starts_a_new_episode():
    tracker = TargetTracker()
    first, second = moving_target(5), moving_target(5, start=(800.0, 100.0), size=(20.0, 20.0))
    assert [tracker.update([b], SIZE) for b in first] == first
    assert tracker.update([second[0]], SIZE) is None  # far away and much smaller: not the target
    tracker.reset()
    assert [tracker.update([b], SIZE) for b in second] == second


def test_target_rows_follow_the_schema():
    rows = target_rows([Box(480.0, 120.0, 96.0, 48.0, 0.7), None], SIZE)
    assert rows.shape == (2, len(schema.TARGET_NAMES))
    np.testing.assert_allclose(rows[0, [schema.TX, schema.TY, schema.TW, schema.TH]], [0.5, 0.25, 0.1, 0.1])
    assert rows[0, schema.TCONF] == pytest.approx(0.7) and rows[0, schema.TVIS] == 1
    assert not rows[1].any()


# --- detection statistics ------------------------------------------------------------------------


def synthetic_target(n=4000, sigma=0.004, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    target = np.zeros((n, 6))
    target[:, schema.TX] = 0.5 + 0.3 * np.sin(t / 80) + rng.normal(0, sigma, n)
    target[:, schema.TY] = 0.5 + 0.2 * np.cos(t / 60) + rng.normal(0, sigma, n)
    target[:, schema.TW] = rng.normal(0.1, 0.01, n)
    target[:, schema.TH] = rng.normal(0.2, 0.02, n)
    target[:, schema.TCONF] = rng.uniform(0.5, 0.9, n)
    target[:, schema.TVIS] = 1
    return target


def hide(target, frames):
    target[frames] = 0
    return target


def test_stats_measure_jitter_sizes_and_confidence():
    target = synthetic_target(sigma=0.004)
    stats = detection_stats(target)
    assert stats.frames == stats.visible_frames == 4000 and stats.miss_rate == 0
    assert stats.center_jitter == pytest.approx(0.004, rel=0.1)  # motion removed, noise kept
    assert stats.box_width_mean == pytest.approx(0.1, abs=0.002)
    assert stats.box_width_std == pytest.approx(0.01, rel=0.1)
    assert stats.box_height_std == pytest.approx(0.02, rel=0.1)
    assert stats.confidence_mean == pytest.approx(0.7, abs=0.01)
    assert stats.confidence_std == pytest.approx(0.4 / np.sqrt(12), rel=0.1)
    assert detection_stats(synthetic_target(sigma=0.0)).center_jitter < 1e-4  # smooth motion only


def test_stats_count_misses_and_runs_per_episode():
    target = hide(synthetic_target(n=100), [*range(10, 13), 40, *range(95, 100)])
    stats = detection_stats(target)
    assert stats.visible_frames == 91 and stats.miss_rate == pytest.approx(0.09)
    assert stats.mean_miss_run == pytest.approx((3 + 1 + 5) / 3)
    # The same misses split by an episode boundary at frame 11: the first run is two runs.
    split = detection_stats(target, episode_bounds=[(0, 11), (11, 100)])
    assert split.mean_miss_run == pytest.approx((1 + 2 + 1 + 5) / 4)
    # Invisible frames never enter the box statistics.
    assert stats.box_width_mean == pytest.approx(target[target[:, schema.TVIS] > 0, schema.TW].mean())


def test_stats_of_no_detections():
    stats = detection_stats(np.zeros((50, 6)))
    assert stats.miss_rate == 1 and stats.visible_frames == 0 and stats.mean_miss_run == 50
    assert stats.center_jitter == 0 and stats.box_width_mean == 0
    assert detection_stats(np.zeros((0, 6))).frames == 0


def test_run_lengths():
    assert run_lengths(np.array([1, 1, 0, 1, 0, 0, 0, 1, 1, 1], bool)).tolist() == [2, 1, 3]
    assert run_lengths(np.zeros(4, bool)).tolist() == []
