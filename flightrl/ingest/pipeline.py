"""``ingest()``: a flight recording into a flightrl LeRobot dataset, start to finish.

    source ──(pass 1: timestamps, angles, commands, logged boxes)──▶ sync ──▶ dataset clock
    source ──(pass 2: pixels, frame by frame)──▶ detector ──▶ tracker ──▶ DatasetWriter ──▶ commit

The camera stream is read twice and never held in memory: the first pass takes only the frame
timestamps, the second decodes each frame the dataset keeps, runs the detector on it when one
is asked for, and hands it straight to lerobot's streaming video encoder. Everything is written
into a hidden folder beside ``out`` (``DatasetWriter``) and moved into place by the last step,
so a failure anywhere leaves ``out`` as it was.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightrl.dataset import schema
from flightrl.dataset.metadata import (
    CameraInfo,
    DetectionStats,
    DetectorInfo,
    EpisodeInfo,
    FlightMetadata,
    GimbalInfo,
    SourceInfo,
    flight_id_of,
)
from flightrl.errors import ConfigError, DatasetError, SourceError, reason
from flightrl.fileio import OutLock, check_out_path
from flightrl.ingest.altitude import FlightAltitude, flight_altitude
from flightrl.ingest.messages import DECODER_NOTES
from flightrl.ingest.records import Box, DetectionRecord, ImageRecord
from flightrl.ingest.sources import TopicOverrides
from flightrl.ingest.sync import SyncConfig, SyncResult, finite_difference_rates, synchronize

DETECT_BATCH = 8
"""Frames handed to a detector at once (YOLO on the CPU runs faster in small batches)."""


@dataclass
class IngestResult:
    out: Path
    metadata: FlightMetadata
    frames: int
    episodes: int
    seconds: float
    """Wall time of the whole ingest (source read, detection, encoding, commit)."""
    sync: SyncResult = field(repr=False, default=None)

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0


# --- small helpers ---------------------------------------------------------------------------


_SHA256_SEEN: dict[tuple, str] = {}
"""sha256s this process has computed, by path and every file's size and modification time: the fleet
ingest asks for a flight's before ingesting it, and the ingest again for its metadata (a minute of
960×480 video is ~150 MB to read twice)."""


def sha256_of(path: str | Path) -> str:
    """sha256 of a file, or of a folder's files (relative names and contents, in sorted order)."""
    path = Path(path)
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    stats = [file.stat() for file in files]
    key = (str(path.resolve()), *((str(f), st.st_size, st.st_mtime_ns) for f, st in zip(files, stats, strict=True)))
    if key in _SHA256_SEEN:
        return _SHA256_SEEN[key]
    digest = hashlib.sha256()
    for file in files:
        if path.is_dir():
            digest.update(str(file.relative_to(path)).encode() + b"\0")
        with file.open("rb") as f:
            while chunk := f.read(1 << 20):
                digest.update(chunk)
    if len(_SHA256_SEEN) > 256:
        _SHA256_SEEN.clear()
    _SHA256_SEEN[key] = digest.hexdigest()
    return _SHA256_SEEN[key]


def decode_frame(record: ImageRecord, where: str) -> np.ndarray:
    """An image record's pixels as H×W×3 uint8 RGB (compressed bytes decoded here, lazily).

    JPEG/PNG decode straight to RGB (``IMREAD_COLOR_RGB``): decoding to BGR and flipping the
    channels costs more than the decode itself at 960×480. What OpenCV cannot decode goes to
    ``messages.decode_compressed`` for its error message.
    """
    if isinstance(record.data, np.ndarray) and record.encoding == "rgb8":
        return record.data
    import cv2

    from flightrl.ingest.messages import decode_compressed, imdecode

    rgb = imdecode(np.frombuffer(record.data, np.uint8), cv2.IMREAD_COLOR_RGB)  # libjpeg's words kept, not printed
    if rgb is not None:
        return rgb

    return decode_compressed(record.data, where=where)


def in_row_order(records: Iterator[ImageRecord], frame_index: np.ndarray) -> Iterator[tuple[int, ImageRecord]]:
    """(row, record) for every dataset row in order, reading the image stream once.

    Rows are in time order and the stream in log order; where stamps jitter the two differ a
    little, so a record needed by a later row waits (still encoded) until that row's turn. A
    frame used by two rows (an fps above the camera's) is yielded twice.
    """
    rows_of: dict[int, list[int]] = {}
    for row, index in enumerate(frame_index.tolist()):
        rows_of.setdefault(index, []).append(row)
    held: dict[int, ImageRecord] = {}
    next_row, total = 0, len(frame_index)
    for index, record in enumerate(records):
        for row in rows_of.get(index, ()):
            held[row] = record
        while next_row in held:
            yield next_row, held.pop(next_row)
            next_row += 1
        if next_row == total:
            return
    if next_row < total:
        raise SourceError(f"the image stream ended after {index + 1 if total else 0} frames on the second "
                          f"read, before frame {int(frame_index[next_row])}", where="image topic",
                          fix="the recording changed while it was read; copy it and ingest the copy")


