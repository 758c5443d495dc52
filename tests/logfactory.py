"""Real flight logs and videos for tests, written with the formats' own libraries.

- ``write_ulog``: a PX4 ULog through ``pyulog``'s writer (``ULog.write_ulog``), topics built as
  pyulog itself holds them after reading a file (formats, subscriptions, numpy records).
- ``write_dataflash``: an ArduPilot ``.bin`` of ``FMT`` + ``MNT`` + ``ATT`` records encoded with
  pymavlink's ``DFReader.DFMessage.get_msgbuf``, in any of the three MNT layouts.
- ``write_tlog``: a MAVLink ``.tlog`` (8-byte big-endian µs timestamp + packet) with packets
  from pymavlink's MAVLink 2 encoder.
- ``write_video``: an H.264 MP4 through PyAV whose frames are a texture seen by a camera turning
  by known yaw/pitch angles (a homography K R K⁻¹ per frame): the motion ``--video-offset auto``
  recovers.

Angles given to the writers are flightrl's (DESIGN.md: degrees, yaw positive right, pitch
negative down; aircraft roll right wing down, pitch nose up, yaw a heading); each writer encodes
them as its format defines, so a reader that gives them back has undone the encoding.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Motion:
    """Timed angle series (degrees) a writer puts into a log."""

    t: np.ndarray
    yaw: np.ndarray
    pitch: np.ndarray
    roll: np.ndarray = None

    def __post_init__(self):
        if self.roll is None:
            self.roll = np.zeros_like(self.t)


def smooth_motion(duration_s: float, rate_hz: float, *, seed: int = 0, t0: float = 0.0, yaw_amp: float = 12.0,
                  pitch_mid: float = -45.0, pitch_amp: float = 8.0) -> Motion:
    """A non-periodic smooth pan/tilt: sums of sinusoids with random frequencies and phases
    (rates stay under ~120 °/s, a gimbal's)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)

    def wave(amp):
        freqs = rng.uniform(0.2, 0.8, 4)
        phases = rng.uniform(0, 2 * np.pi, 4)
        weights = rng.uniform(0.4, 1.0, 4)
        return amp * sum(w * np.sin(2 * np.pi * f * t + p) for w, f, p in zip(weights, freqs, phases, strict=True)) / 2

    return Motion(t=t + t0, yaw=wave(yaw_amp), pitch=pitch_mid + wave(pitch_amp))


def quaternion_from_euler(roll_deg, pitch_deg, yaw_deg) -> np.ndarray:
    """(N, 4) w, x, y, z of Z-Y-X Euler angles (degrees), FRD→NED as PX4 and MAVLink define them."""
    r, p, y = (np.radians(np.asarray(a, dtype=np.float64)) / 2 for a in (roll_deg, pitch_deg, yaw_deg))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=-1)


# --- ULog --------------------------------------------------------------------------------------


@dataclass
class Topic:
    """One uORB topic: fields as (type, name) in order (``timestamp`` first), values per field."""

    name: str
    fields: list[tuple[str, str]]
    values: dict[str, np.ndarray] = field(default_factory=dict)


def gimbal_status_topic(motion: Motion, flags: int = 32) -> Topic:
    q = quaternion_from_euler(motion.roll, motion.pitch, motion.yaw)
    return _quaternion_topic("gimbal_device_attitude_status", motion.t, q, flags, "device_flags",
                             extra=[("uint32_t", "failure_flags")])


def gimbal_setpoint_topic(name: str, motion: Motion, *, flags: int = 0, rates: tuple | None = None) -> Topic:
    """``gimbal_manager_set_attitude`` / ``gimbal_device_set_attitude`` with q and angular velocity
    (``rates`` = (yaw rate, pitch rate) deg/s arrays; NaN = unused, as PX4 writes it)."""
    q = quaternion_from_euler(motion.roll, motion.pitch, motion.yaw)
    topic = _quaternion_topic(name, motion.t, q, flags, "flags")
    nan = np.full(len(motion.t), np.nan)
    yaw_rate, pitch_rate = rates if rates is not None else (nan, nan)
    topic.values["angular_velocity_x"] = nan
    topic.values["angular_velocity_y"] = np.radians(pitch_rate)
    topic.values["angular_velocity_z"] = np.radians(yaw_rate)
    return topic


