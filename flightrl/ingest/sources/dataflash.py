"""ArduPilot DataFlash logs (``.bin``) through pymavlink's ``DFReader``: ``MNT`` and ``ATT``.

``MNT`` (the mount, ``libraries/AP_Mount/LogStructure.h``) has had three field layouts; each is
found by its column names:

| layout | measured | desired (commanded) | units |
|---|---|---|---|
| current (4.3+) | ``Roll, Pitch, YawB, YawE`` | ``DRoll, DPitch, DYawB, DYawE`` | degrees (float) |
| older | ``Roll, Pitch, YawB, YawE`` | ``DesRoll, DesPitch, DesYawB, DesYawE`` | degrees (float) |
| oldest | ``MR, MP, MY`` | ``TR, TP, TY`` | centidegrees (int16; yaw uint16 0…36000) |

Integer columns are centidegrees (divided by 100); DataFlash's own centidegree types (``c``,
``C``) are scaled by pymavlink already. ArduPilot's mount signs are flightrl's (pitch negative
down, yaw positive clockwise). ``YawB`` is relative to the vehicle (flightrl's yaw); where it is
NaN, ``YawE`` (a heading) minus ``ATT.Yaw`` is used. Measured angles are preferred; a log whose
mount reports none (NaN) gives the desired ones, recorded as commanded. ``ATT``'s ``Roll``,
``Pitch``, ``Yaw`` (degrees) are the aircraft's attitude. Times are ``TimeUS`` (µs since boot).

pymavlink prints a "bad header" line on stderr for every junk byte (from its C indexer, past
Python's ``sys.stderr``): those are captured and counted into one warning. A file cut
mid-message, which pymavlink reads without complaint, is found by the last message's length.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from flightrl.errors import SourceError
from flightrl.ingest.records import TopicInfo
from flightrl.ingest.sources.flightlog import (
    LogContent,
    attitude_records,
    captured_output,
    cut_warning,
    gimbal_records,
    require_magic,
    wrap180,
)

MAGIC = b"\xa3\x95\x80"  # every DataFlash log opens with the FMT record describing FMT
FIX = "pass an ArduPilot DataFlash .bin log (the file is damaged or of another kind)"
LAYOUTS = {  # name: (measured roll, pitch, body yaw, earth yaw), (desired ...)
    "current": (("Roll", "Pitch", "YawB", "YawE"), ("DRoll", "DPitch", "DYawB", "DYawE")),
    "older": (("Roll", "Pitch", "YawB", "YawE"), ("DesRoll", "DesPitch", "DesYawB", "DesYawE")),
    "oldest": (("MR", "MP", "MY", None), ("TR", "TP", "TY", None)),
}
INTEGER_FORMATS = set("bBhHiIqQ")


def mnt_layout(columns: list[str]) -> str | None:
    if "DRoll" in columns:
        return "current"
    if "DesRoll" in columns:
        return "older"
    if "MR" in columns and "TR" in columns:
        return "oldest"
    return None


def _time_s(msg) -> float:
    fields = msg.get_fieldnames()
    if "TimeUS" in fields:
        return msg.TimeUS * 1e-6
    return msg.TimeMS * 1e-3 if "TimeMS" in fields else float("nan")


def _read_all(reader, name: str) -> list:
    if name not in reader.name_to_id:
        return []
    reader.rewind()
    out = []
    while (msg := reader.recv_match(type=name)) is not None:
        out.append(msg)
    return out


def _column(messages: list, fmt, name: str | None) -> np.ndarray:
    """A column as float degrees (NaN where absent); integer columns are centidegrees."""
    if name is None or name not in fmt.columns:
        return np.full(len(messages), np.nan)
    values = np.array([getattr(m, name) for m in messages], dtype=np.float64)
    if fmt.msg_fmts[fmt.colhash[name]] in INTEGER_FORMATS:
        values = values / 100.0
    return values


def _first_instance(messages: list) -> list:
    if messages and "I" in messages[0].get_fieldnames():
        first = messages[0].I
        return [m for m in messages if first == m.I]
    return messages


def _mount(log: LogContent, reader, notes: list[str]) -> str | None:
    """Fill the gimbal records from MNT; returns the layout found (None without MNT)."""
    messages = _first_instance(_read_all(reader, "MNT"))
    if not messages:
        log.notes.append("no MNT messages: the mount was not logged (LOG_BITMASK) or the aircraft has none; "
                         "ingest records fixed angles (--fixed-angles YAW PITCH)")
        return None
    fmt = reader.formats[reader.name_to_id["MNT"]]
    layout = mnt_layout(fmt.columns)
    if layout is None:
        log.notes.append(f"MNT has an unknown layout ({','.join(fmt.columns)}): not used")
        return None
    t = np.array([_time_s(m) for m in messages])
    measured, desired = LAYOUTS[layout]
    kind, names = "measured", measured
    if not np.isfinite(_column(messages, fmt, measured[1])).any():
        kind, names = "commanded", desired
        notes.append(f"MNT ({layout} layout) holds no measured angles: the desired ones ({', '.join(desired[:3])}) "
                     "are used as commanded angles")
    roll, pitch, yaw_b, yaw_e = (_column(messages, fmt, n) for n in names)
    earth = ~np.isfinite(yaw_b) & np.isfinite(yaw_e)
    yaw = np.where(earth, yaw_e, wrap180(yaw_b))
    log.gimbal = gimbal_records(t, yaw, pitch, roll, earth_yaw=earth, aircraft=log.aircraft, notes=notes, what="MNT")
    log.gimbal_message, log.angles_kind = "MNT", kind
    log.angle_units = "cdeg" if fmt.msg_fmts[fmt.colhash[names[1]]] in INTEGER_FORMATS else "deg"
    return layout


def _messages(reader, log: LogContent, layout: str | None) -> list[TopicInfo]:
    """Every message type with its count and rate (from the first and last TimeUS of each)."""
    rows = []
    for type_id, offsets in enumerate(reader.offsets):
        name = reader.id_to_name.get(type_id)
        if name is None or not len(offsets):
            continue
        fmt = reader.formats[type_id]
        rate = 0.0
        if fmt.columns[:1] == ["TimeUS"] and fmt.msg_fmts[:1] == ["Q"] and len(offsets) > 1:
            first, last = (struct.unpack_from("<Q", reader.data_map, int(o) + 3)[0] for o in (offsets[0], offsets[-1]))
            rate = (len(offsets) - 1) / ((last - first) * 1e-6) if last > first else 0.0
        role, why = None, "not used (no role for this message)"
        if name == "MNT" and log.gimbal:
            role, why = "gimbal", f"the mount's {log.angles_kind} angles ({layout} layout)"
        elif name == "ATT" and log.aircraft:
            role, why = "aircraft", "the aircraft's attitude (Roll, Pitch, Yaw degrees)"
        rows.append(TopicInfo(name=name, msgtype=f"dataflash/{name}", count=len(offsets), rate_hz=rate, role=role,
                              why=why))
    return rows


def _cut_at(reader) -> int | None:
    """Offset of a message that runs past the end of the file, else None."""
    worst = None
    for type_id, offsets in enumerate(reader.offsets):
        if len(offsets) and type_id in reader.formats:
            last = int(offsets[-1])
            if last + reader.formats[type_id].len > reader.data_len:
                worst = last if worst is None else min(worst, last)
    return worst


def read_dataflash(path: str | Path) -> LogContent:
    """An ArduPilot DataFlash log's messages and records (see the module docstring)."""
    from pymavlink import DFReader

    size = require_magic(path, MAGIC, "ArduPilot DataFlash log", FIX)
    log = LogContent(path=str(path), format="dataflash", clock="seconds since boot")
    with captured_output() as printed:
        try:
            reader = DFReader.DFReader_binary(str(path))
            log.aircraft = _attitude(reader)
            layout = _mount(log, reader, log.notes)
        except Exception as err:  # pymavlink raises many kinds on a damaged file
            raise SourceError(f"pymavlink cannot read it: {err}", where=path, fix=FIX) from err
    bad = sum(line.startswith(("bad header", "Skipped")) for line in printed[0].splitlines())
    if log.aircraft:
        log.aircraft_message = "ATT"
    log.messages = _messages(reader, log, layout)
    if not any(m.name != "FMT" for m in log.messages):
        raise SourceError("no DataFlash messages after the format records", where=path, fix=FIX)
    if bad:
        log.warnings.append(f"{path}: {bad} bytes are not DataFlash records (skipped; pymavlink's "
                            "\"bad header\" lines silenced)")
    cut = _cut_at(reader)
    if cut is not None:
        times = [r.t for r in (log.gimbal[-1:] + log.aircraft[-1:])]
        log.warnings.append(cut_warning(path, cut, size, max(times) if times else None, log.clock))
    reader.close()
    return log


def _attitude(reader) -> list:
    messages = _read_all(reader, "ATT")
    if not messages:
        return []
    t = np.array([_time_s(m) for m in messages])
    return attitude_records(t, *(np.array([getattr(m, f) for m in messages], dtype=np.float64)
                                 for f in ("Roll", "Pitch", "Yaw")))