def image_source(src, source_path: Path, overrides) -> tuple[Path, object]:
    """What pass 2 re-opens for the frames: the recording, or for a flight log its video alone."""
    return Path(getattr(src, "image_path", source_path)), getattr(src, "image_overrides", overrides)


def emit_warnings(src) -> list[str]:
    """The source's warnings (a log cut short, junk skipped, a weak offset estimate), on stderr once."""
    said = list(getattr(src, "warnings", None) or [])
    for line in said:
        print(f"warning: {line}", file=sys.stderr)
    return said


def read_images_again(source_path: Path, overrides) -> Iterator[ImageRecord]:
    """The image stream of a fresh opening of the recording, for pass 2: no reader has to
    support being read twice, and pass 1's reader holds nothing of the pixels."""
    from flightrl.ingest.sources import open_source

    with open_source(source_path, overrides) as src:
        yield from src.images()


class SpreadSample:
    """Up to ``size`` items spread evenly over a stream of unknown length, taken in one pass.

    Every ``stride``-th item is kept; when ``2 × size`` are held, every other one is dropped and
    the stride doubles, so at most ``2 × size`` items are ever held and the kept ones stay evenly
    spaced from the first item to near the last. ``keep`` transforms an item as it is kept.
    """

    def __init__(self, size: int, keep=lambda item: item):
        self.size, self.keep = size, keep
        self.stride, self.seen = 1, 0
        self.held: list = []

    def offer(self, item) -> None:
        if self.seen % self.stride == 0:
            self.held.append(self.keep(item))
            if len(self.held) == 2 * self.size:
                self.held, self.stride = self.held[::2], self.stride * 2
        self.seen += 1

    def items(self) -> list:
        """``size`` of the held items (all of them for a shorter stream), evenly spaced."""
        if len(self.held) <= self.size:
            return list(self.held)
        picks = np.linspace(0, len(self.held) - 1, self.size).round().astype(int)
        return [self.held[i] for i in picks]


CALIBRATION_MAX_SIDE = 1280
"""Decoded frames held for INT8 calibration are shrunk to this (YOLO inputs are 640 or 1280)."""


def calibration_copy(record: ImageRecord) -> ImageRecord:
    """A record safe to hold until pass 1 ends: encoded bytes as they are (small), decoded pixels
    copied (a reader may reuse its buffer) and shrunk, so 32 held 4K frames are not 800 MB."""
    if not isinstance(record.data, np.ndarray):
        return record
    height, width = record.data.shape[:2]
    scale = CALIBRATION_MAX_SIDE / max(height, width)
    if scale >= 1:
        return dataclasses.replace(record, data=record.data.copy())
    import cv2

    small = cv2.resize(record.data, (round(width * scale), round(height * scale)), interpolation=cv2.INTER_AREA)
    return dataclasses.replace(record, data=small)


def plausible_box(box: Box, image_size: tuple[int, int]) -> bool:
    """A logged box that can be tracked: finite, of positive size, and reaching into the image."""
    width, height = image_size
    if not all(math.isfinite(v) for v in (box.cx, box.cy, box.w, box.h, box.confidence)) or box.w <= 0 or box.h <= 0:
        return False
    return box.cx + box.w / 2 > 0 and box.cx - box.w / 2 < width and box.cy + box.h / 2 > 0 \
        and box.cy - box.h / 2 < height


def normalised_target(box: Box | None, image_size: tuple[int, int]) -> np.ndarray:
    """One ``observation.target`` row: the box normalised by the image size, confidence, visible.

    A box reaching past the image edge is cut to the part inside it (the dataset holds boxes within
    the image, as the validator checks), its confidence to [0, 1]; one with nothing inside is unseen."""
    row = np.zeros(len(schema.TARGET_NAMES), np.float32)  # unseen: all zeros (DESIGN.md)
    if box is None:
        return row
    width, height = image_size
    x0, x1 = max(box.cx - box.w / 2, 0.0) / width, min(box.cx + box.w / 2, width) / width
    y0, y1 = max(box.cy - box.h / 2, 0.0) / height, min(box.cy + box.h / 2, height) / height
    if not (x1 > x0 and y1 > y0) or not math.isfinite(box.confidence):
        return row
    row[[schema.TX, schema.TY, schema.TW, schema.TH]] = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0
    row[schema.TCONF], row[schema.TVIS] = min(max(box.confidence, 0.0), 1.0), 1.0
    return row


