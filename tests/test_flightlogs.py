"""Flight logs as drones write them (issue 13): PX4 ULog, ArduPilot DataFlash, MAVLink tlog, GoPro GPMF.

Every log is written by the format's own library (tests/logfactory.py: pyulog's writer,
pymavlink's DataFlash and MAVLink encoders) from angles in flightrl's convention; a reader that
gives them back has undone the format's encoding (quaternions and frame flags, the three MNT
layouts, centidegrees). Expected values are the written arrays, never flightrl's own output.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from flightrl.cli import main
from flightrl.dataset import schema
from flightrl.dataset.metadata import FlightMetadata
from flightrl.ingest.sources import TopicOverrides, open_source
from flightrl.ingest.sources.dataflash import read_dataflash
from flightrl.ingest.sources.gpmf import Stream, gpmf_content, parse_klv, read_gpmf
from flightrl.ingest.sources.gpmf import _collect as collect
from flightrl.ingest.sources.tlog import read_tlog
from flightrl.ingest.sources.ulog import read_ulog
from tests import logfactory as lf
from tests.conftest import shared_file

T_LOG = 40.0
"""Where the flight starts on the log's clock (time since boot)."""


def gimbal_motion(seed: int = 0, rate: float = 20.0, duration: float = 4.0) -> lf.Motion:
    m = lf.smooth_motion(duration, rate, t0=T_LOG, seed=seed)
    m.roll = 0.2 * (m.pitch - m.pitch.mean()) + 1.5  # a little roll, so roll is checked too
    return m


def aircraft_motion(seed: int = 7, rate: float = 50.0, duration: float = 4.0) -> lf.Motion:
    m = lf.smooth_motion(duration, rate, t0=T_LOG, seed=seed, yaw_amp=6.0, pitch_mid=-4.0, pitch_amp=3.0)
    m.yaw = m.yaw + 170.0  # a heading near ±180, so the wrap is crossed
    m.roll = 0.5 * m.pitch
    return m


def as_heading(gimbal: lf.Motion, aircraft: lf.Motion) -> lf.Motion:
    """The gimbal's yaw as an earth-frame heading (gimbal yaw + the aircraft's)."""
    earth = copy.deepcopy(gimbal)
    earth.yaw = gimbal.yaw + np.interp(gimbal.t, aircraft.t, np.unwrap(aircraft.yaw, period=360))
    return earth


def angles(records) -> np.ndarray:
    return np.array([(r.yaw_deg, r.pitch_deg, r.roll_deg) for r in records])


def wrapped(deg) -> np.ndarray:
    return (np.asarray(deg) + 180.0) % 360.0 - 180.0


def assert_angles(records, motion: lf.Motion, atol: float) -> None:
    got = angles(records)
    assert len(got) == len(motion.t)
    np.testing.assert_allclose([r.t for r in records], motion.t, atol=1e-6)
    np.testing.assert_allclose(wrapped(got[:, 0] - motion.yaw), 0.0, atol=atol)
    np.testing.assert_allclose(got[:, 1], motion.pitch, atol=atol)
    np.testing.assert_allclose(got[:, 2], motion.roll, atol=atol)


def assert_attitude(records, motion: lf.Motion, atol: float = 1e-3) -> None:
    got = np.array([(r.roll_deg, r.pitch_deg, r.yaw_deg) for r in records])
    np.testing.assert_allclose(got[:, 0], motion.roll, atol=atol)
    np.testing.assert_allclose(got[:, 1], motion.pitch, atol=atol)
    np.testing.assert_allclose(wrapped(got[:, 2] - motion.yaw), 0.0, atol=atol)


# --- PX4 ULog -----------------------------------------------------------------------------------


