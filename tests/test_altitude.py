"""The flight's hover altitude from its recording's telemetry (``flightrl.ingest.altitude``).

ROS1, ROS2 and MCAP recordings are written by ``tests.bagfactory`` with a relative altitude topic
(MAVROS's ``/mavros/global_position/rel_alt`` Float64, or a ``mavros_msgs/Altitude``); videos with a
telemetry CSV's ``altitude_m`` column or a DJI SRT's height; a PX4 ULog with ``vehicle_local_position``.
The samples come at twice the frame rate, the even ones at the frames' own times and the odd ones no
hover height (0 on the pad, a negative, a NaN gap): the expected altitude is the median of the even ones.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flightrl.cli import main
from flightrl.dataset.metadata import FlightMetadata
from flightrl.errors import ConfigError, SourceError
from flightrl.ingest.altitude import DEFAULT_ALTITUDE_M, flight_altitude
from flightrl.ingest.pipeline import ingest
from flightrl.ingest.records import AltitudeRecord
from flightrl.ingest.sources import TopicOverrides
from flightrl.ingest.sources.select import Channel, choose_topics
from tests import logfactory as lf
from tests.bagfactory import WRITERS, make_flight, with_altitude

REL_ALT = "/mavros/global_position/rel_alt"
N = 8
AT_FRAMES = [12.0, 12.4, 11.8, 12.2, 12.3, 12.1, 11.7, 11.9]
HEIGHTS = [v for h, bad in zip(AT_FRAMES, [0.0, -1.0, float("nan"), 0.0] * 2, strict=True) for v in (h, bad)]
"""At 20 Hz: a frame's height, then one that is none."""
MEDIAN = float(np.median(AT_FRAMES))


FLOAT64 = "std_msgs/msg/Float64"
REL_ALT_TOPIC = {REL_ALT: (HEIGHTS, FLOAT64)}


def written(tmp_path: Path, fmt: str, altitudes: dict[str, tuple[list, str]] | None = None) -> Path:
    """A recording of ``N`` frames with the altitude topics ``altitudes`` (topic → (values, message type))."""
    flight = make_flight(N, detections=False, commands=False)
    for topic, (values, msgtype) in (altitudes or {}).items():
        with_altitude(flight, values, topic=topic, msgtype=msgtype, fps=20.0)
    path = tmp_path / {"ros1": "flight.bag", "mcap": "flight.mcap"}.get(fmt, "flight_bag")
    return WRITERS[fmt](path, flight).path


def ingest_cli(*args) -> int:
    return main(["ingest", *map(str, args), "--no-progress"])


# --- the altitude of a flight's samples ---------------------------------------------------------


def samples(values, t0: float = 0.0) -> list[AltitudeRecord]:
    return [AltitudeRecord(t=t0 + i / 20, altitude_m=v) for i, v in enumerate(values)]


FRAMES = np.arange(N) / 10


def test_the_median_over_the_frames_ignores_the_ground_and_gaps():
    got = flight_altitude(None, samples(HEIGHTS), REL_ALT, FRAMES)
    assert got.altitude_m == pytest.approx(MEDIAN) and got.source == f"telemetry:{REL_ALT}" and got.warning is None
    assert f"altitude {MEDIAN:.2f} m: the median of {REL_ALT} over {N} frames" in got.note


def test_the_flag_beats_the_telemetry_and_the_default_is_said():
    flag = flight_altitude(7.5, samples(HEIGHTS), REL_ALT, FRAMES)
    assert (flag.altitude_m, flag.source) == (7.5, "flag") and f"{MEDIAN:.2f} m from {REL_ALT}" in flag.note
    none = flight_altitude(None, [], None, FRAMES)
    assert (none.altitude_m, none.source) == (DEFAULT_ALTITUDE_M, "default") and "no altitude telemetry" in none.note
    ground = flight_altitude(None, samples([0.0, -1.0, float("inf")]), REL_ALT, FRAMES)
    assert ground.source == "default" and "holds no height above 0 m" in ground.note


def test_a_climbing_flight_is_warned_about():
    got = flight_altitude(None, samples(np.linspace(5.0, 20.0, 2 * N)), REL_ALT, FRAMES)  # 5, 7, ... 19 m at frames
    assert got.altitude_m == pytest.approx(12.0) and "varies a lot" in got.warning


