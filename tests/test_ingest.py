"""`flightrl ingest` end to end on real bags written by tests/bagfactory.py.

Every expected value comes from the flight the bag was written from (bagfactory.Flight), worked
out here independently of flightrl's sync code: angles by np.interp at the frame times, actions
as the latest command before each frame, boxes through the real TargetTracker.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from flightrl.cli import main
from flightrl.dataset import schema
from flightrl.dataset.metadata import FlightMetadata
from flightrl.ingest.detect.pad_follow import FollowConfig
from flightrl.ingest.detect.tracker import TargetTracker
from tests import bagfactory

N_FRAMES = 12  # 10 Hz camera: 1.1 s
FORMATS = ("ros1", "ros2_sqlite3", "ros2_mcap")


def ingest_cli(*args: str) -> int:
    return main(["ingest", *map(str, args), "--no-progress"])


def load(out: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(f"local/{out.name}", root=out, video_backend="pyav")
    table = ds.hf_dataset.with_format("numpy")
    return ds, {k: np.asarray(table[k]) for k in (*schema.NUMERIC_FEATURES, "episode_index")}


def expected_angles(flight: bagfactory.Flight) -> np.ndarray:
    gt = np.array(flight.gimbal_times)
    yaw, pitch = np.array(flight.angles_deg)[:, 0], np.array(flight.angles_deg)[:, 1]
    t = np.array(flight.image_times)
    return np.stack([np.interp(t, gt, yaw), np.interp(t, gt, pitch)], 1)


def expected_targets(flight: bagfactory.Flight) -> np.ndarray:
    tracker = TargetTracker()
    w, h = flight.size
    rows = np.zeros((len(flight.boxes), 6))
    for i, boxes in enumerate(flight.boxes):
        box = tracker.update(boxes, (w, h))
        if box is not None:
            rows[i] = [box.cx / w, box.cy / h, box.w / w, box.h / h, box.confidence, 1.0]
    return rows


def listing(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in sorted(root.rglob("*"))}


def leftovers(parent: Path, name: str) -> list[str]:
    """Hidden partial/old folders the writer might have left beside --out."""
    return [p.name for p in parent.iterdir() if p.name.startswith(f".{name}.")]


@pytest.fixture(scope="module")
def flight():
    return bagfactory.make_flight(N_FRAMES, width=48, height=32, fps=10.0)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", FORMATS)
def test_ingest_each_bag_format_round_trips(tmp_path, flight, fmt):
    name = "flight.bag" if fmt == "ros1" else "flight"  # ROS2 bags are folders
    written = bagfactory.WRITERS[fmt](tmp_path / name, flight, image_encoding="jpeg")
    out = tmp_path / "ds"
    assert ingest_cli(written.path, "--out", out) == 0

    ds, cols = load(out)
    assert ds.num_frames == N_FRAMES and ds.num_episodes == 1
    assert ds.fps == 10
    np.testing.assert_allclose(cols[schema.STATE], expected_angles(flight), atol=1e-3)
    np.testing.assert_allclose(cols[schema.TARGET], expected_targets(flight), atol=1e-5)
    # Commands arrive 7 ms after each frame, answering it: frame i's action is command i (the one in effect
    # over the step frame i starts), not command i − 1 (still in effect at frame i's instant).
    rates = np.array(flight.rates_dps)
    np.testing.assert_allclose(cols[schema.ACTION], rates, atol=1e-3)

    # The pixels survive JPEG + H.264 (lossy: compare on average).
    image = ds[5][schema.IMAGE].numpy().transpose(1, 2, 0) * 255.0
    assert np.abs(image - flight.frames[5]).mean() < 12.0

    meta = FlightMetadata.load(out)
    assert meta.topics == written.topics
    assert meta.gimbal.action_source == "commanded" and meta.gimbal.angles_source == "recorded"
    assert meta.sync.streams["image"].matched == N_FRAMES
    assert meta.detector.name == "log" and meta.detector.stats.frames == N_FRAMES
    assert len(meta.source.sha256) == 64
    assert [e.frames for e in meta.episodes] == [N_FRAMES]
    # Every frame names its flight (issue 15): the first 48 bits of the source's sha256.
    flight_id = int(meta.source.sha256[:12], 16)
    assert [r.flight_id for r in meta.flights] == [flight_id] and {e.flight_id for e in meta.episodes} == {flight_id}
    assert set(np.asarray(ds.hf_dataset.with_format("numpy")[schema.FLIGHT_ID]).reshape(-1).tolist()) == {flight_id}


@pytest.mark.slow
def test_fps_flag_resamples_and_overrides_pick_topics(tmp_path, flight):
    # The aircraft attitude is a second Vector3Stamped: auto-detection must not take it, and
    # naming it with --gimbal-topic must.
    written = bagfactory.write_ros1_bag(tmp_path / "f.bag", flight, attitude_distractor=True)
    out = tmp_path / "ds"
    attitude = bagfactory.DEFAULT_TOPICS["attitude"]
    assert ingest_cli(written.path, "--out", out, "--fps", 5, "--gimbal-topic", attitude,
                      "--detector", "none") == 0
    ds, cols = load(out)
    assert ds.fps == 5 and ds.num_frames == 6  # ticks every 0.2 s over 1.1 s
    # The distractor holds yaw 1°, pitch 2° (as radians, like the gimbal topic).
    np.testing.assert_allclose(cols[schema.STATE], np.tile([1.0, 2.0], (6, 1)), atol=1e-3)
    assert not cols[schema.TARGET].any()  # --detector none: never visible
    meta = FlightMetadata.load(out)
    assert meta.topics["gimbal"] == attitude and meta.detector.name == "none"


@pytest.mark.slow
def test_profile_names_topics_and_flags_beat_it(tmp_path, flight):
    written = bagfactory.write_ros1_bag(tmp_path / "f.bag", flight, attitude_distractor=True)
    attitude = bagfactory.DEFAULT_TOPICS["attitude"]
    profile = tmp_path / "drone.yaml"
    profile.write_text(f"gimbal_topic: {attitude}\ncommand: /nope\n")
    out = tmp_path / "ds"
    # The flag replaces the profile's (wrong) command topic; the profile's gimbal topic stands.
    assert ingest_cli(written.path, "--out", out, "--profile", profile,
                      "--command-topic", written.topics["command"]) == 0
    meta = FlightMetadata.load(out)
    assert meta.topics["gimbal"] == attitude and meta.topics["command"] == written.topics["command"]


def test_flags_map_to_ingest_options(tmp_path):
    """`flightrl ingest`'s flags fill IngestOptions field by field; keyword changes replace fields."""
    import argparse

    from flightrl.cli.ingest import add_arguments, options_from_args
    from flightrl.ingest.pipeline import IngestOptions, ingest
    from flightrl.ingest.sources import TopicOverrides

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    profile = tmp_path / "drone.yaml"
    profile.write_text("gimbal_topic: /attitude\ncommand: /nope\n")
    args = parser.parse_args(["f.bag", "--out", "ds", "--profile", str(profile), "--command-topic", "/cmd",
                              "--fps", "5", "--detector", "pad", "--classes", "2", "--fixed-angles", "15", "-70",
                              "--hfov", "90", "--altitude", "12", "--repo-id", "local/x", "--overwrite",
                              "--no-progress"])
    options = options_from_args(args)
    assert options == IngestOptions(topics=TopicOverrides(gimbal="/attitude", command="/cmd"), fps=5,
                                    detector="pad", classes=["2"], fixed_angles=(15.0, -70.0), hfov_deg=90.0,
                                    altitude_m=12.0, repo_id="local/x", overwrite=True, progress=False)
    assert dataclasses.asdict(options)["topics"]["gimbal"] == "/attitude"
    assert options_from_args(parser.parse_args(["f.bag", "--out", "ds"])) == IngestOptions()
    assert options.sync_config().fps == 5 and IngestOptions().sync_config().fps is None
    with pytest.raises(TypeError):  # a keyword change must name a field
        ingest(tmp_path / "f.bag", tmp_path / "ds", detectr="pad")