def actions_for(sync: SyncResult) -> tuple[np.ndarray, str]:
    """(N, 2) deg/s and where they came from: the commanded rate, else derived from the angles."""
    if sync.command is not None:
        return sync.command, "commanded"
    if sync.angles is not None:
        return finite_difference_rates(sync.tick_time, sync.angles, sync.episode), "derived"
    return np.zeros((sync.num_frames, 2)), "derived"  # fixed angles: the gimbal never moves


def check_paths(source: Path, out: Path, overwrite: bool) -> None:
    """Refuse an --out that exists (without --overwrite), that would swallow the recording, or that
    lies inside the recording's own folder (a ROS2 bag is a folder: a dataset there changes the bag)."""
    if out == source or out in source.parents:
        raise ConfigError("--out would replace the recording itself", where=out,
                          fix="write the dataset to a folder outside the recording")
    bag = source if source.is_dir() else source.parent if source.name == "metadata.yaml" or source.suffix == ".db3" \
        else None
    if bag is not None and bag in out.parents:
        raise ConfigError(f"--out is inside the recording's folder {bag}", where=out,
                          fix="write the dataset to a folder outside the bag")
    if out.exists() and not overwrite:
        raise DatasetError("already exists", where=out, fix="choose another --out or pass --overwrite to replace it")
    if out.exists() and not out.is_dir():
        raise DatasetError("exists and is not a folder", where=out, fix="choose another --out")
    if out.exists() and any(out.iterdir()) and not (out / "meta" / "info.json").exists():
        raise DatasetError("exists and is not a dataset; --overwrite replaces only datasets", where=out,
                           fix="choose another --out, or empty the folder yourself")


# --- detection -------------------------------------------------------------------------------


class TargetSource:
    """One target box per dataset row, from logged detections or a detector run on the frames."""

    def __init__(self, detector, logged: Sequence[DetectionRecord], detection_index: np.ndarray | None,
                 target_class: str | None, image_size: tuple[int, int], classes: Sequence[str] | None = None):
        from flightrl.ingest.detect import TargetTracker

        self.detector = detector
        self.classes = {str(c) for c in classes} if classes else None
        """Logged boxes of other classes are dropped (a detector applies ``classes`` itself)."""
        self.logged = logged
        self.detection_index = detection_index
        self.image_size = image_size
        self.tracker = TargetTracker(target_class=target_class)

    def new_episode(self) -> None:
        self.tracker.reset()
        if hasattr(self.detector, "reset"):  # a detector that follows targets from frame to frame
            self.detector.reset()

    def boxes(self, rows: list[int], images: list[np.ndarray]) -> list[tuple[list[Box], tuple[int, int]]]:
        """Every box of each row's frame, and the image size the boxes are in."""
        if self.detector is not None:
            return [(list(b), self.image_size) for b in self.detector.detect(images)]
        out = []
        for row in rows:
            index = -1 if self.detection_index is None else int(self.detection_index[row])
            record = self.logged[index] if index >= 0 else None
            size = record.image_size if record is not None and record.image_size else self.image_size
            boxes = [b for b in record.boxes if plausible_box(b, size)] if record is not None else []
            if self.classes is not None:
                boxes = [b for b in boxes if b.class_id in self.classes]
            out.append((boxes, size))
        return out

    def targets(self, rows: list[int], images: list[np.ndarray]) -> list[np.ndarray]:
        rows_out = []
        for boxes, size in self.boxes(rows, images):
            if getattr(self.detector, "one_target", False):  # --detector track: its box is the target
                rows_out.append(normalised_target(boxes[0] if boxes else None, size))
                continue
            rows_out.append(normalised_target(self.tracker.update(boxes, size), size))
        return rows_out


def resolve_detector(name: str | None, has_logged: bool, *, weights, classes, int8=None, **target):
    """(detector to run or None, name recorded); fails before any frame is written.

    ``int8``: ``detect.Int8Options`` to run YOLO as its cached INT8 copy (quantised here if absent).
    ``target``: ``init_box`` and ``init_time`` for the ``track`` detector, ``pad_fast`` and ``pad_every_frame``
    for ``pad``.
    """
    if name is None:  # auto: the recording's own boxes when it has them
        name = "log" if has_logged else "none"
    if name == "log" and not has_logged:
        raise SourceError("--detector log, but the recording has no detections topic", where="--detector",
                          fix="pass --detections-topic T, or --detector pad|yolo to detect, or none")
    from flightrl.ingest.detect import make_detector

    try:
        return make_detector(name, weights=weights, classes=classes, int8=int8, **target), name
    except ImportError as err:  # a detector whose module (or its dependency) is not installed
        raise ConfigError(f"the {name} detector is not available ({err})", where="--detector",
                          fix="use --detector log or none") from err


# --- the options -----------------------------------------------------------------------------


