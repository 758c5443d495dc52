"""Flight recordings opened as typed record streams: ``open_source(path) -> Source``.

One entry point reads every supported recording and yields the records of
``flightrl.ingest.records`` (see its ``Source`` protocol)::

    with open_source("flight.bag") as src:
        print(src.selection())          # {'image': '/camera/image_raw', 'gimbal': ..., ...}
        for frame in src.images():      # streamed, one at a time
            ...
        angles = src.gimbal()           # [GimbalRecord(t, yaw_deg, pitch_deg, roll_deg), ...]

Which reader, by content first and suffix second:

| input | reader |
|---|---|
| ROS1 ``.bag`` (``#ROSBAG V2.0`` magic) | ``rosbag.RosbagSource`` (rosbags AnyReader) |
| ROS2 bag folder (``metadata.yaml``; sqlite3 or mcap storage) | ``rosbag.RosbagSource`` |
| plain ``.mcap`` file (MCAP magic, no ``metadata.yaml``) | ``mcap_file.McapSource`` |
| video (``.mp4 .mov .mkv .avi ...``) + telemetry CSV / DJI ``.SRT`` | ``video.VideoSource`` |
| GoPro MP4 with a GPMF track (telemetry in the file itself) | ``video.VideoSource`` + ``gpmf`` |
| PX4 ULog (``ULog`` magic; ``.ulg``) + ``--video`` | ``flightlog.LogVideoSource`` + ``ulog`` |
| ArduPilot DataFlash (``A3 95 80`` FMT header; ``.bin``) + ``--video`` | ``LogVideoSource`` + ``dataflash`` |
| MAVLink telemetry log (``.tlog``) + ``--video`` | ``LogVideoSource`` + ``tlog`` |

Topics are found by message type (rules in ``select``); ``TopicOverrides`` (CLI flags or a YAML
profile) name them instead, and an override naming a topic that is not there is an error
listing the topics that are.
"""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from flightrl.errors import ConfigError, SourceError, reason

ROS1_MAGIC = b"#ROSBAG V2.0"
MCAP_MAGIC = b"\x89MCAP"
ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_MAGIC = b"\xa3\x95\x80"
LOG_SUFFIXES = {".ulg": "ulog", ".bin": "dataflash", ".tlog": "tlog"}
VIDEO_SUFFIXES = (".mp4", ".mov", ".mkv", ".avi", ".m4v", ".webm", ".ts", ".mts")
ANGLE_UNITS = ("rad", "deg")