@pytest.mark.slow
def test_no_gimbal_stream_records_fixed_angles(tmp_path):
    flight = bagfactory.make_flight(8, width=32, height=24, gimbal=False, commands=False, detections=False)
    written = bagfactory.write_ros2_bag(tmp_path / "f", flight, storage="sqlite3")
    out = tmp_path / "ds"
    assert ingest_cli(written.path, "--out", out, "--fixed-angles", 15, -70) == 0
    _, cols = load(out)
    np.testing.assert_allclose(cols[schema.STATE], np.tile([15.0, -70.0], (8, 1)))
    np.testing.assert_allclose(cols[schema.ACTION], 0.0)
    meta = FlightMetadata.load(out)
    assert meta.gimbal.angles_source == "fixed" and meta.gimbal.fixed_angles_deg == (15.0, -70.0)
    assert meta.detector.name == "none" and meta.topics["gimbal"] is None


@pytest.mark.slow
def test_camera_gap_splits_episodes_and_derived_actions(tmp_path):
    flight = bagfactory.make_flight(10, width=32, height=24, commands=False, detections=False)
    # A 3 s hole after frame 5 (longer than gap_s = 1 s); the gimbal stream covers both parts.
    flight.image_times = [t + (3.0 if i >= 5 else 0.0) for i, t in enumerate(flight.image_times)]
    flight.gimbal_times = [bagfactory.T0 + 0.01 * i for i in range(450)]
    flight.angles_deg = [(0.5 * i, -45.0 + 0.1 * i, 0.0) for i in range(450)]  # 50 °/s yaw, 10 °/s pitch
    written = bagfactory.write_ros1_bag(tmp_path / "f.bag", flight, angle_units="deg")
    out = tmp_path / "ds"
    assert ingest_cli(written.path, "--out", out) == 0
    ds, cols = load(out)
    assert ds.num_episodes == 2
    assert cols["episode_index"].tolist() == [0] * 5 + [1] * 5
    np.testing.assert_allclose(cols[schema.ACTION], np.tile([50.0, 10.0], (10, 1)), atol=1e-2)
    assert FlightMetadata.load(out).gimbal.action_source == "derived"