def _quaternion_topic(name, t, q, flags, flag_field, extra=()):
    fields = [("uint64_t", "timestamp"), ("uint8_t", "target_system"), ("uint8_t", "target_component"),
              ("uint16_t", flag_field), ("float[4]", "q"), ("float", "angular_velocity_x"),
              ("float", "angular_velocity_y"), ("float", "angular_velocity_z"), *extra]
    n = len(t)
    values = {"timestamp": np.round(np.asarray(t) * 1e6).astype(np.uint64), "target_system": np.ones(n),
              "target_component": np.full(n, 154), flag_field: np.full(n, flags),
              "angular_velocity_x": np.zeros(n), "angular_velocity_y": np.zeros(n), "angular_velocity_z": np.zeros(n)}
    for i in range(4):
        values[f"q[{i}]"] = q[:, i]
    for _, extra_name in extra:
        values[extra_name] = np.zeros(n)
    return Topic(name, fields, values)


def attitude_topic(motion: Motion) -> Topic:
    """``vehicle_attitude`` with ``motion`` as the aircraft's (yaw, pitch, roll)."""
    q = quaternion_from_euler(motion.roll, motion.pitch, motion.yaw)
    values = {"timestamp": np.round(np.asarray(motion.t) * 1e6).astype(np.uint64)}
    for i in range(4):
        values[f"q[{i}]"] = q[:, i]
    return Topic("vehicle_attitude", [("uint64_t", "timestamp"), ("float[4]", "q")], values)


def write_ulog(path: Path, topics: list[Topic], *, cut_bytes: int = 0) -> Path:
    """A ULog holding ``topics`` through pyulog's own writer; ``cut_bytes`` drops the file's last bytes."""
    from pyulog import ULog

    ulog = ULog(None)
    ulog._file_version = 1
    ulog._start_timestamp = 0
    ulog._msg_info_dict = {"sys_name": "PX4", "ver_hw": "FLIGHTRL_TEST"}
    ulog._msg_info_dict_types = {"sys_name": "char[3]", "ver_hw": "char[13]"}
    for msg_id, t in enumerate(topics):
        fmt = ULog.MessageFormat.__new__(ULog.MessageFormat)
        fmt.name = t.name
        fmt.fields = []
        flat = []
        for type_str, name in t.fields:
            base, _, size = type_str.partition("[")
            count = int(size.rstrip("]")) if size else 0
            fmt.fields.append((base, count, name))
            flat += [(f"{name}[{i}]", base) for i in range(count)] if count else [(name, base)]
        ulog._message_formats[t.name] = fmt
        added = type("Added", (), {})()
        added.multi_id, added.msg_id, added.message_name = 0, msg_id, t.name
        added.field_data = [ULog._FieldData(n, b) for n, b in flat]
        added.timestamp_idx = 0
        added.dtype = np.dtype([(n, ULog._UNPACK_TYPES[b][2]) for n, b in flat]).newbyteorder("<")
        records = np.zeros(len(t.values["timestamp"]), added.dtype)
        for n, _ in flat:
            records[n] = t.values[n]
        added.buffer = records.tobytes()
        ulog._data_list.append(ULog.Data(added))
    ulog.write_ulog(str(path))
    if cut_bytes:
        data = path.read_bytes()
        path.write_bytes(data[:-cut_bytes])
    return path


# --- DataFlash ---------------------------------------------------------------------------------

MNT_LAYOUTS = {
    # name: (format, columns) as ArduPilot has written MNT over the years
    "current": ("QBfffffffff", "TimeUS,I,DRoll,Roll,DPitch,Pitch,DYawB,YawB,DYawE,YawE,Dist"),
    "older": ("QBffffffff", "TimeUS,I,DesRoll,Roll,DesPitch,Pitch,DesYawB,YawB,DesYawE,YawE"),
    "oldest": ("QBhhHhhH", "TimeUS,I,TR,TP,TY,MR,MP,MY"),
}
ATT_FORMAT = ("QffffffffB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF")


def _df_format(type_id: int, name: str, fmt: str, columns: str):
    from pymavlink import DFReader

    length = 3 + struct.calcsize("<" + "".join(DFReader.FORMAT_TO_STRUCT[c][0] for c in fmt))
    return DFReader.DFFormat(type_id, name, length, fmt, columns)


def _df_record(fmt, values: list) -> bytes:
    from pymavlink import DFReader

    buf = DFReader.DFMessage(fmt, values, False, None).get_msgbuf()
    assert buf is not None, f"pymavlink could not encode {fmt.name} {values}"
    return buf


