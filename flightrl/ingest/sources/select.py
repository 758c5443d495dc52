"""Which topic feeds which stream role: auto-detection by message type, and the overrides.

Pure functions over a recording's channel list, so ``flightrl inspect`` and ingest pick the same
topics and give the same reasons. The rules, in order:

- **image**: ``sensor_msgs/Image`` or ``CompressedImage``. Depth-like names (depth, disparity)
  lose to any other; then the most messages wins (highest rate); on a tie the raw image wins over
  the compressed one (the same camera, lossless).
- **command**: ``Vector3Stamped`` or ``TwistStamped`` whose name says command (cmd, command,
  setpoint); the most messages wins.
- **gimbal**: ``JointState``, ``Vector3Stamped`` or ``QuaternionStamped`` not already taken as
  the command. Names that say gimbal (gimbal, ptz, pan_tilt, camera_mount) beat neutral names;
  names that say the aircraft (attitude, imu, odom, vehicle) are never auto-picked, because
  the aircraft's attitude is not the camera's (force one with ``--gimbal-topic``). Then the
  most messages wins.
- **detections**: ``vision_msgs/Detection2DArray``; the most messages wins.
- **aircraft** (the aircraft's attitude, ``observation.aircraft``): ``sensor_msgs/Imu``,
  ``geometry_msgs/PoseStamped``, ``nav_msgs/Odometry`` or ``QuaternionStamped`` not already taken.
  Names that say gimbal or camera are never auto-picked (that attitude is the camera's); an ``Imu``
  whose first message has no orientation (``orientation_covariance[0] == -1``, as mavros'
  ``imu/data_raw``) is skipped; a ``PoseStamped`` or ``QuaternionStamped`` needs a name that says the
  aircraft (attitude, imu, odom, local_position, mavros, dji, drone...). Then a name saying attitude
  beats an ``Imu``, which beats ``Odometry``, which beats the other two; then the most messages wins.
- **altitude** (the hover height, ``FlightMetadata.altitude_m``): a ``std_msgs/Float64`` or ``Float32``
  whose name says relative altitude or height (MAVROS's ``/mavros/global_position/rel_alt``, DJI's
  ``height_above_takeoff``), or a ``mavros_msgs/Altitude`` (its ``relative`` field). Names that say
  gimbal or camera, or an altitude above sea level (amsl, msl), are never auto-picked; a name saying
  relative (rel_alt, relative, above_takeoff, agl) beats an ``Altitude`` message, which beats a plain
  altitude or height name; then the most messages wins.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from flightrl.errors import SourceError

ROLES = ("image", "gimbal", "detections", "command", "aircraft", "altitude")
OPTIONAL_ROLES = ("aircraft", "altitude")
"""Roles a source names in ``selection()`` only where a topic feeds them."""
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
GIMBAL_TYPES = ("sensor_msgs/msg/JointState", "geometry_msgs/msg/Vector3Stamped",
                "geometry_msgs/msg/QuaternionStamped")
DETECTION_TYPES = ("vision_msgs/msg/Detection2DArray",)
COMMAND_TYPES = ("geometry_msgs/msg/Vector3Stamped", "geometry_msgs/msg/TwistStamped")
IMU_TYPE = "sensor_msgs/msg/Imu"
AIRCRAFT_TYPES = (IMU_TYPE, "nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped",
                  "geometry_msgs/msg/QuaternionStamped")
MAVROS_ALTITUDE = "mavros_msgs/msg/Altitude"
ALTITUDE_TYPES = ("std_msgs/msg/Float64", "std_msgs/msg/Float32", MAVROS_ALTITUDE)
ROLE_TYPES = {"image": IMAGE_TYPES, "gimbal": GIMBAL_TYPES, "detections": DETECTION_TYPES,
              "command": COMMAND_TYPES, "aircraft": AIRCRAFT_TYPES, "altitude": ALTITUDE_TYPES}
ROLE_FLAGS = {"image": "--image-topic", "gimbal": "--gimbal-topic", "detections": "--detections-topic",
              "command": "--command-topic", "aircraft": "--aircraft-topic", "altitude": "--altitude-topic"}

COMMAND_WORDS = re.compile(r"cmd|command|setpoint|set_point", re.IGNORECASE)
GIMBAL_WORDS = re.compile(r"gimbal|ptz|pan_?tilt|camera_mount|mount", re.IGNORECASE)
AIRCRAFT_WORDS = re.compile(r"attitude|imu|odom|vehicle|aircraft|body|base_link", re.IGNORECASE)
DEPTH_WORDS = re.compile(r"depth|disparity", re.IGNORECASE)
CAMERA_WORDS = re.compile(r"camera|cam\b|gimbal|ptz|pan_?tilt|mount", re.IGNORECASE)
AIRCRAFT_NAME_WORDS = re.compile(r"attitude|imu|odom|vehicle|aircraft|body|base_link|local_position|mavros|dji|"
                                 r"drone|uav|fcu", re.IGNORECASE)
ATTITUDE_WORDS = re.compile(r"attitude", re.IGNORECASE)
RELATIVE_ALTITUDE_WORDS = re.compile(r"rel_?alt|relative|above_takeoff|above_ground|agl|from_home", re.IGNORECASE)
ALTITUDE_WORDS = re.compile(r"altitude|height|(?<![a-z])alt(?![a-z])", re.IGNORECASE)
SEA_LEVEL_WORDS = re.compile(r"amsl|msl|sea_level|ellipsoid|geoid|wgs84", re.IGNORECASE)
NO_ORIENTATION = "its Imu messages carry no orientation (orientation_covariance[0] = -1)"


@dataclass(frozen=True)
class Channel:
    """One topic of a recording, as the reader's index describes it."""

    topic: str
    msgtype: str
    count: int
    rate_hz: float