@pytest.mark.parametrize(("flags", "frame"), [(32, "vehicle"), (0, "vehicle"), (64, "earth"), (16, "earth")])
def test_ulog_gimbal_quaternion_and_yaw_frame_flags(tmp_path, flags, frame):
    """YAW_IN_VEHICLE_FRAME (32) / neither flag: yaw relative to the aircraft; YAW_IN_EARTH_FRAME (64) /
    YAW_LOCK alone (16): a heading, made relative with vehicle_attitude's yaw."""
    gimbal, aircraft = gimbal_motion(), aircraft_motion()
    written = gimbal if frame == "vehicle" else as_heading(gimbal, aircraft)
    path = lf.write_ulog(tmp_path / "flight.ulg", [lf.gimbal_status_topic(written, flags), lf.attitude_topic(aircraft)])
    log = read_ulog(path)
    assert log.gimbal_message == "gimbal_device_attitude_status" and log.angles_kind == "measured"
    assert_angles(log.gimbal, gimbal, atol=1e-3)  # float32 quaternions
    assert_attitude(log.aircraft, aircraft)
    assert (frame == "earth") == any("earth frame" in n for n in log.notes)
    roles = {m.name: m.role for m in log.messages}
    assert roles == {"gimbal_device_attitude_status": "gimbal", "vehicle_attitude": "aircraft"}


def test_ulog_without_gimbal_status_falls_back_to_setpoints(tmp_path):
    gimbal, aircraft = gimbal_motion(), aircraft_motion()
    rates = (np.full(len(gimbal.t), 8.0), np.full(len(gimbal.t), -3.0))
    topic = lf.gimbal_setpoint_topic("gimbal_manager_set_attitude", gimbal, rates=rates)
    log = read_ulog(lf.write_ulog(tmp_path / "sp.ulg", [topic, lf.attitude_topic(aircraft)]))
    assert log.angles_kind == "commanded" and log.gimbal_message == "gimbal_manager_set_attitude"
    assert_angles(log.gimbal, gimbal, atol=1e-3)
    np.testing.assert_allclose([(c.yaw_rate_dps, c.pitch_rate_dps) for c in log.commands],
                               [(8.0, -3.0)] * len(gimbal.t), atol=1e-4)
    assert any("PX4 does not log it by default" in n for n in log.notes)
    assert any("commanded, not measured" in n for n in log.notes)


# --- ArduPilot DataFlash ------------------------------------------------------------------------


@pytest.mark.parametrize(("layout", "yaw_earth", "atol"), [
    ("current", False, 1e-4), ("current", True, 1e-3), ("older", False, 1e-4), ("older", True, 1e-3),
    ("oldest", False, 0.006),  # centidegrees: half a hundredth of a degree
])
def test_dataflash_mnt_layouts(tmp_path, layout, yaw_earth, atol):
    gimbal, aircraft = gimbal_motion(rate=10.0), aircraft_motion(rate=25.0)
    path = lf.write_dataflash(tmp_path / "flight.bin", mount=gimbal, attitude=aircraft, layout=layout,
                              yaw_earth=yaw_earth)
    log = read_dataflash(path)
    assert log.gimbal_message == "MNT" and log.angles_kind == "measured"
    assert log.angle_units == ("cdeg" if layout == "oldest" else "deg")
    assert_angles(log.gimbal, gimbal, atol=atol)
    assert_attitude(log.aircraft, aircraft)
    mnt = next(m for m in log.messages if m.name == "MNT")
    assert mnt.role == "gimbal" and layout in mnt.why and mnt.rate_hz == pytest.approx(10.0, rel=1e-3)
    assert not log.warnings


def test_dataflash_junk_is_one_warning_and_stderr_stays_quiet(tmp_path, capfd):
    junk = bytes(np.random.default_rng(1).integers(0, 256, 4000, dtype=np.uint8))
    path = lf.write_dataflash(tmp_path / "junk.bin", mount=gimbal_motion(rate=10.0), attitude=aircraft_motion(),
                              junk_tail=junk)
    log = read_dataflash(path)
    printed = capfd.readouterr()
    assert "bad header" not in printed.err and "bad header" not in printed.out  # pymavlink's C indexer, silenced
    assert len(log.gimbal) == 40 and any("not DataFlash records" in w for w in log.warnings)