@dataclass
class IngestOptions:
    """Everything ``ingest()`` can be told beyond the recording and the dataset folder.

    The defaults are ``flightrl ingest SOURCE --out DIR`` with no other flag (``cli/ingest.py``
    maps each flag to a field); ``dataclasses.asdict`` gives the options as a plain dict.
    """

    topics: TopicOverrides = field(default_factory=TopicOverrides)
    """Topic, unit and telemetry choices replacing auto-detection (the topic flags, --profile)."""
    fps: int | None = None
    """Dataset frame rate; None: the camera's median rate, rounded."""
    sync: SyncConfig | None = None
    """Match tolerances and the episode gap (its ``fps`` is replaced by ``fps`` when that is set)."""
    detector: str | None = None
    """log (the recording's Detection2DArray boxes) | pad | yolo | none; None: log if present, else none."""
    weights: str | Path | None = None
    """YOLO model exported to ONNX, for detector yolo."""
    classes: list[str] | None = None
    """Detector classes to keep (names or ids); None: all."""
    target_class: str | None = None
    """Class of the target to track; None: the most confident box's class."""
    int8: bool = False
    """Run YOLO as a static INT8 copy of ``weights``, calibrated on frames sampled during pass 1."""
    int8_cache: str | Path | None = None
    """Folder of cached INT8 models; None: ``~/.cache/flightrl/int8``."""
    init_box: tuple[float, float, float, float] | None = None
    """For detector track: the target's box (x, y of its top-left corner, width, height; pixels)."""
    init_time: float = 0.0
    """For detector track: seconds from the flight's first frame to the frame ``init_box`` is on."""
    pad_fast: bool = False
    """For detector pad: search stable regions at 480 pixels wide, not 960 (about 1.5 times as fast,
    a few points less recall: README, Detection)."""
    pad_every_frame: bool = False
    """For detector pad: search every frame whole, instead of following a found pad in a window
    around it (``detect.pad_follow``, the default: about a tenth of the CPU, README, Detection)."""
    fixed_angles: tuple[float, float] = schema.DEFAULT_FIXED_ANGLES_DEG
    """(yaw, pitch) in degrees for every frame of a recording without gimbal angles."""
    hfov_deg: float | None = None
    """Camera horizontal field of view; None: ``schema.DEFAULT_HFOV_DEG``, recorded as a default."""
    altitude_m: float | None = None
    """Hover height above the target (``--altitude``); None: the median of the recording's altitude telemetry,
    else ``DEFAULT_ALTITUDE_M`` (``flightrl.ingest.altitude``)."""
    gimbal: GimbalInfo | None = None
    """Gimbal limits and maximum rate to record; None: ``GimbalInfo``'s defaults."""
    repo_id: str | None = None
    """LeRobot repo id; None: ``local/<name of out>``."""
    overwrite: bool = False
    """Replace an existing dataset at ``out``."""
    progress: bool = True
    """Show a progress bar on stderr."""
    encoder_threads: int | None = None
    """Threads of the video encoder; None: the encoder's own choice (about one per core). The fleet ingest
    gives each of its flights 1, for its flights already fill the cores."""

    def __post_init__(self):
        if self.topics is None:  # None: detect every topic, as the default does
            self.topics = TopicOverrides()

    def sync_config(self) -> SyncConfig:
        """``sync`` (or the default tolerances) at this ``fps``."""
        return dataclasses.replace(self.sync or SyncConfig(), **({"fps": self.fps} if self.fps is not None else {}))


# --- the pipeline ----------------------------------------------------------------------------


def ingest(source_path: str | Path, out: str | Path, options: IngestOptions | None = None,
           **changes: Any) -> IngestResult:
    """Convert one recording into a dataset at ``out``; see the module docstring for the stages.

    ``changes`` replace fields of ``options`` (or of the defaults): ``ingest(bag, out,
    detector="log", progress=False)`` is ``ingest(bag, out, IngestOptions(detector="log",
    progress=False))``; a name that is not a field of ``IngestOptions`` is a TypeError.
    """
    from flightrl.ingest.detect import check_int8
    from flightrl.ingest.sources import open_source

    options = dataclasses.replace(options or IngestOptions(), **changes)
    if options.int8:
        check_int8(options.detector)  # before anything is read or written
    started = time.perf_counter()
    DECODER_NOTES.reset()
    source_path, out = Path(source_path), check_out_path(out)
    sync_config = options.sync_config()

    # The claim on --out comes first and lasts to the commit: of two ingests to one --out, one writes.
    with OutLock(out) as lock:
        check_paths(source_path.resolve(), out, options.overwrite)
        with open_source(source_path, options.topics) as src:
            where = f"{source_path} topic {src.selection().get('image')}"
            camera = read_camera(src, where, options.int8)
            sync, targets, detector_name, altitude = synchronise(src, camera, options, sync_config, where)
            numeric_rows(sync, options, where)  # refused before pass 2, not after it
            try:
                metadata = write_dataset(src, source_path, out, camera, sync, targets, detector_name, altitude,
                                         options, where, lock)
            except OSError as err:  # a full disk, a folder changed under us: one line, nothing left at --out
                raise DatasetError(f"writing the dataset failed ({reason(err)})", where=out,
                                   fix="check the free space and the permissions of its folder") from err
    say_decoder_notes(source_path)
    return IngestResult(out=out, metadata=metadata, frames=sync.num_frames, episodes=sync.num_episodes,
                        seconds=time.perf_counter() - started, sync=sync)


