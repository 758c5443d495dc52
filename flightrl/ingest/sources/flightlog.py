"""What every flight log gives ingest (``LogContent``), and a log paired with its camera video.

PX4 ULog (``ulog``), ArduPilot DataFlash (``dataflash``), MAVLink telemetry logs (``tlog``) and
GoPro GPMF (``gpmf``) each read their file into one ``LogContent``: every message type found
(for ``flightrl inspect``: count, rate, the role ingest gives it and why), and the records
ingest takes, in flightrl's terms (DESIGN.md: degrees, yaw positive right, pitch negative down):

- **gimbal**: the gimbal's measured angles, or where the log has none its setpoints
  (``angles_kind == "commanded"``, recorded as such in the metadata);
- **command**: gimbal rate commands (deg/s) where the log has them;
- **aircraft**: the aircraft's roll, pitch and yaw (NED/FRD Euler angles, which are flightrl's
  signs already: roll right wing down, pitch nose up, yaw a clockwise compass heading);
- **altitude**: the aircraft's height above its take-off point (metres), where the reader takes one
  (ULog ``vehicle_local_position`` −z, tlog ``GLOBAL_POSITION_INT.relative_alt``; not DataFlash yet).

Times are seconds on the log's own clock (time since boot for ULog and DataFlash, the ground
station's receive time for a tlog). ``LogVideoSource`` puts them on the video's clock with
``--video-offset`` (SPEC §11: log time = video time + offset), given or estimated (``offset``).
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from flightrl.errors import SourceError
from flightrl.ingest.records import (
    AltitudeRecord,
    AttitudeRecord,
    CommandRecord,
    DetectionRecord,
    GimbalRecord,
    ImageRecord,
    TopicInfo,
)

FORMAT_NAMES = {"ulog": "PX4 ULog", "dataflash": "ArduPilot DataFlash log", "tlog": "MAVLink telemetry log",
                "gpmf": "GoPro GPMF track"}
OFFSET_FIX = ("pass --video-offset SECONDS (the log's time at the video's first frame) or --video-offset auto "
              "to estimate it from the camera's motion")
MIN_COVERAGE = 0.9
"""A log covering less of the video than this is a warning (frames outside hold the nearest value)."""


@dataclass
class LogContent:
    """One flight log, read: what it holds (``messages``) and what ingest takes from it."""

    path: str
    format: str
    messages: list[TopicInfo] = field(default_factory=list)
    gimbal: list[GimbalRecord] = field(default_factory=list)
    gimbal_message: str | None = None
    angles_kind: str | None = None
    """measured (the gimbal's own report) | commanded (setpoints: the log has no measured angles)."""
    angle_units: str = "deg"
    """Units the gimbal angles had in the log (the records are degrees)."""
    commands: list[CommandRecord] = field(default_factory=list)
    command_message: str | None = None
    aircraft: list[AttitudeRecord] = field(default_factory=list)
    aircraft_message: str | None = None
    altitude: list[AltitudeRecord] = field(default_factory=list)
    altitude_message: str | None = None
    stabilised: bool = True
    """Gimbal roll and pitch are relative to the horizon (a stabilised gimbal), not to the airframe."""
    notes: list[str] = field(default_factory=list)
    """What ``inspect`` and the metadata say about the choice (no gimbal topic, yaw frame...)."""
    warnings: list[str] = field(default_factory=list)
    clock: str = "time since boot"

    def selection(self) -> dict[str, str | None]:
        return {"image": None, "gimbal": self.gimbal_message if self.gimbal else None, "detections": None,
                "command": self.command_message if self.commands else None,
                "aircraft": self.aircraft_message if self.aircraft else None,
                **({"altitude": self.altitude_message} if self.altitude else {})}

    def span(self) -> tuple[float, float] | None:
        """(first, last) time of the records ingest takes, on the log's clock; None without any."""
        times = [r.t for stream in (self.gimbal, self.aircraft, self.commands) for r in stream[:1] + stream[-1:]]
        return (min(times), max(times)) if times else None

    def shifted(self, offset_s: float) -> LogContent:
        """The same content with every record at ``t − offset_s`` (log clock → video clock)."""
        return replace(self, gimbal=[replace(r, t=r.t - offset_s) for r in self.gimbal],
                       commands=[replace(r, t=r.t - offset_s) for r in self.commands],
                       aircraft=[replace(r, t=r.t - offset_s) for r in self.aircraft],
                       altitude=[replace(r, t=r.t - offset_s) for r in self.altitude])


# --- angles --------------------------------------------------------------------------------------


def quaternion_to_euler_deg(w, x, y, z) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(roll, pitch, yaw) degrees of Hamilton quaternions (w, x, y, z) rotating FRD body axes into
    NED (PX4 uORB and MAVLink gimbal/attitude quaternions): intrinsic Z-Y-X (yaw, pitch, roll).

    Roll is positive right side down, pitch positive nose (camera) up, yaw positive clockwise
    seen from above: flightrl's signs, so nothing is negated.
    """
    w, x, y, z = (np.asarray(v, dtype=np.float64) for v in (w, x, y, z))
    norm = np.sqrt(w * w + x * x + y * y + z * z)
    norm = np.where(norm > 0, norm, 1.0)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.degrees(roll), np.degrees(pitch), np.degrees(yaw)


def quaternion_product(a, b) -> np.ndarray:
    """Hamilton products ``a ⊗ b`` of (N, 4) or (4,) quaternions (w, x, y, z), broadcast: (N, 4)."""
    w1, x1, y1, z1 = np.atleast_2d(np.asarray(a, dtype=np.float64)).T
    w2, x2, y2, z2 = np.atleast_2d(np.asarray(b, dtype=np.float64)).T
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=1)


def wrap180(deg):
    """Angles into [−180, 180)."""
    return (np.asarray(deg, dtype=np.float64) + 180.0) % 360.0 - 180.0


def aircraft_yaw_at(aircraft: list[AttitudeRecord], times: np.ndarray) -> np.ndarray:
    """The aircraft's yaw (unwrapped, interpolated) at ``times``."""
    t = np.array([r.t for r in aircraft])
    yaw = np.unwrap(np.array([r.yaw_deg for r in aircraft]), period=360.0)
    return np.interp(times, t, yaw)


def gimbal_records(t, yaw, pitch, roll, *, earth_yaw=None, aircraft: list[AttitudeRecord] | None = None,
                   notes: list[str] | None = None, what: str = "gimbal") -> list[GimbalRecord]:
    """Gimbal records from arrays (degrees), rows with a NaN angle dropped.

    ``earth_yaw`` marks rows whose yaw is a compass heading: with the aircraft's attitude they
    become relative to the aircraft (flightrl's yaw, 0 = the drone's heading); without it they
    are kept as headings and ``notes`` says so.
    """
    t, yaw, pitch, roll = (np.asarray(v, dtype=np.float64) for v in (t, yaw, pitch, roll))
    earth = np.zeros(len(t), bool) if earth_yaw is None else np.asarray(earth_yaw, bool)
    if earth.any():
        if aircraft:
            yaw = np.where(earth, wrap180(yaw - aircraft_yaw_at(aircraft, t)), yaw)
            if notes is not None:
                notes.append(f"{what} yaw in the earth frame (a heading) made relative to the aircraft's yaw")
        elif notes is not None:
            notes.append(f"{what} yaw is in the earth frame (a heading) and the log has no aircraft attitude: "
                         "kept as a heading")
    keep = np.isfinite(t) & np.isfinite(yaw) & np.isfinite(pitch)
    roll = np.where(np.isfinite(roll), roll, 0.0)
    order = np.argsort(t[keep], kind="stable")
    rows = np.flatnonzero(keep)[order]
    return [GimbalRecord(t=float(t[i]), yaw_deg=float(yaw[i]), pitch_deg=float(pitch[i]), roll_deg=float(roll[i]))
            for i in rows]


def attitude_records(t, roll, pitch, yaw) -> list[AttitudeRecord]:
    """Aircraft records from arrays in degrees (yaw wrapped to ±180), NaN rows dropped, time-sorted."""
    t, roll, pitch, yaw = (np.asarray(v, dtype=np.float64) for v in (t, roll, pitch, yaw))
    keep = np.isfinite(t) & np.isfinite(roll) & np.isfinite(pitch) & np.isfinite(yaw)
    rows = np.flatnonzero(keep)[np.argsort(t[keep], kind="stable")]
    yaw = wrap180(yaw)
    return [AttitudeRecord(t=float(t[i]), roll_deg=float(roll[i]), pitch_deg=float(pitch[i]), yaw_deg=float(yaw[i]))
            for i in rows]


def altitude_records(t, altitude_m) -> list[AltitudeRecord]:
    """Relative altitude samples from arrays in metres, NaN rows dropped, time-sorted."""
    t, altitude_m = (np.asarray(v, dtype=np.float64) for v in (t, altitude_m))
    keep = np.isfinite(t) & np.isfinite(altitude_m)
    rows = np.flatnonzero(keep)[np.argsort(t[keep], kind="stable")]
    return [AltitudeRecord(t=float(t[i]), altitude_m=float(altitude_m[i])) for i in rows]


def command_records(t, yaw_rate_dps, pitch_rate_dps) -> list[CommandRecord]:
    """Rate commands from arrays in deg/s; rows where either rate is NaN (unused) dropped."""
    t, yr, pr = (np.asarray(v, dtype=np.float64) for v in (t, yaw_rate_dps, pitch_rate_dps))
    keep = np.isfinite(t) & np.isfinite(yr) & np.isfinite(pr)
    rows = np.flatnonzero(keep)[np.argsort(t[keep], kind="stable")]
    return [CommandRecord(t=float(t[i]), yaw_rate_dps=float(yr[i]), pitch_rate_dps=float(pr[i])) for i in rows]


# --- reading files ---------------------------------------------------------------------------


def topic(name: str, msgtype: str, times, role: str | None = None, why: str = "") -> TopicInfo:
    """A message type's ``TopicInfo``: count and mean rate (messages − 1 over their span)."""
    times = np.asarray(times, dtype=np.float64)
    span = float(times.max() - times.min()) if len(times) > 1 else 0.0
    rate = (len(times) - 1) / span if span > 0 else 0.0
    return TopicInfo(name=name, msgtype=msgtype, count=len(times), rate_hz=rate, role=role, why=why)


def require_magic(path: str | Path, magic: bytes, kind: str, fix: str) -> int:
    """The file's size; a SourceError when it does not start with ``magic`` (random bytes, another format)."""
    path = Path(path)
    if not path.is_file():
        raise SourceError("log not found", where=path, fix="check the path")
    with path.open("rb") as f:
        head = f.read(len(magic))
    if head != magic:
        raise SourceError(f"not a readable {kind}: it does not start with the format's header", where=path, fix=fix)
    return path.stat().st_size


@contextlib.contextmanager
def captured_output() -> Iterator[list[str]]:
    """Everything written to stdout and stderr inside, by Python or by C extensions (pymavlink's
    indexer prints a "bad header" line per junk byte), kept out of the terminal; the yielded list
    holds the captured text once the block ends."""
    captured: list[str] = []
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    saved = [os.dup(1), os.dup(2)]
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        try:
            os.dup2(tmp.fileno(), 1)
            os.dup2(tmp.fileno(), 2)
            with contextlib.redirect_stdout(sys.__stdout__), contextlib.redirect_stderr(sys.__stderr__):
                yield captured
        finally:
            for stream in (sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__):
                with contextlib.suppress(Exception):
                    stream.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            tmp.seek(0)
            captured.append(tmp.read().decode("utf-8", "replace"))


def cut_warning(path: str | Path, at_byte: int, size: int, last_t: float | None, clock: str) -> str:
    """The warning for a log cut short (a battery pulled mid-flight): where it ends."""
    when = f"; read up to t = {last_t:.2f} s ({clock})" if last_t is not None else ""
    return (f"{path}: the log ends mid-message at byte {at_byte} of {size} (cut short: power lost or the copy "
            f"incomplete){when}")


def no_messages_error(path: str | Path, kind: str, fix: str) -> SourceError:
    return SourceError(f"no {kind} messages could be read", where=path, fix=fix)


# --- a log and a video ------------------------------------------------------------------------


def parse_video_offset(value) -> float | str | None:
    """``--video-offset``: None, seconds (a float) or 'auto'."""
    if value is None or isinstance(value, int | float):
        return None if value is None else float(value)
    text = str(value).strip().lower()
    if text == "auto":
        return "auto"
    try:
        seconds = float(text)
    except ValueError:
        return None
    return seconds if math.isfinite(seconds) else None


class LogVideoSource:
    """A flight log and the camera's video as one Source, everything on the video's clock.

    ``images()`` are the video's frames; ``gimbal()``, ``commands()`` and ``aircraft()`` are
    the log's records at ``t_log − offset``. The offset (``--video-offset``) is resolved when
    a record stream is first asked for: given, or estimated from the camera's motion
    (``auto``, see ``offset.estimate_offset``); a log that then does not overlap the video is
    a SourceError. Without a video only ``topics()`` and ``selection()`` work (``inspect``).
    """

    def __init__(self, path: str | Path, overrides, reader):
        self.path = str(path)
        self.overrides = overrides
        self._reader = reader
        self.video = getattr(overrides, "video", None)
        self._offset_value = parse_video_offset(getattr(overrides, "video_offset", None))
        self.log: LogContent | None = None
        self._video_src = None
        self._shifted: LogContent | None = None
        self.offset_info: dict | None = None
        self.warnings: list[str] = []

    @property
    def format(self) -> str:
        return self.log.format if self.log is not None else "log"

    def __enter__(self) -> LogVideoSource:
        from flightrl.ingest.sources.select import ROLES
        from flightrl.ingest.sources.video import VideoSource

        for role in ROLES:
            if getattr(self.overrides, role, None):
                raise SourceError(f"--{role}-topic does not apply to a flight log", where=self.path,
                                  fix="a log's messages are chosen by type; `flightrl inspect` shows which and why")
        if getattr(self.overrides, "telemetry", None) not in (None, "none"):
            raise SourceError("--telemetry applies to a video alone; a flight log is the telemetry", where=self.path,
                              fix="pass the log as SOURCE and the video with --video")
        self.log = self._reader(self.path)
        self.warnings = list(self.log.warnings)
        if self.video:
            from flightrl.ingest.sources import TopicOverrides

            self._video_src = VideoSource(self.video, TopicOverrides(telemetry="none")).__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self._video_src is not None:
            self._video_src.close()
            self._video_src = None

    # --- what inspect shows ----------------------------------------------------------------------
    def topics(self) -> list[TopicInfo]:
        video = self._video_src.topics()[:1] if self._video_src is not None else []
        return video + list(self.log.messages)

    def selection(self) -> dict[str, str | None]:
        chosen = self.log.selection()
        chosen["image"] = "video" if self._video_src is not None else None
        return chosen

    @property
    def notes(self) -> list[str]:
        return list(self.log.notes)

    @property
    def angles_kind(self) -> str | None:
        return self.log.angles_kind if self.log.gimbal else None

    @property
    def angle_message(self) -> str | None:
        return self.log.gimbal_message if self.log.gimbal else None

    @property
    def angle_units(self) -> str:
        return self.log.angle_units

    @property
    def aircraft_message(self) -> str | None:
        return self.log.aircraft_message if self.log.aircraft else None

    @property
    def altitude_name(self) -> str | None:
        return self.log.altitude_message if self.log.altitude else None

    # --- the Source protocol -------------------------------------------------------------------
    def _video(self):
        if self._video_src is None:
            raise SourceError(f"a {FORMAT_NAMES.get(self.format, 'flight log')} holds no camera frames",
                              where=self.path, fix="pass the camera's video with --video VIDEO, and --video-offset "
                                                   "SECONDS|auto")
        return self._video_src

    def images(self) -> Iterator[ImageRecord]:
        return self._video().images()

    def image_size(self) -> tuple[int, int]:
        return self._video().image_size()

    @property
    def image_path(self) -> str:
        """What pass 2 re-opens for the frames: the video alone (the log is not read twice)."""
        return str(self._video().path)

    @property
    def image_overrides(self):
        from flightrl.ingest.sources import TopicOverrides

        return TopicOverrides(telemetry="none")

    def _aligned(self) -> LogContent:
        if self._shifted is None:
            video = self._video()
            offset = self._resolve_offset(video)
            self._shifted = self.log.shifted(offset)
            self._check_overlap(video, offset)
        return self._shifted

    def gimbal(self) -> list[GimbalRecord]:
        return list(self._aligned().gimbal)

    def commands(self) -> list[CommandRecord]:
        return list(self._aligned().commands)

    def aircraft(self) -> list[AttitudeRecord]:
        return list(self._aligned().aircraft)

    def altitude(self) -> list[AltitudeRecord]:
        return list(self._aligned().altitude)

    def detections(self) -> list[DetectionRecord]:
        return []

    # --- the offset ----------------------------------------------------------------------------
    def _resolve_offset(self, video) -> float:
        value = self._offset_value
        raw = getattr(self.overrides, "video_offset", None)
        if raw is not None and value is None:
            raise SourceError(f"--video-offset {raw!r} is neither seconds nor auto", where="--video-offset",
                              fix="pass e.g. --video-offset 12.5, or --video-offset auto")
        if value is None:
            raise SourceError(f"the log's clock ({self.log.clock}) is not the video's", where=self.path,
                              fix=OFFSET_FIX)
        if value != "auto":
            self.offset_info = {"offset_s": float(value), "source": "given"}
            return float(value)
        from flightrl.ingest.sources.offset import estimate_for_source

        estimate = estimate_for_source(self.log, video, hfov_deg=getattr(self.overrides, "hfov_deg", None))
        self.offset_info = estimate.info()
        if not estimate.trusted:
            self.warnings.append(estimate.warning())
            raise SourceError(f"no trustworthy video offset: {estimate.reason}", where=self.path, fix=OFFSET_FIX)
        return estimate.offset_s

    def _check_overlap(self, video, offset: float) -> None:
        span = self.log.span()
        frames = video.frame_count()
        duration = frames / video.fps if video.fps else 0.0
        if span is None:
            return  # nothing to align: fixed angles, said by inspect and the metadata
        start, end = span[0] - offset, span[1] - offset
        overlap = min(end, duration) - max(start, 0.0)
        where = (f"log data {span[0]:.2f}…{span[1]:.2f} s ({self.log.clock}) is {start:.2f}…{end:.2f} s on the video's "
                 f"clock (offset {offset:+.3f} s); the video runs 0…{duration:.2f} s")
        if overlap <= 0:
            raise SourceError(f"the log and the video do not overlap: {where}", where=self.path,
                              fix="check --video-offset (log time = video time + offset) and that the log and the "
                                  "video are of the same flight")
        if duration > 0 and overlap < MIN_COVERAGE * duration:
            self.warnings.append(f"{self.path}: the log covers {overlap / duration:.0%} of the video ({where}); "
                                 "frames outside it hold the nearest logged value")
