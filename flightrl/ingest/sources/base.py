"""What every message-log source (ROS1, ROS2, plain MCAP) shares: roles, records, streaming.

A subclass only knows its file format: it lists its channels and yields ``(log_time_ns, msg)``
for one topic. Everything in flightrl's terms (which topic is which stream, angles in degrees,
RGB frames) happens here, once, through ``select`` and ``flightrl.ingest.messages``.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import closing
from pathlib import Path

from flightrl.errors import SourceError
from flightrl.ingest import messages, records
from flightrl.ingest.records import CommandRecord, DetectionRecord, GimbalRecord, ImageRecord, TopicInfo
from flightrl.ingest.sources.select import IMU_TYPE, OPTIONAL_ROLES, ROLES, Channel, Choice, choose_topics


class MessageSource:
    """A recording of typed messages. Open with ``with``; images stream, other streams are lists."""

    format = "?"

    def __init__(self, path: str | Path, overrides=None):
        self.path = str(path)
        self.overrides = overrides
        self._channels: list[Channel] | None = None
        self._choice: Choice | None = None
        self._image_size: tuple[int, int] | None = None

    # --- what a file format provides ---------------------------------------------------------
    def _open(self) -> list[Channel]:
        raise NotImplementedError

    def _close(self) -> None:
        raise NotImplementedError

    def _read(self, topic: str) -> Iterator[tuple[int, object]]:
        """(log time ns, deserialised message) of one topic, in log-time order."""
        raise NotImplementedError

    # --- the Source protocol ----------------------------------------------------------------------
    def __enter__(self) -> MessageSource:
        if getattr(self.overrides, "telemetry", None):
            raise SourceError("--telemetry applies to a video source; a message log carries its own topics",
                              where=self.path, fix="name the gimbal topic with --gimbal-topic instead")
        self._channels = self._open()
        try:
            wanted = {role: getattr(self.overrides, role, None) for role in ROLES}
            self._choice = choose_topics(self._channels, wanted, self.path, no_orientation=self._imu_without_orientation())
        except BaseException:
            self._close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self._close()

    def _require_open(self) -> Choice:
        if self._choice is None:
            raise RuntimeError("open the source with `with open_source(...) as src:` first")
        return self._choice

    def topics(self) -> list[TopicInfo]:
        choice = self._require_open()
        return [TopicInfo(name=c.topic, msgtype=c.msgtype, count=c.count, rate_hz=c.rate_hz,
                          role=choice.roles.get(c.topic), why=choice.why.get(c.topic, ""))
                for c in self._channels]

    def selection(self) -> dict[str, str | None]:
        """Role → topic; ``aircraft`` and ``altitude`` only where a topic was chosen for them."""
        return {role: topic for role, topic in self._require_open().selection.items()
                if role not in OPTIONAL_ROLES or topic}

    def _imu_without_orientation(self) -> frozenset[str]:
        """``Imu`` topics whose first message says it has no orientation (orientation_covariance[0] = −1)."""
        found = set()
        for c in self._channels:
            if c.msgtype == IMU_TYPE and c.count:
                with closing(self._read(c.topic)) as stream:
                    first = next(stream, None)
                if first is not None and messages.orientation_of(first[1]) is None:
                    found.add(c.topic)
        return frozenset(found)

    def _stamped(self, topic: str) -> list[tuple[float, object]]:
        return [(messages.stamp_seconds(msg, ns), msg) for ns, msg in self._read(topic)]

    def _where(self, topic: str) -> str:
        return f"{self.path} topic {topic}"

    def images(self) -> Iterator[ImageRecord]:
        """Frames one at a time: raw images decoded to RGB arrays, compressed ones as their bytes."""
        topic = self._require_open().selection["image"]
        where = self._where(topic)
        compressed = self._msgtype(topic).endswith("/CompressedImage")
        for ns, msg in self._read(topic):
            t = messages.stamp_seconds(msg, ns)
            if compressed:  # decoded by whoever needs pixels (messages.decode_compressed)
                yield ImageRecord(t=t, data=bytes(msg.data), encoding=messages.compressed_format(msg))
            else:
                yield ImageRecord(t=t, data=messages.image_to_rgb(msg, where=where), encoding="rgb8")

    def image_size(self) -> tuple[int, int]:
        """(width, height) of the camera frames, from the first one."""
        if self._image_size is None:
            with closing(self.images()) as frames:
                first = next(frames, None)
            if first is None:
                raise SourceError("the image topic holds no messages", where=self.path,
                                  fix="pick another topic with --image-topic")
            pixels = first.data if first.encoding == "rgb8" else messages.decode_compressed(first.data)
            self._image_size = (int(pixels.shape[1]), int(pixels.shape[0]))
        return self._image_size

    def _msgtype(self, topic: str) -> str:
        return next(c.msgtype for c in self._channels if c.topic == topic)

    def gimbal(self) -> list[GimbalRecord]:
        topic = self._require_open().selection["gimbal"]
        if topic is None:
            return []
        units = getattr(self.overrides, "angle_units", None)
        return messages.gimbal_records(self._msgtype(topic), self._stamped(topic), angle_units=units,
                                       where=self._where(topic))

    def commands(self) -> list[CommandRecord]:
        topic = self._require_open().selection["command"]
        if topic is None:
            return []
        units = getattr(self.overrides, "angle_units", None)
        return messages.command_records(self._msgtype(topic), self._stamped(topic), angle_units=units,
                                        where=self._where(topic))

    def aircraft(self) -> list[records.AttitudeRecord]:
        """The aircraft's roll, pitch, yaw (degrees, flightrl's signs) from its attitude topic, if one was chosen."""
        topic = self._require_open().selection["aircraft"]
        return [] if topic is None else messages.aircraft_records(self._stamped(topic))

    def altitude(self) -> list[records.AltitudeRecord]:
        """The relative altitude samples (metres) of the altitude topic, if one was chosen."""
        topic = self._require_open().selection["altitude"]
        return [] if topic is None else messages.altitude_records(self._stamped(topic))

    @property
    def altitude_name(self) -> str | None:
        """The altitude topic, as ``FlightMetadata.altitude_source`` names it."""
        return self._require_open().selection["altitude"]

    @property
    def aircraft_message(self) -> str | None:
        topic = self._require_open().selection["aircraft"]
        return None if topic is None else self._msgtype(topic)

    @property
    def notes(self) -> list[str]:
        """What ``inspect`` and the metadata say about the choice: the aircraft attitude's frames."""
        topic = self._require_open().selection["aircraft"]
        if topic is None:
            return []
        return [f"aircraft attitude from {topic} ({self._msgtype(topic)}): a REP-103 orientation (FLU body in an "
                "ENU world) turned into NED/FRD roll, pitch, yaw; the yaw is a compass heading where the source's "
                "is referenced to east (an IMU without a magnetometer starts anywhere)"]

    def detections(self) -> list[DetectionRecord]:
        topic = self._require_open().selection["detections"]
        if topic is None:
            return []
        size = self.image_size()
        return [messages.detections_record(t, msg, size) for t, msg in self._stamped(topic)]


def rate_hz(count: int, start_ns: int, end_ns: int) -> float:
    """Mean rate of a topic over the recording's span (messages − 1 over seconds)."""
    span = (end_ns - start_ns) * 1e-9
    return (count - 1) / span if count > 1 and span > 0 else 0.0
