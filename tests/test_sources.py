"""Sources read back exactly what real recordings hold: every format, encoding and angle message.

Recordings are written by ``tests.bagfactory`` with rosbags / mcap (real files, no mocks), and
the real karma flight in ``../shared/data`` (ROS1 bag, ROS2 mcap bag, mp4).
"""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np
import pytest

from flightrl.errors import ConfigError, SourceError
from flightrl.ingest.messages import decode_compressed
from flightrl.ingest.sources import TopicOverrides, open_source
from flightrl.ingest.sources.select import Channel, choose_topics
from tests import bagfactory
from tests.bagfactory import WRITERS, Written, make_flight
from tests.conftest import shared_file

FORMATS = tuple(WRITERS)


def record_path(tmp_path: Path, fmt: str) -> Path:
    return tmp_path / {"ros1": "flight.bag", "mcap": "flight.mcap"}.get(fmt, "flight_bag")


def write(tmp_path: Path, fmt: str, flight=None, **kw) -> Written:
    return WRITERS[fmt](record_path(tmp_path, fmt), flight, **kw)


def assert_frames_match(written: Written, records) -> None:
    assert len(records) == len(written.images)
    for record, (t, want) in zip(records, written.images, strict=True):
        assert record.t == pytest.approx(t, abs=1e-6)
        if written.image_encoding == "jpeg":
            assert record.encoding == "jpeg" and isinstance(record.data, bytes)
            got = decode_compressed(record.data)
            assert got.shape == want.shape
            assert np.abs(got.astype(int) - want).mean() < 4.0
        else:
            assert record.encoding == "rgb8"
            np.testing.assert_array_equal(record.data, want)


def assert_gimbal_matches(written: Written, records) -> None:
    flight = written.flight
    assert len(records) == len(flight.gimbal_times)
    for record, t, (yaw, pitch, roll) in zip(records, flight.gimbal_times, flight.angles_deg, strict=True):
        assert record.t == pytest.approx(t, abs=1e-6)
        assert (record.yaw_deg, record.pitch_deg, record.roll_deg) == (
            pytest.approx(yaw, abs=1e-4), pytest.approx(pitch, abs=1e-4), pytest.approx(roll, abs=1e-4))


# --- every format × every image encoding ------------------------------------------------------


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8", "rgba8", "jpeg"])
def test_frames_read_back_as_written(tmp_path, fmt, encoding):
    written = write(tmp_path, fmt, image_encoding=encoding)
    with open_source(written.path) as src:
        assert src.selection() == written.topics
        assert_frames_match(written, list(src.images()))
        assert src.image_size() == written.flight.size


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("angle_msg,units", [("joint_state", "rad"), ("vector3", "rad"), ("vector3", "deg"),
                                             ("quaternion", "rad")])
def test_gimbal_angles_read_back_in_degrees(tmp_path, fmt, angle_msg, units):
    written = write(tmp_path, fmt, angle_msg=angle_msg, angle_units=units)
    with open_source(written.path) as src:
        assert src.selection()["gimbal"] == bagfactory.DEFAULT_TOPICS["gimbal"]
        assert_gimbal_matches(written, src.gimbal())


@pytest.mark.slow
@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("legacy_vision", [False, True])
def test_detections_boxes_exact(tmp_path, fmt, legacy_vision):
    written = write(tmp_path, fmt, legacy_vision=legacy_vision)
    with open_source(written.path) as src:
        records = src.detections()
    flight = written.flight
    assert [r.t for r in records] == pytest.approx(flight.detection_times, abs=1e-6)
    assert [list(r.boxes) for r in records] == flight.boxes
    assert all(r.image_size == flight.size for r in records)


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("command_msg,units", [("vector3", "rad"), ("vector3", "deg"), ("twist", "rad")])
def test_rate_commands_read_back(tmp_path, fmt, command_msg, units):
    written = write(tmp_path, fmt, command_msg=command_msg, angle_units=units)
    with open_source(written.path) as src:
        commands = src.commands()
    flight = written.flight
    assert len(commands) == len(flight.command_times)
    for cmd, t, (yaw_rate, pitch_rate) in zip(commands, flight.command_times, flight.rates_dps, strict=True):
        assert cmd.t == pytest.approx(t, abs=1e-6)
        assert (cmd.yaw_rate_dps, cmd.pitch_rate_dps) == (pytest.approx(yaw_rate, abs=1e-4),
                                                          pytest.approx(pitch_rate, abs=1e-4))


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_zero_header_stamps_fall_back_to_log_time(tmp_path, fmt):
    written = write(tmp_path, fmt, zero_stamps=True)
    with open_source(written.path) as src:
        assert [r.t for r in src.images()] == pytest.approx(written.flight.image_times, abs=1e-6)
        assert_gimbal_matches(written, src.gimbal())


