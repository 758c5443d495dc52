"""Flight metadata: what lerobot's own files do not say about a flight (``meta/flightrl.json``).

Written by ingest, read by validate, the replay environment and the viewer. Plain dataclasses,
serialised as JSON; unknown keys are an error, so a file of another schema is caught early.

The file (``schema_version`` ``flightrl/2``) holds one ``FlightRecord`` per flight, keyed by its
``flight_id`` (the per-frame feature ``schema.FLIGHT_ID``), and the dataset's episodes, each naming
its flight. ``FlightMetadata`` is what every reader gets: for one flight that flight's record, for
many the dataset-level view (`combine`): their common camera, fps, altitude and gimbal (ingest refuses
flights that differ), pooled detection statistics (`pool_detection_stats`), and ``flights`` with every
record. A ``flightrl/1`` file (one flight, before issue 15) is upgraded on load (`upgrade_v1`).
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
    flight_id: int | None = None
    """The flight the episode came from (its ``FlightRecord.flight_id``, the ``flight_id`` of its frames)."""


def flight_id_of(sha256: str) -> int:
    """A flight's stable id: the first 48 bits of its source's sha256 (exact in float64 stats)."""
    return int(sha256[:12], 16)


@dataclass
class FlightFields:
    """What describes one flight: a FlightRecord's fields (besides its id), and FlightMetadata's view of them."""

    source: SourceInfo
    topics: dict[str, str | None]
    """Stream role (image, gimbal, detections, command) to the topic or column used."""
    sync: SyncInfo
    camera: CameraInfo
    gimbal: GimbalInfo
    detector: DetectorInfo
    altitude_m: float = 10.0
    """Hover height above the target's ground plane (flag, telemetry or default)."""
    altitude_source: str = "default"
    """Where ``altitude_m`` came from: ``flag`` (--altitude), ``telemetry:<topic or column>`` (the median of the
    recording's relative altitude over the frames) or ``default``. Files written before it existed load with
    ``default``: their altitude was the flag or the default, which they did not say."""
    aircraft: dict[str, Any] | None = None
    """Where ``observation.aircraft`` came from (``message``, ``units``), when the dataset has it."""


PER_FLIGHT = tuple(f.name for f in dataclasses.fields(FlightFields))
"""The fields of FlightMetadata that describe one flight (a FlightRecord's, besides its id)."""


@dataclass
class FlightRecord(FlightFields):
    """One flight of a dataset: what FlightMetadata says of a one-flight dataset, under the flight's id."""

    flight_id: int = field(kw_only=True)


@dataclass
class FlightMetadata(FlightFields):
    """The dataset's flight metadata as readers take it (see the module docstring)."""

    episodes: list[EpisodeInfo] = field(default_factory=list)
    schema_version: str = schema.SCHEMA_VERSION
    flightrl_version: str = "0.1.0"
    flights: list[FlightRecord] = field(default_factory=list)
    """Every flight's record (as read from the file); empty for one made in code: `records` derives it."""

    def records(self) -> list[FlightRecord]:
        """One record per flight: ``flights``, or for a one-flight FlightMetadata made in code its own fields."""
        if self.flights:
            return list(self.flights)
        return [FlightRecord(flight_id=flight_id_of(self.source.sha256), **{k: getattr(self, k) for k in PER_FLIGHT})]

    def to_dict(self) -> dict[str, Any]:
        """The ``flightrl/2`` file: the flights' records and the episodes, each naming its flight."""
        records = self.records()
        episodes = []
        for e in self.episodes:
            if e.flight_id is None and len(records) != 1:
                raise ValueError(f"episode {e.index} names no flight, and the dataset has {len(records)}")
            episodes.append({**asdict(e), "flight_id": records[0].flight_id if e.flight_id is None else e.flight_id})
        return {"schema_version": schema.SCHEMA_VERSION, "flightrl_version": self.flightrl_version,
                "flights": [asdict(r) for r in records], "episodes": episodes}

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, where: str | Path = "flight metadata") -> FlightMetadata:
        """Read a ``flightrl/2`` file, or a ``flightrl/1`` one (upgraded: `upgrade_v1`), as its view (`combine`)."""
        fix = "re-ingest the recording with this version of flightrl"
        version = data.get("schema_version") if isinstance(data, dict) else None
        if version not in (schema.SCHEMA_VERSION, schema.SCHEMA_V1):
            raise DatasetError(f"schema {version!r}, expected {schema.SCHEMA_VERSION!r} (or {schema.SCHEMA_V1!r})",
                               where=where, fix=fix)
        try:
            data = upgrade_v1(data) if version == schema.SCHEMA_V1 else data
            unknown = sorted(set(data) - {"schema_version", "flightrl_version", "flights", "episodes"})
            if unknown:
                raise TypeError(f"unexpected keys {unknown}")
            records = [_build(FlightRecord, r) for r in data["flights"]]
            episodes = [_build(EpisodeInfo, e) for e in data["episodes"]]
            if not records:
                raise TypeError("no flight records")
            return combine(records, episodes, flightrl_version=data.get("flightrl_version", "0.1.0"))
        except (TypeError, KeyError, ValueError, AttributeError) as err:
            raise DatasetError(f"malformed flight metadata: {err}", where=where, fix=fix) from err

    def save(self, dataset_root: Path) -> Path:
        from flightrl.fileio import write_text_atomic

        path = Path(dataset_root) / schema.METADATA_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(path, json.dumps(self.to_dict(), indent=2) + "\n")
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