def say_decoder_notes(source_path: Path) -> None:
    """Once, on stderr: how many frames libjpeg called damaged (they were decoded as far as they go)."""
    if DECODER_NOTES.frames:
        print(f"note: {source_path}: {DECODER_NOTES.frames} JPEG frame read(s) were damaged (libjpeg: "
              f"{DECODER_NOTES.first}); decoded as far as they go", file=sys.stderr)


@dataclass
class CameraPass:
    """What pass 1 took from the camera stream: no pixels but the first frame's size."""

    times: list[float]
    """Every frame's time on the recording clock, in stream order."""
    size: tuple[int, int]
    """(width, height) of the first frame."""
    calibration: SpreadSample | None
    """With --int8: frames spread over the flight (JPEGs still encoded) to calibrate on."""


def read_camera(src, where: str, int8: bool) -> CameraPass:
    """Pass 1 over the image stream: the timestamps, the first frame decoded for the camera size,
    and with ``int8`` 16 frames spread over the flight held back for calibration."""
    from flightrl.ingest.detect import CALIBRATION_FRAMES

    times, first = [], None
    calibration = SpreadSample(CALIBRATION_FRAMES, keep=calibration_copy) if int8 else None
    for record in src.images():
        times.append(record.t)
        if first is None:
            first = decode_frame(record, where)
        if calibration is not None:
            calibration.offer(record)
    if first is None:
        raise SourceError("the image stream holds no frames", where=where, fix="pick another --image-topic")
    height, width = first.shape[:2]
    return CameraPass(times=times, size=(width, height), calibration=calibration)


def synchronise(src, camera: CameraPass, options: IngestOptions, sync_config: SyncConfig,
                where: str) -> tuple[SyncResult, TargetSource, str, FlightAltitude]:
    """Read the other streams, pick the detector and put everything on the dataset clock.

    Returns the synchronised rows, where each row's target box comes from, the detector's
    recorded name and the flight's altitude (over the rows' frames). Logged boxes are synchronised
    only when no detector runs on the frames.
    """
    from flightrl.ingest.detect import Int8Options

    try:
        gimbal_records, commands, logged = src.gimbal(), src.commands(), src.detections()
        aircraft = src.aircraft() if hasattr(src, "aircraft") else []
        heights = src.altitude() if hasattr(src, "altitude") else []
    finally:
        emit_warnings(src)
    gimbal_records, commands = plausible_records(gimbal_records, commands, src.selection(), where)
    int8_options = None
    if camera.calibration is not None:
        calibration = camera.calibration
        int8_options = Int8Options(
            calibration_frames=lambda: [decode_frame(r, where) for r in calibration.items()],
            cache_dir=options.int8_cache, progress=options.progress)
    run_detector, detector_name = resolve_detector(options.detector, bool(logged), weights=options.weights,
                                                   classes=options.classes, int8=int8_options,
                                                   init_box=options.init_box, init_time=options.init_time,
                                                   pad_fast=options.pad_fast, pad_every_frame=options.pad_every_frame)
    sync = synchronize(camera.times, gimbal=gimbal_records, commands=commands, aircraft=aircraft,
                       detections=logged if run_detector is None else (), config=sync_config, where=where)
    sync.video_offset = getattr(src, "offset_info", None)
    telemetry = getattr(src, "telemetry", None)
    check_gimbal_coverage(gimbal_records, sync, str(telemetry) if telemetry else None, where)
    targets = TargetSource(run_detector, logged, sync.detection_index, options.target_class, camera.size,
                           options.classes)
    altitude = flight_altitude(options.altitude_m, heights, getattr(src, "altitude_name", None), sync.frame_time)
    if altitude.warning:
        print(f"warning: {altitude.warning}", file=sys.stderr)
    return sync, targets, detector_name, altitude