# --- MAVLink tlog ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("message", "atol"), [("GIMBAL_DEVICE_ATTITUDE_STATUS", 1e-3), ("MOUNT_ORIENTATION", 1e-4),
                                               ("MOUNT_STATUS", 0.006)])
def test_tlog_gimbal_messages(tmp_path, message, atol):
    gimbal, aircraft = gimbal_motion(), aircraft_motion()
    path = lf.write_tlog(tmp_path / "flight.tlog", t0_unix=0.0, gimbal=gimbal, gimbal_message=message,
                         attitude=aircraft, setpoint=gimbal)
    log = read_tlog(path)
    assert log.gimbal_message == message and log.angles_kind == "measured"
    assert_angles(log.gimbal, gimbal, atol=atol)
    assert_attitude(log.aircraft, aircraft, atol=1e-4)
    roles = {m.name: m.role for m in log.messages}
    assert roles[message] == "gimbal" and roles["ATTITUDE"] == "aircraft"
    assert roles["GIMBAL_MANAGER_SET_PITCHYAW"] is None  # measured angles win; its rates are NaN (unused)


def test_tlog_setpoints_only_are_commanded_angles(tmp_path):
    gimbal = gimbal_motion()
    gimbal.roll = np.zeros_like(gimbal.t)
    log = read_tlog(lf.write_tlog(tmp_path / "sp.tlog", setpoint=gimbal, attitude=aircraft_motion()))
    assert log.angles_kind == "commanded" and log.gimbal_message == "GIMBAL_MANAGER_SET_PITCHYAW"
    np.testing.assert_allclose([r.t for r in log.gimbal], 1_700_000_000.0 + gimbal.t, atol=1e-5)
    got = angles(log.gimbal)
    np.testing.assert_allclose(got[:, :2], np.stack([gimbal.yaw, gimbal.pitch], 1), atol=1e-4)


# --- GoPro GPMF -----------------------------------------------------------------------------------


def klv(key: str, kind: str, size: int, repeat: int, payload: bytes) -> bytes:
    head = key.encode() + (kind.encode() if kind else b"\0") + bytes([size]) + repeat.to_bytes(2, "big")
    return head + payload + b"\0" * (-len(payload) % 4)


def test_gpmf_klv_walk_decodes_cori_quaternions():
    """A HERO8-style stream: CORI as int16 quaternions scaled by SCAL 32767, nested DEVC/STRM."""
    q = lf.quaternion_from_euler([0.0, 1.0], [-30.0, -31.0], [10.0, 12.0])
    ints = np.round(q * 32767).astype(">i2")
    strm = klv("STNM", "c", 1, 18, b"CameraOrientation\0") + klv("SCAL", "s", 2, 1, (32767).to_bytes(2, "big")) + \
        klv("CORI", "s", 8, 2, ints.tobytes())
    stream_item = klv("STRM", "", 1, len(strm), strm)
    payload = klv("DEVC", "", 1, len(stream_item), stream_item)
    (devc,) = parse_klv(payload)
    (strm_item,) = devc.children
    assert [c.key for c in strm_item.children] == ["STNM", "SCAL", "CORI"]
    streams: dict[str, Stream] = {}
    collect(parse_klv(payload), 0.0, 1.0, streams)  # one packet of 1 s: samples spread over it
    log = gpmf_content("clip.mp4", streams)
    assert log.gimbal_message == "CORI"
    got = angles(log.gimbal)
    np.testing.assert_allclose(got, [[10.0, -30.0, 0.0], [12.0, -31.0, 1.0]], atol=0.01)
    assert [r.t for r in log.gimbal] == [0.0, 0.5]