def upgrade_v1(data: dict[str, Any]) -> dict[str, Any]:
    """A ``flightrl/1`` file (one flight: the whole file its record, episodes without flight ids) as
    ``flightrl/2``: one record, keyed by the id of its source's sha256, that every episode belongs to."""
    record = {k: v for k, v in data.items() if k not in ("episodes", "schema_version", "flightrl_version")}
    record["flight_id"] = flight_id_of(record["source"]["sha256"])
    episodes = [{**e, "flight_id": record["flight_id"]} for e in data.get("episodes", [])]
    return {"schema_version": schema.SCHEMA_VERSION, "flightrl_version": data.get("flightrl_version", "0.1.0"),
            "flights": [record], "episodes": episodes}


def combine(records: list[FlightRecord], episodes: list[EpisodeInfo], *,
            flightrl_version: str = "0.1.0") -> FlightMetadata:
    """The dataset-level FlightMetadata of its flights: one flight's own record, or for many their common
    camera size, fps and gimbal limits (the first flight's: ingest refuses flights that differ), their
    altitude and field of view averaged over frames (flights may differ in these: the replay env flies
    each episode at its own flight's, `flightrl.env.sim.FlightTable`), a field the flights disagree on as
    ``"mixed"`` (gimbal sources, detector names joined), and the detection statistics pooled over all
    frames."""
    first = records[0]
    if len(records) == 1:
        return FlightMetadata(**{k: getattr(first, k) for k in PER_FLIGHT}, episodes=list(episodes),
                              flightrl_version=flightrl_version, flights=list(records))
    import hashlib

    def common(values, mixed="mixed"):
        return values[0] if all(v == values[0] for v in values) else mixed

    shas = sorted(r.source.sha256 for r in records)
    source = SourceInfo(path=f"{len(records)} flights", sha256=hashlib.sha256("\n".join(shas).encode()).hexdigest(),
                        format=",".join(sorted({r.source.format for r in records})))
    roles = sorted({role for r in records for role in r.topics})
    topics = {role: common([r.topics.get(role) for r in records], "(per flight)") for role in roles}
    gimbal = dataclasses.replace(first.gimbal, **{name: common([getattr(r.gimbal, name) for r in records])
                                                  for name in ("angles_source", "action_source", "angle_message",
                                                               "angle_units")},
                                 fixed_angles_deg=common([r.gimbal.fixed_angles_deg for r in records], None))
    names = sorted({r.detector.name for r in records})
    detector = DetectorInfo(name=",".join(names), settings=common([r.detector.settings for r in records], {}),
                            target_class=common([r.detector.target_class for r in records], None),
                            stats=pool_detection_stats([r.detector.stats for r in records]))
    sync = SyncInfo(fps=first.sync.fps, tolerance_s=max(r.sync.tolerance_s for r in records),
                    gap_s=max(r.sync.gap_s for r in records))
    camera = dataclasses.replace(first.camera, hfov_deg=_frame_mean([r.camera.hfov_deg for r in records], records),
                                 hfov_source=common([r.camera.hfov_source for r in records]))
    return FlightMetadata(source=source, topics=topics, sync=sync, camera=camera, gimbal=gimbal, detector=detector,
                          episodes=list(episodes), altitude_m=_frame_mean([r.altitude_m for r in records], records),
                          altitude_source=common([r.altitude_source for r in records]),
                          aircraft=first.aircraft, flightrl_version=flightrl_version, flights=list(records))


def _frame_mean(values: list[float], records: list[FlightRecord]) -> float:
    """The flights' values averaged over their frames (exactly the value when they all agree)."""
    if all(v == values[0] for v in values):
        return values[0]
    frames = [max(r.detector.stats.frames, 1) for r in records]
    return float(sum(v * n for v, n in zip(values, frames, strict=True)) / sum(frames))


def pool_detection_stats(stats: list[DetectionStats]) -> DetectionStats:
    """The detection statistics of several flights as one: counts summed, rates over all frames, means and
    stds over all visible frames (each flight weighted by its visible frames), the jitter as their rms, the
    mean miss run over all runs of misses."""
    import numpy as np

    frames = sum(s.frames for s in stats)
    visible = np.array([s.visible_frames for s in stats], float)
    if frames == 0:
        return DetectionStats()
    weight = visible / visible.sum() if visible.sum() > 0 else np.zeros(len(stats))

    def mean_std(mean_name: str, std_name: str) -> tuple[float, float]:
        means = np.array([getattr(s, mean_name) for s in stats])
        stds = np.array([getattr(s, std_name) for s in stats])
        mean = float(weight @ means)
        return mean, float(np.sqrt(max(weight @ (stds**2 + means**2) - mean**2, 0.0)))

    misses = np.array([s.frames - s.visible_frames for s in stats], float)
    runs = np.array([m / s.mean_miss_run if s.mean_miss_run > 0 else 0.0 for m, s in zip(misses, stats, strict=True)])
    (w_mean, w_std), (h_mean, h_std), (c_mean, c_std) = (mean_std("box_width_mean", "box_width_std"),
                                                         mean_std("box_height_mean", "box_height_std"),
                                                         mean_std("confidence_mean", "confidence_std"))
    return DetectionStats(
        frames=int(frames), visible_frames=int(visible.sum()), miss_rate=float(1.0 - visible.sum() / frames),
        center_jitter=float(np.sqrt(weight @ np.array([s.center_jitter**2 for s in stats]))),
        box_width_mean=w_mean, box_width_std=w_std, box_height_mean=h_mean, box_height_std=h_std,
        confidence_mean=c_mean, confidence_std=c_std,
        mean_miss_run=float(misses.sum() / runs.sum()) if runs.sum() > 0 else 0.0)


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
    if hint.startswith("list[FlightRecord]"):
        return [_build(FlightRecord, v) for v in value]
    if hint.startswith("tuple") and value is not None:
        return tuple(value)
    return value
