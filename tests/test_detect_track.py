"""``--detector track``: a box drawn once, followed forward and backward through a flight.

The flights are made from real aerial frames (AU-AIR, karma.mp4) warped by a known camera
motion (pan, zoom, roll), so every frame's true box is the warped box of the target."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from flightrl.errors import ConfigError
from flightrl.ingest.detect import make_detector
from flightrl.ingest.detect.track import TARGET_CLASS, BoxTracker
from tests.conftest import shared_file

WIDTH, HEIGHT = 960, 480


def camera_path(n: int, source_size: tuple[int, int], target_xy: tuple[float, float], leave=(0.55, 0.65)):
    """(n, 3, 3) maps source pixels → view pixels: the view pans across the target (leaving it
    for the frames between ``leave`` fractions of the flight), zooms ±25 % and rolls ±20°."""
    maps = []
    for t in range(n):
        phase = t / max(n - 1, 1)
        zoom = 0.5 * (1 + 0.25 * math.sin(2 * math.pi * phase))
        roll = math.radians(20 * math.sin(2 * math.pi * phase * 0.75))
        # The target drifts from left of the view's centre to the right; in the leave window the
        # view jumps away from it and comes back.
        dx = (phase - 0.5) * 500
        if leave[0] <= phase < leave[1]:
            dx += 2600
        centre = np.array(target_xy) + [dx, 80 * math.sin(4 * math.pi * phase)]
        c, s = math.cos(roll) * zoom, math.sin(roll) * zoom
        maps.append(np.array([[c, -s, WIDTH / 2 - c * centre[0] + s * centre[1]],
                              [s, c, HEIGHT / 2 - s * centre[0] - c * centre[1]], [0, 0, 1.0]]))
    return np.array(maps)


def warped_flight(source: np.ndarray, target_box, n: int = 80, seed: int = 0):
    """(RGB views as a camera streams them, JPEG 85; (n, 3, 3) maps source → view)."""
    x, y, w, h = target_box
    rng = np.random.default_rng(seed)
    maps = camera_path(n, (source.shape[1], source.shape[0]), (x + w / 2, y + h / 2))
    frames = []
    for m in maps:
        view = cv2.warpAffine(source, m[:2], (WIDTH, HEIGHT), flags=cv2.INTER_LINEAR)
        view = np.clip(view + 2.0 * rng.standard_normal(view.shape, dtype=np.float32), 0, 255).astype(np.uint8)
        jpeg = cv2.imencode(".jpg", view, [cv2.IMWRITE_JPEG_QUALITY, 85])[1]
        frames.append(cv2.imdecode(jpeg, cv2.IMREAD_UNCHANGED))
    return frames, maps


def true_boxes(maps: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """(n, 4) box cx, cy, w, h of the source region ``corners`` (4, 2) in each view; NaN where
    any of it is out of view."""
    out = []
    for m in maps:
        pts = cv2.perspectiveTransform(corners[None].astype(np.float64), m)[0]
        lo, hi = pts.min(0), pts.max(0)
        inside = lo[0] >= 0 and lo[1] >= 0 and hi[0] <= WIDTH and hi[1] <= HEIGHT
        out.append([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, *(hi - lo)] if inside else [np.nan] * 4)
    return np.array(out)


def iou(box, t) -> float:
    ix = max(0.0, min(box.cx + box.w / 2, t[0] + t[2] / 2) - max(box.cx - box.w / 2, t[0] - t[2] / 2))
    iy = max(0.0, min(box.cy + box.h / 2, t[1] + t[3] / 2) - max(box.cy - box.h / 2, t[1] - t[3] / 2))
    return ix * iy / (box.w * box.h + t[2] * t[3] - ix * iy)


def run_tracker(frames, maps, target_box, init: int):
    """Draw the box around the target on frame ``init`` (the box of its warped outline), track,
    score against the box of that drawn region in every view (what the user marked)."""
    x, y, w, h = target_box
    drawn = true_boxes(maps[init : init + 1], np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]]))[0]
    cx, cy, bw, bh = drawn
    region = np.array([[cx - bw / 2, cy - bh / 2], [cx + bw / 2, cy - bh / 2], [cx + bw / 2, cy + bh / 2],
                       [cx - bw / 2, cy + bh / 2]])
    truth = true_boxes(maps, cv2.perspectiveTransform(region[None], np.linalg.inv(maps[init]))[0])
    tracker = BoxTracker((cx - bw / 2, cy - bh / 2, bw, bh), init_time=init / 10)
    boxes = tracker.follow(enumerate(frames), np.arange(len(frames)) / 10)
    seen = ~np.isnan(truth[:, 0])
    good = [boxes[i] is not None and iou(boxes[i], truth[i]) >= 0.5 for i in np.flatnonzero(seen)]
    false = [boxes[i] is not None for i in np.flatnonzero(~seen)]
    return boxes, float(np.mean(good)), int(sum(false)), int((~seen).sum())


def auair_target(index: int = 0):
    """An AU-AIR frame and one of its annotated vehicles (x, y, w, h), away from the frame's edges."""
    folder = shared_file("real/auair_subset")
    annotations = json.loads((folder / "annotations.json").read_text())["annotations"]
    names = sorted(p.name for p in (folder / "images").glob("*.jpg"))
    entry = next(a for a in annotations if a["image_name"] == names[index])
    boxes = [b for b in entry["bbox"] if 60 <= b["width"] <= 300 and 40 <= b["height"] <= 300
             and 300 < b["left"] < 1500 and 200 < b["top"] < 800]
    image = cv2.imread(str(folder / "images" / names[index]), cv2.IMREAD_COLOR)[..., ::-1].copy()
    if not boxes:
        return image, (900.0, 500.0, 160.0, 110.0)  # no vehicle in the middle: any patch of ground
    b = boxes[0]
    return image, (float(b["left"]), float(b["top"]), float(b["width"]), float(b["height"]))