def test_gopro_file_without_gpmf_is_refused(tmp_path, capsys):
    video = lf.write_video(tmp_path / "GX010042.MP4", None, fps=10, duration_s=0.5, size=(64, 48),
                           metadata={"handler_name": "GoPro AVC"})
    out = tmp_path / "ds"
    assert main(["ingest", str(video), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(video) in err[0] and "GPMF" in err[0] and "--telemetry none" in err[0]
    assert not out.exists()
    with open_source(video, TopicOverrides(telemetry="none")) as src:  # the way out the message names
        assert src.selection()["gimbal"] is None


@pytest.mark.shared_data
def test_karma_gpmf_channels_equal_the_derived_bag():
    """karma.mp4's own GPMF track and the ROS bag made from it hold the same gimbal and attitude values."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    streams: dict[str, list] = {"/karma/gimbal_status_raw": [], "/karma/attitude_rpy": [],
                                "/camera/image_raw/compressed": []}
    bag = shared_file("derived/karma_real_derived.bag")
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for conn, _, raw in reader.messages():
            if conn.topic in streams:
                msg = reader.deserialize(raw, conn.msgtype)
                t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                v = getattr(msg, "vector", None)
                streams[conn.topic].append((t, *((v.x, v.y, v.z) if v is not None else ())))
    t0 = streams["/camera/image_raw/compressed"][0][0]  # the bag's clock: the video's first frame = t0
    gimbal_bag = np.array(streams["/karma/gimbal_status_raw"])
    attitude_bag = np.array(streams["/karma/attitude_rpy"])
    with open_source(shared_file("real/gopro_karma/karma.mp4")) as src:
        assert src.format == "gpmf" and src.selection()["gimbal"] == "CYTS" and src.selection()["aircraft"] == "ATTD"
        gimbal, aircraft = src.gimbal(), src.aircraft()
    assert len(gimbal) == len(gimbal_bag) == 48 and len(aircraft) == len(attitude_bag) == 47
    np.testing.assert_allclose([g.t for g in gimbal], gimbal_bag[:, 0] - t0, atol=1e-5)
    # CYTS / ATTD rad as x, y, z = roll, pitch, yaw in the bag; degrees here.
    np.testing.assert_allclose(angles(gimbal), np.degrees(gimbal_bag[:, [3, 2, 1]]), atol=1e-4)
    np.testing.assert_allclose([(a.roll_deg, a.pitch_deg, a.yaw_deg) for a in aircraft],
                               np.degrees(attitude_bag[:, 1:]), atol=1e-4)


def test_gpmf_absent_on_a_plain_video_is_no_error(tmp_path):
    import av

    video = lf.write_video(tmp_path / "plain.mp4", None, fps=10, duration_s=0.3, size=(64, 48))
    with av.open(str(video)) as container:
        assert read_gpmf(str(video), container) is None


# --- bad input, cut logs -------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".ulg", ".bin", ".tlog"])
def test_random_bytes_named_as_a_log_exit_2_in_one_line(tmp_path, capfd, suffix):
    path = tmp_path / f"flight{suffix}"
    path.write_bytes(bytes(np.random.default_rng(3).integers(0, 256, 20_000, dtype=np.uint8)))
    video = lf.write_video(tmp_path / "v.mp4", None, fps=10, duration_s=0.3, size=(64, 48))
    out = tmp_path / "ds"
    assert main(["ingest", str(path), "--video", str(video), "--video-offset", "0", "--out", str(out)]) == 2
    printed = capfd.readouterr()
    lines = printed.err.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and "(" in lines[0], printed.err  # the file, what, the fix
    assert "bad header" not in printed.err + printed.out
    assert not out.exists()
    assert main(["inspect", str(path)]) == 2


@pytest.mark.parametrize("kind", ["ulog", "dataflash", "tlog"])
def test_a_cut_log_is_read_up_to_the_cut_with_a_warning(tmp_path, kind):
    gimbal, aircraft = gimbal_motion(rate=10.0), aircraft_motion(rate=20.0)
    if kind == "ulog":
        path = lf.write_ulog(tmp_path / "cut.ulg", [lf.gimbal_status_topic(gimbal), lf.attitude_topic(aircraft)],
                             cut_bytes=9)
        log = read_ulog(path)
    elif kind == "dataflash":
        path = lf.write_dataflash(tmp_path / "cut.bin", mount=gimbal, attitude=aircraft, cut_bytes=9)
        log = read_dataflash(path)
    else:
        path = lf.write_tlog(tmp_path / "cut.tlog", t0_unix=0.0, gimbal=gimbal, attitude=aircraft, cut_bytes=9)
        log = read_tlog(path)
    (warning,) = log.warnings
    assert "ends mid-message" in warning and str(path) in warning and "read up to t = " in warning
    n = len(log.gimbal)
    assert len(gimbal.t) - 1 <= n <= len(gimbal.t)  # only the last message lost
    assert_angles(log.gimbal, lf.Motion(gimbal.t[:n], gimbal.yaw[:n], gimbal.pitch[:n], gimbal.roll[:n]), atol=0.01)


def test_log_and_video_that_do_not_overlap_exit_2(tmp_path, capsys):
    path = lf.write_ulog(tmp_path / "f.ulg", [lf.gimbal_status_topic(gimbal_motion()), lf.attitude_topic(
        aircraft_motion())])
    video = lf.write_video(tmp_path / "v.mp4", None, fps=10, duration_s=0.5, size=(64, 48))
    out = tmp_path / "ds"
    assert main(["ingest", str(path), "--video", str(video), "--video-offset", "500", "--out", str(out),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "do not overlap" in err[0] and str(path) in err[0] and "--video-offset" in err[0]
    assert not out.exists()
    # Without an offset a log's clock is not the video's: said, with both ways out.
    assert main(["ingest", str(path), "--video", str(video), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--video-offset SECONDS" in err and "auto" in err and not out.exists()


def test_a_log_without_video_says_how_to_pair_it(tmp_path, capsys):
    path = lf.write_tlog(tmp_path / "f.tlog", gimbal=gimbal_motion(), attitude=aircraft_motion())
    assert main(["ingest", str(path), "--out", str(tmp_path / "ds"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "holds no camera frames" in err and "--video VIDEO" in err


# --- inspect --------------------------------------------------------------------------------------


def test_inspect_shows_each_logs_messages_rates_roles_and_why(tmp_path, capsys):
    gimbal, aircraft = gimbal_motion(), aircraft_motion()
    logs = {
        "ulog": lf.write_ulog(tmp_path / "a.ulg", [lf.gimbal_status_topic(gimbal), lf.attitude_topic(aircraft)]),
        "dataflash": lf.write_dataflash(tmp_path / "a.bin", mount=gimbal, attitude=aircraft, layout="older"),
        "tlog": lf.write_tlog(tmp_path / "a.tlog", gimbal=gimbal, attitude=aircraft),
    }
    gimbal_name = {"ulog": "gimbal_device_attitude_status", "dataflash": "MNT", "tlog": "GIMBAL_DEVICE_ATTITUDE_STATUS"}
    for kind, path in logs.items():
        assert main(["inspect", str(path), "--json"]) == 0
        report = json.loads(capsys.readouterr().out)
        assert report["format"] == kind
        topics = {t["name"]: t for t in report["topics"]}
        g = topics[gimbal_name[kind]]
        assert g["role"] == "gimbal" and g["count"] == len(gimbal.t) and g["rate_hz"] == pytest.approx(20.0, rel=1e-3)
        assert g["why"] and report["selection"]["gimbal"] == gimbal_name[kind]
        assert report["selection"]["aircraft"] and report["selection"]["image"] is None


@pytest.mark.shared_data
def test_inspect_real_px4_log_says_there_is_no_gimbal_topic(capsys):
    assert main(["inspect", str(shared_file("real/px4_ulog/sample_log_small.ulg"))]) == 0
    out = capsys.readouterr().out
    assert "no gimbal_device_attitude_status topic: PX4 does not log it by default" in out
    assert "aircraft: vehicle_attitude" in out and "fixed angles" in out
    line = next(x for x in out.splitlines() if x.startswith("vehicle_attitude "))
    assert "1298" in line and "aircraft" in line


# --- end to end: a log and its video into a dataset ---------------------------------------------


def write_log(kind: str, tmp_path: Path, gimbal: lf.Motion, aircraft: lf.Motion) -> Path:
    if kind == "ulog":
        return lf.write_ulog(tmp_path / "flight.ulg", [lf.gimbal_status_topic(as_heading(gimbal, aircraft), 64),
                                                       lf.attitude_topic(aircraft)])
    if kind == "dataflash":
        return lf.write_dataflash(tmp_path / "flight.bin", mount=gimbal, attitude=aircraft, layout="oldest")
    return lf.write_tlog(tmp_path / "flight.tlog", t0_unix=0.0, gimbal=gimbal, gimbal_message="MOUNT_STATUS",
                         attitude=aircraft)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["ulog", "dataflash", "tlog"])
def test_ingest_a_log_with_its_video(tmp_path, capsys, kind):
    """ULog (earth-frame quaternion), DataFlash (oldest MNT layout, centidegrees), tlog (MOUNT_STATUS)
    paired with a video at a given offset: the dataset's angles are the written ones at each frame's time."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from flightrl.dataset.validate import validate_dataset

    gimbal, aircraft = gimbal_motion(rate=10.0), aircraft_motion(rate=25.0)
    log = write_log(kind, tmp_path, gimbal, aircraft)
    video = lf.write_video(tmp_path / "cam.mp4", None, fps=10, duration_s=2.0, size=(96, 64))
    offset = T_LOG + 1.0  # log time = video time + offset
    out = tmp_path / "ds"
    assert main(["ingest", str(log), "--video", str(video), "--video-offset", str(offset), "--out", str(out),
                 "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "aircraft attitude" in printed and "(given)" in printed
    report = validate_dataset(out)
    assert report.ok, report.to_text()

    ds = LeRobotDataset(f"local/{out.name}", root=out, video_backend="pyav")
    table = ds.hf_dataset.with_format("numpy")
    state, aircraft_rows = np.asarray(table[schema.STATE]), np.asarray(table[schema.AIRCRAFT])
    t_log = np.asarray(table["timestamp"]) + offset
    tol = 0.01 if kind == "ulog" else 0.02  # centidegrees in the DataFlash and tlog mounts
    np.testing.assert_allclose(state[:, 0], np.interp(t_log, gimbal.t, gimbal.yaw), atol=tol)
    np.testing.assert_allclose(state[:, 1], np.interp(t_log, gimbal.t, gimbal.pitch), atol=tol)
    heading = np.unwrap(aircraft.yaw, period=360)
    np.testing.assert_allclose(aircraft_rows[:, 0], np.interp(t_log, aircraft.t, aircraft.roll), atol=1e-3)
    np.testing.assert_allclose(wrapped(aircraft_rows[:, 2] - np.interp(t_log, aircraft.t, heading)), 0, atol=1e-3)

    meta = FlightMetadata.load(out)
    assert meta.source.format == kind and meta.source.video == str(video) and meta.source.video_sha256
    assert meta.sync.video_offset == {"offset_s": offset, "source": "given"}
    assert set(meta.sync.streams) == {"image", "gimbal", "aircraft"}
    assert meta.sync.streams["gimbal"].match_rate > 0.4 and meta.sync.streams["aircraft"].matched == ds.num_frames
    assert meta.gimbal.angles_source == "recorded" and meta.aircraft["message"]


@pytest.mark.slow
@pytest.mark.shared_data
def test_real_px4_log_with_a_video_records_aircraft_attitude_and_fixed_angles(tmp_path, capsys):
    from flightrl.dataset.load import load_flight
    from flightrl.dataset.validate import validate_dataset

    log = shared_file("real/px4_ulog/sample_log_small.ulg")
    video = lf.write_video(tmp_path / "cam.mp4", None, fps=10, duration_s=3.0, size=(96, 64))
    out = tmp_path / "px4"
    assert main(["ingest", str(log), "--video", str(video), "--video-offset", "21.5", "--out", str(out),
                 "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "fixed angles" in printed and "aircraft attitude (vehicle_attitude)" in printed
    assert "note: no gimbal_device_attitude_status topic" in printed
    assert validate_dataset(out).ok
    flight = load_flight(out)
    assert flight.metadata.gimbal.angles_source == "fixed" and flight.aircraft is not None
    np.testing.assert_allclose(flight.state, np.tile(schema.DEFAULT_FIXED_ANGLES_DEG, (flight.num_frames, 1)))
    # The attitude is vehicle_attitude's quaternion at each frame's log time, read here with pyulog.
    from pyulog import ULog

    att = ULog(str(log), ["vehicle_attitude"]).get_dataset("vehicle_attitude").data
    t = att["timestamp"] * 1e-6
    w, x, y, z = (att[f"q[{i}]"].astype(np.float64) for i in range(4))
    roll = np.degrees(np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)))
    yaw = np.degrees(np.unwrap(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))))
    t_log = flight.timestamp + 21.5
    np.testing.assert_allclose(flight.aircraft[:, 0], np.interp(t_log, t, roll), atol=1e-3)
    np.testing.assert_allclose(wrapped(flight.aircraft[:, 2] - np.interp(t_log, t, yaw)), 0, atol=1e-3)
    assert any("PX4 does not log it by default" in n for n in flight.metadata.source.notes)


@pytest.mark.slow
@pytest.mark.shared_data
def test_karma_mp4_ingests_its_gpmf_without_a_flag(tmp_path):
    from flightrl.dataset.load import load_flight
    from flightrl.dataset.validate import validate_dataset

    out = tmp_path / "karma"
    assert main(["ingest", str(shared_file("real/gopro_karma/karma.mp4")), "--out", str(out), "--no-progress"]) == 0
    assert validate_dataset(out).ok
    flight = load_flight(out, via="lerobot")
    meta = flight.metadata
    assert meta.source.format == "gpmf" and meta.topics["gimbal"] == "CYTS" and meta.topics["aircraft"] == "ATTD"
    assert meta.gimbal.angle_message == "CYTS" and meta.gimbal.angles_source == "recorded"
    # The derived bag's /karma/gimbal_status_raw (CYTS rad as x, y, z) at the same frame times.
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    rows = []
    with AnyReader([shared_file("derived/karma_real_derived.bag")],
                   default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        t0 = None
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            t0 = t if t0 is None else t0
            if conn.topic == "/karma/gimbal_status_raw":
                rows.append((t - t0, msg.vector.y, msg.vector.z))
    bag = np.array(rows)
    import av

    with av.open(str(shared_file("real/gopro_karma/karma.mp4"))) as container:
        stream = container.streams.video[0]
        frame_times = np.array([float(f.pts * stream.time_base) for f in container.decode(stream)])
    shown = frame_times[np.abs(frame_times[None, :] - flight.timestamp[:, None]).argmin(axis=1)]
    np.testing.assert_allclose(flight.state[:, 0], np.interp(shown, bag[:, 0], np.degrees(np.unwrap(bag[:, 2]))),
                               atol=1e-3)
    np.testing.assert_allclose(flight.state[:, 1], np.interp(shown, bag[:, 0], np.degrees(bag[:, 1])), atol=1e-3)
    assert flight.aircraft is not None and flight.aircraft.shape == (flight.num_frames, 3)


def test_a_cut_log_that_no_longer_reaches_the_video_exits_2_after_the_warning(tmp_path, capsys):
    """A battery pulled mid-flight: the log keeps its first half; a video of the second half has nothing."""
    gimbal, aircraft = gimbal_motion(rate=10.0), aircraft_motion(rate=20.0)
    full = lf.write_ulog(tmp_path / "full.ulg", [lf.gimbal_status_topic(gimbal), lf.attitude_topic(aircraft)])
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(full.read_bytes()[:int(full.stat().st_size * 0.55)])
    video = lf.write_video(tmp_path / "v.mp4", None, fps=10, duration_s=0.8, size=(64, 48))
    out = tmp_path / "ds"
    assert main(["ingest", str(cut), "--video", str(video), "--video-offset", str(T_LOG + 3.0), "--out", str(out),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("warning:") and "ends mid-message" in err[0] and "read up to t = " in err[0]
    assert err[-1].startswith("error:") and "do not overlap" in err[-1] and not out.exists()