def normalise_msgtype(name: str) -> str:
    """'sensor_msgs/Image' and 'sensor_msgs/msg/Image' both as 'sensor_msgs/msg/Image'."""
    parts = name.strip().split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name.strip()


def short_type(msgtype: str) -> str:
    return msgtype.rsplit("/", 1)[-1]


@dataclass
class Choice:
    """The topic chosen for every role, and a reason for every topic."""

    selection: dict[str, str | None]
    roles: dict[str, str | None]
    """topic → role it feeds (None: unused)."""
    why: dict[str, str]
    """topic → why it was or was not picked."""


def _list_topics(channels: list[Channel]) -> str:
    return ", ".join(f"{c.topic} ({short_type(c.msgtype)})" for c in channels) or "none"


def _override(role: str, topic: str, channels: list[Channel], where: Path | str) -> Channel:
    """The channel an override names, checked to exist and to have a type the role can read."""
    by_topic = {c.topic: c for c in channels}
    flag = ROLE_FLAGS[role]
    if topic not in by_topic:
        raise SourceError(f"{flag} {topic!r} is not a topic of this recording", where=where,
                          fix=f"topics there: {_list_topics(channels)}")
    channel = by_topic[topic]
    if channel.msgtype not in ROLE_TYPES[role]:
        raise SourceError(
            f"{flag} {topic!r} is a {channel.msgtype}, which cannot be the {role} stream", where=where,
            fix=f"pick a topic of type {', '.join(map(short_type, ROLE_TYPES[role]))}")
    return channel


def _image_key(c: Channel):
    return (not DEPTH_WORDS.search(c.topic), c.count, c.msgtype == "sensor_msgs/msg/Image")


def _gimbal_score(c: Channel) -> int:
    if GIMBAL_WORDS.search(c.topic):
        return 2
    if AIRCRAFT_WORDS.search(c.topic):
        return -1
    return 1 if c.msgtype == "sensor_msgs/msg/JointState" else 0


def _pick(choice: Choice, role: str, candidates: list[Channel], key, reason) -> None:
    """Give ``role`` the best of ``candidates`` (unless an override took it), with the reasons."""
    if choice.selection[role] or not candidates:
        return
    best = max(candidates, key=key)
    choice.selection[role] = best.topic
    choice.why[best.topic] = f"{role}: {reason(best, candidates)}"
    for other in candidates:
        choice.why.setdefault(other.topic, f"{role} candidate, not picked: {best.topic} ranks higher")


