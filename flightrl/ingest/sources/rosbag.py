"""ROS1 ``.bag`` files and ROS2 bag folders (sqlite3 or mcap storage), through rosbags' AnyReader.

Message types come from the bag's own definitions where it carries them (every ROS1 bag, and
ROS2 bags with definitions in their storage); otherwise from ROS1 Noetic / ROS2 Humble plus
vision_msgs (``rostypes.make_typestore``). Nothing needs a ROS installation.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from flightrl.errors import SourceError, reason
from flightrl.ingest.sources.base import MessageSource, rate_hz
from flightrl.ingest.sources.rostypes import make_typestore
from flightrl.ingest.sources.select import Channel, normalise_msgtype

FIX_DAMAGED = {
    "rosbag1": "the file is damaged or not a bag: re-copy it, or repair it with `rosbag reindex`",
    "rosbag2": "the bag is damaged: re-copy the folder, or repair it with `ros2 bag reindex`",
}


class RosbagSource(MessageSource):
    def __init__(self, path: str | Path, overrides=None):
        super().__init__(path, overrides)
        self.ros1 = Path(path).suffix == ".bag" and Path(path).is_file()
        self.format = "rosbag1" if self.ros1 else "rosbag2"
        self._reader = None

    def _open(self) -> list[Channel]:
        from rosbags.highlevel import AnyReader

        try:
            reader = AnyReader([Path(self.path)], default_typestore=make_typestore(ros1=self.ros1))
            reader.open()
        except Exception as err:  # rosbags raises several types; all mean "cannot read this file"
            raise SourceError(f"cannot read {self.format} recording: {reason(err)}", where=self.path,
                              fix=FIX_DAMAGED[self.format]) from err
        self._reader = reader
        counts: dict[str, int] = {}
        types: dict[str, str] = {}
        for conn in reader.connections:  # a ROS1 topic may have several connections
            counts[conn.topic] = counts.get(conn.topic, 0) + conn.msgcount
            types[conn.topic] = normalise_msgtype(conn.msgtype)
        return [Channel(topic, types[topic], counts[topic], rate_hz(counts[topic], reader.start_time,
                                                                     reader.end_time))
                for topic in sorted(counts)] if reader.connections else []

    def _close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def _read(self, topic: str) -> Iterator[tuple[int, object]]:
        reader = self._reader
        connections = [c for c in reader.connections if c.topic == topic]
        try:
            for conn, log_ns, raw in reader.messages(connections=connections):
                yield log_ns, reader.deserialize(raw, conn.msgtype)
        except SourceError:
            raise
        except Exception as err:
            raise SourceError(f"reading {topic} failed: {reason(err)}", where=self.path,
                              fix=FIX_DAMAGED[self.format]) from err
