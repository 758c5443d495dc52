"""MAVLink telemetry logs (``.tlog``, as QGroundControl and MAVProxy write them) through pymavlink.

A tlog is a sequence of [8-byte big-endian receive time, µs since the epoch][MAVLink 1 or 2
packet]. Each packet is decoded with pymavlink's MAVLink 2 parser (``ardupilotmega`` dialect,
which includes ``common``; CRCs checked), so no global dialect setting is touched. What is taken:

- **gimbal**, the first present of: ``GIMBAL_DEVICE_ATTITUDE_STATUS`` (quaternion ``q``, yaw
  frame from ``flags`` as in ``ulog``), ``MOUNT_ORIENTATION`` (roll, pitch, yaw relative to
  the vehicle, degrees), ``MOUNT_STATUS`` (ArduPilot: ``pointing_a`` pitch, ``pointing_b``
  roll, ``pointing_c`` yaw, centidegrees); without any, ``GIMBAL_MANAGER_SET_PITCHYAW``'s
  pitch and yaw (rad) as commanded angles.
- **command**: ``GIMBAL_MANAGER_SET_PITCHYAW``'s ``yaw_rate`` / ``pitch_rate`` (rad/s) where set.
- **aircraft**: ``ATTITUDE`` (roll, pitch, yaw in rad).
- **altitude**: ``GLOBAL_POSITION_INT.relative_alt`` (millimetres above home).

Times: the receive time (the ground station's clock, seconds since the epoch). Junk between
packets is skipped and counted; a packet cut off by the end of the file is a warning.
"""

from __future__ import annotations

import struct
from collections import defaultdict
from pathlib import Path

import numpy as np

from flightrl.errors import SourceError
from flightrl.ingest.sources.flightlog import (
    LogContent,
    altitude_records,
    attitude_records,
    command_records,
    cut_warning,
    gimbal_records,
    quaternion_to_euler_deg,
    topic,
)
from flightrl.ingest.sources.ulog import earth_frame_yaw

FIX = "pass a MAVLink .tlog written by a ground station (the file is damaged or of another kind)"
GIMBAL_MESSAGES = ("GIMBAL_DEVICE_ATTITUDE_STATUS", "MOUNT_ORIENTATION", "MOUNT_STATUS")
SETPOINT = "GIMBAL_MANAGER_SET_PITCHYAW"
ATTITUDE = "ATTITUDE"
POSITION = "GLOBAL_POSITION_INT"
WANTED = (*GIMBAL_MESSAGES, SETPOINT, ATTITUDE)
MAX_JUNK_RUN = 1 << 16
"""Bytes of junk tolerated before the file is taken for something else."""
V1, V2 = 0xFE, 0xFD


def _frame_length(data: bytes, at: int) -> int | None:
    """Length of the MAVLink frame starting at ``at`` (None: not a frame start)."""
    if at + 3 > len(data):
        return None
    magic, payload = data[at], data[at + 1]
    if magic == V1:
        return payload + 8
    if magic == V2:
        return payload + 12 + (13 if data[at + 2] & 0x01 else 0)
    return None


def read_packets(path: str | Path):
    """(receive time s, message) for every decodable packet; also junk byte count and cut offset."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    data = Path(path).read_bytes()
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    packets, junk, cut, at, run = [], 0, None, 0, 0
    while at + 8 < len(data):
        length = _frame_length(data, at + 8)
        if length is not None and at + 8 + length > len(data):
            cut = at
            break
        msg = None
        if length is not None:
            try:
                msg = mav.decode(bytearray(data[at + 8:at + 8 + length]))
            except Exception:  # noqa: BLE001 - a CRC or length mismatch: not a packet here
                msg = None
        if msg is None:
            junk, run, at = junk + 1, run + 1, at + 1
            if run > MAX_JUNK_RUN and not packets:
                break
            continue
        run = 0
        if not msg.get_type().startswith("UNKNOWN"):  # other dialects' ids decode unchecked: skipped
            packets.append((struct.unpack_from(">Q", data, at)[0] * 1e-6, msg))
        at += 8 + length
    return packets, junk, cut, len(data)


def read_tlog(path: str | Path) -> LogContent:
    """A tlog's messages and records (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise SourceError("log not found", where=path, fix="check the path")
    packets, junk, cut, size = read_packets(path)
    if not packets:
        raise SourceError("no MAVLink packets found (not a telemetry log)", where=path, fix=FIX)
    by_type: dict[str, list] = defaultdict(list)
    for t, msg in packets:
        by_type[msg.get_type()].append((t, msg))
    log = LogContent(path=str(path), format="tlog", clock="ground-station time, seconds since the epoch")
    roles: dict[str, tuple[str, str]] = {}
    if by_type.get(ATTITUDE):
        t, m = zip(*by_type[ATTITUDE], strict=True)
        log.aircraft = attitude_records(t, *(np.degrees([getattr(x, f) for x in m]) for f in ("roll", "pitch", "yaw")))
        log.aircraft_message = ATTITUDE
        roles[ATTITUDE] = ("aircraft", "the aircraft's attitude (roll, pitch, yaw rad)")
    _take_gimbal(log, by_type, roles)
    if by_type.get(POSITION):
        t, m = zip(*by_type[POSITION], strict=True)
        log.altitude = altitude_records(t, np.array([x.relative_alt for x in m], dtype=np.float64) / 1000.0)
        log.altitude_message = POSITION
        roles[POSITION] = ("altitude", "the height above home (relative_alt, mm)")
    log.messages = [topic(name, f"mavlink/{name}", [t for t, _ in items], *roles.get(name, (None, _why(name))))
                    for name, items in sorted(by_type.items())]
    if junk:
        log.warnings.append(f"{path}: {junk} bytes between packets are not MAVLink (skipped)")
    if cut is not None:
        log.warnings.append(cut_warning(path, cut, size, packets[-1][0], log.clock))
    return log