def test_samples_on_another_clock_give_their_median_with_a_warning():
    got = flight_altitude(None, samples([9.0, 10.0, 11.0], t0=500.0), REL_ALT, FRAMES)
    assert got.altitude_m == 10.0 and "reach none of the camera frames" in got.warning


# --- which topic ---------------------------------------------------------------------------------


CAMERA = Channel("/camera/image_raw", "sensor_msgs/msg/Image", 100, 10.0)


def choose(*channels: Channel, **overrides):
    return choose_topics([CAMERA, *channels], overrides, "test.bag")


def test_relative_names_win_and_gimbal_camera_sea_level_and_neutral_names_are_never_picked():
    rel = Channel(REL_ALT, "std_msgs/msg/Float64", 50, 5.0)
    mavros = Channel("/mavros/altitude", "mavros_msgs/msg/Altitude", 90, 9.0)
    others = [Channel("/gimbal/height", "std_msgs/msg/Float64", 99, 10.0),
              Channel("/camera/altitude", "std_msgs/msg/Float32", 99, 10.0),
              Channel("/gps/altitude_amsl", "std_msgs/msg/Float64", 99, 10.0),
              Channel("/battery/voltage", "std_msgs/msg/Float64", 99, 10.0)]
    choice = choose(rel, mavros, *others)
    assert choice.selection["altitude"] == REL_ALT and "relative altitude" in choice.why[REL_ALT]
    assert choose(mavros, *others).selection["altitude"] == "/mavros/altitude"
    assert choose(*others).selection["altitude"] is None
    why = choose(*others).why
    assert "gimbal or camera" in why["/gimbal/height"] and "gimbal or camera" in why["/camera/altitude"]
    assert "sea level" in why["/gps/altitude_amsl"] and "nothing of altitude" in why["/battery/voltage"]
    assert choose(*others, altitude="/battery/voltage").selection["altitude"] == "/battery/voltage"


def test_a_number_for_the_altitude_topic_is_a_config_error():
    with pytest.raises(ConfigError) as err:
        TopicOverrides(altitude="12")
    assert "--altitude M" in err.value.fix


# --- ingest end to end -------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["ros1", "ros2_sqlite3", "mcap"])
def test_a_rel_alt_topic_is_the_flights_altitude(tmp_path, fmt, capsys):
    path = written(tmp_path, fmt, REL_ALT_TOPIC)
    assert ingest_cli(path, "--out", tmp_path / "ds") == 0
    meta = FlightMetadata.load(tmp_path / "ds")
    assert meta.altitude_m == pytest.approx(MEDIAN) and meta.altitude_source == f"telemetry:{REL_ALT}"
    assert meta.topics["altitude"] == REL_ALT and meta.flights[0].altitude_source == f"telemetry:{REL_ALT}"
    assert f"note: altitude {MEDIAN:.2f} m: the median of {REL_ALT} over {N} frames" in capsys.readouterr().out


def test_the_flag_beats_the_topic(tmp_path):
    path = written(tmp_path, "ros1", REL_ALT_TOPIC)
    assert ingest_cli(path, "--out", tmp_path / "ds", "--altitude", 7.5) == 0
    meta = FlightMetadata.load(tmp_path / "ds")
    assert (meta.altitude_m, meta.altitude_source) == (7.5, "flag") and "altitude" not in meta.topics


@pytest.mark.slow
def test_the_altitude_topic_flag_and_profile_pick_among_two(tmp_path):
    other = [30.0] * 2 * N
    path = written(tmp_path, "ros2_mcap", {**REL_ALT_TOPIC, "/drone/height": (other, "mavros_msgs/msg/Altitude")})
    meta = ingest(path, tmp_path / "auto", progress=False).metadata
    assert meta.altitude_source == f"telemetry:{REL_ALT}"
    meta = ingest(path, tmp_path / "flag", topics=TopicOverrides(altitude="/drone/height"), progress=False).metadata
    assert (meta.altitude_m, meta.altitude_source) == (30.0, "telemetry:/drone/height")
    profile = tmp_path / "p.yaml"
    profile.write_text("altitude_topic: /drone/height\n")
    assert ingest_cli(path, "--out", tmp_path / "profile", "--profile", profile) == 0
    assert FlightMetadata.load(tmp_path / "profile").altitude_m == 30.0


