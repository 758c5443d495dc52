"""PX4 ULog (``.ulg``) through ``pyulog``: gimbal angles, gimbal commands, aircraft attitude.

What is taken (uORB topics; PX4's message definitions in ``msg/*.msg``):

- **gimbal**: ``gimbal_device_attitude_status.q`` (w, x, y, z; FRD→NED, Z-Y-X Euler, see
  ``flightlog.quaternion_to_euler_deg``). Roll and pitch are relative to the horizon; the yaw
  frame follows ``device_flags`` as MAVLink's GIMBAL_DEVICE_ATTITUDE_STATUS defines it:
  ``YAW_IN_VEHICLE_FRAME`` (32) relative to the vehicle, ``YAW_IN_EARTH_FRAME`` (64) relative
  to north, neither: north when ``YAW_LOCK`` (16) is set, else the vehicle. A yaw relative to
  north is made relative to the vehicle with ``vehicle_attitude``'s yaw.
- PX4 does not log ``gimbal_device_attitude_status`` by default. Without it the **setpoints**
  are taken as commanded angles (``angles_kind = "commanded"``): ``gimbal_device_set_attitude.q``,
  ``gimbal_manager_set_attitude.q`` or ``gimbal_manager_set_pitchyaw`` (pitch, yaw in rad),
  in that order; without any, the angles are fixed (``--fixed-angles``) and inspect says so.
- **command**: the rate set-points of the same messages (``angular_velocity_y/z``,
  ``pitch_rate``/``yaw_rate``, rad/s; NaN means unused and is skipped).
- **aircraft**: ``vehicle_attitude.q`` as roll, pitch, yaw.
- **altitude**: ``vehicle_local_position`` −``z`` (NED metres from the EKF origin, the take-off point),
  rows with ``z_valid`` false dropped: the height the flight hovers at.

Times: each message's ``timestamp`` (µs since boot). A file cut mid-message (power lost) is
read up to the cut with a warning; random bytes are refused (no ``ULog`` header).
"""

from __future__ import annotations

import contextlib
import io
import struct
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
    require_magic,
    topic,
)

MAGIC = b"ULog\x01\x12\x35"
FIX = "pass a PX4 .ulg log (the file is damaged or of another kind)"
STATUS = "gimbal_device_attitude_status"
SETPOINTS = ("gimbal_device_set_attitude", "gimbal_manager_set_attitude", "gimbal_manager_set_pitchyaw")
ATTITUDE = "vehicle_attitude"
LOCAL_POSITION = "vehicle_local_position"
YAW_LOCK, YAW_IN_VEHICLE_FRAME, YAW_IN_EARTH_FRAME = 16, 32, 64


def earth_frame_yaw(flags: np.ndarray) -> np.ndarray:
    """Rows whose quaternion yaw is relative to north (MAVLink GIMBAL_DEVICE_FLAGS)."""
    flags = np.asarray(flags, dtype=np.int64)
    return ((flags & YAW_IN_EARTH_FRAME) != 0) | (((flags & YAW_IN_VEHICLE_FRAME) == 0) & ((flags & YAW_LOCK) != 0))


def cut_offset(path: str | Path) -> int | None:
    """Byte offset of a message that runs past the end of the file (a cut log), else None.

    Walks the message headers (uint16 size, uint8 type) from the definitions on; stops without
    a verdict at anything that does not look like a message (pyulog resyncs there).
    """
    data = Path(path).read_bytes()
    ofs = 16
    while ofs + 3 <= len(data):
        size, kind = struct.unpack_from("<HB", data, ofs)
        if size == 0 or kind not in b"FDIMPQARSOLCB":
            return None
        if ofs + 3 + size > len(data):
            return ofs
        ofs += 3 + size
    return ofs if ofs < len(data) else None


def _fields(data: dict, name: str) -> np.ndarray | None:
    values = data.get(name)
    return None if values is None else np.asarray(values, dtype=np.float64)