# --- topic choice and overrides -----------------------------------------------------------------


def test_aircraft_attitude_is_not_taken_for_the_gimbal(tmp_path):
    written = write(tmp_path, "ros1", attitude_distractor=True)
    with open_source(written.path) as src:
        assert src.selection()["gimbal"] == "/gimbal/angles"
        why = {t.name: t.why for t in src.topics()}
        assert "attitude" in why["/drone/attitude_rpy"] and "/drone/attitude_rpy" in why["/gimbal/angles"]


def test_frames_without_gimbal_angles(tmp_path):
    flight = make_flight(gimbal=False, detections=False, commands=False)
    written = write(tmp_path, "ros2_sqlite3", flight, attitude_distractor=True)
    with open_source(written.path) as src:
        assert src.selection() == {"image": "/camera/image_raw", "gimbal": None, "detections": None,
                                   "command": None}
        assert src.gimbal() == [] and src.detections() == [] and src.commands() == []
        assert len(list(src.images())) == len(flight.frames)


def test_override_picks_the_named_topic(tmp_path):
    written = write(tmp_path, "mcap", attitude_distractor=True, angle_msg="vector3")
    with open_source(written.path, TopicOverrides(gimbal="/drone/attitude_rpy")) as src:
        assert src.selection()["gimbal"] == "/drone/attitude_rpy"
        angles = src.gimbal()
    # The distractor holds yaw, pitch, roll = 1°, 2°, 3°, written in radians.
    assert (angles[0].yaw_deg, angles[0].pitch_deg, angles[0].roll_deg) == (
        pytest.approx(1.0), pytest.approx(2.0), pytest.approx(3.0))


def test_angle_units_override_reads_small_degree_values(tmp_path):
    flight = make_flight()
    flight.angles_deg = [(0.5 * i, -1.0 - 0.25 * i, 0.1) for i in range(len(flight.gimbal_times))]  # all < 2π
    written = write(tmp_path, "ros1", flight, angle_msg="vector3", angle_units="deg")
    with open_source(written.path) as src:
        auto = src.gimbal()  # every |value| ≤ 2π: read as radians, per SPEC §8
    assert auto[1].yaw_deg == pytest.approx(np.degrees(0.5))
    with open_source(written.path, TopicOverrides(angle_units="deg")) as src:
        assert_gimbal_matches(written, src.gimbal())


@pytest.mark.parametrize("fmt", ["ros1", "ros2_mcap"])
def test_override_naming_a_missing_topic_lists_the_topics(tmp_path, fmt):
    written = write(tmp_path, fmt)
    overrides = TopicOverrides(image="/camera/does_not_exist")
    with pytest.raises(SourceError) as err, open_source(written.path, overrides):
        pass
    assert "/camera/does_not_exist" in err.value.message and "--image-topic" in err.value.message
    assert "/camera/image_raw" in err.value.fix and "/gimbal/angles" in err.value.fix
    assert err.value.where == str(written.path)


def test_override_of_the_wrong_type_is_refused(tmp_path):
    written = write(tmp_path, "ros1")
    overrides = TopicOverrides(image="/gimbal/angles")
    with pytest.raises(SourceError, match="cannot be the image stream"), open_source(written.path, overrides):
        pass


def test_profile_yaml_and_flags_over_it(tmp_path):
    profile = tmp_path / "drone.yaml"
    profile.write_text("image_topic: /cam\ngimbal: /g\nangle_units: deg\n")
    loaded = TopicOverrides.from_profile(profile)
    assert (loaded.image, loaded.gimbal, loaded.angle_units) == ("/cam", "/g", "deg")
    merged = loaded.merged(TopicOverrides(gimbal="/flag"))
    assert (merged.image, merged.gimbal) == ("/cam", "/flag")
    profile.write_text("camera: /cam\n")
    with pytest.raises(ConfigError, match="unknown profile key"):
        TopicOverrides.from_profile(profile)
    with pytest.raises(ConfigError):
        TopicOverrides(angle_units="grad")


def _channels(*spec):
    return [Channel(topic, msgtype, count, float(count)) for topic, msgtype, count in spec]


IMG, CIMG = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"
V3 = "geometry_msgs/msg/Vector3Stamped"