def write_dataflash(path: Path, *, mount: Motion | None, attitude: Motion | None, layout: str = "current",
                    yaw_earth: bool = False, junk_tail: bytes = b"", cut_bytes: int = 0) -> Path:
    """FMT + MNT (``layout``) + ATT records; mount yaw written in the body frame (``YawB``) or, with
    ``yaw_earth``, only as the earth-frame heading (``YawE``, ``YawB`` NaN)."""
    from pymavlink import DFReader

    fmt_fmt = DFReader.DFFormat(0x80, "FMT", 89, "BBnNZ", "Type,Length,Name,Format,Columns")
    mnt = _df_format(0x81, "MNT", *MNT_LAYOUTS[layout])
    att = _df_format(0x82, "ATT", *ATT_FORMAT)
    out = bytearray()
    for f in (fmt_fmt, mnt, att):
        out += _df_record(fmt_fmt, [f.type, f.len, f.name, "".join(f.format), ",".join(f.columns)])
    rows = []
    if attitude is not None:
        for t, r, p, y in zip(attitude.t, attitude.roll, attitude.pitch, attitude.yaw, strict=True):
            rows.append((t, _df_record(att, [int(round(t * 1e6)), r, r, p, p, y % 360, y % 360, 0.0, 0.0, 0])))
    if mount is not None:
        heading = np.zeros_like(mount.t)
        if attitude is not None:
            heading = np.interp(mount.t, attitude.t, np.unwrap(attitude.yaw, period=360))
        for t, r, p, y, h in zip(mount.t, mount.roll, mount.pitch, mount.yaw, heading, strict=True):
            us = int(round(t * 1e6))
            if layout == "oldest":  # centidegrees, yaw 0..36000
                values = [us, 0, int(round(r * 100)), int(round(p * 100)), int(round((y % 360) * 100)),
                          int(round(r * 100)), int(round(p * 100)), int(round((y % 360) * 100))]
            else:
                yaw_b = math.nan if yaw_earth else y
                yaw_e = (y + h) % 360
                values = [us, 0, r, r, p, p, yaw_b, yaw_b, yaw_e, yaw_e] + ([12.0] if layout == "current" else [])
                if layout == "older":
                    values = [us, 0, r, r, p, p, yaw_b, yaw_b, yaw_e, yaw_e]
            rows.append((t, _df_record(mnt, values)))
    for _, buf in sorted(rows, key=lambda row: row[0]):
        out += buf
    out += junk_tail
    path.write_bytes(bytes(out[:len(out) - cut_bytes]))
    return path


# --- MAVLink tlog ----------------------------------------------------------------------------


