"""A video file plus gimbal telemetry (a CSV, or a DJI ``.SRT``) as a Source.

Frames stream through PyAV, one decoded RGB frame at a time; each frame's time is its
presentation timestamp (PTS − first PTS) × time base: seconds from the video's first frame.

Telemetry, found with ``--telemetry FILE`` or beside the video with the same stem
(``flight.mp4`` + ``flight.csv`` / ``flight.SRT``):

- **CSV**, one row per sample, a header naming the columns::

      time_s,gimbal_yaw_deg,gimbal_pitch_deg[,gimbal_roll_deg]
      0.000,12.5,-45.0
      0.100,12.9,-45.2

  ``time_s`` is seconds on the video's clock (0 = first frame). Angles in degrees, DESIGN.md
  convention (yaw positive right, pitch negative down). Accepted aliases: ``time``, ``t``,
  ``timestamp``, ``t_s`` for the time; ``yaw``, ``yaw_deg``, ``gimbal_yaw`` and ``pitch``,
  ``pitch_deg``, ``gimbal_pitch`` (likewise roll) for the angles. An optional ``altitude_m``
  (or ``rel_alt_m``, ``height_m``) column is the aircraft's height above the take-off ground in
  metres: its median over the frames is the flight's hover altitude; an empty or NaN cell there
  leaves the row's angles in.
- **DJI SRT**: see ``flightrl.ingest.sources.srt``.
- **GoPro GPMF**, read from the video file itself when no ``--telemetry`` is given (see
  ``flightrl.ingest.sources.gpmf``): the Karma gimbal's status (or HERO8+ camera orientation)
  and the aircraft's attitude; ``format`` is then ``gpmf``.

``--telemetry none`` ingests the frames alone. Without telemetry the video still ingests:
``selection()["gimbal"]`` is None (a GoPro file whose GPMF track was lost is refused instead).
"""

from __future__ import annotations

import contextlib
import csv
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from flightrl.errors import SourceError, reason
from flightrl.ingest.records import (
    AltitudeRecord,
    AttitudeRecord,
    CommandRecord,
    DetectionRecord,
    GimbalRecord,
    ImageRecord,
    TopicInfo,
)
from flightrl.ingest.sources.select import ROLES
from flightrl.ingest.sources.srt import SRT_HEIGHT, parse_srt_entries, srt_altitude, srt_gimbal

VIDEO_TOPIC = "video"
TELEMETRY_TOPIC = "telemetry"
FLOAT32_MAX = 3.4028234663852886e38
CSV_FORMAT = "time_s,gimbal_yaw_deg,gimbal_pitch_deg[,gimbal_roll_deg] (seconds from the video start, degrees)"
CSV_ALIASES = {
    "time_s": ("time_s", "time", "t", "t_s", "timestamp", "timestamp_s", "seconds"),
    "yaw": ("gimbal_yaw_deg", "yaw_deg", "gimbal_yaw", "yaw"),
    "pitch": ("gimbal_pitch_deg", "pitch_deg", "gimbal_pitch", "pitch"),
    "roll": ("gimbal_roll_deg", "roll_deg", "gimbal_roll", "roll"),
    "altitude": ("altitude_m", "rel_alt_m", "height_m"),
}
ANGLE_ROLES = ("time_s", "yaw", "pitch", "roll")


@dataclass
class Telemetry:
    """What a telemetry file beside a video holds: gimbal angles, and the altitude where it has a column."""

    gimbal: list[GimbalRecord]
    altitude: list[AltitudeRecord] = field(default_factory=list)
    altitude_name: str | None = None
    """The column (or SRT field) the altitude came from."""


def _column(header: list[str], role: str) -> int | None:
    names = [h.strip().lower() for h in header]
    for alias in CSV_ALIASES[role]:
        if alias in names:
            return names.index(alias)
    return None


def _cell(row: list[str], index: int, *, optional: bool) -> float:
    """A cell's number; an empty or missing cell of an optional column (the altitude) is a gap (NaN)."""
    if optional and (index >= len(row) or not row[index].strip()):
        return math.nan
    return float(row[index])