def _why(name: str) -> str:
    return "not used (no role for this message)"


def _gimbal_arrays(name: str, items: list):
    """(t, yaw, pitch, roll, earth-frame rows) of one gimbal message type, degrees."""
    t = np.array([x[0] for x in items])
    msgs = [x[1] for x in items]
    if name == "GIMBAL_DEVICE_ATTITUDE_STATUS":
        q = np.array([m.q for m in msgs], dtype=np.float64)
        roll, pitch, yaw = quaternion_to_euler_deg(q[:, 0], q[:, 1], q[:, 2], q[:, 3])
        return t, yaw, pitch, roll, earth_frame_yaw([m.flags for m in msgs])
    if name == "MOUNT_ORIENTATION":
        yaw = np.array([m.yaw for m in msgs], dtype=np.float64)
        absolute = np.array([getattr(m, "yaw_absolute", np.nan) for m in msgs], dtype=np.float64)
        earth = ~np.isfinite(yaw) & np.isfinite(absolute)
        return (t, np.where(earth, absolute, yaw), np.array([m.pitch for m in msgs], float),
                np.array([m.roll for m in msgs], float), earth)
    # MOUNT_STATUS, ArduPilot: a = pitch, b = roll, c = yaw (body frame), centidegrees
    return (t, np.array([m.pointing_c for m in msgs]) / 100.0, np.array([m.pointing_a for m in msgs]) / 100.0,
            np.array([m.pointing_b for m in msgs]) / 100.0, None)


def _take_gimbal(log: LogContent, by_type: dict, roles: dict) -> None:
    for name in GIMBAL_MESSAGES:
        if by_type.get(name):
            t, yaw, pitch, roll, earth = _gimbal_arrays(name, by_type[name])
            log.gimbal = gimbal_records(t, yaw, pitch, roll, earth_yaw=earth, aircraft=log.aircraft,
                                        notes=log.notes, what=name)
            if log.gimbal:
                log.gimbal_message, log.angles_kind = name, "measured"
                log.angle_units = "rad" if name.startswith("GIMBAL") else ("cdeg" if name == "MOUNT_STATUS" else "deg")
                roles[name] = ("gimbal", "the gimbal's measured attitude")
                break
    for name in GIMBAL_MESSAGES:
        if by_type.get(name) and name not in roles:
            roles[name] = (None, f"gimbal attitude, not needed: {log.gimbal_message} ranks higher")
    if not log.gimbal:
        log.notes.append("no GIMBAL_DEVICE_ATTITUDE_STATUS, MOUNT_ORIENTATION or MOUNT_STATUS: no measured "
                         "gimbal angles in the log")
    items = by_type.get(SETPOINT)
    if not items:
        if not log.gimbal:
            log.notes.append("no gimbal angles in the log: ingest records fixed angles (--fixed-angles YAW PITCH)")
        return
    t = np.array([x[0] for x in items])
    msgs = [x[1] for x in items]
    took = []
    if not log.gimbal:
        yaw, pitch = (np.degrees(np.array([getattr(m, f) for m in msgs], float)) for f in ("yaw", "pitch"))
        log.gimbal = gimbal_records(t, yaw, pitch, np.zeros_like(t), earth_yaw=earth_frame_yaw([m.flags for m in msgs]),
                                    aircraft=log.aircraft, notes=log.notes, what=SETPOINT)
        if log.gimbal:
            log.gimbal_message, log.angles_kind, log.angle_units = SETPOINT, "commanded", "rad"
            log.notes.append(f"gimbal angles are the setpoints of {SETPOINT}: commanded, not measured")
            took.append(("gimbal", "setpoint angles (commanded), for want of a measured gimbal attitude"))
    rates = [np.degrees(np.array([getattr(m, f) for m in msgs], float)) for f in ("yaw_rate", "pitch_rate")]
    log.commands = command_records(t, *rates)
    if log.commands:
        log.command_message = SETPOINT
        took.append(("command", "gimbal rate set-points (yaw_rate, pitch_rate rad/s)"))
    roles[SETPOINT] = (took[0][0], "; ".join(w for _, w in took)) if took else (None, "setpoint without usable values")
