"""Real flight recordings for tests: ROS1 bags, ROS2 bags (sqlite3 / mcap) and plain MCAP files.

``make_flight()`` builds the content (frames, gimbal angles, boxes, rate commands, each with its
own timestamps), and the ``write_*`` functions put it into a real file with rosbags or mcap, in
the message type and encoding asked for. Each writer returns a ``Written``: the content plus
what a correct reader must give back (RGB pixels, angles in the DESIGN.md convention, degrees),
so a test compares the reader's records with it.

Conventions the writers encode (the readers must undo them):
- JointState positions are radians, joints named ``yaw`` / ``pitch`` / ``roll``, gimbal sign
  (yaw positive right, pitch negative down), as a gimbal driver reports them.
- Vector3Stamped holds (roll, pitch, yaw) as x, y, z, gimbal sign, in rad or deg.
- QuaternionStamped is a ROS orientation (REP-103: yaw positive left, pitch positive down),
  intrinsic Z-Y-X (yaw, pitch, roll).
- Commands: Vector3Stamped (roll, pitch, yaw) rates, gimbal sign, in rad/s (deg/s with
  ``angle_units="deg"``, like the angles); or TwistStamped ``angular`` in rad/s, REP-103 sign.
- Aircraft attitude (``make_flight(aircraft=KIND)``, off by default): an ``Imu``, ``PoseStamped``,
  ``Odometry`` or ``QuaternionStamped`` orientation, REP-103 (FLU body in an ENU world), made from
  flightrl's NED/FRD roll, pitch, yaw with rotation matrices (not the reader's quaternion algebra).
  ``imu_no_orientation`` writes an Imu with ``orientation_covariance[0] = -1`` (no orientation).
- Altitude (``with_altitude``, off by default): metres per sample on a topic of its own, as a
  ``std_msgs/Float64`` (MAVROS's ``rel_alt``; no header, so its time is the log time) or a
  ``mavros_msgs/Altitude`` (the value in ``relative``, ``amsl`` 100 m above it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer

from flightrl.ingest.records import Box
from flightrl.ingest.sources.rostypes import make_typestore

T0 = 1_700_000_000.0
"""Recording start, seconds since the epoch (a realistic clock, so float precision is tested)."""

RAW_ENCODINGS = ("rgb8", "bgr8", "mono8", "rgba8", "bgra8", "16UC1")
ANGLE_MSGS = ("joint_state", "vector3", "quaternion")
COMMAND_MSGS = ("vector3", "twist")
AIRCRAFT_MSGS = {
    "imu": ("/mavros/imu/data", "sensor_msgs/msg/Imu"),
    "imu_no_orientation": ("/mavros/imu/data_raw", "sensor_msgs/msg/Imu"),
    "pose": ("/mavros/local_position/pose", "geometry_msgs/msg/PoseStamped"),
    "odometry": ("/mavros/local_position/odom", "nav_msgs/msg/Odometry"),
    "quaternion": ("/dji_sdk/attitude", "geometry_msgs/msg/QuaternionStamped"),
}
"""Aircraft attitude message kinds: (default topic, message type)."""


@dataclass
class Flight:
    """What a recording holds, in flightrl's terms (DESIGN.md angles, degrees, pixel boxes)."""

    image_times: list[float]
    frames: list[np.ndarray]
    """RGB uint8 H×W×3."""
    gimbal_times: list[float] = field(default_factory=list)
    angles_deg: list[tuple[float, float, float]] = field(default_factory=list)
    """(yaw, pitch, roll) per gimbal time."""
    detection_times: list[float] = field(default_factory=list)
    boxes: list[list[Box]] = field(default_factory=list)
    command_times: list[float] = field(default_factory=list)
    rates_dps: list[tuple[float, float]] = field(default_factory=list)
    """(yaw rate, pitch rate) per command time."""
    aircraft_times: list[float] = field(default_factory=list)
    attitude_deg: list[tuple[float, float, float]] = field(default_factory=list)
    """(roll, pitch, yaw) per aircraft time: flightrl's signs (NED/FRD), yaw a heading in [−180, 180)."""
    aircraft_msg: str | None = None
    """Which ``AIRCRAFT_MSGS`` kind holds the attitude; None: no attitude topic."""
    altitudes: dict[str, tuple[str, list[tuple[float, float]]]] = field(default_factory=dict)
    """Altitude topics (``with_altitude``): topic → (message type, [(t, metres)])."""

    @property
    def size(self) -> tuple[int, int]:
        h, w = self.frames[0].shape[:2]
        return w, h


