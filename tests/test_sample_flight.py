"""The embedded sample flight: a real, deterministic ROS2 bag whose truth agrees with its pixels."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from flightrl import sample_flight as sf
from flightrl.errors import ConfigError

SMALL = dict(seconds=3.0, fps=10, width=320, height=160, seed=3)


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory) -> tuple[Path, sf.SampleTruth]:
    bag = tmp_path_factory.mktemp("sample") / "flight"
    truth = sf.render_sample_flight(bag, **SMALL)
    return bag, truth


def read_bag(bag: Path) -> dict[str, list]:
    """Every message of the bag, deserialised, grouped by topic, as (log time ns, message)."""
    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


@pytest.mark.slow
def test_same_arguments_give_byte_identical_bags(tmp_path, small_bag):
    bag, _ = small_bag
    again = tmp_path / "flight"  # same folder name: metadata.yaml names the .mcap after its folder
    sf.render_sample_flight(again, **SMALL)
    for name in ("flight.mcap", "metadata.yaml", sf.TRUTH_FILE):
        assert (again / name).read_bytes() == (bag / name).read_bytes(), name
    other = tmp_path / "other" / "flight"
    sf.render_sample_flight(other, **{**SMALL, "seed": 4})
    assert (other / "flight.mcap").read_bytes() != (bag / "flight.mcap").read_bytes()


@pytest.mark.slow
def test_bag_holds_the_stated_topics_types_and_counts(small_bag):
    bag, truth = small_bag
    frames = round(SMALL["seconds"] * SMALL["fps"])
    assert (bag / "metadata.yaml").is_file() and (bag / "flight.mcap").is_file()
    with AnyReader([bag]) as reader:
        found = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
    assert found == {
        sf.IMAGE_TOPIC: ("sensor_msgs/msg/CompressedImage", frames),
        sf.GIMBAL_TOPIC: ("geometry_msgs/msg/Vector3Stamped", 2 * frames),
        sf.COMMAND_TOPIC: ("geometry_msgs/msg/Vector3Stamped", frames),
        sf.DETECTIONS_TOPIC: ("vision_msgs/msg/Detection2DArray", frames),
    }
    assert len(truth.stamp_ns) == frames


def test_images_are_jpegs_of_the_stated_size_stamped_like_the_truth(small_bag):
    bag, truth = small_bag
    images = read_bag(bag)[sf.IMAGE_TOPIC]
    assert [stamp_ns(m) for _, m in images] == truth.stamp_ns.tolist()
    for log_t, msg in images[:3]:
        assert msg.format == "jpeg" and log_t >= stamp_ns(msg)
        frame = cv2.imdecode(np.asarray(msg.data), cv2.IMREAD_COLOR)
        assert frame.shape == (SMALL["height"], SMALL["width"], 3)


def test_gimbal_angles_are_design_angles_in_radians(small_bag):
    """Vector3Stamped (roll, pitch, yaw) in rad: degrees(y) is the pitch, degrees(z) the yaw, no sign flips."""
    bag, truth = small_bag
    angles = {stamp_ns(m): m.vector for _, m in read_bag(bag)[sf.GIMBAL_TOPIC]}
    at_frames = [angles[s] for s in truth.stamp_ns]  # every frame time is also a gimbal tick
    np.testing.assert_allclose([math.degrees(v.y) for v in at_frames], truth.gimbal_pitch_deg, atol=1e-9)
    np.testing.assert_allclose([math.degrees(v.z) for v in at_frames], truth.gimbal_yaw_deg, atol=1e-9)
    assert all(v.x == 0.0 for v in angles.values())
    pitch = np.array([math.degrees(v.y) for v in angles.values()])
    assert np.all((pitch < -30) & (pitch > -90))  # looking obliquely down, around the nominal −60°


def test_rate_commands_turn_the_gimbal_toward_the_detected_pad(small_bag):
    """DESIGN.md: a pad right of centre is chased by positive yaw rate, below centre by negative pitch rate."""
    bag, _ = small_bag
    messages = read_bag(bag)
    commands = [m.vector for _, m in messages[sf.COMMAND_TOPIC]]
    threshold = sf.SampleFlightConfig().tracker_min_confidence
    followed = 0
    for command, (_, detections) in zip(commands, messages[sf.DETECTIONS_TOPIC], strict=True):
        tracked = [(d.results[0].hypothesis.score, d.bbox.center.position) for d in detections.detections
                   if d.results[0].hypothesis.score >= threshold]
        assert command.x == 0  # (roll, pitch, yaw) rates: no roll
        if not tracked:
            assert command.y == 0 and command.z == 0  # nothing to follow: hold still
            continue
        best = max(tracked, key=lambda sc: sc[0])[1]
        assert np.sign(command.z) == np.sign(best.x - SMALL["width"] / 2)
        assert np.sign(command.y) == -np.sign(best.y - SMALL["height"] / 2)
        assert max(abs(command.y), abs(command.z)) < math.radians(60)  # rad/s, within the rate limit
        followed += 1
    assert followed > 0.8 * len(commands)


def rim_box(truth: sf.SampleTruth, k: int, points: int = 2000) -> np.ndarray:
    """The pad's box from DESIGN.md's pinhole formulas, written out here independently of the renderer."""
    psi, theta = math.radians(truth.gimbal_yaw_deg[k]), math.radians(truth.gimbal_pitch_deg[k])
    d = np.array([math.cos(theta) * math.sin(psi), math.cos(theta) * math.cos(psi), math.sin(theta)])
    r = np.array([math.cos(psi), -math.sin(psi), 0.0])
    b = np.cross(d, r)
    a = np.linspace(0, 2 * np.pi, points, endpoint=False)
    radius = truth.config["pad_diameter_m"] / 2
    rim = np.column_stack([truth.pad_xy[k, 0] + radius * np.cos(a), truth.pad_xy[k, 1] + radius * np.sin(a),
                           np.zeros(points)])
    rel = rim - truth.drone_xyz[k]
    width, height = truth.config["width"], truth.config["height"]
    f = (width / 2) / math.tan(math.radians(truth.config["hfov_deg"]) / 2)
    u = width / 2 + f * (rel @ r) / (rel @ d)
    v = height / 2 + f * (rel @ b) / (rel @ d)
    return np.array([(u.min() + u.max()) / 2, (v.min() + v.max()) / 2, u.max() - u.min(), v.max() - v.min()])


def test_truth_boxes_are_the_projected_pad(small_bag):
    _, truth = small_bag
    for k in range(len(truth.stamp_ns)):
        np.testing.assert_allclose(truth.pad_box_px[k], rim_box(truth, k), atol=0.3)
    assert truth.visible.all()  # the tracker keeps it in view in this short flight
    # the pad wanders around the centre but is not pinned to it
    offset = truth.pad_box_px[:, :2] - [SMALL["width"] / 2, SMALL["height"] / 2]
    assert np.abs(offset).max() > 2 and np.abs(offset[:, 0]).max() < SMALL["width"] / 4


@pytest.mark.slow
def test_the_pad_is_where_the_truth_says_in_the_pixels(small_bag):
    """The white H and ring lie inside the true box: their centroid is near its centre."""
    bag, truth = small_bag
    for k, (_, msg) in enumerate(read_bag(bag)[sf.IMAGE_TOPIC]):
        frame = cv2.imdecode(np.asarray(msg.data), cv2.IMREAD_COLOR)
        white = (frame.min(axis=2) > 190).astype(np.float64)
        cx, cy, w, h = truth.pad_box_px[k]
        x0, x1, y0, y1 = int(cx - w / 2), int(math.ceil(cx + w / 2)), int(cy - h / 2), int(math.ceil(cy + h / 2))
        inside = white[y0:y1, x0:x1]
        assert inside.mean() > 0.15, f"frame {k}: little white inside the pad box"
        assert white.mean() < 0.05  # the rest of the scene is not white
        ys, xs = np.nonzero(inside)
        assert abs(xs.mean() + x0 + 0.5 - cx) < w / 6 and abs(ys.mean() + y0 + 0.5 - cy) < h / 6
        # The pad's white rim is one unbroken blob spanning the true box: plainly there for a detector.
        _, labels, blobs, _ = cv2.connectedComponentsWithStats((frame.min(axis=2) > 160).astype(np.uint8))
        in_box = np.unique(labels[y0:y1, x0:x1])
        in_box = in_box[in_box > 0]
        rim = in_box[np.argmax(blobs[in_box, cv2.CC_STAT_WIDTH])]  # the widest white blob in the box
        _, _, rim_w, rim_h, _ = blobs[rim]
        assert abs(rim_w - w) <= 3 and abs(rim_h - h) <= 3, f"frame {k}: rim {rim_w}×{rim_h}, box {w:.1f}×{h:.1f}"


def test_detections_in_the_bag_are_the_jittered_truth(small_bag):
    bag, truth = small_bag
    for k, (log_t, msg) in enumerate(read_bag(bag)[sf.DETECTIONS_TOPIC]):
        assert stamp_ns(msg) == truth.stamp_ns[k] and log_t > stamp_ns(msg)  # stamped with its image, logged later
        boxes = np.array([[d.bbox.center.position.x, d.bbox.center.position.y, d.bbox.size_x, d.bbox.size_y]
                          for d in msg.detections]).reshape(-1, 4)
        scores = [d.results[0].hypothesis.score for d in msg.detections]
        assert all(d.results[0].hypothesis.class_id == sf.PAD_CLASS for d in msg.detections)
        if truth.detected[k]:
            np.testing.assert_allclose(boxes[0], truth.detection_box_px[k])
            assert 0.6 <= scores[0] <= 0.95
            assert np.all(np.abs(boxes[0, :2] - truth.pad_box_px[k, :2]) < 8)
            assert np.all(np.abs(boxes[0, 2:] / truth.pad_box_px[k, 2:] - 1) < 0.15)
        else:
            assert all(s < 0.6 for s in scores)  # only a rare false positive, if anything


@pytest.mark.slow
def test_detector_noise_has_the_stated_statistics():
    cfg = sf.SampleFlightConfig()
    noise = sf.draw_detector_noise(40_000, cfg, np.random.default_rng(0))
    assert 0.05 <= noise.missed.mean() <= 0.10
    starts = np.flatnonzero(np.diff(noise.missed.astype(int)) == 1)
    assert 1.5 <= noise.missed.sum() / len(starts) <= 3.0  # misses come in short runs, not alone
    jitter = noise.center_offset_px.std(axis=0)
    assert np.all((jitter > 0.8) & (jitter < 3.0))
    assert noise.confidence.min() >= 0.6 and noise.confidence.max() <= 0.95 and noise.confidence.std() > 0.02
    assert 0.002 < noise.false_positive.mean() < 0.03
    assert np.all(noise.fp_confidence < cfg.tracker_min_confidence + 0.1)


@pytest.mark.slow
def test_the_default_tracker_holds_the_pad_near_the_centre():
    """The recording is also the offline data training is seeded with: its tracker must track (v2).
    The v1 gain (1.2/s) let the pad wander ~30 px from the centre (median) and fails this."""
    cfg = sf.SampleFlightConfig()
    flight = sf.simulate_flight(cfg)
    offset = np.hypot(flight.pad_center[:, 0] - cfg.width / 2, flight.pad_center[:, 1] - cfg.height / 2)
    assert flight.visible.all()
    assert np.median(offset) < 12 and np.percentile(offset, 95) < 30


def test_the_demo_renders_the_default_sample_flight():
    from flightrl.cli.demo import DemoBudget

    assert DemoBudget.seconds == sf.SampleFlightConfig.seconds


def test_truth_round_trips_through_json(small_bag):
    bag, truth = small_bag
    loaded = sf.SampleTruth.load(bag)
    np.testing.assert_array_equal(loaded.stamp_ns, truth.stamp_ns)
    np.testing.assert_array_equal(loaded.visible, truth.visible)
    np.testing.assert_allclose(loaded.pad_box_px, truth.pad_box_px)
    np.testing.assert_allclose(loaded.t[-1], (len(truth.stamp_ns) - 1) / SMALL["fps"])


@pytest.mark.slow
def test_sample_flight_path_renders_once_then_reuses_the_cache(tmp_path):
    args = dict(seconds=1.0, fps=5, width=64, height=32)
    bag = sf.sample_flight_path(tmp_path, **args)
    assert (bag / "metadata.yaml").is_file() and (bag / sf.TRUTH_FILE).is_file()
    mtime = (bag / sf.TRUTH_FILE).stat().st_mtime_ns
    assert sf.sample_flight_path(tmp_path, **args) == bag
    assert (bag / sf.TRUTH_FILE).stat().st_mtime_ns == mtime
    assert [p.name for p in tmp_path.iterdir()] == [bag.name]  # no temporary folders left behind


@pytest.mark.slow
def test_sqlite3_storage_is_a_readable_bag_too(tmp_path):
    bag = tmp_path / "flight"
    sf.render_sample_flight(bag, seconds=1.0, fps=5, width=64, height=32, storage="sqlite3")
    with AnyReader([bag]) as reader:
        assert {c.topic: c.msgcount for c in reader.connections}[sf.IMAGE_TOPIC] == 5


def test_bad_requests_raise_errors_that_say_what_to_do(tmp_path):
    (tmp_path / "taken").mkdir()
    with pytest.raises(ConfigError, match="exists already") as err:
        sf.render_sample_flight(tmp_path / "taken", seconds=1.0, fps=5, width=64, height=32)
    assert err.value.where and err.value.fix
    with pytest.raises(ConfigError, match="image size"):
        sf.render_sample_flight(tmp_path / "odd", seconds=1.0, fps=5, width=63, height=32)
    with pytest.raises(ConfigError, match="storage"):
        sf.render_sample_flight(tmp_path / "x", seconds=1.0, fps=5, width=64, height=32, storage="zip")


def test_flightrl_sources_read_the_bag_as_the_truth_says(small_bag):
    """The project's own reader picks every topic and gets the angles, commands and boxes back in DESIGN units."""
    from flightrl.ingest.sources import open_source

    bag, truth = small_bag
    with open_source(bag) as src:
        assert src.selection() == sf.TOPICS
        gimbal, commands, detections = src.gimbal(), src.commands(), src.detections()
        assert src.image_size() == (SMALL["width"], SMALL["height"])
    by_time = {round(g.t, 6): g for g in gimbal}
    frame_t = truth.stamp_ns / 1e9
    at_frames = [by_time[round(t, 6)] for t in frame_t]
    np.testing.assert_allclose([g.yaw_deg for g in at_frames], truth.gimbal_yaw_deg, atol=1e-6)
    np.testing.assert_allclose([g.pitch_deg for g in at_frames], truth.gimbal_pitch_deg, atol=1e-6)
    rates = np.array([(c.yaw_rate_dps, c.pitch_rate_dps) for c in commands])
    assert 0.5 < np.abs(rates).max() < 60  # deg/s after the reader's unit rule, not 57× off
    seen = [(d, k) for k, d in enumerate(detections) if truth.detected[k]]
    for record, k in seen:
        best = max(record.boxes, key=lambda b: b.confidence)
        np.testing.assert_allclose([best.cx, best.cy, best.w, best.h], truth.detection_box_px[k])
        assert best.class_id == sf.PAD_CLASS
