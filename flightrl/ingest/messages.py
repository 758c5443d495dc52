"""ROS messages → flightrl records: pure conversions, no file access.

Each function takes one deserialised message (a rosbags message object, or anything with the
same attribute names) and returns numbers in flightrl's terms (DESIGN.md): gimbal yaw positive
turning right, pitch 0 at the horizon and negative looking down, degrees; boxes in pixels of the
source image; times in seconds on the recording clock.

Sign conventions of the sources, and why:
- ``JointState`` and ``Vector3Stamped`` gimbal angles are taken with the gimbal's own sign, as
  gimbal drivers publish them (DJI OSDK/PSDK, Gremsy, SIYI: yaw positive right, pitch negative
  down). They are not geometric ROS orientations, so REP-103 does not apply to them.
- ``QuaternionStamped`` (and a ``TwistStamped`` rate command) *is* a ROS geometric quantity, so
  REP-103 applies: z up, yaw counter-clockwise positive, pitch about +y (left) positive nose
  down. Both signs are flipped to reach flightrl's convention.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile

import cv2
import numpy as np

from flightrl.errors import SourceError
from flightrl.ingest.records import (
    AltitudeRecord,
    AttitudeRecord,
    Box,
    CommandRecord,
    DetectionRecord,
    GimbalRecord,
)
from flightrl.ingest.sources.flightlog import attitude_records, quaternion_product, quaternion_to_euler_deg

RAW_ENCODINGS = ("rgb8", "bgr8", "mono8", "rgba8", "bgra8")
"""sensor_msgs/Image encodings ``image_to_rgb`` decodes."""

TWO_PI = 2.0 * math.pi
YAW_NAMES = ("yaw", "pan")
PITCH_NAMES = ("pitch", "tilt")
ROLL_NAMES = ("roll",)


def stamp_seconds(msg, log_time_ns: int) -> float:
    """The header stamp in seconds when it is set (non-zero), else the log time."""
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is not None:
        sec, nsec = int(stamp.sec), int(getattr(stamp, "nanosec", getattr(stamp, "nsec", 0)))
        if sec or nsec:
            return sec + nsec * 1e-9
    return log_time_ns * 1e-9


# --- images ----------------------------------------------------------------------------------


def image_to_rgb(msg, *, where: str | None = None) -> np.ndarray:
    """A ``sensor_msgs/Image`` as an H×W×3 uint8 RGB array (copy; honours ``step`` padding)."""
    encoding = str(msg.encoding).lower()
    channels = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}.get(encoding)
    if channels is None:
        raise SourceError(
            f"image encoding {msg.encoding!r} is not supported", where=where,
            fix=f"record the camera as one of {', '.join(RAW_ENCODINGS)} or as a CompressedImage "
                "(JPEG/PNG); depth and 16-bit images are not camera frames ingest can use",
        )
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if height * step > data.size or step < width * channels:
        raise SourceError(
            f"image message holds {data.size} bytes, expected {height}×{step} for {width}×{height} {encoding}",
            where=where, fix="the recording is damaged; re-record or pick another image topic")
    rows = data[: height * step].reshape(height, step)[:, : width * channels]
    pixels = rows.reshape(height, width, channels)
    if encoding == "mono8":
        return np.repeat(pixels, 3, axis=2)
    if encoding in ("bgr8", "bgra8"):
        pixels = pixels[..., 2::-1]
    return np.ascontiguousarray(pixels[..., :3])


def compressed_format(msg) -> str:
    """'jpeg' or 'png' for a ``sensor_msgs/CompressedImage``, from its format string or magic bytes."""
    text = str(getattr(msg, "format", "")).lower()
    if "png" in text:
        return "png"
    if "jpeg" in text or "jpg" in text:
        return "jpeg"
    head = bytes(np.asarray(msg.data[:8], dtype=np.uint8))
    return "png" if head.startswith(b"\x89PNG") else "jpeg"


class DecoderNotes:
    """What libjpeg prints on stderr (fd 2) while a frame decodes ("Corrupt JPEG data: premature end of
    data segment"), caught instead of shown between flightrl's own lines: the frames it spoke of are
    counted, with its first words, for ingest to say once (`imdecode`)."""

    def __init__(self):
        self.frames = 0
        self.first: str | None = None
        self._file = None

    def reset(self) -> None:
        self.frames, self.first = 0, None

    @contextlib.contextmanager
    def catching(self):
        if self._file is None:
            self._file = tempfile.TemporaryFile()  # noqa: SIM115 - kept for the process: one per decode is slow
        saved = os.dup(2)
        os.dup2(self._file.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            self._file.seek(0)
            text = self._file.read().decode(errors="replace").strip()
            self._file.seek(0)
            self._file.truncate()
            if text:
                self.frames += 1
                self.first = self.first or text.splitlines()[0]


DECODER_NOTES = DecoderNotes()


def imdecode(buffer: np.ndarray, flags: int) -> np.ndarray | None:
    """``cv2.imdecode`` with libjpeg's complaints caught in `DECODER_NOTES` instead of printed."""
    with DECODER_NOTES.catching():
        return cv2.imdecode(buffer, flags)


def decode_compressed(data: bytes | np.ndarray, *, where: str | None = None) -> np.ndarray:
    """JPEG or PNG bytes as an H×W×3 uint8 RGB array."""
    buffer = np.frombuffer(data, dtype=np.uint8) if isinstance(data, bytes | bytearray | memoryview) else data
    bgr = imdecode(np.asarray(buffer, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise SourceError("a compressed image could not be decoded (not JPEG or PNG, or damaged)", where=where,
                          fix="check the image topic's format, or pick another image topic with --image-topic")
    return np.ascontiguousarray(bgr[..., ::-1])


# --- gimbal angles ---------------------------------------------------------------------------


def angles_from_joint_state(msg, *, where: str | None = None) -> tuple[float, float, float]:
    """(yaw, pitch, roll) degrees from a ``JointState``: joints named yaw/pan, pitch/tilt, roll (radians).

    Joint names match when they end with the axis word (``gimbal_yaw_joint`` counts as yaw). A
    missing roll reads 0; a missing yaw or pitch is an error naming the joints present.
    """
    names = [str(n).lower().removesuffix("_joint") for n in msg.name]
    position = np.asarray(msg.position, dtype=np.float64)

    def find(words, required):
        for i, name in enumerate(names):
            if any(name == w or name.endswith(("_" + w, "/" + w)) for w in words):
                if i >= position.size:
                    break
                return math.degrees(position[i])
        if required:
            raise SourceError(
                f"JointState has no {'/'.join(words)} joint (joints: {', '.join(msg.name) or 'none'})",
                where=where, fix="name the gimbal joints yaw/pan and pitch/tilt, or pick another --gimbal-topic")
        return 0.0

    return find(YAW_NAMES, True), find(PITCH_NAMES, True), find(ROLL_NAMES, False)


def vector3_rpy(msg) -> tuple[float, float, float]:
    """(roll, pitch, yaw) as stored in a ``Vector3Stamped`` (x, y, z), units untouched."""
    v = msg.vector
    return float(v.x), float(v.y), float(v.z)


def vector3_units(values: np.ndarray, override: str | None = None) -> str:
    """'deg' or 'rad' for a Vector3Stamped angle stream (SPEC §8).

    Radians unless the values can only be degrees (any |value| > 2π), or ``override`` says.
    """
    if override in ("rad", "deg"):
        return override
    values = np.asarray(values, dtype=np.float64)
    return "deg" if values.size and float(np.nanmax(np.abs(values))) > TWO_PI else "rad"


def quaternion_to_yaw_pitch_roll(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """(yaw, pitch, roll) degrees in flightrl's convention from a REP-103 orientation quaternion.

    Euler convention: intrinsic Z-Y-X (yaw about z, then pitch about the new y, then roll about
    the new x), the aerospace/ROS ``tf`` RPY order. REP-103 yaw is counter-clockwise positive and
    pitch about +y (left) is nose-down positive, so both are negated: flightrl yaw turns right,
    flightrl pitch is negative looking down.
    """
    norm = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    return -math.degrees(yaw), -math.degrees(pitch), math.degrees(roll)


def gimbal_records(msgtype: str, stamped: list[tuple[float, object]], *, angle_units: str | None = None,
                   where: str | None = None) -> list[GimbalRecord]:
    """Gimbal angle messages of one topic, ``[(t, msg)]``, as GimbalRecords in degrees."""
    kind = msgtype.rsplit("/", 1)[-1]
    if kind == "JointState":
        return [GimbalRecord(t, *angles) for t, msg in stamped
                for angles in [angles_from_joint_state(msg, where=where)]]
    if kind == "QuaternionStamped":
        out = []
        for t, msg in stamped:
            q = msg.quaternion
            out.append(GimbalRecord(t, *quaternion_to_yaw_pitch_roll(q.x, q.y, q.z, q.w)))
        return out
    if kind == "Vector3Stamped":
        rpy = np.array([vector3_rpy(msg) for _, msg in stamped], dtype=np.float64).reshape(-1, 3)
        if vector3_units(rpy, angle_units) == "rad":
            rpy = np.degrees(rpy)
        return [GimbalRecord(t, yaw_deg=float(y), pitch_deg=float(p), roll_deg=float(r))
                for (t, _), (r, p, y) in zip(stamped, rpy, strict=True)]
    raise SourceError(f"message type {msgtype} cannot hold gimbal angles", where=where,
                      fix="pick a JointState, Vector3Stamped or QuaternionStamped topic with --gimbal-topic")


def command_records(msgtype: str, stamped: list[tuple[float, object]], *, angle_units: str | None = None,
                    where: str | None = None) -> list[CommandRecord]:
    """Gimbal rate commands of one topic as CommandRecords (deg/s, flightrl sign).

    ``Vector3Stamped``: (roll, pitch, yaw) rates with the gimbal's own sign, units by the same rule
    as angles. ``TwistStamped``: ``angular`` in rad/s, REP-103 sign (negated, see module doc).
    """
    kind = msgtype.rsplit("/", 1)[-1]
    if kind == "Vector3Stamped":
        rpy = np.array([vector3_rpy(msg) for _, msg in stamped], dtype=np.float64).reshape(-1, 3)
        if vector3_units(rpy, angle_units) == "rad":
            rpy = np.degrees(rpy)
        return [CommandRecord(t, yaw_rate_dps=float(y), pitch_rate_dps=float(p))
                for (t, _), (_r, p, y) in zip(stamped, rpy, strict=True)]
    if kind == "TwistStamped":
        return [CommandRecord(t, yaw_rate_dps=-math.degrees(msg.twist.angular.z),
                              pitch_rate_dps=-math.degrees(msg.twist.angular.y)) for t, msg in stamped]
    raise SourceError(f"message type {msgtype} cannot hold gimbal rate commands", where=where,
                      fix="pick a Vector3Stamped or TwistStamped topic with --command-topic")


# --- aircraft attitude -----------------------------------------------------------------------

# Frames. A ROS orientation (REP-103, REP-105) rotates the body's FLU axes (x forward, y left, z up;
# ``base_link``) into an ENU world (x east, y north, z up): mavros' /mavros/imu/data and
# /mavros/local_position/pose, dji_sdk's /dji_sdk/attitude ("FLU body to ENU ground") and most IMU
# drivers publish it so. PX4 and MAVLink quaternions rotate FRD axes into NED, and
# ``flightlog.quaternion_to_euler_deg`` turns those into flightrl's roll, pitch, yaw. So a ROS
# quaternion q is first re-expressed as q_NED←FRD = q_NED←ENU ⊗ q ⊗ q_FLU←FRD, with both fixed
# rotations half turns: ENU→NED about (x + y)/√2 (east↔north swapped, up → down), FRD→FLU about x
# (right → left, down → up), as mavros' ``ftf::transform_orientation_*`` does. Level and facing
# east (q = identity) is then roll 0, pitch 0, yaw +90 (a heading). An IMU without a magnetometer
# has an arbitrary yaw reference; its yaw is kept as it comes.
NED_FROM_ENU = np.array([0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0])
"""(w, x, y, z): a half turn about (x + y)/√2, taking ENU coordinates to NED."""
FLU_FROM_FRD = np.array([0.0, 1.0, 0.0, 0.0])
"""(w, x, y, z): a half turn about x, taking FRD body coordinates to FLU."""


def ros_orientation_rpy_deg(x, y, z, w) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(roll, pitch, yaw) degrees, flightrl's signs (NED/FRD: roll right wing down, pitch nose up, yaw a
    clockwise heading), of REP-103 orientations (x, y, z, w; FLU body in an ENU world). Arrays or numbers."""
    q = np.stack([np.asarray(v, dtype=np.float64).reshape(-1) for v in (w, x, y, z)], axis=1)
    ned = quaternion_product(quaternion_product(NED_FROM_ENU, q), FLU_FROM_FRD)
    return quaternion_to_euler_deg(*ned.T)


def orientation_of(msg):
    """The orientation quaternion of an aircraft attitude message (``Imu``, ``PoseStamped``, ``Odometry``,
    ``QuaternionStamped``), or None for an ``Imu`` that says it has none (orientation_covariance[0] = −1)."""
    if hasattr(msg, "orientation_covariance"):  # sensor_msgs/Imu
        return None if float(msg.orientation_covariance[0]) == -1.0 else msg.orientation
    if hasattr(msg, "quaternion"):  # geometry_msgs/QuaternionStamped
        return msg.quaternion
    pose = msg.pose  # geometry_msgs/PoseStamped: pose.orientation; nav_msgs/Odometry: pose.pose.orientation
    return getattr(pose, "pose", pose).orientation


def aircraft_records(stamped: list[tuple[float, object]]) -> list[AttitudeRecord]:
    """The aircraft's attitude from one topic's orientation messages, ``[(t, msg)]``, in degrees.

    Messages without an orientation (an ``Imu``'s covariance −1, an all-zero quaternion) are dropped."""
    rows = [(t, q.x, q.y, q.z, q.w) for t, msg in stamped for q in [orientation_of(msg)] if q is not None]
    values = np.array(rows, dtype=np.float64).reshape(-1, 5)
    values = values[np.linalg.norm(values[:, 1:], axis=1) > 1e-6]
    roll, pitch, yaw = ros_orientation_rpy_deg(*values[:, 1:].T)
    return attitude_records(values[:, 0], roll, pitch, yaw)


# --- altitude --------------------------------------------------------------------------------


def altitude_records(stamped: list[tuple[float, object]]) -> list[AltitudeRecord]:
    """The relative altitude (metres) of one topic's messages, ``[(t, msg)]``: a ``Float64`` / ``Float32``'s
    ``data``, a ``mavros_msgs/Altitude``'s ``relative``. Every sample is kept; which are plausible is the
    ingest's call (``flightrl.ingest.altitude``)."""
    return [AltitudeRecord(t=t, altitude_m=float(msg.relative if hasattr(msg, "relative") else msg.data))
            for t, msg in stamped]


# --- detections -----------------------------------------------------------------------------


def _box_center(bbox) -> tuple[float, float]:
    center = bbox.center
    position = getattr(center, "position", None)  # vision_msgs 4.x: center.position.x
    point = position if position is not None else center  # legacy: geometry_msgs/Pose2D center.x
    return float(point.x), float(point.y)


def _best_hypothesis(results) -> tuple[float, str]:
    """(score, class id) of the highest-scoring hypothesis; (1.0, '') when there is none."""
    best = (1.0, "")
    top = -math.inf
    for result in results:
        hypothesis = getattr(result, "hypothesis", None)  # 4.x: results[].hypothesis.class_id/score
        holder = hypothesis if hypothesis is not None else result  # legacy: results[].id/score
        score = float(holder.score)
        class_id = getattr(holder, "class_id", getattr(holder, "id", ""))
        if score > top:
            top, best = score, (score, str(class_id))
    return best


def detections_record(t: float, msg, image_size: tuple[int, int] | None = None) -> DetectionRecord:
    """A ``vision_msgs/Detection2DArray`` as a DetectionRecord of pixel boxes (centre, size)."""
    boxes = []
    for detection in msg.detections:
        cx, cy = _box_center(detection.bbox)
        confidence, class_id = _best_hypothesis(detection.results)
        boxes.append(Box(cx=cx, cy=cy, w=float(detection.bbox.size_x), h=float(detection.bbox.size_y),
                         confidence=confidence, class_id=class_id))
    return DetectionRecord(t=t, boxes=tuple(boxes), image_size=image_size)