def plausible_records(gimbal_records, commands, selection: dict, where: str) -> tuple[list, list]:
    """The gimbal and command records sync can work with: a NaN or infinite sample is a gap in the log
    (dropped, as a telemetry CSV's empty cell is), and an angle beyond ``YAW_LIMIT_DEG`` or a rate beyond
    float32 is no gimbal's: refused here, naming the first, before any arithmetic overflows on it."""
    from flightrl.dataset.validate import YAW_LIMIT_DEG

    source = where.split(" topic ")[0]
    gimbal_records = [r for r in gimbal_records if math.isfinite(r.yaw_deg) and math.isfinite(r.pitch_deg)]
    commands = [c for c in commands if math.isfinite(c.yaw_rate_dps) and math.isfinite(c.pitch_rate_dps)]
    for r in gimbal_records:
        if max(abs(r.yaw_deg), abs(r.pitch_deg)) > YAW_LIMIT_DEG:
            raise SourceError(f"gimbal angles ({r.yaw_deg:.6g}°, {r.pitch_deg:.6g}°) at t = {r.t:.3f} s are no "
                              f"gimbal's (beyond ±{YAW_LIMIT_DEG:g}°)", where=f"{source} topic {selection.get('gimbal')}",
                              fix="check the gimbal stream and --angle-units")
    for c in commands:
        if max(abs(c.yaw_rate_dps), abs(c.pitch_rate_dps)) > 3.4e38:
            raise SourceError(f"a gimbal rate command at t = {c.t:.3f} s is beyond float32 "
                              f"({c.yaw_rate_dps:.6g}, {c.pitch_rate_dps:.6g} °/s)",
                              where=f"{source} topic {selection.get('command')}", fix="check the command stream")
    return gimbal_records, commands


MIN_TELEMETRY_COVERAGE = 0.9
"""Share of the dataset's frames a video's telemetry must cover (from its first sample to its last, give
or take one of its periods): below it most angles would be one held value labelled "recorded"."""
MIN_TOPIC_COVERAGE = 0.5
"""The same for a message log's gimbal topic, which may start a little late or stop a little early
(a lone frame after a camera gap), but not miss most of the flight."""


def check_gimbal_coverage(gimbal_records, sync: SyncResult, telemetry: str | None, where: str) -> None:
    """Refuse angles that do not cover the camera's frames: telemetry timed off the video, or a gimbal
    topic that covers too little of the flight (the sync would hold its end values over the rest)."""
    if sync.angles is None or not len(gimbal_records):
        return
    times = np.sort(np.array([r.t for r in gimbal_records], dtype=np.float64))
    period = float(np.median(np.diff(times))) if len(times) > 1 else 0.0
    frames = sync.frame_time
    covered = float(np.mean((frames >= times[0] - period - 1e-9) & (frames <= times[-1] + period + 1e-9)))
    needed = MIN_TELEMETRY_COVERAGE if telemetry else MIN_TOPIC_COVERAGE
    if covered < needed:
        fix = ("its times are seconds from the video's first frame: shift them to match the video, or pass this "
               "video's own telemetry") if telemetry else \
            "pick the gimbal topic of this flight with --gimbal-topic"
        raise SourceError(f"the gimbal angles cover {covered:.0%} of the camera frames (at least {needed:.0%} "
                          f"needed): angles span {times[0]:.3f}–{times[-1]:.3f} s, frames "
                          f"{frames[0]:.3f}–{frames[-1]:.3f} s", where=telemetry or where, fix=fix)


def numeric_rows(sync: SyncResult, options: IngestOptions, where: str) -> tuple[np.ndarray, np.ndarray, str]:
    """(state, action, where the actions came from): the rows the dataset will hold, refused here when
    they hold what no gimbal does (values beyond float32, pitch outside the limits, jumps and rates
    beyond the maximum rate: `flightrl.dataset.validate.motion_problems`), before anything is written."""
    from flightrl.dataset.validate import PITCH_TOLERANCE_DEG, motion_problems

    state = sync.angles if sync.angles is not None else np.tile(np.asarray(options.fixed_angles, float),
                                                                (sync.num_frames, 1))
    with np.errstate(all="ignore"):  # what overflows is refused below, in words
        action, action_source = actions_for(sync)
    gimbal = options.gimbal or GimbalInfo()
    what = "gimbal angles" if sync.angles is not None else "--fixed-angles"
    fix = "check the recording's gimbal stream and --angle-units" if sync.angles is not None else \
        "pass --fixed-angles YAW PITCH within the gimbal's limits"
    with np.errstate(over="ignore", invalid="ignore"):
        state32, action32 = state.astype(np.float32), action.astype(np.float32)
    for name, values in ((what, state32), ("gimbal rates", action32)):
        bad = np.flatnonzero(~np.all(np.isfinite(values), axis=1))
        if len(bad):
            raise SourceError(f"{name} at dataset frame {bad[0]} are not finite float32 numbers "
                              f"({', '.join(f'{v:.6g}' for v in (state if values is state32 else action)[bad[0]])})",
                              where=where, fix=fix)
    pitch = state32[:, 1].astype(np.float64)
    lo, hi = gimbal.pitch_min_deg, gimbal.pitch_max_deg
    bad = np.flatnonzero((pitch < lo - PITCH_TOLERANCE_DEG) | (pitch > hi + PITCH_TOLERANCE_DEG))
    if len(bad):
        raise SourceError(f"{what}: pitch {pitch[bad[0]]:.6g}° at dataset frame {bad[0]} is outside the gimbal's "
                          f"limits {lo:g}..{hi:g}° ({len(bad)} frames)", where=where, fix=fix)
    bounds = [(s.start, s.stop) for s in sync.episode_slices()]
    problems = motion_problems(state32.astype(np.float64), action32.astype(np.float64), bounds, sync.fps,
                               gimbal.max_rate_dps)
    if problems:
        check, row, message = problems[0]
        raise SourceError(f"{what if check != 'action_range' else 'gimbal rates'}: {message} "
                          f"(from dataset frame {row})", where=where, fix=fix)
    return state, action, action_source


