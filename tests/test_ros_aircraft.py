"""ROS aircraft attitude topics feed ``observation.aircraft`` (issue 13): Imu, PoseStamped, Odometry and
QuaternionStamped orientations from ROS1 bags, ROS2 bags and plain MCAP files.

Recordings are written by ``tests.bagfactory`` with rosbags / mcap; the orientations there are made
from flightrl's NED/FRD roll, pitch, yaw with rotation matrices, so reading them back checks the
reader's quaternion algebra (the ULog helper, ``flightlog.quaternion_to_euler_deg``, after the ENU/FLU
to NED/FRD re-expression) against an independent construction.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from flightrl.cli import main
from flightrl.dataset.load import load_flight
from flightrl.errors import SourceError
from flightrl.ingest.messages import ros_orientation_rpy_deg
from flightrl.ingest.pipeline import ingest
from flightrl.ingest.sources import TopicOverrides, open_source
from flightrl.ingest.sources.flightlog import quaternion_to_euler_deg
from flightrl.ingest.sources.select import Channel, choose_topics
from tests.bagfactory import AIRCRAFT_MSGS, WRITERS, _ros_orientation, make_flight
from tests.logfactory import quaternion_from_euler

FORMATS = tuple(WRITERS)
KINDS = ("imu", "pose", "odometry", "quaternion")


def write(tmp_path: Path, fmt: str, flight=None, **kw):
    path = tmp_path / {"ros1": "flight.bag", "mcap": "flight.mcap"}.get(fmt, "flight_bag")
    return WRITERS[fmt](path, flight, **kw)


def wrapped_error(got, want) -> np.ndarray:
    return (np.asarray(got, dtype=np.float64) - np.asarray(want, dtype=np.float64) + 180.0) % 360.0 - 180.0


# --- the frame conversion -----------------------------------------------------------------------


def half_turn(axis: tuple[float, float, float], deg: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``deg`` about a unit axis."""
    s, c = math.sin(math.radians(deg) / 2), math.cos(math.radians(deg) / 2)
    return axis[0] * s, axis[1] * s, axis[2] * s, c


@pytest.mark.parametrize("axis, deg, want", [
    ((0, 0, 1), 0.0, (0.0, 0.0, 90.0)),      # FLU level along ENU x: facing east, heading 90
    ((0, 0, 1), 90.0, (0.0, 0.0, 0.0)),      # turned 90° counter-clockwise (REP-103): facing north
    ((0, 0, 1), 135.0, (0.0, 0.0, -45.0)),   # north-west
    ((0, 1, 0), -10.0, (0.0, 10.0, 90.0)),   # about the left axis, negative: nose up
    ((1, 0, 0), 20.0, (20.0, 0.0, 90.0)),    # about the forward axis: left wing up = right wing down
])
def test_known_rotations_become_flightrl_roll_pitch_yaw(axis, deg, want):
    got = np.ravel(ros_orientation_rpy_deg(*half_turn(axis, deg)))
    np.testing.assert_allclose(wrapped_error(got, want), 0.0, atol=1e-9)


def test_the_conversion_ends_in_the_ulog_helper():
    """A PX4 quaternion (FRD in NED) of an attitude and the ROS one (FLU in ENU) of it read the same."""
    attitude = (5.0, 10.0, 30.0)  # roll right wing down, pitch nose up, heading
    q_ned = quaternion_from_euler(*attitude)  # as a PX4 vehicle_attitude.q (w, x, y, z)
    np.testing.assert_allclose(np.ravel(quaternion_to_euler_deg(*q_ned)), attitude, atol=1e-9)
    np.testing.assert_allclose(np.ravel(ros_orientation_rpy_deg(*_ros_orientation(*attitude))), attitude, atol=1e-9)


# --- which topic, and why ----------------------------------------------------------------------


CAMERA = Channel("/camera/image_raw", "sensor_msgs/msg/Image", 100, 10.0)


def choose(*channels: Channel, no_orientation=frozenset(), **overrides):
    return choose_topics([CAMERA, *channels], overrides, "test.bag", no_orientation=frozenset(no_orientation))


