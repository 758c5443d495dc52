"""``--detector pad`` through a flight: a found pad followed in a window around it, the whole frame
searched on a cadence (``flightrl.ingest.detect.pad_follow``).

The flights are pads rendered with exact boxes into a textured ground that moves with them
(``pad_styles.render_flight``: drift, turn, altitude change, and a stretch out of view)."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from flightrl.ingest.detect import make_detector
from flightrl.ingest.detect.pad import PadDetector
from flightrl.ingest.detect.pad_follow import FollowConfig, PadFollower
from flightrl.ingest.detect.pad_styles import (
    PAD_STYLES,
    SceneParams,
    decode_jpeg,
    draw_scene_params,
    render_flight,
    render_scene,
)
from flightrl.ingest.records import Box
from tests.test_detect_pad import background, iou

WIDTH, HEIGHT = 960, 480


def flight(style: str, frames: int = 90, seed: int = 0, size: float = 80.0, leave=(0.55, 0.65)):
    """(RGB frames as decoded from their JPEGs, (frames, 4) true boxes, NaN out of view): 3 s at 30 fps
    of a camera drifting over the pad, its motion repeating every 90 frames."""
    rng = np.random.default_rng(seed)
    params = SceneParams(style, size, 20.0, 15.0, 8.0, (480.0, 240.0), 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 2.0, 80)
    jpegs, truth = render_flight(background(rng, WIDTH, HEIGHT), params, frames, rng, leave=leave, period=90)
    return [decode_jpeg(j) for j in jpegs], truth


class Counting(PadDetector):
    """The pad detector, counting the whole frames it is asked to search (windows are smaller)."""

    whole = 0
    windows = 0

    def detect_one(self, image, frame_width=None):
        self.whole += image.shape[:2] == (HEIGHT, WIDTH)
        self.windows += image.shape[:2] != (HEIGHT, WIDTH)
        return super().detect_one(image, frame_width)


def found(boxes, truth) -> np.ndarray:
    """Per frame: a box with IoU ≥ 0.5 with the true one (False where the pad is out of view)."""
    return np.array([not np.isnan(t[0]) and any(iou(b, t) >= 0.5 for b in bs) for bs, t in zip(boxes, truth, strict=True)])


@pytest.mark.slow
@pytest.mark.parametrize("style", ["h_dark_square", "fiducial", "platform_disc"])
def test_a_followed_pad_is_found_as_often_as_by_searching_every_frame_at_a_fraction_of_the_searches(style):
    frames, truth = flight(style)
    in_view = ~np.isnan(truth[:, 0])
    every = found([PadDetector(threads=1).detect_one(f) for f in frames], truth)
    counting = Counting(threads=1)
    boxes = PadFollower(counting).detect_flight(frames)
    followed = found(boxes, truth)
    print(f"{style}: every frame {every[in_view].mean():.1%}, followed {followed[in_view].mean():.1%}, "
          f"{counting.whole} whole-frame searches of {len(frames)} frames")
    assert followed[in_view].mean() >= max(every[in_view].mean() - 0.02, 0.6)
    assert counting.whole <= 10  # against 90: every 60 frames while followed, every 8 after it left the view
    assert not any(boxes[t] for t in np.flatnonzero(~in_view))  # no box where the pad is out of view


@pytest.mark.slow
def test_the_whole_frame_is_searched_half_as_often_while_no_pad_has_been_seen_for_a_while():
    """Through frames without a pad the whole-frame searches are the CPU; ``idle_after`` frames after a pad was last
    followed (or after the flight's start) they slow from ``search_every`` to ``idle_search_every``, and speed up
    again once a pad has been seen."""
    config = FollowConfig()
    ground = background(np.random.default_rng(3), WIDTH, HEIGHT)
    counting = Counting(threads=1)
    follower = PadFollower(counting)
    searches = []  # per batch of the pad-free flight
    for _ in range(6):
        before = counting.whole
        assert not any(follower.detect([ground] * follower.batch_frames))
        searches.append(counting.whole - before)
    idle_from = -(-config.idle_after // follower.batch_frames)  # the first batch wholly past idle_after
    assert searches[0] == follower.batch_frames // config.search_every  # a flight starts at the active cadence
    assert searches[idle_from:] == [follower.batch_frames // config.idle_search_every] * (6 - idle_from)
    # a pad in view for the first 30 frames, then gone: the searches come every search_every frames for idle_after
    frames, truth = flight("h_dark_square", frames=30)
    frames += [ground] * 96
    counting, slow = Counting(threads=1), Counting(threads=1)
    boxes = PadFollower(counting).detect_flight(frames)
    assert found(boxes[:30], truth)[~np.isnan(truth[:, 0])].mean() >= 0.8 and not any(boxes[40:])
    PadFollower(slow, replace(config, search_every=config.idle_search_every)).detect_flight(frames)
    assert counting.whole >= slow.whole + config.idle_after // config.search_every // 2  # 12 against 8


@pytest.mark.slow
@pytest.mark.parametrize("style", ["h_light_square", "platform_square"])
def test_between_window_searches_a_followed_pad_is_found_by_its_look(style):
    """The detector searches a followed pad's window in one frame of ``verify_every``; in the others the pad's
    look where it last found it is matched: as many pads found, the box on the pad, a fraction of the searches."""
    frames, truth = flight(style, seed=5)
    in_view = ~np.isnan(truth[:, 0])
    runs = {}
    for verify_every in (1, FollowConfig().verify_every):
        counting = Counting(threads=1)
        boxes = PadFollower(counting, FollowConfig(verify_every=verify_every)).detect_flight(frames)
        runs[verify_every] = found(boxes, truth)[in_view].mean(), counting.windows, boxes
    (searched, windows, _), (matched, fewer, boxes) = runs.values()
    print(f"{style}: recall {searched:.1%} with a window searched every frame ({windows}), {matched:.1%} matching "
          f"between ({fewer})")
    assert matched >= searched - 0.02 and matched >= 0.8
    assert fewer <= 0.4 * windows
    assert not any(boxes[t] for t in np.flatnonzero(~in_view))


@pytest.mark.slow
def test_a_match_that_fails_leaves_the_window_to_the_detector():
    frames, _ = flight("h_dark_disc", frames=48, seed=6)
    never = PadFollower(PadDetector(threads=1), FollowConfig(min_match=1.01)).detect_flight(frames)  # no match can
    assert never == PadFollower(PadDetector(threads=1), FollowConfig(verify_every=1)).detect_flight(frames)
    assert any(never)


def test_a_look_is_matched_where_the_pad_moved_and_not_where_it_leaves_the_frame():
    frames, truth = flight("h_dark_square", frames=1, leave=(1, 1))
    follower = PadFollower(PadDetector(threads=1))
    cx, cy, w, h = truth[0]
    pad = Box(cx, cy, w, h, confidence=0.8)
    look = follower._look(frames[0], pad)
    moved = np.roll(frames[0], (7, -5), axis=(0, 1))  # the pad 5 px left and 7 px down
    box = follower._matched(moved, pad, look)
    assert box is not None and abs(box.cx - (cx - 5)) <= 1.5 and abs(box.cy - (cy + 7)) <= 1.5
    assert box.w == pytest.approx(w) and 0.7 * 0.8 <= box.confidence <= 0.8
    shift = int(cx - w / 4)  # a quarter of the pad beyond the frame's left edge
    leaving = np.roll(frames[0], -shift, axis=1)
    leaving[:, -shift:] = frames[0][:, -shift:]  # the ground there, not the pad's part wrapped round
    assert follower._matched(leaving, replace(pad, cx=cx - shift), look) is None
    darker = (frames[0] * 0.4).astype(np.uint8)  # the same pattern, far darker: not the pad's look
    assert follower._matched(darker, pad, look) is None


@pytest.mark.slow
def test_a_window_searched_as_part_of_its_frame_finds_the_whole_frame_search_s_box():
    """The follower's window is searched with the frame's reduction and neighbourhood
    (``frame_width``): what it finds there is what the whole frame's search found."""
    detector, scenes, same = PadDetector(threads=1), 0, 0
    for style in PAD_STYLES:
        rng = np.random.default_rng(sum(map(ord, style)))
        for _ in range(12):
            params = draw_scene_params(style, rng, WIDTH, HEIGHT, size_range=(40, 90), tilt_max=30)
            frame, truth = render_scene(background(rng, WIDTH, HEIGHT), params, rng)
            whole = [b for b in detector.detect_one(frame) if iou(b, truth) >= 0.5]
            if not whole:
                continue
            reach = 1.5 * max(truth[2], truth[3])
            x0, y0 = int(max(truth[0] - reach, 0)), int(max(truth[1] - reach, 0))
            window = np.ascontiguousarray(frame[y0 : int(truth[1] + reach), x0 : int(truth[0] + reach)])
            boxes = detector.detect_one(window, frame_width=WIDTH)
            reference = (whole[0].cx - x0, whole[0].cy - y0, whole[0].w, whole[0].h)
            scenes += 1
            same += any(iou(b, reference) >= 0.9 for b in boxes)
    # Measured: 71 of 77 (without frame_width, searched as a frame of its own: 57).
    assert scenes >= 60 and same >= 0.85 * scenes, (same, scenes)


@pytest.mark.slow
def test_a_pad_coming_into_view_between_two_searches_is_reported_from_the_frame_it_does():
    frames, truth = flight("h_dark_square", seed=1)
    back = int(np.flatnonzero(~np.isnan(truth[:, 0]))[-1])  # the flight ends in view …
    back = int(np.flatnonzero(np.isnan(truth[: back + 1, 0]))[-1]) + 1  # … after the stretch out of view
    every = found([PadDetector(threads=1).detect_one(f) for f in frames], truth)
    first = back + int(np.argmax(every[back:]))  # where the whole-frame search first finds it again
    followed = found(PadFollower(PadDetector(threads=1)).detect_flight(frames), truth)
    assert followed[first : first + 4].all(), (back, first, followed[back:].astype(int))


@pytest.mark.slow
def test_a_frame_the_pad_is_missed_in_gets_the_box_between_its_neighbours():
    frames, truth = flight("h_dark_square", frames=16, seed=2, leave=(1, 1))
    assert not np.isnan(truth[:, 0]).any()
    blurred = [f.copy() for f in frames]
    blurred[5] = cv2.GaussianBlur(frames[5], (0, 0), 12)  # nothing in it is a pad any more
    assert PadDetector(threads=1).detect_one(blurred[5]) == []
    boxes = PadFollower(PadDetector(threads=1)).detect(blurred)
    assert found(boxes, truth).all()
    neighbours = min(b.confidence for t in (4, 6) for b in boxes[t])
    assert boxes[5][0].confidence == pytest.approx(0.9 * neighbours, abs=0.01)


@pytest.mark.slow
def test_a_new_episode_forgets_the_followed_pad():
    frames, _ = flight("h_dark_square", frames=32, seed=3, leave=(1, 1))
    counting = Counting(threads=1)
    follower = PadFollower(counting)
    follower.detect(frames[:16])
    followed = counting.whole
    follower.detect(frames[16:24])  # followed: no whole-frame search within 30 frames
    assert counting.whole == followed
    follower.reset()
    follower.detect(frames[24:32])  # nothing followed: the whole frame is searched within 8 frames
    assert counting.whole == followed + 1


@pytest.mark.slow
def test_searching_ahead_on_a_second_thread_changes_no_box():
    frames, _ = flight("fiducial", frames=48, seed=4)
    alone = PadFollower(PadDetector(threads=1)).detect_flight(frames)
    ahead = PadFollower(PadDetector(threads=2))
    assert ahead.detect_flight(frames) == alone
    assert ahead._pool is not None  # it did search ahead


def test_follow_is_the_default_and_recorded():
    follower = make_detector("pad", conf=0.4)
    assert isinstance(follower, PadFollower) and follower.settings["conf"] == 0.4
    assert follower.settings["follow"] == vars(FollowConfig())
    assert follower.batch_frames >= FollowConfig().search_every  # a pad found is followed back that far
    assert isinstance(make_detector("pad", pad_every_frame=True), PadDetector)


def test_pad_every_frame_without_the_pad_detector_is_a_usage_error(tmp_path, capsys):
    from flightrl.cli import main

    assert main(["ingest", str(tmp_path / "missing.bag"), "--out", str(tmp_path / "x"), "--pad-every-frame"]) != 0
    err = capsys.readouterr().err
    assert "--pad-every-frame" in err and "--detector pad" in err
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_a_pad_moving_more_than_a_window_a_frame_is_followed_once_its_motion_is_known():
    """Until a pad has been found in two frames its motion is unknown and its window is centred where it was: a pad
    moving 80 px a frame (1.7 pad sizes) has left a window of ``window`` sizes, so the first search after it was
    found looks ``first_window`` sizes each way. Followed in every frame, as the whole-frame search finds it; with
    the first window as narrow as the others, in one."""
    rng = np.random.default_rng(0)
    params = SceneParams("h_dark_square", 48.0, 20.0, 15.0, 8.0, (60.0, 240.0), 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 2.0, 80)
    frame, box = render_scene(background(rng, WIDTH, HEIGHT), params, rng)
    frames = [np.roll(frame, 80 * k, axis=1) for k in range(11)]  # the pad crosses the frame left to right
    truth = np.array([[box[0] + 80 * k, box[1], box[2], box[3]] for k in range(11)])
    assert found([PadDetector(threads=1).detect_one(f) for f in frames], truth).all()
    assert found(PadFollower(PadDetector(threads=1)).detect_flight(frames), truth).all()
    config = FollowConfig()
    narrow = PadFollower(PadDetector(threads=1), replace(config, first_window=config.window)).detect_flight(frames)
    assert found(narrow, truth).mean() <= 0.2