@pytest.mark.slow
def test_a_lone_frame_after_a_gap_is_an_episode_of_one(tmp_path):
    flight = bagfactory.make_flight(6, width=32, height=24, commands=False, detections=False)
    flight.image_times[-1] += 5.0
    written = bagfactory.write_ros1_bag(tmp_path / "f.bag", flight)
    out = tmp_path / "ds"
    assert ingest_cli(written.path, "--out", out) == 0
    ds, cols = load(out)
    assert cols["episode_index"].tolist() == [0] * 5 + [1]
    assert tuple(ds[5][schema.IMAGE].shape) == (3, 24, 32)
    np.testing.assert_allclose(cols[schema.ACTION][5], 0.0)  # no neighbours to differentiate with


@pytest.mark.slow
def test_existing_dataset_is_kept_without_overwrite_and_replaced_with_it(tmp_path, flight, capsys):
    written = bagfactory.write_ros1_bag(tmp_path / "f.bag", flight)
    out = tmp_path / "ds"
    assert ingest_cli(written.path, "--out", out) == 0
    before = listing(out)
    capsys.readouterr()

    assert ingest_cli(written.path, "--out", out, "--fps", 5) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "already exists" in err and "--overwrite" in err and "\n" not in err
    assert listing(out) == before

    assert ingest_cli(written.path, "--out", out, "--fps", 5, "--overwrite") == 0
    ds, _ = load(out)
    assert ds.fps == 5 and ds.num_frames == 6
    assert leftovers(tmp_path, "ds") == []

    # --overwrite replaces datasets only, never a folder of other files.
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    assert ingest_cli(written.path, "--out", other, "--overwrite") == 2
    assert "not a dataset" in capsys.readouterr().err
    assert [p.name for p in other.iterdir()] == ["keep.txt"]