@pytest.mark.shared_data
@pytest.mark.slow
@pytest.mark.parametrize("index", [0, 25, 50])
def test_follows_a_vehicle_on_real_aerial_frames_forward_and_backward(index):
    source, target = auair_target(index)
    frames, maps = warped_flight(source, target, seed=index)
    boxes, rate, false, unseen = run_tracker(frames, maps, target, init=len(frames) // 3)
    print(f"AU-AIR frame {index}: IoU >= 0.5 on {rate:.1%} of in-view frames; boxes on {false} of {unseen} "
          "frames with the target out of view")
    assert rate >= 0.9
    assert false <= 0.3 * unseen
    assert all(b is None or (b.class_id == TARGET_CLASS and 0 <= b.confidence <= 1) for b in boxes)


@pytest.mark.shared_data
@pytest.mark.slow
def test_follows_a_patch_of_the_real_coastline_flight():
    import av

    with av.open(str(shared_file("real/gopro_karma/karma.mp4"))) as container:
        frame = next(f for i, f in enumerate(container.decode(video=0)) if i == 120).to_ndarray(format="rgb24")
    source = cv2.resize(frame, None, fx=2.2, fy=2.2, interpolation=cv2.INTER_CUBIC)
    target = (source.shape[1] * 0.45, source.shape[0] * 0.55, 150.0, 100.0)  # a patch of shore, no object
    frames, maps = warped_flight(source, target, seed=3)
    _, rate, false, unseen = run_tracker(frames, maps, target, init=0)
    print(f"karma.mp4 patch: IoU >= 0.5 on {rate:.1%} of in-view frames, boxes on {false} of {unseen} unseen")
    assert rate >= 0.9


def test_track_needs_a_box():
    with pytest.raises(ConfigError, match="--init-box"):
        make_detector("track")
    with pytest.raises(ConfigError, match="--init-box"):
        make_detector("track", init_box=(10, 10, 0, 5))
    tracker = make_detector("track", init_box=(1, 2, 30, 20), init_time=1.5)
    assert tracker.name == "track" and tracker.settings["init_box"] == (1.0, 2.0, 30.0, 20.0)
    assert tracker.settings["init_time"] == 1.5


@pytest.mark.slow
def test_follows_a_drawn_target_on_synthetic_ground():
    rng = np.random.default_rng(0)
    ground = cv2.resize(rng.integers(0, 255, (120, 240, 3), np.uint8), (1920, 1080), interpolation=cv2.INTER_CUBIC)
    cv2.rectangle(ground, (900, 500), (1020, 580), (240, 240, 60), -1)
    cv2.circle(ground, (960, 540), 25, (20, 20, 200), -1)
    frames, maps = warped_flight(ground, (900.0, 500.0, 121.0, 81.0), n=40)
    boxes, rate, false, unseen = run_tracker(frames, maps, (900.0, 500.0, 121.0, 81.0), init=20)
    assert rate >= 0.9 and boxes[20] is not None and boxes[0] is not None


@pytest.mark.slow
def test_ingest_with_the_tracker_writes_the_followed_box(tmp_path, capsys):
    from flightrl.cli import main
    from flightrl.dataset import schema
    from flightrl.dataset.metadata import FlightMetadata
    from tests import bagfactory
    from tests.test_ingest import load

    rng = np.random.default_rng(1)
    ground = cv2.resize(rng.integers(0, 255, (60, 120, 3), np.uint8), (960, 540), interpolation=cv2.INTER_CUBIC)
    cv2.rectangle(ground, (440, 240), (520, 300), (240, 240, 60), -1)
    cv2.circle(ground, (480, 270), 18, (20, 20, 200), -1)
    maps = [np.array([[0.5, 0, 240 - 0.5 * (480 + 6 * (i - 6))], [0, 0.5, 160 - 0.5 * 270], [0, 0, 1]])
            for i in range(12)]  # a 480×320 view panning across the target
    flight = bagfactory.make_flight(12, width=480, height=320, detections=False, commands=False)
    flight.frames = [cv2.warpAffine(ground, m[:2], (480, 320)) for m in maps]
    written = bagfactory.write_ros1_bag(tmp_path / "f.bag", flight, image_encoding="jpeg")
    truth = true_boxes(np.array(maps), np.array([[440, 240], [521, 240], [521, 301], [440, 301]], float))
    x, y = truth[6, 0] - truth[6, 2] / 2, truth[6, 1] - truth[6, 3] / 2
    out = tmp_path / "ds"
    box_flags = ["--init-box", *(f"{v:.1f}" for v in (x, y, truth[6, 2], truth[6, 3])), "--init-time", "0.6"]
    assert main(["ingest", str(written.path), "--out", str(out), "--detector", "track", *box_flags,
                 "--no-progress"]) == 0
    _, cols = load(out)
    target = cols[schema.TARGET]
    assert target[:, schema.TVIS].tolist() == [1.0] * 12  # forward and backward from frame 6
    found = target[:, :4] * [480, 320, 480, 320]
    from flightrl.ingest.records import Box

    assert all(iou(Box(*f), t) >= 0.7 for f, t in zip(found, truth, strict=True))
    meta = FlightMetadata.load(out)
    assert meta.detector.name == "track" and meta.detector.settings["init_time"] == 0.6

    # --init-box without --detector track, and track without a box, are usage errors.
    for flags in (["--detector", "pad", *box_flags], ["--detector", "track"]):
        assert main(["ingest", str(written.path), "--out", str(tmp_path / "x"), *flags, "--no-progress"]) != 0
        assert "--init-box" in capsys.readouterr().err
