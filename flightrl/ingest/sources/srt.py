"""DJI ``.SRT`` subtitle telemetry: gimbal angles (and position, altitude, camera settings) per entry.

DJI aircraft write a subtitle file beside each video; each entry covers a stretch of the video
(``00:15:04,904 --> 00:15:05,905``) and its text holds telemetry. Formats differ by model;
this parser reads the ``key (a, b, c)`` / ``[key : value]`` fields where it finds them:

- ``G.PRY (pitch°, roll°, yaw°)``: the gimbal's pitch, roll and yaw (Phantom 4 RTK, Mavic 2
  and others). Pitch 0 at the horizon, negative down, as DESIGN.md. Yaw is DJI's gimbal yaw,
  a compass heading (degrees, positive clockwise): kept as written; ``F.PRY`` holds the
  aircraft's (pitch, roll, yaw), from which a yaw relative to the aircraft follows.
- ``gb_yaw`` / ``gb_pitch`` / ``gb_roll`` (``[gb_yaw : -76.0 gb_pitch : -27.3 ...]``, newer models).
- ``GPS (lon, lat, alt)``, ``H 17.39m`` (height above home), ``[latitude : ...]`` /
  ``[altitude: ...]`` (newer models, above sea level), kept in ``SrtEntry``; the height above home
  (``H`` or ``[rel_alt: ...]``) is the flight's altitude (``srt_altitude``), the sea-level one is not.

Entries without gimbal angles (many models log none) are kept in ``parse_srt_entries`` and
left out of ``parse_srt``. Times are the entry's start, in seconds from the video's start.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from flightrl.errors import SourceError
from flightrl.ingest.records import AltitudeRecord, GimbalRecord

_TIME = re.compile(r"(-?\d+):(\d\d):(\d\d)[,.](\d{1,3})\s*-->\s*(-?\d+):(\d\d):(\d\d)[,.](\d{1,3})")
_NUMBER = r"[-+]?\d+(?:\.\d+)?"
_TRIPLE = rf"\(\s*({_NUMBER})°?\s*,\s*({_NUMBER})°?\s*,\s*({_NUMBER})°?\s*m?\)"
_GIMBAL_PRY = re.compile(rf"G\.PRY\s*{_TRIPLE}")
_FLIGHT_PRY = re.compile(rf"F\.PRY\s*{_TRIPLE}")
_GPS = re.compile(rf"GPS\s*{_TRIPLE}")
_HEIGHT = re.compile(rf"(?<![.\w])H\s+({_NUMBER})m")
_BRACKET = re.compile(rf"\[?\s*(\w+)\s*:\s*({_NUMBER})")
SRT_HEIGHT = "H/rel_alt"
"""How the metadata names an SRT's height above home (``H 17.39m`` or ``[rel_alt: 17.39 ...]``)."""


@dataclass(frozen=True)
class SrtEntry:
    """One subtitle entry's telemetry; fields the entry lacks are None."""

    index: int
    t_start: float
    t_end: float
    gimbal_pitch_deg: float | None = None
    gimbal_roll_deg: float | None = None
    gimbal_yaw_deg: float | None = None
    aircraft_pitch_deg: float | None = None
    aircraft_roll_deg: float | None = None
    aircraft_yaw_deg: float | None = None
    latitude: float | None = None
    longitude: float | None = None
    altitude_m: float | None = None
    height_m: float | None = None


def _seconds(h: str, m: str, s: str, ms: str) -> float:
    return int(h) * 3600 + int(m) * 60 + int(s) + int(ms.ljust(3, "0")) / 1000.0


def _parse_entry(index: int, times: re.Match, text: str) -> SrtEntry:
    values: dict[str, float | None] = {}
    if m := _GIMBAL_PRY.search(text):
        values.update(gimbal_pitch_deg=float(m[1]), gimbal_roll_deg=float(m[2]), gimbal_yaw_deg=float(m[3]))
    if m := _FLIGHT_PRY.search(text):
        values.update(aircraft_pitch_deg=float(m[1]), aircraft_roll_deg=float(m[2]),
                      aircraft_yaw_deg=float(m[3]))
    if m := _GPS.search(text):  # DJI writes GPS (longitude, latitude, satellites or altitude)
        values.update(longitude=float(m[1]), latitude=float(m[2]))
    if m := _HEIGHT.search(text):
        values["height_m"] = float(m[1])
    brackets = {k.lower(): float(v) for k, v in _BRACKET.findall(text)}
    for key, field in (("gb_pitch", "gimbal_pitch_deg"), ("gb_roll", "gimbal_roll_deg"),
                       ("gb_yaw", "gimbal_yaw_deg"), ("latitude", "latitude"), ("longitude", "longitude"),
                       ("longtitude", "longitude"), ("altitude", "altitude_m"), ("rel_alt", "height_m")):
        if key in brackets and values.get(field) is None:
            values[field] = brackets[key]
    return SrtEntry(index=index, t_start=_seconds(*times.groups()[:4]), t_end=_seconds(*times.groups()[4:]),
                    **values)


def parse_srt_entries(path: str | Path) -> list[SrtEntry]:
    """Every entry of a DJI ``.SRT`` file, in file order."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig", errors="replace")
    except FileNotFoundError as err:
        raise SourceError("telemetry file not found", where=path, fix="check the --telemetry path") from err
    entries = []
    for block in re.split(r"\r?\n\s*\r?\n", text.strip()):
        lines = block.strip().splitlines()
        for i, line in enumerate(lines):
            if times := _TIME.search(line):
                index = int(lines[0]) if i > 0 and lines[0].strip().isdigit() else len(entries) + 1
                if "-" in times[1] or "-" in times[5]:
                    raise SourceError(f"entry {index} has a negative time ({times[0]})", where=path,
                                      fix="subtitle times count from the video's start and cannot be negative; "
                                          "fix or remove that entry")
                entries.append(_parse_entry(index, times, "\n".join(lines[i + 1:])))
                break
    if not entries:
        raise SourceError("no subtitle entries (`00:00:01,000 --> 00:00:02,000` lines) found", where=path,
                          fix="pass the DJI .SRT file written beside the video")
    return entries


def parse_srt(path: str | Path) -> list[GimbalRecord]:
    """The gimbal angles of a DJI ``.SRT`` file: one record per entry that holds them.

    ``t`` is the entry's start (seconds into the video); angles in degrees as DJI writes them
    (pitch negative down; yaw is the gimbal's compass heading, see the module docstring).
    """
    return srt_gimbal(parse_srt_entries(path))


def srt_gimbal(entries: list[SrtEntry]) -> list[GimbalRecord]:
    """One gimbal record per entry that holds both angles (see ``parse_srt``)."""
    return [GimbalRecord(t=e.t_start, yaw_deg=e.gimbal_yaw_deg, pitch_deg=e.gimbal_pitch_deg,
                         roll_deg=e.gimbal_roll_deg or 0.0)
            for e in entries if e.gimbal_yaw_deg is not None and e.gimbal_pitch_deg is not None]


def srt_altitude(entries: list[SrtEntry]) -> list[AltitudeRecord]:
    """The height above home (``H`` / ``rel_alt``, metres) of every entry that holds it, at the entry's
    start: the hover height. The ``altitude`` field is above sea level and is not used."""
    return [AltitudeRecord(t=e.t_start, altitude_m=e.height_m) for e in entries if e.height_m is not None]
