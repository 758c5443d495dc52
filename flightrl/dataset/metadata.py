"""Flight metadata: what lerobot's own files do not say about a flight (``meta/flightrl.json``).

Written by ingest, read by validate, the replay environment and the viewer. Plain dataclasses,
serialised as JSON; unknown keys are an error, so a file of another schema is caught early.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from flightrl.dataset import schema
from flightrl.errors import DatasetError


@dataclass
class SourceInfo:
    path: str
    """The recording ingested (as given on the command line)."""
    sha256: str
    format: str
    """rosbag1 | rosbag2 | mcap | video | gpmf (a GoPro MP4's own telemetry) | ulog | dataflash | tlog."""
    telemetry: str | None = None
    """The telemetry CSV or DJI .SRT read beside a video, if any."""
    telemetry_sha256: str | None = None
    video: str | None = None
    """The camera's video paired with a flight log (``--video``)."""
    video_sha256: str | None = None
    warnings: list[str] = field(default_factory=list)
    """What the source warned about (a log cut short, junk skipped, a partial overlap...)."""
    notes: list[str] = field(default_factory=list)
    """What the source said about its choices (no gimbal topic, setpoints used, yaw frame...)."""


@dataclass
class StreamSync:
    """How one stream lined up with the dataset clock (SPEC §7: measured offsets)."""

    messages: int = 0
    matched: int = 0
    match_rate: float = 0.0
    dt_median_s: float = 0.0
    dt_p95_s: float = 0.0
    dt_max_s: float = 0.0
    stale: int = 0
    """Ticks whose nearest message was older than the tolerance (value held or interpolated across a gap)."""
    missing: int = 0
    """Ticks with no message within the tolerance at all."""


@dataclass
class SyncInfo:
    fps: float
    tolerance_s: float
    gap_s: float
    """A camera gap longer than this starts a new episode."""
    streams: dict[str, StreamSync] = field(default_factory=dict)
    """Keyed by stream role: image, gimbal, detections, command, aircraft."""
    video_offset: dict[str, Any] | None = None
    """A flight log with a video: ``offset_s`` (log time = video time + offset) and ``source``
    (given | estimated); an estimate adds its ``correlation``, ``search_range_s`` and more."""


@dataclass
class CameraInfo:
    width: int
    height: int
    hfov_deg: float = schema.DEFAULT_HFOV_DEG
    hfov_source: str = "default"
    """default | flag | profile: where the field of view came from."""


@dataclass
class GimbalInfo:
    pitch_min_deg: float = schema.PITCH_LIMITS_DEG[0]
    pitch_max_deg: float = schema.PITCH_LIMITS_DEG[1]
    max_rate_dps: float = 120.0
    angles_source: str = "recorded"
    """recorded | commanded (a log's setpoints, no measured angles) | fixed: fixed when the
    recording held no gimbal angles (SPEC §8)."""
    fixed_angles_deg: tuple[float, float] | None = None
    """(yaw, pitch) used for every frame when angles_source is fixed."""
    angle_message: str | None = None
    """JointState | Vector3Stamped | QuaternionStamped | csv | srt."""
    angle_units: str = "deg"
    """Units found in the source: rad | deg (the dataset always holds degrees)."""
    action_source: str = "derived"
    """commanded (a command topic) | derived (finite differences of the angles)."""


@dataclass
class DetectionStats:
    """Detector behaviour, for the replay environment's noise and miss model."""

    frames: int = 0
    visible_frames: int = 0
    miss_rate: float = 0.0
    """Share of frames without a box for the tracked target."""
    center_jitter: float = 0.0
    """Std of the frame-to-frame change of the box centre (normalised units) beyond smooth motion."""
    box_width_mean: float = 0.0
    box_width_std: float = 0.0
    box_height_mean: float = 0.0
    box_height_std: float = 0.0
    confidence_mean: float = 0.0
    confidence_std: float = 0.0
    mean_miss_run: float = 0.0
    """Mean length (frames) of a run of misses."""


@dataclass
class DetectorInfo:
    name: str = "none"
    """log | pad | yolo | none."""
    settings: dict[str, Any] = field(default_factory=dict)
    """The detector's own settings (thresholds, model file...); yolo run with ``--int8`` adds
    ``precision: "int8"``, ``int8_model`` (the cached copy) and ``int8_cache`` (created | reused)."""
    target_class: str | None = None
    stats: DetectionStats = field(default_factory=DetectionStats)


@dataclass
class EpisodeInfo:
    index: int
    frames: int
    start_time_s: float
    """Source clock (seconds since the recording started) of the episode's first frame."""


@dataclass
class FlightMetadata:
    source: SourceInfo
    topics: dict[str, str | None]
    """Stream role (image, gimbal, detections, command) to the topic or column used."""
    sync: SyncInfo
    camera: CameraInfo
    gimbal: GimbalInfo
    detector: DetectorInfo
    episodes: list[EpisodeInfo] = field(default_factory=list)
    altitude_m: float = 10.0
    """Hover height above the target's ground plane (flag, telemetry or default)."""
    aircraft: dict[str, Any] | None = None
    """Where ``observation.aircraft`` came from (``message``, ``units``), when the dataset has it."""
    schema_version: str = schema.SCHEMA_VERSION
    flightrl_version: str = "0.1.0"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, where: str | Path = "flight metadata") -> FlightMetadata:
        if data.get("schema_version") != schema.SCHEMA_VERSION:
            raise DatasetError(
                f"schema {data.get('schema_version')!r}, expected {schema.SCHEMA_VERSION!r}",
                where=where,
                fix="re-ingest the recording with this version of flightrl",
            )
        try:
            return _build(cls, data)
        except (TypeError, KeyError) as err:
            raise DatasetError(f"malformed flight metadata: {err}", where=where,
                               fix="re-ingest the recording with this version of flightrl") from err

    def save(self, dataset_root: Path) -> Path:
        path = Path(dataset_root) / schema.METADATA_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    @classmethod
    def load(cls, dataset_root: Path) -> FlightMetadata:
        path = Path(dataset_root) / schema.METADATA_FILE
        if not path.is_file():
            raise DatasetError("no flight metadata", where=path,
                               fix="this is not a flightrl dataset; create one with `flightrl ingest`")
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise DatasetError(f"not valid JSON ({err})", where=path, fix="re-ingest the recording") from err
        return cls.from_dict(data, where=path)


def _build(cls, data):
    """Rebuild nested dataclasses from plain dicts; unknown keys raise TypeError."""
    if not dataclasses.is_dataclass(cls):
        return data
    hints = {f.name: f.type for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        if key not in hints:
            raise TypeError(f"unexpected key {key!r} in {cls.__name__}")
        kwargs[key] = _coerce(hints[key], value)
    return cls(**kwargs)


_NESTED = {"SourceInfo": SourceInfo, "SyncInfo": SyncInfo, "CameraInfo": CameraInfo, "GimbalInfo": GimbalInfo,
           "DetectorInfo": DetectorInfo, "DetectionStats": DetectionStats, "StreamSync": StreamSync}


def _coerce(hint, value):
    hint = str(hint)
    if hint in _NESTED and isinstance(value, dict):
        return _build(_NESTED[hint], value)
    if hint.startswith("dict[str, StreamSync]"):
        return {k: _build(StreamSync, v) for k, v in value.items()}
    if hint.startswith("list[EpisodeInfo]"):
        return [_build(EpisodeInfo, v) for v in value]
    if hint.startswith("tuple") and value is not None:
        return tuple(value)
    return value