def _taken(choice: Choice) -> set[str]:
    return {t for t in choice.selection.values() if t}


def choose_topics(channels: list[Channel], overrides: dict[str, str | None], where: Path | str, *,
                  no_orientation: frozenset[str] = frozenset()) -> Choice:
    """Pick a topic per role (overrides first, then the rules in the module docstring).

    ``no_orientation``: ``Imu`` topics whose messages carry no orientation (the reader looked).
    """
    choice = Choice(selection=dict.fromkeys(ROLES), roles={}, why={})
    selection, why = choice.selection, choice.why
    for role in ROLES:
        if overrides.get(role):
            selection[role] = _override(role, overrides[role], channels, where).topic
            why[selection[role]] = f"{role}: set by {ROLE_FLAGS[role]} / profile"
    if selection["aircraft"] in no_orientation:
        raise SourceError(f"--aircraft-topic {selection['aircraft']!r}: {NO_ORIENTATION}", where=where,
                          fix="name a topic holding the aircraft's orientation (an Imu with orientation, a pose, "
                              "odometry or an attitude quaternion)")

    images = [c for c in channels if c.msgtype in IMAGE_TYPES]

    def image_reason(best, cands):
        if len(cands) == 1:
            return "the only image topic"
        tied = [c for c in cands if c.count == best.count and c is not best]
        if tied and DEPTH_WORDS.search(tied[0].topic) is None:
            return f"most messages ({best.count}); raw preferred over compressed on a tie"
        return f"most messages ({best.count}) among {len(cands)} image topics (highest rate)"

    _pick(choice, "image", images, _image_key, image_reason)
    if selection["image"] is None:
        raise SourceError("no camera image topic (sensor_msgs/Image or CompressedImage) in this recording",
                          where=where, fix=f"record the camera, or name it with --image-topic; topics there: "
                                           f"{_list_topics(channels)}")

    commands = [c for c in channels if c.msgtype in COMMAND_TYPES and COMMAND_WORDS.search(c.topic)
                and c.topic not in _taken(choice)]
    _pick(choice, "command", commands, lambda c: c.count,
          lambda b, cs: f"rate-command type with a command name ({short_type(b.msgtype)})")
    _choose_gimbal(choice, channels)
    detections = [c for c in channels if c.msgtype in DETECTION_TYPES]
    _pick(choice, "detections", detections, lambda c: c.count,
          lambda b, cs: "the only Detection2DArray topic" if len(cs) == 1 else f"most messages ({b.count})")
    _choose_aircraft(choice, channels, no_orientation)
    _choose_altitude(choice, channels)

    choice.roles = {c.topic: None for c in channels}
    for role, topic in selection.items():
        if topic:
            choice.roles[topic] = role
    for c in channels:
        why.setdefault(c.topic, f"not used ({short_type(c.msgtype)} is no role's type)")
    return choice


def _choose_gimbal(choice: Choice, channels: list[Channel]) -> None:
    taken = _taken(choice)
    gimbals = [c for c in channels if c.msgtype in GIMBAL_TYPES and c.topic not in taken
               and not COMMAND_WORDS.search(c.topic)]
    for c in gimbals:
        if _gimbal_score(c) < 0:
            choice.why[c.topic] = ("gimbal candidate, not picked: the name says aircraft attitude, not the gimbal "
                                   "(use --gimbal-topic to force it)")
    usable = [c for c in gimbals if _gimbal_score(c) >= 0]

    def gimbal_reason(best, cands):
        named = "the name says gimbal" if _gimbal_score(best) == 2 else f"{short_type(best.msgtype)} angles"
        rivals = [c.topic for c in gimbals if c is not best]
        return named + (f", preferred over {', '.join(rivals)}" if rivals else "")

    _pick(choice, "gimbal", usable, lambda c: (_gimbal_score(c), c.count), gimbal_reason)