def test_image_rules_rate_then_raw_over_compressed_and_never_depth():
    choice = choose_topics(_channels(("/a/image_raw", IMG, 100), ("/a/image_raw/compressed", CIMG, 100),
                                     ("/b/image", CIMG, 30), ("/depth/image_raw", IMG, 300)), {}, "x")
    assert choice.selection["image"] == "/a/image_raw"
    assert "raw preferred" in choice.why["/a/image_raw"]
    choice = choose_topics(_channels(("/a/image_raw", IMG, 10), ("/b/compressed", CIMG, 30)), {}, "x")
    assert choice.selection["image"] == "/b/compressed" and "highest rate" in choice.why["/b/compressed"]


def test_command_named_topics_are_commands_not_gimbal():
    choice = choose_topics(_channels(("/cam", IMG, 5), ("/gimbal/cmd", V3, 5), ("/gimbal/state", V3, 5),
                                     ("/mavros/imu/attitude", V3, 50)), {}, "x")
    assert choice.selection["command"] == "/gimbal/cmd" and choice.selection["gimbal"] == "/gimbal/state"
    assert choice.roles["/mavros/imu/attitude"] is None


# --- real flight data -----------------------------------------------------------------------


@pytest.mark.shared_data
@pytest.mark.parametrize("relative,fmt", [("derived/karma_real_derived.bag", "rosbag1"),
                                          ("derived/karma_real_derived_mcap", "rosbag2")])
def test_real_karma_bags(relative, fmt):
    with open_source(shared_file(relative)) as src:
        assert src.format == fmt
        counts = {t.name: t.count for t in src.topics()}
        assert counts == {"/camera/image_raw/compressed": 60, "/karma/gimbal_status_raw": 48,
                          "/karma/attitude_rpy": 47, "/karma/gps": 47}
        selection = src.selection()
        assert selection["image"] == "/camera/image_raw/compressed"
        assert selection["gimbal"] == "/karma/gimbal_status_raw"
        assert "gimbal" in {t.name: t.why for t in src.topics()}["/karma/gimbal_status_raw"]
        frames = list(src.images())
        gimbal = src.gimbal()
        assert len(frames) == 60 and len(gimbal) == 48
        assert decode_compressed(frames[0].data).shape == (240, 428, 3)
        assert src.image_size() == (428, 240)
        assert 11.0 < frames[-1].t - frames[0].t < 12.0
    # CYTS angles are radians (all |value| ≤ 2π) and a stabilised gimbal stays within a few tens of degrees.
    yaw = np.array([g.yaw_deg for g in gimbal])
    assert np.all(np.abs(yaw) < 90.0) and np.ptp(yaw) > 0.1


@pytest.mark.shared_data
def test_karma_bag_and_mcap_agree():
    with open_source(shared_file("derived/karma_real_derived.bag")) as a, \
            open_source(shared_file("derived/karma_real_derived_mcap")) as b:
        assert a.gimbal() == b.gimbal()
        assert [f.data for f in a.images()] == [f.data for f in b.images()]


@pytest.mark.slow
@pytest.mark.shared_data
def test_real_video_with_a_telemetry_csv(tmp_path):
    video = shared_file("real/gopro_karma/karma.mp4")
    csv = tmp_path / "karma_telemetry.csv"
    csv.write_text("Time,Yaw,Pitch_deg\n0.0,5.0,-30.0\n6.0,10.0,-35.5\n12.0,15.0,-40.0\n")  # aliases
    with open_source(video, TopicOverrides(telemetry=str(csv))) as src:
        assert src.format == "video"
        (video_topic, telemetry) = src.topics()
        assert video_topic.count == 362 and video_topic.rate_hz == pytest.approx(29.97, abs=0.01)
        assert telemetry.role == "gimbal" and src.selection()["gimbal"] == "telemetry"
        assert [(g.t, g.yaw_deg, g.pitch_deg) for g in src.gimbal()] == [
            (0.0, 5.0, -30.0), (6.0, 10.0, -35.5), (12.0, 15.0, -40.0)]
        times = []
        for frame in src.images():
            times.append(frame.t)
            assert frame.data.shape == (480, 854, 3)
    assert len(times) == 362 and times[0] == 0.0
    assert np.allclose(np.diff(times), 1001 / 30000, atol=1e-6)