def test_mavros_topics_pick_the_imu_with_orientation():
    channels = [Channel("/mavros/imu/data", "sensor_msgs/msg/Imu", 500, 50.0),
                Channel("/mavros/imu/data_raw", "sensor_msgs/msg/Imu", 500, 50.0),
                Channel("/mavros/local_position/pose", "geometry_msgs/msg/PoseStamped", 300, 30.0),
                Channel("/mavros/local_position/odom", "nav_msgs/msg/Odometry", 300, 30.0),
                Channel("/gimbal/imu", "sensor_msgs/msg/Imu", 900, 90.0),
                Channel("/landing_pad/pose", "geometry_msgs/msg/PoseStamped", 900, 90.0)]
    choice = choose(*channels, no_orientation={"/mavros/imu/data_raw"})
    assert choice.selection["aircraft"] == "/mavros/imu/data"
    assert choice.roles["/mavros/imu/data"] == "aircraft"
    assert choice.why["/mavros/imu/data"].startswith("aircraft: an Imu orientation")
    assert "orientation_covariance" in choice.why["/mavros/imu/data_raw"]
    assert "ranks higher" in choice.why["/mavros/local_position/odom"]
    assert "gimbal or camera" in choice.why["/gimbal/imu"]
    assert "nothing of the aircraft" in choice.why["/landing_pad/pose"]
    assert choice.selection["gimbal"] is None  # an Imu is never a gimbal


def test_an_attitude_name_beats_an_imu_and_is_not_taken_for_the_gimbal():
    choice = choose(Channel("/dji_sdk/imu", "sensor_msgs/msg/Imu", 400, 400.0),
                    Channel("/dji_sdk/attitude", "geometry_msgs/msg/QuaternionStamped", 100, 100.0),
                    Channel("/dji_sdk/gimbal_angle", "geometry_msgs/msg/Vector3Stamped", 50, 50.0))
    assert choice.selection["aircraft"] == "/dji_sdk/attitude"
    assert choice.selection["gimbal"] == "/dji_sdk/gimbal_angle"
    assert "the name says attitude" in choice.why["/dji_sdk/attitude"]


def test_override_and_its_errors():
    imu = Channel("/imu", "sensor_msgs/msg/Imu", 10, 10.0)
    pose = Channel("/target/pose", "geometry_msgs/msg/PoseStamped", 10, 10.0)
    assert choose(imu, pose, aircraft="/target/pose").selection["aircraft"] == "/target/pose"
    with pytest.raises(SourceError, match="--aircraft-topic '/camera/image_raw' is a sensor_msgs/msg/Image"):
        choose(imu, aircraft="/camera/image_raw")
    with pytest.raises(SourceError, match="no orientation"):
        choose(imu, no_orientation={"/imu"}, aircraft="/imu")


# --- real recordings ---------------------------------------------------------------------------


