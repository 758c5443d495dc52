"""Ingest real flight data (../shared/data): the Karma flight as ROS1, ROS2 MCAP and video + CSV.

Expected values are read from the recordings here with rosbags and PyAV directly, not through
flightrl's sources; each test skips when the shared data is absent.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flightrl.cli import main
from flightrl.dataset import schema
from flightrl.dataset.metadata import FlightMetadata
from tests.conftest import shared_file

GIMBAL_TOPIC = "/karma/gimbal_status_raw"
IMAGE_TOPIC = "/camera/image_raw/compressed"


def ingest_cli(*args) -> int:
    return main(["ingest", *map(str, args), "--no-progress"])


def load(out: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(f"local/{out.name}", root=out, video_backend="pyav")
    table = ds.hf_dataset.with_format("numpy")
    return ds, {k: np.asarray(table[k]) for k in (*schema.NUMERIC_FEATURES, "timestamp", "episode_index")}


def assert_valid(out: Path) -> None:
    from flightrl.dataset.validate import validate_dataset

    report = validate_dataset(out)
    assert report.ok, report.to_text()


def bag_streams(path: Path):
    """(image stamps, gimbal stamps, gimbal (roll, pitch, yaw) rad) read with rosbags' AnyReader."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    images, gimbal_t, gimbal = [], [], []
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for conn, _, raw in reader.messages():
            if conn.topic not in (IMAGE_TOPIC, GIMBAL_TOPIC):
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            if conn.topic == IMAGE_TOPIC:
                images.append(t)
            else:
                gimbal_t.append(t)
                gimbal.append((msg.vector.x, msg.vector.y, msg.vector.z))
    return np.array(images), np.array(gimbal_t), np.array(gimbal)


@pytest.mark.slow
@pytest.mark.parametrize("relative", ["derived/karma_real_derived.bag", "derived/karma_real_derived_mcap"])
def test_karma_bag(tmp_path, relative):
    source = shared_file(relative)
    out = tmp_path / "karma"
    assert ingest_cli(source, "--out", out) == 0
    assert_valid(out)

    ds, cols = load(out)
    images, gimbal_t, rpy = bag_streams(source)
    assert ds.fps == round(1.0 / np.median(np.diff(images)))  # 5 Hz camera → 5 fps
    assert ds.num_frames == len(images) and ds.num_episodes == 1  # a regular camera: one tick per frame
    # Gimbal angles (radians, as x, y, z = roll, pitch, yaw) interpolated at each frame's time.
    yaw = np.interp(images, gimbal_t, np.degrees(np.unwrap(rpy[:, 2])))
    pitch = np.interp(images, gimbal_t, np.degrees(rpy[:, 1]))
    np.testing.assert_allclose(cols[schema.STATE], np.stack([yaw, pitch], 1), atol=1e-3)
    # No command topic: actions are the angles' rate of change, deg/s.
    np.testing.assert_allclose(cols[schema.ACTION], np.gradient(np.stack([yaw, pitch], 1), images, axis=0),
                               atol=1e-2)
    frame = ds[0][schema.IMAGE]
    assert tuple(frame.shape) == (3, 240, 428)

    meta = FlightMetadata.load(out)
    assert meta.topics["gimbal"] == GIMBAL_TOPIC and meta.topics["image"] == IMAGE_TOPIC
    assert meta.gimbal.angle_message == "Vector3Stamped" and meta.gimbal.action_source == "derived"
    assert meta.detector.name == "none" and not cols[schema.TARGET].any()
    assert (meta.camera.width, meta.camera.height) == (428, 240)


@pytest.mark.slow
def test_karma_video_with_telemetry_csv(tmp_path):
    video = shared_file("real/gopro_karma/karma.mp4")
    csv = tmp_path / "karma_gimbal.csv"
    t = np.arange(0.0, 12.5, 0.1)
    csv.write_text("time_s,gimbal_yaw_deg,gimbal_pitch_deg\n"
                   + "".join(f"{a:.3f},{5.0 * a:.4f},{-30.0 - a:.4f}\n" for a in t))
    out = tmp_path / "karma_video"
    assert ingest_cli(video, "--out", out, "--telemetry", csv, "--hfov", 118, "--altitude", 25) == 0
    assert_valid(out)

    import av

    with av.open(str(video)) as container:
        stream = container.streams.video[0]
        frames, rate = stream.frames, float(stream.average_rate)
    ds, cols = load(out)
    assert ds.fps == round(rate) == 30
    # 29.97 Hz resampled at 30 fps over the same 12 s: at most one frame more or fewer.
    assert abs(ds.num_frames - frames) <= 1 and ds.num_episodes == 1
    # Each row shows the frame nearest its tick (within half a camera period), and the angles
    # are the CSV's straight lines at that frame's time.
    half_period = 0.5 / rate
    tick = cols["timestamp"]
    assert np.all(np.abs(cols[schema.STATE][:, 0] - 5.0 * tick) <= 5.0 * half_period + 1e-3)
    assert np.all(np.abs(cols[schema.STATE][:, 1] - (-30.0 - tick)) <= half_period + 1e-3)
    np.testing.assert_allclose(cols[schema.ACTION][1:-1], np.tile([5.0, -1.0], (ds.num_frames - 2, 1)), atol=0.3)

    meta = FlightMetadata.load(out)
    assert meta.source.format == "video" and meta.source.telemetry == str(csv)
    assert meta.gimbal.angles_source == "recorded" and meta.gimbal.angle_units == "deg"
    assert meta.source.telemetry_sha256 and len(meta.source.telemetry_sha256) == 64
    assert meta.camera.hfov_deg == 118 and meta.camera.hfov_source == "flag" and meta.altitude_m == 25
    assert (meta.camera.width, meta.camera.height) == (854, 480)