@pytest.mark.slow
def test_classes_filter_logged_boxes(tmp_path, flight):
    # Frames 1, 4, 7, 10 carry a second box of class "2"; keeping only "2" tracks that one.
    written = bagfactory.write_ros1_bag(tmp_path / "f.bag", flight)
    out = tmp_path / "ds"
    assert ingest_cli(written.path, "--out", out, "--classes", "2") == 0
    _, cols = load(out)
    visible = cols[schema.TARGET][:, schema.TVIS] > 0
    has_class_2 = [any(b.class_id == "2" for b in boxes) for boxes in flight.boxes]
    assert visible.tolist() == has_class_2
    np.testing.assert_allclose(cols[schema.TARGET][visible, schema.TX], 20.0 / 48)


def rewrite_ros1(src: Path, dst: Path, change) -> None:
    """Copy a ROS1 bag, passing each message through ``change(topic, i, msg) -> msg | None``."""
    from rosbags.rosbag1 import Reader, Writer

    from flightrl.ingest.sources.rostypes import make_typestore

    store = make_typestore(ros1=True, legacy_vision=True)
    counts: dict[str, int] = {}
    with Reader(src) as reader, Writer(dst) as writer:
        conns = {}
        for conn, ns, raw in reader.messages():
            i = counts[conn.topic] = counts.get(conn.topic, -1) + 1
            msg = change(conn.topic, i, store.deserialize_ros1(raw, conn.msgtype))
            if msg is None:
                continue
            if conn.topic not in conns:
                conns[conn.topic] = writer.add_connection(conn.topic, conn.msgtype, typestore=store)
            writer.write(conns[conn.topic], ns, store.serialize_ros1(msg, conn.msgtype))


def assert_failed_cleanly(rc: int, capsys, out: Path, *words: str) -> None:
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err, err
    for word in words:
        assert word in err, err
    assert not out.exists()
    assert leftovers(out.parent, out.name) == []