def assert_attitude_matches(flight, records) -> None:
    assert [r.t for r in records] == pytest.approx(flight.aircraft_times, abs=1e-6)
    got = np.array([(r.roll_deg, r.pitch_deg, r.yaw_deg) for r in records])
    np.testing.assert_allclose(wrapped_error(got, flight.attitude_deg), 0.0, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("kind", KINDS)
def test_every_format_and_message_reads_back_the_written_attitude(tmp_path, fmt, kind):
    written = write(tmp_path, fmt, make_flight(aircraft=kind))
    with open_source(written.path) as src:
        assert src.selection() == written.topics
        assert src.selection()["aircraft"] == AIRCRAFT_MSGS[kind][0]
        assert src.aircraft_message == AIRCRAFT_MSGS[kind][1]
        assert_attitude_matches(written.flight, src.aircraft())
        assert any("REP-103" in note for note in src.notes)


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_an_imu_without_orientation_is_skipped(tmp_path, fmt):
    written = write(tmp_path, fmt, make_flight(aircraft="imu_no_orientation"), attitude_distractor=True)
    with open_source(written.path) as src:
        assert "aircraft" not in src.selection() and src.aircraft() == [] and src.notes == []
        why = {t.name: t.why for t in src.topics()}
    assert "orientation_covariance[0] = -1" in why["/mavros/imu/data_raw"]
    with pytest.raises(SourceError, match="no orientation"):
        open_source(written.path, TopicOverrides(aircraft="/mavros/imu/data_raw")).__enter__()


def test_a_bag_without_one_has_no_aircraft_role(tmp_path):
    written = write(tmp_path, "ros1", attitude_distractor=True)  # a Vector3Stamped attitude: not a quaternion
    with open_source(written.path) as src:
        assert "aircraft" not in src.selection() and src.aircraft() == []
        assert src.aircraft_message is None


# --- inspect -----------------------------------------------------------------------------------


def inspect_json(capsys, *argv) -> dict:
    assert main(["inspect", *map(str, argv), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_inspect_names_the_aircraft_topic_and_why(tmp_path, capsys):
    written = write(tmp_path, "ros1", make_flight(aircraft="imu"), attitude_distractor=True)
    report = inspect_json(capsys, written.path)
    assert report["selection"]["aircraft"] == "/mavros/imu/data"
    row = next(t for t in report["topics"] if t["name"] == "/mavros/imu/data")
    assert row["role"] == "aircraft" and row["type"] == "sensor_msgs/msg/Imu"
    assert "Imu orientation" in row["why"] and "ENU" in row["why"]
    assert main(["inspect", str(written.path)]) == 0
    table = capsys.readouterr().out
    assert "  aircraft: /mavros/imu/data" in table and "note: aircraft attitude from /mavros/imu/data" in table


def test_aircraft_topic_flag_and_profile(tmp_path, capsys):
    written = write(tmp_path, "mcap", make_flight(aircraft="pose"), topics={"aircraft": "/vrpn/target/pose"})
    assert "aircraft" not in inspect_json(capsys, written.path)["selection"]  # a neutral pose name
    assert inspect_json(capsys, written.path, "--aircraft-topic", "/vrpn/target/pose")["selection"]["aircraft"] \
        == "/vrpn/target/pose"
    profile = tmp_path / "p.yaml"
    profile.write_text("aircraft_topic: /vrpn/target/pose\n")
    assert inspect_json(capsys, written.path, "--profile", profile)["selection"]["aircraft"] == "/vrpn/target/pose"
    assert main(["inspect", str(written.path), "--aircraft-topic", "/detector/detections"]) == 2
    assert "cannot be the aircraft stream" in capsys.readouterr().err


# --- ingest ------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("fmt, kind", [("ros1", "imu"), ("ros2_sqlite3", "odometry"), ("ros2_mcap", "pose"),
                                       ("mcap", "quaternion")])
def test_ingest_writes_the_attitude_at_every_frame(tmp_path, fmt, kind):
    from flightrl.dataset.validate import validate_dataset

    flight = make_flight(10, aircraft=kind)
    written = write(tmp_path, fmt, flight)
    out = tmp_path / "ds"
    result = ingest(written.path, out, detector="log", progress=False)
    assert validate_dataset(out).ok
    meta = result.metadata
    assert meta.topics["aircraft"] == AIRCRAFT_MSGS[kind][0]
    assert meta.aircraft["message"] == AIRCRAFT_MSGS[kind][1]
    assert meta.sync.streams["aircraft"].match_rate == 1.0
    assert any("REP-103" in note for note in meta.source.notes)
    data = load_flight(out)
    # Every frame's stamp is an attitude sample's: the dataset holds the written angles themselves.
    by_time = dict(zip(flight.aircraft_times, flight.attitude_deg, strict=True))
    want = np.array([by_time[t] for t in flight.image_times])
    assert data.aircraft.shape == (len(flight.image_times), 3)
    np.testing.assert_allclose(wrapped_error(data.aircraft, want), 0.0, atol=1e-4)


@pytest.mark.slow
def test_lerobot_reads_the_ingested_attitude(tmp_path):
    flight = make_flight(8, aircraft="imu")
    written = write(tmp_path, "ros2_sqlite3", flight)
    ingest(written.path, tmp_path / "ds", detector="log", progress=False)
    data = load_flight(tmp_path / "ds", via="lerobot")
    by_time = dict(zip(flight.aircraft_times, flight.attitude_deg, strict=True))
    want = np.array([by_time[t] for t in flight.image_times])
    np.testing.assert_allclose(wrapped_error(data.aircraft, want), 0.0, atol=1e-4)


@pytest.mark.slow
def test_a_bag_without_an_attitude_topic_ingests_without_the_feature(tmp_path):
    written = write(tmp_path, "ros1", make_flight(8, aircraft="imu_no_orientation"), attitude_distractor=True)
    result = ingest(written.path, tmp_path / "ds", detector="log", progress=False)
    assert "aircraft" not in result.metadata.topics and result.metadata.aircraft is None
    assert load_flight(tmp_path / "ds").aircraft is None


def test_aircraft_topic_is_refused_where_no_topics_are_chosen(tmp_path):
    """A flight log's messages are chosen by type: --aircraft-topic there is an error, not ignored."""
    log = tmp_path / "flight.ulg"
    log.write_bytes(b"not read: the flag is refused first")
    with pytest.raises(SourceError, match="--aircraft-topic does not apply to a flight log"):
        open_source(log, TopicOverrides(aircraft="/mavros/imu/data")).__enter__()