def _quaternion(data: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    q = [_fields(data, f"q[{i}]") for i in range(4)]
    return None if any(v is None for v in q) else quaternion_to_euler_deg(*q)


def _gimbal_from(name: str, data: dict, t: np.ndarray, aircraft, notes: list[str]):
    """(gimbal records, command records) of one gimbal message (status or setpoint)."""
    if name == "gimbal_manager_set_pitchyaw":
        pitch, yaw = np.degrees(_fields(data, "pitch")), np.degrees(_fields(data, "yaw"))
        roll, earth = np.zeros_like(pitch), None
        flags = _fields(data, "flags")
        if flags is not None:
            earth = earth_frame_yaw(flags)
        rates = (np.degrees(_fields(data, "yaw_rate")), np.degrees(_fields(data, "pitch_rate")))
    else:
        angles = _quaternion(data)
        if angles is None:
            return [], []
        roll, pitch, yaw = angles
        flags = _fields(data, "device_flags" if name == STATUS else "flags")
        earth = earth_frame_yaw(flags) if flags is not None else None
        wz, wy = _fields(data, "angular_velocity_z"), _fields(data, "angular_velocity_y")
        rates = (np.degrees(wz), np.degrees(wy)) if wz is not None and wy is not None else None
    gimbal = gimbal_records(t, yaw, pitch, roll, earth_yaw=earth, aircraft=aircraft, notes=notes, what=name)
    commands = command_records(t, *rates) if rates is not None and name != STATUS else []
    return gimbal, commands


def read_ulog(path: str | Path) -> LogContent:
    """A PX4 ULog's messages and records (see the module docstring)."""
    from pyulog import ULog

    size = require_magic(path, MAGIC, "PX4 ULog", FIX)
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # pyulog prints corruption notes
            ulog = ULog(str(path))
    except Exception as err:  # ULogException, struct.error, ValueError on damaged definitions
        raise SourceError(f"pyulog cannot read it: {err}", where=path, fix=FIX) from err
    log = LogContent(path=str(path), format="ulog", clock="seconds since boot")
    datasets = {}
    for d in sorted(ulog.data_list, key=lambda d: (d.name, d.multi_id)):
        name = d.name if d.multi_id == 0 else f"{d.name}.{d.multi_id}"
        datasets[name] = d
    if not datasets:
        raise SourceError("the log holds no data messages", where=path, fix=FIX)
    times = {name: np.asarray(d.data["timestamp"], dtype=np.float64) * 1e-6 for name, d in datasets.items()}
    roles: dict[str, tuple[str, str]] = {}

    if ATTITUDE in datasets:
        roll, pitch, yaw = _quaternion(datasets[ATTITUDE].data)
        log.aircraft = attitude_records(times[ATTITUDE], roll, pitch, yaw)
        log.aircraft_message = ATTITUDE
        roles[ATTITUDE] = ("aircraft", "the aircraft's attitude quaternion (q, NED)")
    _take_gimbal(log, datasets, times, roles)
    _take_altitude(log, datasets, times, roles)
    log.messages = [topic(name, "ulog/" + d.name, times[name], *roles.get(name, (None, _unused_why(d.name))))
                    for name, d in datasets.items()]
    cut = cut_offset(path)
    if cut is not None:
        last = max(float(t[-1]) for t in times.values() if len(t))
        log.warnings.append(cut_warning(path, cut, size, last, log.clock))
    return log


def _take_altitude(log: LogContent, datasets: dict, times: dict, roles: dict) -> None:
    """The height above the take-off point: ``vehicle_local_position`` −z where z is valid."""
    data = datasets[LOCAL_POSITION].data if LOCAL_POSITION in datasets else {}
    if "z" not in data:
        return
    height = -np.asarray(data["z"], dtype=np.float64)
    if "z_valid" in data:
        height = np.where(np.asarray(data["z_valid"]) != 0, height, np.nan)
    log.altitude = altitude_records(times[LOCAL_POSITION], height)
    if log.altitude:
        log.altitude_message = LOCAL_POSITION
        roles[LOCAL_POSITION] = ("altitude", "the height above the take-off point (−z, NED metres)")


def _take_gimbal(log: LogContent, datasets: dict, times: dict, roles: dict) -> None:
    """The gimbal angles: the measured status, else the first setpoint present; the notes say which."""
    status = STATUS if STATUS in datasets else None
    if status is not None:
        log.gimbal, _ = _gimbal_from(STATUS, datasets[STATUS].data, times[STATUS], log.aircraft, log.notes)
        log.gimbal_message, log.angles_kind, log.angle_units = STATUS, "measured", "rad"
        roles[STATUS] = ("gimbal", "the gimbal's measured attitude (quaternion; yaw frame from device_flags)")
    else:
        log.notes.append(f"no {STATUS} topic: PX4 does not log it by default (add it to the logger's topics, "
                         "e.g. etc/logging/logger_topics.txt)")
    for name in SETPOINTS:
        if name not in datasets:
            continue
        gimbal, commands = _gimbal_from(name, datasets[name].data, times[name], log.aircraft, log.notes)
        took = []
        if not log.gimbal and gimbal:
            log.gimbal, log.gimbal_message, log.angles_kind, log.angle_units = gimbal, name, "commanded", "rad"
            log.notes.append(f"gimbal angles are the setpoints of {name}: commanded, not measured")
            took.append(("gimbal", "setpoint angles (commanded), for want of a measured gimbal status"))
        if commands and not log.commands:
            log.commands, log.command_message = commands, name
            took.append(("command", "gimbal rate set-points (angular velocity, rad/s)"))
        if took:
            roles[name] = (took[0][0], "; ".join(why for _, why in took))
        else:
            roles[name] = (None, f"gimbal setpoint, not needed: angles from {log.gimbal_message}"
                           if log.gimbal else "gimbal setpoint without usable values")
    if not log.gimbal:
        log.notes.append("no gimbal angles in the log: ingest records fixed angles (--fixed-angles YAW PITCH)")


def _unused_why(name: str) -> str:
    if name.startswith("vehicle_attitude_setpoint"):
        return "not used: the aircraft's attitude setpoint, not the gimbal's"
    if name.startswith(("vehicle_gps", "vehicle_local_position", "vehicle_global_position")):
        return "not used: position (no dataset feature)"
    return "not used (no role for this topic)"