@dataclass
class TopicOverrides:
    """Topic and unit choices that replace auto-detection. ``None`` means: detect.

    A YAML profile holds the same keys (``image_topic`` etc. are accepted too)::

        image: /camera/image_raw/compressed
        gimbal: /dji_osdk_ros/gimbal_angle
        aircraft: /dji_osdk_ros/attitude
        altitude: /mavros/global_position/rel_alt
        angle_units: deg
    """

    image: str | None = None
    gimbal: str | None = None
    detections: str | None = None
    command: str | None = None
    aircraft: str | None = None
    """The aircraft's attitude (Imu, PoseStamped, Odometry, QuaternionStamped) for ``observation.aircraft``."""
    altitude: str | None = None
    """The relative altitude (Float64/Float32 metres, mavros_msgs/Altitude) whose median is the hover height."""
    angle_units: str | None = None
    """'rad' | 'deg' for Vector3Stamped angles and rate commands; None: degrees if any |value| > 2π."""
    telemetry: str | None = None
    """CSV or DJI .SRT beside a video; 'none': the frames alone (no GPMF or telemetry file read)."""
    video: str | None = None
    """The camera's video for a flight log (PX4 .ulg, ArduPilot .bin, MAVLink .tlog)."""
    video_offset: str | None = None
    """Seconds (log time = video time + offset) or 'auto' (estimated from the camera's motion)."""

    def __post_init__(self):
        if self.altitude is not None and _is_number(self.altitude):
            raise ConfigError(f"altitude {self.altitude!r} names a topic, not metres", where="--altitude-topic / profile",
                              fix="name the relative altitude topic (e.g. /mavros/global_position/rel_alt), or pass "
                                  "the hover height with `flightrl ingest --altitude M`")
        if self.angle_units is not None and self.angle_units not in ANGLE_UNITS:
            raise ConfigError(f"unknown angle units {self.angle_units!r}", where="--angle-units",
                              fix=f"choose one of: {', '.join(ANGLE_UNITS)}")
        if self.video_offset is not None:
            from flightrl.ingest.sources.flightlog import parse_video_offset

            if parse_video_offset(self.video_offset) is None:
                raise ConfigError(f"--video-offset {self.video_offset!r} is neither seconds nor auto",
                                  where="--video-offset", fix="pass e.g. --video-offset 12.5, or --video-offset auto")
            self.video_offset = str(self.video_offset)

    @classmethod
    def from_profile(cls, path: str | Path) -> TopicOverrides:
        """Read a YAML profile: a mapping of the field names (or ``<role>_topic``) to values."""
        import yaml

        path = Path(path)
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except FileNotFoundError as err:
            raise ConfigError("profile not found", where=path, fix="check the --profile path") from err
        except yaml.YAMLError as err:
            raise ConfigError(f"profile is not valid YAML: {reason(err)}", where=path,
                              fix="write it as `key: value` lines") from err
        if not isinstance(data, dict):
            raise ConfigError("profile must be a mapping of keys to values", where=path,
                              fix=f"use keys: {', '.join(f.name for f in fields(cls))}")
        allowed = {f.name for f in fields(cls)}
        values = {}
        for key, value in data.items():
            name = str(key).removesuffix("_topic")
            if name not in allowed:
                raise ConfigError(f"unknown profile key {key!r}", where=path,
                                  fix=f"use keys: {', '.join(sorted(allowed))}")
            values[name] = None if value is None else str(value)
        for key in ("telemetry", "video"):  # relative to the profile
            if values.get(key) and values[key] != "none" and not Path(values[key]).is_absolute():
                values[key] = str(path.parent / values[key])
        return cls(**values)

    def merged(self, other: TopicOverrides) -> TopicOverrides:
        """These values, each replaced by ``other``'s where that one is set (flags beat a profile)."""
        return TopicOverrides(**{k: v if getattr(other, k) is None else getattr(other, k)
                                 for k, v in asdict(self).items()})

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> TopicOverrides:
        """From the flags ``add_override_arguments`` declares: the profile first, flags over it."""
        flags = cls(image=getattr(args, "image_topic", None), gimbal=getattr(args, "gimbal_topic", None),
                    detections=getattr(args, "detections_topic", None),
                    command=getattr(args, "command_topic", None), aircraft=getattr(args, "aircraft_topic", None),
                    altitude=getattr(args, "altitude_topic", None),
                    angle_units=getattr(args, "angle_units", None),
                    telemetry=getattr(args, "telemetry", None), video=getattr(args, "video", None),
                    video_offset=getattr(args, "video_offset", None))
        profile = getattr(args, "profile", None)
        return cls.from_profile(profile).merged(flags) if profile else flags


def add_override_arguments(parser: argparse.ArgumentParser) -> None:
    """The topic/telemetry/profile flags shared by ``flightrl inspect`` and ``flightrl ingest``."""
    parser.add_argument("--image-topic", metavar="T", help="camera topic; unset: detected by type")
    parser.add_argument("--gimbal-topic", metavar="T", help="gimbal angle topic (JointState, Vector3Stamped, "
                                                           "QuaternionStamped)")
    parser.add_argument("--detections-topic", metavar="T", help="vision_msgs/Detection2DArray topic")
    parser.add_argument("--command-topic", metavar="T", help="gimbal rate command topic")
    parser.add_argument("--aircraft-topic", metavar="T", help="aircraft attitude topic for observation.aircraft "
                        "(Imu, PoseStamped, Odometry, QuaternionStamped); unset: detected by type and name")
    parser.add_argument("--altitude-topic", metavar="T", help="relative altitude topic (std_msgs/Float64 or "
                        "Float32 metres, mavros_msgs/Altitude) whose median over the frames is the hover height; "
                        "unset: detected by type and name (rel_alt, altitude, height); --altitude beats it")
    parser.add_argument("--telemetry", metavar="FILE", help="telemetry CSV or DJI .SRT for a video source; 'none': "
                        "the frames alone (a GoPro MP4's own GPMF telemetry is read without this flag)")
    parser.add_argument("--video", metavar="VIDEO", help="the camera's video, for a flight log SOURCE (PX4 .ulg, "
                                                         "ArduPilot .bin, MAVLink .tlog)")
    parser.add_argument("--video-offset", metavar="SECONDS|auto",
                        help="log time of the video's first frame (log time = video time + offset), or auto: "
                             "estimated by matching the camera's motion in the video and in the log")
    parser.add_argument("--angle-units", choices=ANGLE_UNITS, help="units of Vector3Stamped angles and "
                        "rate commands; unset: degrees if any |value| > 2π, else radians")
    parser.add_argument("--profile", metavar="FILE.yaml", help="YAML with the same keys (image, gimbal, "
                        "detections, command, aircraft, altitude, angle_units, telemetry)")


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _magic(path: Path) -> bytes:
    with path.open("rb") as f:
        return f.read(16)