def read_telemetry_csv(path: str | Path) -> Telemetry:
    """Gimbal angles (and the altitude column's samples) from a telemetry CSV (format in the module
    docstring), sorted by time."""
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError as err:
        raise SourceError("telemetry file not found", where=path, fix="check the --telemetry path") from err
    if not rows:
        raise SourceError("telemetry CSV is empty", where=path, fix=f"write the columns {CSV_FORMAT}")
    header = rows[0]
    cols = {role: _column(header, role) for role in CSV_ALIASES}
    missing = [role for role in ("time_s", "yaw", "pitch") if cols[role] is None]
    if missing:
        raise SourceError(f"telemetry CSV has no {'/'.join(missing)} column (header: {','.join(header)})",
                          where=path, fix=f"name the columns {CSV_FORMAT}")
    records, altitude = [], []
    for line, row in enumerate(rows[1:], start=2):
        if not any(cell.strip() for cell in row):
            continue
        try:
            values = {role: _cell(row, i, optional=role == "altitude") for role, i in cols.items() if i is not None}
        except (ValueError, IndexError) as err:
            raise SourceError(f"line {line} is not numeric: {','.join(row)}", where=path,
                              fix=f"each row must hold numbers for {CSV_FORMAT}") from err
        if math.isfinite(values["time_s"]) and math.isfinite(values.get("altitude", math.nan)):
            altitude.append(AltitudeRecord(t=values["time_s"], altitude_m=values["altitude"]))
        if not all(math.isfinite(v) for role, v in values.items() if role in ANGLE_ROLES):
            continue  # a gap in the log; sync interpolates across it
        if any(abs(v) > FLOAT32_MAX for role, v in values.items() if role in ANGLE_ROLES):
            raise SourceError(f"line {line} holds a value beyond what a dataset can store (float32, "
                              f"±{FLOAT32_MAX:.3g}): {','.join(row)}", where=path,
                              fix=f"each row must hold seconds and degrees: {CSV_FORMAT}")
        records.append(GimbalRecord(t=values["time_s"], yaw_deg=values["yaw"], pitch_deg=values["pitch"],
                                    roll_deg=values.get("roll", 0.0)))
    if not records:
        raise SourceError("telemetry CSV holds no rows of finite angles under its header", where=path,
                          fix=f"write one row per sample under the header: {CSV_FORMAT}")
    records.sort(key=lambda r: r.t)
    altitude.sort(key=lambda r: r.t)
    name = header[cols["altitude"]].strip() if cols["altitude"] is not None else None
    return Telemetry(records, altitude, name)


def read_telemetry(path: Path) -> Telemetry:
    """A telemetry file by its suffix: a DJI ``.SRT`` (its H / rel_alt height) or a CSV."""
    if path.suffix.lower() != ".srt":
        return read_telemetry_csv(path)
    entries = parse_srt_entries(path)
    altitude = srt_altitude(entries)
    return Telemetry(srt_gimbal(entries), altitude, SRT_HEIGHT if altitude else None)


def find_telemetry(video: Path) -> Path | None:
    """A telemetry file beside the video with the same stem (.csv, .srt, .SRT), if there is one."""
    for suffix in (".csv", ".CSV", ".srt", ".SRT"):
        candidate = video.with_suffix(suffix)
        if candidate.exists():
            return candidate
    return None


NO_TELEMETRY = "none"
"""``--telemetry none``: the frames alone (fixed angles), no GPMF or file beside the video read."""