def make_flight(
    n_frames: int = 6,
    *,
    width: int = 32,
    height: int = 24,
    fps: float = 10.0,
    gimbal_hz: float = 20.0,
    detections: bool = True,
    commands: bool = True,
    gimbal: bool = True,
    aircraft: str | None = None,
    seed: int = 0,
) -> Flight:
    """Random textured frames, a slowly turning gimbal, one or two boxes per frame, rate commands, and with
    ``aircraft`` (an ``AIRCRAFT_MSGS`` kind) the aircraft's attitude at twice the frame rate (every frame's
    stamp among them), its heading crossing ±180°."""
    rng = np.random.default_rng(seed)
    image_times = [T0 + i / fps for i in range(n_frames)]
    # Smooth blocks survive JPEG far better than per-pixel noise, so the tolerance can stay tight.
    frames = []
    for _ in range(n_frames):
        small = rng.integers(0, 256, (max(height // 8, 1), max(width // 8, 1), 3), dtype=np.uint8)
        frames.append(cv2.resize(small, (width, height), interpolation=cv2.INTER_LINEAR))
    flight = Flight(image_times=image_times, frames=frames)
    duration = n_frames / fps
    if gimbal:
        n = max(int(duration * gimbal_hz), 2)
        flight.gimbal_times = [T0 + 0.013 + i / gimbal_hz for i in range(n)]
        flight.angles_deg = [
            (30.0 * math.sin(i / 5.0) - 40.0, -45.0 + 20.0 * math.cos(i / 7.0), 2.0 * math.sin(i / 3.0))
            for i in range(n)
        ]
    if detections:
        flight.detection_times = list(image_times)
        for i in range(n_frames):
            frame_boxes = [] if i % 4 == 3 else [
                Box(cx=10.5 + i, cy=8.25 + 0.5 * i, w=6.0, h=4.5, confidence=0.9 - 0.05 * i, class_id="7")
            ]
            if i % 3 == 1:
                frame_boxes.append(Box(cx=20.0, cy=15.0, w=3.0, h=3.0, confidence=0.4, class_id="2"))
            flight.boxes.append(frame_boxes)
    if commands:
        flight.command_times = [T0 + 0.007 + i / fps for i in range(n_frames)]
        flight.rates_dps = [(12.5 * math.sin(i), -8.0 + i) for i in range(n_frames)]
    if aircraft:
        if aircraft not in AIRCRAFT_MSGS:
            raise ValueError(f"unknown aircraft message {aircraft!r}; choose one of {tuple(AIRCRAFT_MSGS)}")
        flight.aircraft_msg = aircraft
        flight.aircraft_times = [T0 + i / (2 * fps) for i in range(2 * n_frames)]
        flight.attitude_deg = [(6.0 * math.sin(i / 4.0), 4.0 - 3.0 * math.cos(i / 5.0), (172.0 + 2.5 * i + 180.0) % 360.0
                                - 180.0) for i in range(2 * n_frames)]
    return flight


def with_altitude(flight: Flight, values, *, topic: str = "/mavros/global_position/rel_alt",
                  msgtype: str = "std_msgs/msg/Float64", fps: float = 10.0) -> Flight:
    """``flight`` with an altitude topic: ``values`` (metres) at ``fps`` from the first frame's time."""
    start = flight.image_times[0]
    flight.altitudes[topic] = (msgtype, [(start + i / fps, float(v)) for i, v in enumerate(values)])
    return flight


def _altitude_msg(store, t: float, metres: float, msgtype: str):
    if msgtype == "mavros_msgs/msg/Altitude":
        return store.types[msgtype](header=_header(store, t, "map"), monotonic=metres, amsl=metres + 100.0,
                                    local=metres, relative=metres, terrain=0.0, bottom_clearance=metres)
    return store.types[msgtype](data=metres)


@dataclass
class Written:
    """A recording on disk, its topics by role, and what a reader must give back."""

    path: Path
    flight: Flight
    topics: dict[str, str | None]
    images: list[tuple[float, np.ndarray]]
    """(t, expected RGB H×W×3) per frame; for JPEG the original (compare with a tolerance)."""
    image_encoding: str
    legacy_vision: bool


# --- message construction (rosbags message classes) ---------------------------------------------


def _stamp(store, t: float):
    sec = int(math.floor(t))
    return store.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))


def _header(store, t: float, frame_id: str = "camera"):
    cls = store.types["std_msgs/msg/Header"]
    if "seq" in cls.__dataclass_fields__:
        return cls(seq=0, stamp=_stamp(store, t), frame_id=frame_id)
    return cls(stamp=_stamp(store, t), frame_id=frame_id)


def _raw_image(store, t: float, rgb: np.ndarray, encoding: str):
    """A sensor_msgs/Image in ``encoding``, and the RGB a reader must decode from it."""
    expected = rgb
    if encoding == "rgb8":
        data = rgb
    elif encoding == "bgr8":
        data = rgb[..., ::-1]
    elif encoding == "mono8":
        data = rgb[..., 0]
        expected = np.repeat(data[..., None], 3, axis=2)
    elif encoding in ("rgba8", "bgra8"):
        alpha = np.full(rgb.shape[:2] + (1,), 200, np.uint8)
        data = np.concatenate([rgb if encoding == "rgba8" else rgb[..., ::-1], alpha], axis=2)
    elif encoding == "16UC1":
        data = rgb[..., 0].astype(np.uint16) * 257
    else:
        raise ValueError(f"bagfactory cannot write encoding {encoding!r}")
    data = np.ascontiguousarray(data)
    h, w = rgb.shape[:2]
    msg = store.types["sensor_msgs/msg/Image"](
        header=_header(store, t), height=h, width=w, encoding=encoding, is_bigendian=0,
        step=data.strides[0], data=data.reshape(-1).view(np.uint8),
    )
    return msg, expected


def _compressed_image(store, t: float, rgb: np.ndarray):
    ok, jpeg = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    msg = store.types["sensor_msgs/msg/CompressedImage"](
        header=_header(store, t), format="rgb8; jpeg compressed bgr8", data=jpeg.reshape(-1),
    )
    return msg, rgb


def _quaternion_zyx(yaw: float, pitch: float, roll: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of intrinsic Z-Y-X rotation by yaw, pitch, roll (radians)."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def _gimbal_msg(store, t: float, angles_deg: tuple[float, float, float], kind: str, units: str):
    yaw, pitch, roll = angles_deg
    if kind == "joint_state":
        return store.types["sensor_msgs/msg/JointState"](
            header=_header(store, t, "gimbal"), name=["roll", "pitch", "yaw"],
            position=np.radians([roll, pitch, yaw]), velocity=np.zeros(0), effort=np.zeros(0),
        )
    if kind == "vector3":
        scale = 1.0 if units == "deg" else math.pi / 180.0
        vec = store.types["geometry_msgs/msg/Vector3"](x=roll * scale, y=pitch * scale, z=yaw * scale)
        return store.types["geometry_msgs/msg/Vector3Stamped"](header=_header(store, t, "gimbal"), vector=vec)
    if kind == "quaternion":
        # REP-103 signs: yaw counter-clockwise positive, pitch nose-down positive.
        x, y, z, w = _quaternion_zyx(math.radians(-yaw), math.radians(-pitch), math.radians(roll))
        quat = store.types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)
        return store.types["geometry_msgs/msg/QuaternionStamped"](
            header=_header(store, t, "gimbal"), quaternion=quat)
    raise ValueError(f"unknown angle message {kind!r}; choose one of {ANGLE_MSGS}")


def _command_msg(store, t: float, rates_dps: tuple[float, float], kind: str, units: str = "rad"):
    yaw_rate, pitch_rate = rates_dps
    vec3 = store.types["geometry_msgs/msg/Vector3"]
    if kind == "vector3":
        scale = 1.0 if units == "deg" else math.pi / 180.0
        return store.types["geometry_msgs/msg/Vector3Stamped"](
            header=_header(store, t, "gimbal"), vector=vec3(x=0.0, y=pitch_rate * scale, z=yaw_rate * scale))
    if kind == "twist":
        twist = store.types["geometry_msgs/msg/Twist"](
            linear=vec3(x=0.0, y=0.0, z=0.0),
            angular=vec3(x=0.0, y=-math.radians(pitch_rate), z=-math.radians(yaw_rate)),
        )
        return store.types["geometry_msgs/msg/TwistStamped"](header=_header(store, t, "gimbal"), twist=twist)
    raise ValueError(f"unknown command message {kind!r}; choose one of {COMMAND_MSGS}")


def _ros_orientation(roll_deg: float, pitch_deg: float, yaw_deg: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the REP-103 orientation (FLU body in ENU) of an aircraft whose NED/FRD Z-Y-X Euler
    angles are these: R_ENU←FLU = P_ENU←NED · Rz(yaw) Ry(pitch) Rx(roll) · P_FRD←FLU, as a quaternion."""
    r, p, y = (math.radians(a) for a in (roll_deg, pitch_deg, yaw_deg))
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    enu_from_ned = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]])  # (E, N, U) = (N, E, −D)
    frd_from_flu = np.diag([1, -1, -1])  # (F, R, D) = (F, −L, −U)
    m = enu_from_ned @ rz @ ry @ rx @ frd_from_flu
    # The matrix's quaternion (Shepperd: from its largest of w², x², y², z²).
    k = int(np.argmax([np.trace(m), m[0, 0], m[1, 1], m[2, 2]]))
    if k == 0:
        w = math.sqrt(1 + np.trace(m)) / 2
        x, y, z = (m[2, 1] - m[1, 2]) / (4 * w), (m[0, 2] - m[2, 0]) / (4 * w), (m[1, 0] - m[0, 1]) / (4 * w)
    else:
        i, j, h = {1: (0, 1, 2), 2: (1, 2, 0), 3: (2, 0, 1)}[k]
        v = [0.0, 0.0, 0.0]
        v[i] = math.sqrt(1 + m[i, i] - m[j, j] - m[h, h]) / 2
        v[j], v[h] = (m[i, j] + m[j, i]) / (4 * v[i]), (m[i, h] + m[h, i]) / (4 * v[i])
        w = (m[h, j] - m[j, h]) / (4 * v[i])
        x, y, z = v
    return float(x), float(y), float(z), float(w)


def _aircraft_msg(store, t: float, attitude_deg: tuple[float, float, float], kind: str):
    """One aircraft attitude message of ``kind`` (an ``AIRCRAFT_MSGS`` key)."""
    types = store.types
    x, y, z, w = (0.0, 0.0, 0.0, 0.0) if kind == "imu_no_orientation" else _ros_orientation(*attitude_deg)
    quat = types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)
    header = _header(store, t, "base_link")
    if kind == "quaternion":
        return types["geometry_msgs/msg/QuaternionStamped"](header=header, quaternion=quat)
    vec3 = types["geometry_msgs/msg/Vector3"]
    if kind.startswith("imu"):
        covariance = np.zeros(9)
        covariance[0] = -1.0 if kind == "imu_no_orientation" else 1e-4
        return types["sensor_msgs/msg/Imu"](
            header=header, orientation=quat, orientation_covariance=covariance,
            angular_velocity=vec3(x=0.0, y=0.0, z=0.1), angular_velocity_covariance=np.zeros(9),
            linear_acceleration=vec3(x=0.0, y=0.0, z=9.81), linear_acceleration_covariance=np.zeros(9))
    pose = types["geometry_msgs/msg/Pose"](position=types["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=10.0),
                                           orientation=quat)
    if kind == "pose":
        return types["geometry_msgs/msg/PoseStamped"](header=header, pose=pose)
    twist = types["geometry_msgs/msg/Twist"](linear=vec3(x=0.0, y=0.0, z=0.0), angular=vec3(x=0.0, y=0.0, z=0.0))
    return types["nav_msgs/msg/Odometry"](
        header=header, child_frame_id="base_link",
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=types["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))


def _detections_msg(store, t: float, boxes: list[Box], legacy: bool):
    types = store.types
    pose_cov = types["geometry_msgs/msg/PoseWithCovariance"](
        pose=types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
            orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
        covariance=np.zeros(36),
    )
    detections = []
    for box in boxes:
        if legacy:
            center = types["geometry_msgs/msg/Pose2D"](x=box.cx, y=box.cy, theta=0.0)
            result = types["vision_msgs/msg/ObjectHypothesisWithPose"](
                id=int(box.class_id), score=box.confidence, pose=pose_cov)
            empty = types["sensor_msgs/msg/Image"](
                header=_header(store, t), height=0, width=0, encoding="", is_bigendian=0, step=0,
                data=np.zeros(0, np.uint8))
            extra = {"source_img": empty}
        else:
            center = types["vision_msgs/msg/Pose2D"](
                position=types["vision_msgs/msg/Point2D"](x=box.cx, y=box.cy), theta=0.0)
            result = types["vision_msgs/msg/ObjectHypothesisWithPose"](
                hypothesis=types["vision_msgs/msg/ObjectHypothesis"](class_id=box.class_id, score=box.confidence),
                pose=pose_cov)
            extra = {"id": ""}
        bbox = types["vision_msgs/msg/BoundingBox2D"](center=center, size_x=box.w, size_y=box.h)
        detections.append(types["vision_msgs/msg/Detection2D"](
            header=_header(store, t), results=[result], bbox=bbox, **extra))
    return types["vision_msgs/msg/Detection2DArray"](header=_header(store, t), detections=detections)


# --- the messages of a recording, in log-time order --------------------------------------------------


DEFAULT_TOPICS = {
    "image": "/camera/image_raw",
    "compressed": "/camera/image_raw/compressed",
    "gimbal": "/gimbal/angles",
    "detections": "/detector/detections",
    "command": "/gimbal/cmd_rate",
    "attitude": "/drone/attitude_rpy",
}


def _messages(
    store, flight: Flight, *, image_encoding: str, angle_msg: str, angle_units: str, command_msg: str,
    legacy_vision: bool, topics: dict[str, str], zero_stamps: bool, attitude_distractor: bool,
):
    """(topic, msgtype, log time s, message) of the whole flight, and the expected RGB frames."""
    out, expected = [], []
    stamp = (lambda t: 0.0) if zero_stamps else (lambda t: t)
    for t, rgb in zip(flight.image_times, flight.frames, strict=True):
        if image_encoding == "jpeg":
            msg, want = _compressed_image(store, stamp(t), rgb)
            out.append((topics["image"], "sensor_msgs/msg/CompressedImage", t, msg))
        else:
            msg, want = _raw_image(store, stamp(t), rgb, image_encoding)
            out.append((topics["image"], "sensor_msgs/msg/Image", t, msg))
        expected.append((t, want))
    gimbal_types = {"joint_state": "sensor_msgs/msg/JointState", "vector3": "geometry_msgs/msg/Vector3Stamped",
                    "quaternion": "geometry_msgs/msg/QuaternionStamped"}
    for t, angles in zip(flight.gimbal_times, flight.angles_deg, strict=True):
        out.append((topics["gimbal"], gimbal_types[angle_msg], t,
                    _gimbal_msg(store, stamp(t), angles, angle_msg, angle_units)))
        if attitude_distractor:  # aircraft attitude, yaw/pitch/roll 1°/2°/3°: must not be taken as gimbal
            out.append((topics["attitude"], "geometry_msgs/msg/Vector3Stamped", t,
                        _gimbal_msg(store, stamp(t), (1.0, 2.0, 3.0), "vector3", "rad")))
    for t, boxes in zip(flight.detection_times, flight.boxes, strict=True):
        out.append((topics["detections"], "vision_msgs/msg/Detection2DArray", t,
                    _detections_msg(store, stamp(t), boxes, legacy_vision)))
    command_types = {"vector3": "geometry_msgs/msg/Vector3Stamped", "twist": "geometry_msgs/msg/TwistStamped"}
    for t, rates in zip(flight.command_times, flight.rates_dps, strict=True):
        out.append((topics["command"], command_types[command_msg], t, _command_msg(store, stamp(t), rates, command_msg, angle_units)))
    for t, attitude in zip(flight.aircraft_times, flight.attitude_deg, strict=True):
        out.append((topics["aircraft"], AIRCRAFT_MSGS[flight.aircraft_msg][1], t,
                    _aircraft_msg(store, stamp(t), attitude, flight.aircraft_msg)))
    for topic, (msgtype, samples) in flight.altitudes.items():
        out += [(topic, msgtype, t, _altitude_msg(store, stamp(t), metres, msgtype)) for t, metres in samples]
    out.sort(key=lambda m: m[2])
    return out, expected


def _plan(flight, image_encoding, topics, attitude_distractor):
    chosen = dict(DEFAULT_TOPICS)
    if image_encoding == "jpeg":
        chosen["image"] = chosen["compressed"]
    chosen.update(topics or {})
    roles = {
        "image": chosen["image"],
        "gimbal": chosen["gimbal"] if flight.gimbal_times else None,
        "detections": chosen["detections"] if flight.detection_times else None,
        "command": chosen["command"] if flight.command_times else None,
    }
    if flight.aircraft_msg:
        chosen.setdefault("aircraft", AIRCRAFT_MSGS[flight.aircraft_msg][0])
        if flight.aircraft_msg != "imu_no_orientation":  # a source names the role only where it is fed
            roles["aircraft"] = chosen["aircraft"]
    return chosen, roles


def _plain(value):
    """A rosbags message as nested dicts, lists and bytes: what mcap-ros2-support's encoder takes."""
    if isinstance(value, np.ndarray):
        return value.tobytes() if value.dtype == np.uint8 else value.tolist()
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if hasattr(value, "__dataclass_fields__"):
        return {k: _plain(getattr(value, k)) for k in value.__dataclass_fields__ if k != "__msgtype__"}
    return value


def _ns(t: float) -> int:
    return int(round(t * 1e9))


def _prepare(flight, *, ros1, image_encoding, angle_msg, angle_units, command_msg, legacy_vision, topics,
             zero_stamps, attitude_distractor):
    """What every writer needs: the flight, its typestore, the topic roles, the messages and what to expect back."""
    flight = flight or make_flight()
    store = make_typestore(ros1=ros1, legacy_vision=legacy_vision)
    chosen, roles = _plan(flight, image_encoding, topics, attitude_distractor)
    messages, expected = _messages(
        store, flight, image_encoding=image_encoding, angle_msg=angle_msg, angle_units=angle_units,
        command_msg=command_msg, legacy_vision=legacy_vision, topics=chosen, zero_stamps=zero_stamps,
        attitude_distractor=attitude_distractor)
    return flight, store, roles, messages, expected


def write_ros1_bag(
    path: str | Path, flight: Flight | None = None, *, image_encoding: str = "rgb8",
    angle_msg: str = "vector3", angle_units: str = "rad", command_msg: str = "vector3",
    legacy_vision: bool = True, topics: dict[str, str] | None = None, zero_stamps: bool = False,
    attitude_distractor: bool = False,
) -> Written:
    """A ROS1 ``.bag`` (rosbags Writer, Noetic types, legacy vision_msgs unless told otherwise)."""
    flight, store, roles, messages, expected = _prepare(
        flight, ros1=True, image_encoding=image_encoding, angle_msg=angle_msg, angle_units=angle_units,
        command_msg=command_msg, legacy_vision=legacy_vision, topics=topics, zero_stamps=zero_stamps,
        attitude_distractor=attitude_distractor)
    path = Path(path)
    with Ros1Writer(path) as writer:
        connections = {}
        for topic, msgtype, t, msg in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(connections[topic], _ns(t), store.serialize_ros1(msg, msgtype))
    return Written(path, flight, roles, expected, image_encoding, legacy_vision)


def write_ros2_bag(
    path: str | Path, flight: Flight | None = None, *, storage: str = "sqlite3", image_encoding: str = "rgb8",
    angle_msg: str = "joint_state", angle_units: str = "rad", command_msg: str = "twist",
    legacy_vision: bool = False, topics: dict[str, str] | None = None, zero_stamps: bool = False,
    attitude_distractor: bool = False,
) -> Written:
    """A ROS2 bag folder (``metadata.yaml`` + sqlite3 ``.db3`` or ``.mcap``), Humble types."""
    flight, store, roles, messages, expected = _prepare(
        flight, ros1=False, image_encoding=image_encoding, angle_msg=angle_msg, angle_units=angle_units,
        command_msg=command_msg, legacy_vision=legacy_vision, topics=topics, zero_stamps=zero_stamps,
        attitude_distractor=attitude_distractor)
    plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
    path = Path(path)
    with Ros2Writer(path, version=9, storage_plugin=plugin) as writer:
        connections = {}
        for topic, msgtype, t, msg in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(connections[topic], _ns(t), bytes(store.serialize_cdr(msg, msgtype)))
    return Written(path, flight, roles, expected, image_encoding, legacy_vision)


def write_mcap(
    path: str | Path, flight: Flight | None = None, *, image_encoding: str = "jpeg",
    angle_msg: str = "quaternion", angle_units: str = "rad", command_msg: str = "vector3",
    legacy_vision: bool = False, topics: dict[str, str] | None = None, zero_stamps: bool = False,
    attitude_distractor: bool = False,
) -> Written:
    """A plain ``.mcap`` file (no metadata.yaml), ROS2 CDR messages encoded by mcap-ros2-support."""
    from mcap_ros2.writer import Writer as McapRos2Writer

    flight, store, roles, messages, expected = _prepare(
        flight, ros1=False, image_encoding=image_encoding, angle_msg=angle_msg, angle_units=angle_units,
        command_msg=command_msg, legacy_vision=legacy_vision, topics=topics, zero_stamps=zero_stamps,
        attitude_distractor=attitude_distractor)
    path = Path(path)
    with path.open("wb") as stream:
        writer = McapRos2Writer(stream)
        schemas = {}
        for topic, msgtype, t, msg in messages:
            if msgtype not in schemas:
                schemas[msgtype] = writer.register_msgdef(msgtype, store.generate_msgdef(msgtype, ros_version=2)[0])
            writer.write_message(topic, schemas[msgtype], _plain(msg), log_time=_ns(t), publish_time=_ns(t))
        writer.finish()
    return Written(path, flight, roles, expected, image_encoding, legacy_vision)


WRITERS = {
    "ros1": write_ros1_bag,
    "ros2_sqlite3": lambda path, flight=None, **kw: write_ros2_bag(path, flight, storage="sqlite3", **kw),
    "ros2_mcap": lambda path, flight=None, **kw: write_ros2_bag(path, flight, storage="mcap", **kw),
    "mcap": write_mcap,
}
"""Every recording format by name, for parametrised tests. ``path`` for ros2_* is a folder to create."""
