"""GoPro GPMF telemetry read from the MP4 itself: the KLV stream of its ``GoPro MET`` data track.

GoPro cameras write a timed metadata track (handler ``GoPro MET``, codec tag ``gpmd``) beside
the video: one packet per ~1 s, each a GPMF KLV tree (gopro/gpmf-parser's ``docs/README.md``):
an 8-byte header per item (FourCC key, type char, struct size, big-endian repeat count), the
payload padded to 4 bytes, type 0 nesting further items. Sticky items before a stream's data
(``SCAL`` scale, ``TYPE`` of a complex ``?`` struct, ``STNM`` name, ``UNIT``/``SIUN`` units)
apply to it. PyPI's GPMF readers were not sound for this (unmaintained since 2020, or
GPS/IMU-only), so the KLV walk is here: small, and checked against the Karma sample.

What is taken, with the samples of a packet spread evenly over its duration (the packet's
time is the video's clock, so no offset is needed):

- **gimbal**: the Karma's ``CYTS`` (Coyote, the Karma gimbal, status: its three ``rad``
  fields as roll, pitch, yaw, as the derived ROS bag of the same flight holds them, the yaw
  relative to the aircraft); else HERO8+ ``CORI`` (camera orientation quaternion w, x, y, z
  relative to the camera at the start of the capture; with ``IORI``, the image's orientation
  relative to the camera body, the product of the two), Z-Y-X Euler like ``flightlog``.
- **aircraft**: the Karma's ``ATTD`` attitude (its roll, pitch, yaw ``rad`` fields).
- GPS (``GPS5``/``GPS9``, ``GPRI``, ``GLPI``) and IMU (``ACCL``, ``GYRO``) are listed by
  ``inspect`` and not part of the dataset.

A file whose metadata says GoPro but that has no GPMF track (remuxing and most editors drop
it) is refused, naming the fix: the camera's original file, ``--telemetry FILE``, or
``--telemetry none`` for fixed angles.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

from flightrl.errors import SourceError
from flightrl.ingest.sources.flightlog import (
    LogContent,
    attitude_records,
    gimbal_records,
    quaternion_product,
    quaternion_to_euler_deg,
    topic,
)

# GPMF type char -> struct code (big-endian); 'q'/'Q' are fixed point (Q15.16, Q31.32).
TYPES = {"b": "b", "B": "B", "c": "c", "d": "d", "f": "f", "F": "4s", "G": "16s", "j": "q", "J": "Q", "l": "i",
         "L": "I", "q": "i", "Q": "q", "s": "h", "S": "H", "U": "16s"}
FIXED_POINT = {"q": 1 / 65536.0, "Q": 1 / 4294967296.0}
STICKY = {"SCAL", "TYPE", "STNM", "UNIT", "SIUN", "TSMP", "TICK", "TOCK", "EMPT", "STMP", "TIMO", "ORIN", "ORIO",
          "MTRX", "DVID", "DVNM", "TMPC", "RMRK"}
GPS = {"GPS5", "GPS9", "GPRI", "GLPI"}
IMU = {"ACCL", "GYRO", "MAGN", "GRAV"}
GOPRO_MARKS = ("GoPro AVC", "GoPro H.265", "GoPro HEVC", "GoPro MET", "GoPro TCD")
GPMF_FIX = ("ingest the camera's original MP4 (remuxing and most editors drop the GPMF track), or pass "
            "--telemetry FILE.csv, or --telemetry none for fixed angles")


@dataclass
class Klv:
    key: str
    type: str
    size: int
    repeat: int
    payload: bytes
    children: list = field(default_factory=list)


def parse_klv(buf: bytes) -> list[Klv]:
    """The KLV items of a GPMF payload, nested items as ``children``; a truncated tail is dropped."""
    items, at = [], 0
    while at + 8 <= len(buf):
        key = buf[at:at + 4].decode("latin-1")
        kind, size, repeat = buf[at + 4], buf[at + 5], struct.unpack_from(">H", buf, at + 6)[0]
        length = size * repeat
        payload = bytes(buf[at + 8:at + 8 + length])
        if len(payload) < length or not key.strip("\0"):
            break
        item = Klv(key=key, type=chr(kind) if kind else "\0", size=size, repeat=repeat, payload=payload)
        if kind == 0:
            item.children = parse_klv(payload)
        items.append(item)
        at += 8 + ((length + 3) & ~3)
    return items


def _text(item: Klv) -> str:
    return item.payload.split(b"\0")[0].decode("latin-1", "replace")


def decode(item: Klv, type_string: str | None = None) -> np.ndarray:
    """An item's samples as a float (repeat, fields) array; ``type_string`` is TYPE for ``?`` items."""
    chars = list(type_string) if item.type == "?" and type_string else [item.type]
    codes = [TYPES.get(c) for c in chars]
    if not item.repeat or not item.size or any(c is None or c.endswith("s") or c == "c" for c in codes):
        return np.empty((0, 0))
    per = struct.calcsize(">" + "".join(codes))
    fields = len(codes) * (item.size // per) if item.type != "?" else len(codes)
    fmt = ">" + "".join(codes) * (fields // len(codes))
    if struct.calcsize(fmt) != item.size:
        return np.empty((0, 0))
    rows = [struct.unpack_from(fmt, item.payload, i * item.size) for i in range(item.repeat)]
    values = np.array(rows, dtype=np.float64).reshape(item.repeat, -1)
    for j, c in enumerate(chars * (values.shape[1] // len(chars))):
        values[:, j] *= FIXED_POINT.get(c, 1.0)
    return values


def _scaled(values: np.ndarray, scal: np.ndarray | None) -> np.ndarray:
    if scal is None or not scal.size:
        return values
    scale = scal.reshape(-1)
    if scale.size == 1 or scale.size == values.shape[1]:
        return values / np.where(scale == 0, 1.0, scale)
    return values


def _units(sticky: dict) -> list[str]:
    item = sticky.get("UNIT") or sticky.get("SIUN")
    if item is None or item.size == 0:
        return []
    return [item.payload[i * item.size:(i + 1) * item.size].split(b"\0")[0].decode("latin-1")
            for i in range(item.repeat)]


@dataclass
class Stream:
    """One GPMF data stream over the whole file: samples (t, fields) on the video clock."""

    key: str
    name: str = ""
    device: str = ""
    units: list[str] = field(default_factory=list)
    times: list[np.ndarray] = field(default_factory=list)
    values: list[np.ndarray] = field(default_factory=list)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.values:
            return np.empty(0), np.empty((0, 0))
        width = max(v.shape[1] for v in self.values)
        keep = [(t, v) for t, v in zip(self.times, self.values, strict=True) if v.shape[1] == width]
        return np.concatenate([t for t, _ in keep]), np.concatenate([v for _, v in keep])


def _collect(items: list[Klv], t0: float, duration: float, streams: dict[str, Stream], device: str = "") -> None:
    for item in items:
        if item.key == "DEVC":
            name = next((_text(c) for c in item.children if c.key == "DVNM"), device)
            _collect(item.children, t0, duration, streams, name)
        elif item.key == "STRM":
            _stream(item.children, t0, duration, streams, device)


def _stream(children: list[Klv], t0: float, duration: float, streams: dict[str, Stream], device: str) -> None:
    sticky: dict[str, Klv] = {}
    for item in children:
        if item.key in STICKY or item.type == "\0":
            sticky[item.key] = item
            continue
        type_string = _text(sticky["TYPE"]) if "TYPE" in sticky else None
        values = decode(item, type_string)
        if not values.size:
            continue
        scal = decode(sticky["SCAL"]) if "SCAL" in sticky else None
        values = _scaled(values, scal)
        n = len(values)
        stream = streams.setdefault(item.key, Stream(key=item.key, device=device))
        stream.name = _text(sticky["STNM"]) if "STNM" in sticky else stream.name
        stream.units = _units(sticky) or stream.units
        stream.times.append(t0 + duration * np.arange(n) / n)
        stream.values.append(values)


def find_track(container):
    """The GPMF data stream of an opened PyAV container, or None."""
    for stream in container.streams:
        if stream.type == "data" and "GoPro MET" in stream.metadata.get("handler_name", ""):
            return stream
    return None


def looks_like_gopro(container) -> bool:
    """Whether the file's metadata names a GoPro camera (handler names, firmware, encoder)."""
    marks = [container.metadata.get("firmware", ""), container.metadata.get("encoder", "")]
    for stream in container.streams:
        marks += [stream.metadata.get("handler_name", ""), stream.metadata.get("encoder", "")]
    return any(m in text for text in marks for m in GOPRO_MARKS) or \
        str(container.metadata.get("firmware", "")).startswith(("HD", "H1", "H2"))


def read_streams(container, track) -> dict[str, Stream]:
    """Every data stream of the GPMF track, on the video's clock (seconds from its first frame)."""
    video = container.streams.video[0]
    video_start = float((video.start_time or 0) * video.time_base)
    streams: dict[str, Stream] = {}
    packets = [(p.pts, p.duration, bytes(p)) for p in container.demux(track) if p.size]
    container.seek(0)
    base = track.time_base
    for k, (pts, duration, payload) in enumerate(packets):
        if pts is None:
            continue
        t0 = float(pts * base) - video_start
        if not duration and k + 1 < len(packets) and packets[k + 1][0] is not None:
            duration = packets[k + 1][0] - pts
        _collect(parse_klv(payload), t0, float((duration or 0) * base) or 1.0, streams)
    return streams


def _angle_columns(stream: Stream) -> list[int]:
    """Columns whose unit is radians (CYTS / ATTD angles), in order."""
    return [i for i, u in enumerate(stream.units) if u.strip() == "rad"]


def _quaternions(stream: Stream) -> tuple[np.ndarray, np.ndarray]:
    t, v = stream.arrays()
    return t, v[:, :4] if v.ndim == 2 and v.shape[1] >= 4 else np.empty((0, 4))


def gpmf_content(path: str, streams: dict[str, Stream]) -> LogContent:
    """What ingest takes from the GPMF streams (see the module docstring)."""
    log = LogContent(path=path, format="gpmf", clock="the video's clock (GPMF packets are timed with the frames)")
    roles: dict[str, tuple[str, str]] = {}
    if "ATTD" in streams and len(cols := _angle_columns(streams["ATTD"])) >= 3:
        t, v = streams["ATTD"].arrays()
        log.aircraft = attitude_records(t, *(np.degrees(v[:, c]) for c in cols[:3]))
        log.aircraft_message = "ATTD"
        roles["ATTD"] = ("aircraft", "the Karma's attitude (roll, pitch, yaw rad)")
    if "CYTS" in streams and len(cols := _angle_columns(streams["CYTS"])) >= 3:
        t, v = streams["CYTS"].arrays()
        roll, pitch, yaw = (np.degrees(v[:, c]) for c in cols[:3])
        log.gimbal = gimbal_records(t, yaw, pitch, roll)
        log.gimbal_message, log.angles_kind, log.angle_units = "CYTS", "measured", "rad"
        roles["CYTS"] = ("gimbal", "the Karma gimbal's status angles (roll, pitch, yaw rad)")
    elif "CORI" in streams:
        t, q = _quaternions(streams["CORI"])
        how = "camera orientation relative to the capture's start (CORI)"
        if "IORI" in streams:
            ti, qi = _quaternions(streams["IORI"])
            if len(ti) == len(t):
                q, how = quaternion_product(q, qi), "image orientation (CORI × IORI) relative to the capture's start"
                roles["IORI"] = ("gimbal", "combined with CORI: the image's orientation in the camera body")
        roll, pitch, yaw = quaternion_to_euler_deg(*q.T)
        log.gimbal = gimbal_records(t, yaw, pitch, roll)
        log.gimbal_message, log.angles_kind = "CORI", "measured"
        log.notes.append(f"gimbal angles are the {how}: relative angles, not a gimbal's")
        roles["CORI"] = ("gimbal", how)
    if not log.gimbal:
        log.notes.append("the GPMF track has no gimbal status (CYTS) or camera orientation (CORI): ingest records "
                         "fixed angles (--fixed-angles YAW PITCH)")
    for key, stream in sorted(streams.items()):
        t, _ = stream.arrays()
        role, why = roles.get(key, (None, _why(key)))
        label = f"{stream.device}: {stream.name}" if stream.name else stream.device
        log.messages.append(topic(key, f"gpmf/{key}" + (f" ({label})" if label else ""), t, role, why))
    return log


def _why(key: str) -> str:
    if key in GPS:
        return "not used: GPS (no dataset feature)"
    if key in IMU:
        return "not used: IMU (no dataset feature)"
    return "not used (no role for this stream)"


def read_gpmf(path: str, container) -> LogContent | None:
    """The GPMF content of an opened video, None without a GPMF track (SourceError for a GoPro file)."""
    track = find_track(container)
    if track is None:
        if looks_like_gopro(container):
            raise SourceError("a GoPro video without its GPMF telemetry track", where=path, fix=GPMF_FIX)
        return None
    streams = read_streams(container, track)
    if not streams:
        raise SourceError("the GPMF track holds no telemetry (damaged or empty)", where=path, fix=GPMF_FIX)
    return gpmf_content(path, streams)