class VideoSource:
    format = "video"

    def __init__(self, path: str | Path, overrides=None):
        self.path = str(path)
        self.overrides = overrides
        telemetry = getattr(overrides, "telemetry", None)
        self.no_telemetry = telemetry == NO_TELEMETRY
        if telemetry and not self.no_telemetry and not Path(telemetry).exists():
            raise SourceError("telemetry file not found", where=telemetry, fix="check the --telemetry path")
        self.telemetry = Path(telemetry) if telemetry and not self.no_telemetry else None
        self._container = None
        self._gimbal: list[GimbalRecord] | None = None
        self._altitude: list[AltitudeRecord] = []
        self.altitude_name: str | None = None
        """The telemetry's altitude column (or SRT field), where it has one."""
        self.gpmf = None
        """The GPMF content (``flightlog.LogContent``) when the telemetry came from the file itself."""

    def __enter__(self) -> VideoSource:
        import av

        try:
            self._container = av.open(self.path)
        except Exception as err:  # PyAV raises InvalidDataError, FileNotFoundError, ...
            raise SourceError(f"cannot open video: {reason(err, 240)}", where=self.path,
                              fix="the file is damaged or not a video; check it plays") from err
        if not self._container.streams.video:
            self._container.close()
            raise SourceError("the file has no video stream", where=self.path, fix="pass a video file")
        if self._container.streams.video[0].codec_context is None:  # a damaged header: no codec to decode with
            self._container.close()
            raise SourceError("the video stream names no codec that can decode it", where=self.path,
                              fix="the file is damaged; re-copy it or re-encode it with ffmpeg")
        for role in ROLES:
            if getattr(self.overrides, role, None):
                self.close()
                raise SourceError(f"--{role}-topic does not apply to a video file", where=self.path,
                                  fix="a video's gimbal angles and altitude come from --telemetry FILE.csv|FILE.SRT "
                                      "(the CSV's altitude_m column, the SRT's height)")
        try:
            self._read_telemetry()
        except BaseException:
            self.close()
            raise
        return self

    def _read_telemetry(self) -> None:
        """--telemetry FILE, else the file's own GPMF track, else a CSV / SRT beside the video."""
        if self.no_telemetry:
            return
        if self.telemetry is None:
            from flightrl.ingest.sources.gpmf import read_gpmf

            self.gpmf = read_gpmf(self.path, self._container)
            if self.gpmf is not None:
                self.format = "gpmf"
                self._gimbal = list(self.gpmf.gimbal)
                return
            self.telemetry = find_telemetry(Path(self.path))
        if self.telemetry is not None:
            telemetry = read_telemetry(self.telemetry)
            self._gimbal, self._altitude, self.altitude_name = telemetry.gimbal, telemetry.altitude, telemetry.altitude_name

    def close(self) -> None:
        if self._container is not None:
            self._container.close()
            self._container = None

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def _stream(self):
        if self._container is None:
            raise RuntimeError("open the source with `with open_source(...) as src:` first")
        return self._container.streams.video[0]

    @property
    def fps(self) -> float:
        rate = self._stream.average_rate or self._stream.guessed_rate
        return float(rate) if rate else 0.0

    def frame_count(self) -> int:
        stream = self._stream
        if stream.frames:
            return int(stream.frames)
        duration = float(stream.duration * stream.time_base) if stream.duration else 0.0
        return int(round(duration * self.fps))

    def topics(self) -> list[TopicInfo]:
        stream = self._stream
        topics = [TopicInfo(name=VIDEO_TOPIC, msgtype=f"video/{stream.codec_context.name}",
                            count=self.frame_count(), rate_hz=self.fps, role="image",
                            why=f"the video's frames ({stream.codec_context.width}×{stream.codec_context.height})")]
        if self.gpmf is not None:
            return topics + list(self.gpmf.messages)
        if self._gimbal is not None:
            span = self._gimbal[-1].t - self._gimbal[0].t if len(self._gimbal) > 1 else 0.0
            rate = (len(self._gimbal) - 1) / span if span > 0 else 0.0
            topics.append(TopicInfo(name=TELEMETRY_TOPIC, msgtype=f"telemetry/{self.telemetry.suffix.lstrip('.')}",
                                    count=len(self._gimbal), rate_hz=rate, role="gimbal" if self._gimbal else None,
                                    why=(f"gimbal angles from {self.telemetry}" if self._gimbal
                                         else f"{self.telemetry} holds no gimbal angles") + self._altitude_why()))
        return topics

    def selection(self) -> dict[str, str | None]:
        if self.gpmf is not None:
            return {**self.gpmf.selection(), "image": VIDEO_TOPIC}
        return {"image": VIDEO_TOPIC, "gimbal": TELEMETRY_TOPIC if self._gimbal else None,
                "detections": None, "command": None, **({"altitude": TELEMETRY_TOPIC} if self._altitude else {})}

    def _altitude_why(self) -> str:
        if self._altitude:
            return f"; altitude from its {self.altitude_name} column" if self.altitude_name != SRT_HEIGHT else \
                f"; altitude from its {SRT_HEIGHT} height"
        return "; no altitude column (altitude_m, rel_alt_m, height_m)" if self.telemetry.suffix.lower() != ".srt" \
            else "; no height (H, rel_alt)"

    def altitude(self) -> list[AltitudeRecord]:
        """The telemetry's relative altitude samples (metres), if it has them."""
        return list(self._altitude)

    @property
    def notes(self) -> list[str]:
        return list(self.gpmf.notes) if self.gpmf is not None else []

    @property
    def angle_message(self) -> str | None:
        return self.gpmf.gimbal_message if self.gpmf is not None and self._gimbal else None

    @property
    def angle_units(self) -> str | None:
        return self.gpmf.angle_units if self.gpmf is not None and self._gimbal else None

    @property
    def aircraft_message(self) -> str | None:
        return self.gpmf.aircraft_message if self.gpmf is not None and self.gpmf.aircraft else None

    @property
    def angles_kind(self) -> str | None:
        return self.gpmf.angles_kind if self.gpmf is not None and self._gimbal else None

    def aircraft(self) -> list[AttitudeRecord]:
        return list(self.gpmf.aircraft) if self.gpmf is not None else []

    def images(self) -> Iterator[ImageRecord]:
        stream = self._stream
        if stream.thread_type != "AUTO":
            with contextlib.suppress(RuntimeError):  # read before (a log's offset estimate): codec open
                stream.thread_type = "AUTO"
        try:
            self._container.seek(0)
        except Exception as err:  # a damaged index: PyAV raises its own OSError subclasses
            raise SourceError(f"the video cannot be read from its start: {reason(err)}", where=self.path,
                              fix="the file is damaged; re-copy it or re-encode it with ffmpeg") from err
        start = stream.start_time or 0  # PTS of the first frame: the telemetry's t = 0
        try:
            for index, frame in enumerate(self._container.decode(stream)):
                pts = frame.pts if frame.pts is not None else start + round(index / (self.fps or 30.0)
                                                                               / stream.time_base)
                t = float((pts - start) * stream.time_base)
                yield ImageRecord(t=t, data=frame.to_ndarray(format="rgb24"), encoding="rgb8")
        except Exception as err:
            if isinstance(err, SourceError | GeneratorExit):
                raise
            raise SourceError(f"decoding the video failed: {reason(err)}", where=self.path,
                              fix="the file is damaged; re-copy it or re-encode it with ffmpeg") from err

    def image_size(self) -> tuple[int, int]:
        ctx = self._stream.codec_context
        return int(ctx.width), int(ctx.height)

    def gimbal(self) -> list[GimbalRecord]:
        return list(self._gimbal or [])

    def commands(self) -> list[CommandRecord]:
        return []

    def detections(self) -> list[DetectionRecord]:
        return []