def _aircraft_score(c: Channel) -> int:
    """3: the name says attitude; 2: an Imu; 1: Odometry; 0: a pose or quaternion named for the aircraft;
    −1: not the aircraft's (a gimbal or camera name, or a pose or quaternion with a neutral name)."""
    if CAMERA_WORDS.search(c.topic):
        return -1
    if ATTITUDE_WORDS.search(c.topic):
        return 3
    if c.msgtype == IMU_TYPE:
        return 2
    if c.msgtype == "nav_msgs/msg/Odometry":
        return 1
    return 0 if AIRCRAFT_NAME_WORDS.search(c.topic) else -1


def _choose_aircraft(choice: Choice, channels: list[Channel], no_orientation: frozenset[str]) -> None:
    """The aircraft attitude topic, where there is one (``selection["aircraft"]`` stays None otherwise)."""
    taken = _taken(choice)
    candidates = [c for c in channels if c.msgtype in AIRCRAFT_TYPES and c.topic not in taken]
    usable = []
    for c in candidates:
        if c.topic in no_orientation:
            choice.why[c.topic] = f"aircraft candidate, not picked: {NO_ORIENTATION}"
        elif _aircraft_score(c) < 0:
            said = "gimbal or camera" if CAMERA_WORDS.search(c.topic) else "nothing of the aircraft"
            choice.why.setdefault(c.topic, f"aircraft candidate, not picked: the name says {said} "
                                           "(use --aircraft-topic to force it)")
        else:
            usable.append(c)

    def aircraft_reason(best, cands):
        kind = short_type(best.msgtype)
        named = "the name says attitude" if _aircraft_score(best) == 3 else             f"an {kind} orientation" if best.msgtype == IMU_TYPE else f"{kind} orientation, the name says aircraft"
        rivals = [c.topic for c in cands if c is not best]
        return f"{named} ({kind}; REP-103 ENU/FLU, read as NED roll, pitch, yaw)" + \
            (f", preferred over {', '.join(rivals)}" if rivals else "")

    _pick(choice, "aircraft", usable, lambda c: (_aircraft_score(c), c.count), aircraft_reason)


def _altitude_score(c: Channel) -> int:
    """3: the name says relative altitude; 2: a mavros_msgs/Altitude; 1: the name says altitude or height;
    −1: not the hover height (a gimbal or camera name, an altitude above sea level, a neutral name)."""
    if CAMERA_WORDS.search(c.topic) or SEA_LEVEL_WORDS.search(c.topic):
        return -1
    if RELATIVE_ALTITUDE_WORDS.search(c.topic):
        return 3
    if c.msgtype == MAVROS_ALTITUDE:
        return 2
    return 1 if ALTITUDE_WORDS.search(c.topic) else -1


def _altitude_refusal(c: Channel) -> str:
    """Why an altitude-typed topic is not auto-picked (its score is −1)."""
    if CAMERA_WORDS.search(c.topic):
        return "the name says gimbal or camera"
    if SEA_LEVEL_WORDS.search(c.topic):
        return "the name says an altitude above sea level, not the height above the ground"
    return "the name says nothing of altitude or height"


def _choose_altitude(choice: Choice, channels: list[Channel]) -> None:
    """The relative-altitude topic, where there is one: a Float64 of any name would be a guess (a battery
    voltage, a temperature), so only names and types that say height above the ground are taken."""
    candidates = [c for c in channels if c.msgtype in ALTITUDE_TYPES and c.topic not in _taken(choice)]
    for c in candidates:
        if _altitude_score(c) < 0:
            choice.why.setdefault(c.topic, f"altitude candidate, not picked: {_altitude_refusal(c)} "
                                           "(use --altitude-topic to force it)")
    usable = [c for c in candidates if _altitude_score(c) >= 0]

    def altitude_reason(best, cands):
        score = _altitude_score(best)
        named = "the name says relative altitude" if score == 3 else "its relative field (mavros_msgs/Altitude)" \
            if score == 2 else "the name says altitude or height"
        if score != 2 and best.msgtype == MAVROS_ALTITUDE:
            named += ", its relative field"
        rivals = [c.topic for c in cands if c is not best]
        return f"{named} ({short_type(best.msgtype)}, metres)" + (f", preferred over {', '.join(rivals)}" if rivals else "")

    _pick(choice, "altitude", usable, lambda c: (_altitude_score(c), c.count), altitude_reason)