def test_an_override_naming_a_missing_topic_is_a_one_line_error(tmp_path, capsys):
    path = written(tmp_path, "ros1", REL_ALT_TOPIC)
    assert ingest_cli(path, "--out", tmp_path / "ds", "--altitude-topic", "/nope") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--altitude-topic '/nope'" in err and REL_ALT in err
    assert not (tmp_path / "ds").exists()


def test_no_telemetry_records_the_default(tmp_path):
    path = written(tmp_path, "ros1")
    meta = ingest(path, tmp_path / "ds", progress=False).metadata
    assert (meta.altitude_m, meta.altitude_source) == (DEFAULT_ALTITUDE_M, "default")
    assert any("the default (no altitude telemetry" in n for n in meta.source.notes)


def test_inspect_names_the_altitude_topic_and_why(tmp_path, capsys):
    path = written(tmp_path, "ros1", REL_ALT_TOPIC)
    assert main(["inspect", str(path)]) == 0
    table = capsys.readouterr().out
    assert f"  altitude: {REL_ALT}" in table and f"altitude: the median of {REL_ALT} over the frames" in table
    assert main(["inspect", str(path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    row = next(t for t in report["topics"] if t["name"] == REL_ALT)
    assert row["role"] == "altitude" and "relative altitude" in row["why"]


# --- videos and flight logs ----------------------------------------------------------------------


def video(tmp_path: Path) -> Path:
    return lf.write_video(tmp_path / "clip.mp4", None, fps=10, duration_s=N / 10, size=(64, 48))


@pytest.mark.parametrize("column", ["altitude_m", "rel_alt_m", "height_m"])
def test_a_csv_altitude_column(tmp_path, column):
    clip = video(tmp_path)
    rows = "".join(f"{i / 20:.2f},1.0,-45.0,{'' if h != h else h}\n" for i, h in enumerate(HEIGHTS))
    clip.with_suffix(".csv").write_text(f"time_s,gimbal_yaw_deg,gimbal_pitch_deg,{column}\n{rows}")
    meta = ingest(clip, tmp_path / "ds", progress=False).metadata
    assert meta.altitude_m == pytest.approx(MEDIAN) and meta.altitude_source == f"telemetry:{column}"
    assert meta.gimbal.angles_source == "recorded"


def test_a_dji_srt_height(tmp_path):
    clip = video(tmp_path)
    entries = [f"{i + 1}\n00:00:00,{100 * i:03d} --> 00:00:00,{100 * i + 99:03d}\n"
               f"[rel_alt: {20.0 + 0.1 * i:.1f} abs_alt: 130.0] [gb_yaw : 1.0 gb_pitch : -45.0 gb_roll : 0.0]\n"
               for i in range(N)]
    clip.with_suffix(".SRT").write_text("\n".join(entries))
    meta = ingest(clip, tmp_path / "ds", progress=False).metadata
    assert meta.altitude_m == pytest.approx(20.35) and meta.altitude_source == "telemetry:H/rel_alt"


def test_a_ulog_local_position(tmp_path):
    t = 5.0 + 0.05 * np.arange(40)
    z = -np.full(len(t), 14.0)
    z[:3] = 0.0  # still on the ground: no hover height
    position = lf.Topic("vehicle_local_position", [("uint64_t", "timestamp"), ("float", "z"), ("bool", "z_valid")],
                        {"timestamp": np.round(t * 1e6).astype(np.uint64), "z": z.astype(np.float32),
                         "z_valid": np.ones(len(t), np.uint8)})
    log = lf.write_ulog(tmp_path / "flight.ulg", [position])
    meta = ingest(log, tmp_path / "ds", topics=TopicOverrides(video=str(video(tmp_path)), video_offset="5.0"),
                  progress=False).metadata
    assert (meta.altitude_m, meta.altitude_source) == (14.0, "telemetry:vehicle_local_position")


def test_the_altitude_topic_flag_does_not_apply_to_a_video(tmp_path):
    with pytest.raises(SourceError) as err:
        ingest(video(tmp_path), tmp_path / "ds", topics=TopicOverrides(altitude=REL_ALT), progress=False)
    assert "--altitude-topic does not apply to a video file" in err.value.message