@pytest.mark.shared_data
def test_real_video_alone_with_gpmf_none_and_with_the_dji_srt():
    video = shared_file("real/gopro_karma/karma.mp4")
    with open_source(video) as src:  # a GoPro MP4: its own GPMF track (the Karma gimbal) without a flag
        assert src.format == "gpmf" and src.selection()["gimbal"] == "CYTS" and len(src.gimbal()) == 48
    with open_source(video, TopicOverrides(telemetry="none")) as src:
        assert src.selection()["gimbal"] is None and src.gimbal() == []
    srt = shared_file("real/dji_srt/mix_p4rtk_mavic2pro.srt")
    with open_source(video, TopicOverrides(telemetry=str(srt))) as src:
        assert [g.pitch_deg for g in src.gimbal()] == [-27.3, -29.8, -43.8, -45.4, -45.4, -45.4]


def test_video_finds_telemetry_beside_it(tmp_path):
    video = tmp_path / "clip.mp4"
    with av.open(str(video), "w") as out:
        stream = out.add_stream("libx264", rate=10)
        stream.width, stream.height, stream.pix_fmt = 32, 32, "yuv420p"
        for i in range(5):
            frame = av.VideoFrame.from_ndarray(np.full((32, 32, 3), 40 * i, np.uint8), format="rgb24")
            out.mux(stream.encode(frame))
        out.mux(stream.encode())
    (tmp_path / "clip.csv").write_text("time_s,gimbal_yaw_deg,gimbal_pitch_deg,gimbal_roll_deg\n0,1,-2,0.5\n")
    with open_source(video) as src:
        assert src.gimbal()[0].roll_deg == 0.5 and src.image_size() == (32, 32)
        times = [f.t for f in src.images()]
    assert times == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])


@pytest.mark.shared_data
def test_telemetry_csv_without_angle_columns_says_the_format(tmp_path):
    video = shared_file("real/gopro_karma/karma.mp4")
    csv = tmp_path / "bad.csv"
    csv.write_text("time_s,heading\n0,1\n")
    with pytest.raises(SourceError) as err, open_source(video, TopicOverrides(telemetry=str(csv))):
        pass
    assert "yaw" in err.value.message and "gimbal_yaw_deg" in err.value.fix and err.value.where == str(csv)


# --- bad input ------------------------------------------------------------------------------


def _assert_source_error(path, where=None):
    with pytest.raises(SourceError) as err, open_source(path) as src:
        list(src.images())
        src.gimbal()
    assert err.value.where is not None and str(where or path) in err.value.where
    assert err.value.fix
    return err.value


def test_missing_file(tmp_path):
    assert "not found" in _assert_source_error(tmp_path / "nope.bag").message


@pytest.mark.parametrize("name", ["random.bag", "random.mcap"])
def test_random_bytes(tmp_path, name):
    path = tmp_path / name
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    _assert_source_error(path)


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_truncated_recording(tmp_path, fmt):
    written = write(tmp_path, fmt, flight=make_flight(n_frames=12))
    data = written.path.read_bytes()
    written.path.write_bytes(data[: len(data) // 2])
    _assert_source_error(written.path)


@pytest.mark.parametrize("fmt,pattern", [("ros2_sqlite3", "*.db3"), ("ros2_mcap", "*.mcap")])
def test_truncated_ros2_bag(tmp_path, fmt, pattern):
    written = write(tmp_path, fmt, flight=make_flight(n_frames=12))
    (storage,) = written.path.glob(pattern)
    data = storage.read_bytes()
    storage.write_bytes(data[: len(data) // 2])
    assert "reindex" in _assert_source_error(written.path).fix


def test_bag_without_an_image_topic(tmp_path):
    written = write(tmp_path, "ros1", flight=make_flight(n_frames=0, detections=False, commands=False))
    err = _assert_source_error(written.path)
    assert "no camera image topic" in err.message and "/gimbal/angles" in err.fix


@pytest.mark.parametrize("fmt", FORMATS)
def test_unsupported_image_encoding(tmp_path, fmt):
    written = write(tmp_path, fmt, image_encoding="16UC1")
    err = _assert_source_error(written.path)
    assert "16UC1" in err.message and "rgb8" in err.fix and "/camera/image_raw" in err.where


def test_folder_that_is_not_a_bag(tmp_path):
    (tmp_path / "x.mcap").write_bytes(b"")
    err = _assert_source_error(tmp_path)
    assert "x.mcap" in err.fix


def test_ros1_bag_with_another_suffix_is_told_to_rename(tmp_path):
    written = write(tmp_path, "ros1")
    renamed = written.path.rename(tmp_path / "flight.bag.orig")
    assert _assert_source_error(renamed).fix == "rename it to flight.bag"