@pytest.mark.slow
def test_failures_leave_nothing_at_out(tmp_path, flight, capsys):
    good = bagfactory.write_ros1_bag(tmp_path / "good.bag", flight, image_encoding="jpeg")
    image_topic = good.topics["image"]
    out = tmp_path / "ds"

    # A frame that is not JPEG, half way through: fails while the dataset is being written.
    def corrupt(topic, i, msg):
        if topic == image_topic and i == 7:
            return dataclasses.replace(msg, data=np.frombuffer(b"not a jpeg" * 8, np.uint8))
        return msg

    rewrite_ros1(good.path, tmp_path / "corrupt_frame.bag", corrupt)
    assert_failed_cleanly(ingest_cli(tmp_path / "corrupt_frame.bag", "--out", out), capsys, out,
                          "could not be decoded")

    # No camera at all.
    rewrite_ros1(good.path, tmp_path / "no_camera.bag", lambda topic, i, msg: None if topic == image_topic else msg)
    assert_failed_cleanly(ingest_cli(tmp_path / "no_camera.bag", "--out", out), capsys, out, "no_camera.bag")

    # A truncated bag file.
    data = good.path.read_bytes()
    (tmp_path / "truncated.bag").write_bytes(data[: len(data) // 3])
    assert_failed_cleanly(ingest_cli(tmp_path / "truncated.bag", "--out", out), capsys, out, "truncated.bag")

    # A topic override naming a topic that is not there.
    assert_failed_cleanly(ingest_cli(good.path, "--out", out, "--image-topic", "/nope"), capsys, out, "/nope")

    # --detector log on a recording without detections.
    plain = bagfactory.make_flight(4, width=32, height=24, detections=False)
    no_det = bagfactory.write_ros1_bag(tmp_path / "no_det.bag", plain)
    assert_failed_cleanly(ingest_cli(no_det.path, "--out", out, "--detector", "log"), capsys, out, "--detector")


@pytest.mark.slow
def test_out_inside_the_recording_is_refused(tmp_path, flight, capsys):
    written = bagfactory.write_ros2_bag(tmp_path / "bag", flight)
    rc = ingest_cli(written.path, "--out", written.path, "--overwrite")
    assert rc == 2 and "recording" in capsys.readouterr().err
    assert (written.path / "metadata.yaml").exists()


@pytest.mark.slow
def test_pad_detector_runs_on_the_written_frames(tmp_path):
    from tests.test_detect_pad import draw_pad_scene

    frame, truth = draw_pad_scene(np.random.default_rng(3), width=480, height=320)
    flight = bagfactory.make_flight(6, width=480, height=320, detections=False, commands=False)
    flight.frames = [frame] * 6  # a pad held still under a hovering camera
    written = bagfactory.write_ros1_bag(tmp_path / "f.bag", flight, image_encoding="jpeg")
    out = tmp_path / "ds"
    assert ingest_cli(written.path, "--out", out, "--detector", "pad") == 0
    _, cols = load(out)
    target = cols[schema.TARGET]
    assert target[:, schema.TVIS].tolist() == [1.0] * 6
    box = target[0, :4] * [480, 320, 480, 320]
    x0, y0 = np.maximum(box[:2] - box[2:] / 2, truth[:2] - truth[2:] / 2)
    x1, y1 = np.minimum(box[:2] + box[2:] / 2, truth[:2] + truth[2:] / 2)
    inter = max(x1 - x0, 0) * max(y1 - y0, 0)
    assert inter / (box[2] * box[3] + truth[2] * truth[3] - inter) > 0.5
    meta = FlightMetadata.load(out)
    assert meta.detector.name == "pad" and meta.detector.stats.visible_frames == 6
    assert meta.detector.settings["region_width"] == 960
    assert meta.detector.settings["follow"]["search_every"] == FollowConfig().search_every  # followed by default
    # --pad-fast and --pad-every-frame reach the detector and are recorded with the dataset.
    assert ingest_cli(written.path, "--out", tmp_path / "fast", "--detector", "pad", "--pad-fast",
                      "--pad-every-frame") == 0
    fast = FlightMetadata.load(tmp_path / "fast")
    assert fast.detector.settings["region_width"] == 480 and fast.detector.stats.visible_frames == 6
    assert "follow" not in fast.detector.settings


def test_yolo_without_weights_is_a_usage_error(tmp_path, flight, capsys):
    written = bagfactory.write_ros1_bag(tmp_path / "f.bag", flight)
    out = tmp_path / "ds"
    assert_failed_cleanly(ingest_cli(written.path, "--out", out, "--detector", "yolo"), capsys, out, "--weights")


def test_rows_come_in_order_from_one_read_of_a_jittered_stream():
    from flightrl.ingest.pipeline import in_row_order
    from flightrl.ingest.records import ImageRecord

    records = [ImageRecord(t=float(i), data=b"", encoding="jpeg") for i in range(5)]
    read = []

    def stream():
        for r in records:
            read.append(r.t)
            yield r

    # Row 1 needs the 3rd record, row 2 the 2nd (stamps out of log order); row 4 repeats record 3.
    rows = list(in_row_order(stream(), np.array([0, 2, 1, 3, 3])))
    assert [row for row, _ in rows] == [0, 1, 2, 3, 4]
    assert [rec.t for _, rec in rows] == [0.0, 2.0, 1.0, 3.0, 3.0]
    assert read == [0.0, 1.0, 2.0, 3.0]  # stops once every row is served: record 4 is never read


def test_spread_sample_covers_a_stream_of_unknown_length():
    from flightrl.ingest.pipeline import SpreadSample

    for n in (3, 16, 17, 31, 100, 1000, 4097):
        sample = SpreadSample(16)
        for i in range(n):
            sample.offer(i)
            assert len(sample.held) < 32  # never more than twice the sample held
        picked = sample.items()
        assert len(picked) == min(n, 16) and picked == sorted(set(picked))
        assert picked[0] == 0 and picked[-1] >= n - 1 - n / 16  # from the start to near the end
        if n >= 32:
            gaps = np.diff(picked)
            assert gaps.max() <= 2 * gaps.min() + 1, (n, picked)  # evenly spread


@pytest.mark.slow
def test_int8_yolo_ingest_quantises_once_and_reuses_the_cache(tmp_path, capsys):
    from flightrl.ingest.detect.yolo import int8_cache_path
    from tests.test_detect_yolo import export_tiny_conv_yolo

    weights = export_tiny_conv_yolo(tmp_path / "tiny.onnx")
    cache = tmp_path / "int8-cache"
    int8 = ("--detector", "yolo", "--weights", weights, "--int8", "--int8-cache", cache)
    first = bagfactory.write_ros1_bag(tmp_path / "a.bag", bagfactory.make_flight(8, width=96, height=64, seed=1),
                                      image_encoding="jpeg")
    assert ingest_cli(first.path, "--out", tmp_path / "a", *int8) == 0
    captured = capsys.readouterr()
    assert "calibrating" in captured.err and "8 frames" in captured.err  # every frame of a short flight
    assert "(yolo int8)" in captured.out
    cached = int8_cache_path(weights, imgsz=640, cache_dir=cache)
    assert [p.name for p in cache.iterdir()] == [cached.name]
    stamp = cached.stat().st_mtime_ns, cached.stat().st_ino

    ds, cols = load(tmp_path / "a")
    assert ds.num_frames == 8
    meta = FlightMetadata.load(tmp_path / "a")
    assert meta.detector.name == "yolo" and meta.detector.settings["precision"] == "int8"
    assert meta.detector.settings["int8_cache"] == "created" and meta.detector.settings["weights"] == "tiny.onnx"
    assert meta.detector.stats.visible_frames > 0  # the INT8 model's scores survived quantisation
    np.testing.assert_array_equal(cols[schema.TARGET][:, schema.TVIS] > 0,
                                  cols[schema.TARGET][:, schema.TCONF] > 0.25)

    # Another flight, the same weights: the cached copy is loaded, not made again.
    other = bagfactory.write_ros2_bag(tmp_path / "b", bagfactory.make_flight(5, width=64, height=48, seed=2))
    assert ingest_cli(other.path, "--out", tmp_path / "b_ds", *int8) == 0
    err = capsys.readouterr().err
    assert "reusing" in err and "calibrating" not in err
    assert (cached.stat().st_mtime_ns, cached.stat().st_ino) == stamp
    assert FlightMetadata.load(tmp_path / "b_ds").detector.settings["int8_cache"] == "reused"


def test_int8_needs_the_yolo_detector(tmp_path, flight, capsys):
    from flightrl.errors import ConfigError
    from flightrl.ingest.pipeline import IngestOptions, ingest

    written = bagfactory.write_ros1_bag(tmp_path / "f.bag", flight)
    out = tmp_path / "ds"
    assert_failed_cleanly(ingest_cli(written.path, "--out", out, "--detector", "pad", "--int8"), capsys, out,
                          "--int8", "--detector yolo")
    assert_failed_cleanly(ingest_cli(written.path, "--out", out, "--int8"), capsys, out, "--int8")
    with pytest.raises(ConfigError) as info:  # the Python entry refuses it too, before reading anything
        ingest(tmp_path / "missing.bag", out, IngestOptions(detector="none", int8=True))
    assert info.value.where == "--int8"
    assert not out.exists() and leftovers(tmp_path, "ds") == []