def write_dataset(src, source_path: Path, out: Path, camera: CameraPass, sync: SyncResult, targets: TargetSource,
                  detector_name: str, altitude: FlightAltitude, options: IngestOptions, where: str,
                  lock=None) -> FlightMetadata:
    """Pass 2 (decode, detect, write, frame by frame), then the metadata; commit moves it into place."""
    from flightrl.dataset.writer import DatasetWriter

    width, height = camera.size
    state, action, action_source = numeric_rows(sync, options, where)
    task = f"track the {options.target_class}" if options.target_class else "track the target"
    topics = options.topics
    source = _source_info(source_path, src, topics)
    source.notes.append(altitude.note)  # the report's line on the altitude (`flightrl ingest` prints the notes)
    source.warnings += [altitude.warning] if altitude.warning else []
    flight_id = flight_id_of(source.sha256)
    with DatasetWriter(out, fps=sync.fps, height=height, width=width, repo_id=options.repo_id, task=task,
                       overwrite=options.overwrite, lock=lock, aircraft=sync.aircraft is not None,
                       flight_id=flight_id, encoder_threads=options.encoder_threads,
                       frames_handed_over=True) as writer, \
            _progress_bar(sync.num_frames, options.progress) as bar:
        if getattr(targets.detector, "one_target", False):  # --detector track: a pass over the flight first
            frames = in_row_order(read_images_again(*image_source(src, source_path, topics)), sync.frame_index)
            targets.detector.follow(((row, decode_frame(r, where)) for row, r in frames),
                                    sync.tick_time - sync.tick_time[0])
        target_rows = write_frames(writer, read_images_again(*image_source(src, source_path, topics)), sync, state,
                                   action, targets, camera.size, where, bar)
        selection = src.selection()
        metadata = FlightMetadata(
            source=source,
            topics=_topics_used(selection, altitude),
            sync=sync.info(),
            camera=_camera_info(camera.size, options.hfov_deg),
            gimbal=_gimbal_info(options.gimbal, src, selection, topics, sync, options.fixed_angles, action_source),
            detector=_detector_info(detector_name, targets.detector, options.weights, options.classes,
                                    options.target_class, targets.tracker, target_rows, sync),
            episodes=[EpisodeInfo(index=i, frames=s.stop - s.start,
                                  start_time_s=float(sync.tick_time[s.start] - sync.tick_time[0]), flight_id=flight_id)
                      for i, s in enumerate(sync.episode_slices())],
            altitude_m=altitude.altitude_m, altitude_source=altitude.source,
            aircraft=_aircraft_info(src) if sync.aircraft is not None else None,
        )
        metadata = FlightMetadata.from_dict(metadata.to_dict())  # as a reader of the file will see it
        writer.commit(metadata)
    return metadata


def write_frames(writer, records: Iterator[ImageRecord], sync: SyncResult, state: np.ndarray, action: np.ndarray,
                 targets: TargetSource, size: tuple[int, int], where: str, bar) -> np.ndarray:
    """Pass 2: decode each dataset row's frame, find its target, hand it to the writer.

    Frames wait in small batches only when a detector runs (it is faster on a few at once).
    Returns the (N, 6) ``observation.target`` rows written, for the detection statistics.
    """
    width, height = size
    target_rows = np.zeros((sync.num_frames, len(schema.TARGET_NAMES)), np.float32)
    batch = getattr(targets.detector, "batch_frames", DETECT_BATCH) if targets.detector is not None else 1
    pending: list[tuple[int, np.ndarray]] = []

    def flush() -> None:
        rows = [row for row, _ in pending]
        for (row, image), target in zip(pending, targets.targets(rows, [im for _, im in pending]), strict=True):
            target_rows[row] = target
            writer.add_frame(image, state[row], target, action[row],
                             *(() if sync.aircraft is None else (sync.aircraft[row],)))
        bar.update(len(pending))
        pending.clear()

    try:
        for row, record in in_row_order(records, sync.frame_index):
            if row > 0 and sync.episode[row] != sync.episode[row - 1]:
                flush()
                writer.end_episode()
                targets.new_episode()
            image = decode_frame(record, where)
            if image.shape != (height, width, 3):
                raise SourceError(f"frame {int(sync.frame_index[row])} is {image.shape[1]}×{image.shape[0]}, "
                                  f"the first was {width}×{height}", where=where,
                                  fix="a dataset needs one camera size; split the recording")
            pending.append((row, image))
            if len(pending) >= batch:
                flush()
        flush()
    finally:
        records.close()  # closes pass 2's reader even when it was not read to the end
    return target_rows