def write_tlog(path: Path, *, t0_unix: float = 1_700_000_000.0, gimbal: Motion | None = None,
               gimbal_message: str = "GIMBAL_DEVICE_ATTITUDE_STATUS", flags: int = 32,
               attitude: Motion | None = None, setpoint: Motion | None = None, cut_bytes: int = 0) -> Path:
    """A ground station's log: each packet after its receive time (µs since the epoch, big-endian)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    packets: list[tuple[float, bytes]] = []

    def add(t, msg, component=1):
        mav.srcComponent = component
        packets.append((t, msg.pack(mav, force_mavlink1=False)))

    if attitude is not None:
        for t, r, p, y in zip(attitude.t, attitude.roll, attitude.pitch, attitude.yaw, strict=True):
            add(t, mavlink.MAVLink_attitude_message(int(t * 1000), *np.radians([r, p, wrap(y)]), 0.0, 0.0, 0.0))
    if gimbal is not None:
        for t, r, p, y in zip(gimbal.t, gimbal.roll, gimbal.pitch, gimbal.yaw, strict=True):
            add(t, _gimbal_message(mavlink, gimbal_message, t, r, p, y, flags), component=154)
    if setpoint is not None:
        for t, p, y in zip(setpoint.t, setpoint.pitch, setpoint.yaw, strict=True):
            add(t, mavlink.MAVLink_gimbal_manager_set_pitchyaw_message(1, 1, 0, 0, math.radians(p), math.radians(y),
                                                                        math.nan, math.nan))
    out = bytearray()
    for t, buf in sorted(packets, key=lambda p: p[0]):
        out += struct.pack(">Q", int(round((t0_unix + t) * 1e6))) + buf
    path.write_bytes(bytes(out[:len(out) - cut_bytes]))
    return path


def wrap(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def _gimbal_message(mavlink, kind, t, r, p, y, flags):
    ms = int(t * 1000)
    if kind == "GIMBAL_DEVICE_ATTITUDE_STATUS":
        q = quaternion_from_euler(r, p, y)
        return mavlink.MAVLink_gimbal_device_attitude_status_message(1, 1, ms, flags, [float(v) for v in q], 0.0, 0.0,
                                                                     0.0, 0, math.nan, math.nan, 0)
    if kind == "MOUNT_ORIENTATION":
        return mavlink.MAVLink_mount_orientation_message(ms, r, p, wrap(y), math.nan)
    if kind == "MOUNT_STATUS":  # ArduPilot: pointing_a pitch, _b roll, _c yaw, centidegrees
        return mavlink.MAVLink_mount_status_message(1, 1, int(round(p * 100)), int(round(r * 100)),
                                                    int(round(wrap(y) * 100)), 0)
    raise ValueError(kind)


# --- video -------------------------------------------------------------------------------------


def texture(width: int, height: int, seed: int = 0) -> np.ndarray:
    """A wide RGB scene with structure at several scales (blobs and edges), for optical flow."""
    import cv2

    rng = np.random.default_rng(seed)
    base = rng.random((height // 8 + 1, width // 8 + 1, 3)).astype(np.float32)
    img = cv2.resize(base, (width, height), interpolation=cv2.INTER_CUBIC)
    fine = cv2.resize(rng.random((height // 2 + 1, width // 2 + 1, 3)).astype(np.float32), (width, height))
    img = 0.7 * img + 0.3 * fine
    for _ in range(60):
        x, y = int(rng.integers(0, width)), int(rng.integers(0, height))
        cv2.circle(img, (x, y), int(rng.integers(4, 30)), tuple(float(v) for v in rng.random(3)), -1)
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


def rotated_view(scene: np.ndarray, yaw_deg: float, pitch_deg: float, size: tuple[int, int],
                 hfov_deg: float = 60.0, roll_deg: float = 0.0) -> np.ndarray:
    """The image a camera of ``size`` sees of a far ``scene`` after turning by yaw/pitch (and roll):
    a rotation homography K R K⁻¹ about the scene's centre."""
    import cv2

    w, h = size
    sh, sw = scene.shape[:2]
    f = (w / 2) / math.tan(math.radians(hfov_deg) / 2)
    k_out = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
    k_in = np.array([[f, 0, sw / 2], [0, f, sh / 2], [0, 0, 1]])
    yaw, pitch, roll = (math.radians(a) for a in (yaw_deg, pitch_deg, roll_deg))
    ry = np.array([[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0], [-math.sin(yaw), 0, math.cos(yaw)]])
    rx = np.array([[1, 0, 0], [0, math.cos(pitch), -math.sin(pitch)], [0, math.sin(pitch), math.cos(pitch)]])
    rz = np.array([[math.cos(roll), -math.sin(roll), 0], [math.sin(roll), math.cos(roll), 0], [0, 0, 1]])
    homography = k_in @ (ry @ rx @ rz) @ np.linalg.inv(k_out)  # output pixel -> scene pixel
    return cv2.warpPerspective(scene, homography, (w, h), flags=cv2.WARP_INVERSE_MAP | cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT)


def write_video(path: Path, motion: Motion | None, *, fps: int = 30, duration_s: float = 4.0,
                size: tuple[int, int] = (320, 240), seed: int = 0, hfov_deg: float = 60.0,
                metadata: dict | None = None) -> Path:
    """An H.264 MP4 whose frame i shows the scene turned by ``motion`` at t = i / fps (video clock;
    ``motion`` None: a camera that stays still and an unrelated, flickering scene)."""
    import av

    w, h = size
    scene = texture(3 * w, 3 * h, seed)
    rng = np.random.default_rng(seed + 1)
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        stream.options = {"preset": "ultrafast", "crf": "18"}
        for key, value in (metadata or {}).items():
            stream.metadata[key] = value
        for i in range(int(round(duration_s * fps))):
            t = i / fps
            if motion is None:
                frame = rotated_view(scene, float(rng.normal(0, 3)), float(rng.normal(0, 3)), size, hfov_deg)
            else:  # the turn from the motion's mean pose (the scene is centred on it)
                yaw = float(np.interp(t, motion.t, motion.yaw) - motion.yaw.mean())
                pitch = float(np.interp(t, motion.t, motion.pitch) - motion.pitch.mean())
                frame = rotated_view(scene, yaw, pitch, size, hfov_deg)
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path