def _log_source(kind: str, path: Path, overrides: TopicOverrides):
    from flightrl.ingest.sources.flightlog import LogVideoSource

    if kind == "ulog":
        from flightrl.ingest.sources.ulog import read_ulog as reader
    elif kind == "dataflash":
        from flightrl.ingest.sources.dataflash import read_dataflash as reader
    else:
        from flightrl.ingest.sources.tlog import read_tlog as reader
    if overrides.video and not Path(overrides.video).exists():
        raise SourceError("video not found", where=overrides.video, fix="check the --video path")
    return LogVideoSource(path, overrides, reader)


def open_source(path: str | Path, overrides: TopicOverrides | None = None):
    """The right reader for ``path`` (see the table in this module's docstring), not yet entered.

    Use it as a context manager. Raises ``SourceError`` for a missing path or a file no reader
    recognises; a damaged file of a known kind raises when entered.
    """
    overrides = overrides or TopicOverrides()
    path = Path(path)
    if not path.exists():
        raise SourceError("recording not found", where=path, fix="check the path")
    if path.is_file() and (path.name == "metadata.yaml" or path.suffix == ".db3"):
        path = path.parent  # a file inside a ROS2 bag folder: the folder is the bag
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            from flightrl.ingest.sources.rosbag import RosbagSource

            return RosbagSource(path, overrides)
        inside = sorted(p.name for p in path.glob("*.mcap"))
        raise SourceError("folder is not a ROS2 bag (no metadata.yaml)", where=path,
                          fix=f"pass the .mcap file itself ({', '.join(inside)})" if inside else
                          "pass a ROS1 .bag, a ROS2 bag folder, an .mcap file or a video file")
    magic = _magic(path)
    suffix = path.suffix.lower()
    if magic.startswith(ROS1_MAGIC):
        if suffix != ".bag":  # rosbags tells ROS1 from ROS2 by the suffix
            raise SourceError("a ROS1 bag must be named *.bag", where=path,
                              fix=f"rename it to {path.name.split('.')[0]}.bag")
        from flightrl.ingest.sources.rosbag import RosbagSource

        return RosbagSource(path, overrides)
    if magic.startswith(MCAP_MAGIC):
        from flightrl.ingest.sources.mcap_file import McapSource

        return McapSource(path, overrides)
    kind = "ulog" if magic.startswith(ULOG_MAGIC) else "dataflash" if magic.startswith(DATAFLASH_MAGIC) else \
        LOG_SUFFIXES.get(suffix)
    if kind is not None:
        return _log_source(kind, path, overrides)
    if overrides.video:
        raise SourceError("--video pairs a flight log with its video; this is not a flight log", where=path,
                          fix="pass a PX4 .ulg, an ArduPilot .bin or a MAVLink .tlog as SOURCE")
    if suffix in VIDEO_SUFFIXES:
        from flightrl.ingest.sources.video import VideoSource

        return VideoSource(path, overrides)
    if suffix == ".bag":
        raise SourceError("not a ROS1 bag (no #ROSBAG V2.0 header)", where=path,
                          fix="the file is damaged or misnamed; ROS1 bags start with '#ROSBAG V2.0'")
    if suffix == ".mcap":
        raise SourceError("not an MCAP file (no MCAP magic bytes)", where=path,
                          fix="the file is damaged or misnamed; re-copy it")
    if suffix in (".csv", ".srt"):
        raise SourceError("telemetry is not a recording on its own", where=path,
                          fix="pass the video file and this file with --telemetry")
    raise SourceError(f"unknown recording type {suffix or '(no suffix)'!r}", where=path,
                      fix="pass a ROS1 .bag, a ROS2 bag folder, an .mcap file, a flight log (.ulg, .bin, .tlog) "
                          f"with --video, or a video file ({', '.join(VIDEO_SUFFIXES)})")


__all__ = ["TopicOverrides", "add_override_arguments", "open_source"]