def _progress_bar(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc="ingest", disable=not enabled, file=sys.stderr,
                dynamic_ncols=True, leave=False)


def _topics_used(selection: dict, altitude: FlightAltitude) -> dict[str, str | None]:
    """Role → topic of the streams the dataset holds: the aircraft's only where the recording has one, the
    altitude's only where it gave the flight's altitude (not where --altitude beat it)."""
    used = {role: selection.get(role) for role in ("image", "gimbal", "detections", "command")}
    if selection.get("aircraft"):
        used["aircraft"] = selection["aircraft"]
    if altitude.source.startswith("telemetry:") and selection.get("altitude"):
        used["altitude"] = selection["altitude"]
    return used


def _camera_info(size: tuple[int, int], hfov_deg: float | None) -> CameraInfo:
    width, height = size
    return CameraInfo(width=int(width), height=int(height),
                      hfov_deg=float(hfov_deg) if hfov_deg is not None else schema.DEFAULT_HFOV_DEG,
                      hfov_source="flag" if hfov_deg is not None else "default")


def _source_info(path: Path, src, overrides) -> SourceInfo:
    # A video source may find its telemetry beside the video without a flag.
    telemetry = getattr(src, "telemetry", None) or getattr(overrides, "telemetry", None)
    telemetry = None if telemetry == "none" else telemetry
    video = getattr(src, "video", None)  # the camera's video beside a flight log
    return SourceInfo(path=str(path), sha256=sha256_of(path), format=getattr(src, "format", "?"),
                      telemetry=str(telemetry) if telemetry else None,
                      telemetry_sha256=sha256_of(telemetry) if telemetry and Path(telemetry).is_file() else None,
                      video=str(video) if video else None, video_sha256=sha256_of(video) if video else None,
                      warnings=list(getattr(src, "warnings", None) or []),
                      notes=list(getattr(src, "notes", None) or []))


def _aircraft_info(src) -> dict:
    """Where ``observation.aircraft`` came from."""
    return {"message": getattr(src, "aircraft_message", None), "units": "deg",
            "convention": "roll right wing down, pitch nose up, yaw a clockwise heading (unwrapped)"}


def _gimbal_info(base: GimbalInfo | None, src, selection, overrides, sync: SyncResult, fixed_angles,
                 action_source: str) -> GimbalInfo:
    info = GimbalInfo(**vars(base)) if base is not None else GimbalInfo()
    info.action_source = action_source
    if sync.angles is None:
        info.angles_source, info.fixed_angles_deg = "fixed", tuple(float(a) for a in fixed_angles)
        info.angle_message, info.angle_units = None, "deg"
        return info
    # A flight log without measured angles gives its setpoints: "commanded" (flightlog.LogContent).
    info.angles_source = "commanded" if getattr(src, "angles_kind", None) == "commanded" else "recorded"
    info.fixed_angles_deg = None
    topic = selection.get("gimbal")
    msgtype = next((t.msgtype for t in src.topics() if t.name == topic), None) if topic else None
    info.angle_message = getattr(src, "angle_message", None) or (msgtype.rsplit("/", 1)[-1] if msgtype else None)
    # Units found in the source: the reader's finding where it reports one, else the override,
    # else what the message type fixes (telemetry files hold degrees; JointState and quaternions
    # radians by definition; Vector3Stamped radians unless told, SPEC §8).
    fixed_by_type = "deg" if msgtype and msgtype.startswith("telemetry/") else "rad"
    info.angle_units = getattr(src, "angle_units", None) or getattr(overrides, "angle_units", None) or fixed_by_type
    return info


def _detector_info(name: str, detector, weights, classes, target_class, tracker, target_rows,
                   sync: SyncResult) -> DetectorInfo:
    from flightrl.ingest.detect import detection_stats

    settings = dict(getattr(detector, "settings", {}) or {})
    if weights is not None:
        settings.setdefault("weights", str(weights))
    if classes:
        settings.setdefault("classes", [str(c) for c in classes])
    bounds = [(s.start, s.stop) for s in sync.episode_slices()]
    stats = detection_stats(target_rows, bounds) if len(target_rows) else DetectionStats()
    return DetectorInfo(name=name, settings=settings,
                        target_class=target_class or getattr(tracker, "class_id", None), stats=stats)
