"""Plain ``.mcap`` files (no ``metadata.yaml``) with ROS2 CDR messages, through the ``mcap`` reader.

Foxglove, ``ros2 bag record -s mcap`` (the file alone) and many robots' loggers write these.
Types come from the file's schemas (``ros2msg`` or ``ros2idl``), parsed by rosbags, and each
message is deserialised with rosbags' CDR reader, so messages look exactly as they do from a
bag. Messages in other encodings (JSON, protobuf) are listed but cannot be read.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from flightrl.errors import SourceError, reason
from flightrl.ingest.sources.base import MessageSource, rate_hz
from flightrl.ingest.sources.select import Channel, normalise_msgtype

FIX_DAMAGED = "the file is damaged or not MCAP: re-copy it, or repair it with `mcap recover FILE`"


def _typestore_from_schemas(schemas) -> object:
    """A rosbags typestore holding every ROS2 schema of the file."""
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    types = {}
    for schema in schemas:
        text = schema.data.decode()
        if schema.encoding == "ros2msg":
            types.update(get_types_from_msg(text, normalise_msgtype(schema.name)))
        elif schema.encoding == "ros2idl":
            sep = "=" * 80 + "\n"
            for part in (text.split(sep)[1:] if text.startswith(sep) else [text]):
                types.update(get_types_from_idl(part.split("\n", 1)[1] if part.startswith("IDL: ") else part))
    store = get_typestore(Stores.EMPTY)
    store.register(types)
    return store


class McapSource(MessageSource):
    format = "mcap"

    def __init__(self, path: str | Path, overrides=None):
        super().__init__(path, overrides)
        self._stream = None
        self._reader = None
        self._store = None
        self._cdr_topics: set[str] = set()

    def _open(self) -> list[Channel]:
        from mcap.reader import make_reader

        self._stream = open(self.path, "rb")  # noqa: SIM115 (closed in _close)
        try:
            self._reader = make_reader(self._stream)
            summary = self._reader.get_summary()
        except Exception as err:
            self._close()
            raise SourceError(f"cannot read MCAP file: {reason(err)}", where=self.path, fix=FIX_DAMAGED) from err
        if summary is None or summary.statistics is None:
            self._close()
            raise SourceError("MCAP file has no summary section (it was not closed properly, or is truncated)",
                              where=self.path, fix=FIX_DAMAGED)
        try:
            self._store = _typestore_from_schemas(summary.schemas.values())
        except Exception as err:
            self._close()
            raise SourceError(f"MCAP schemas are not valid ROS2 message definitions: {reason(err)}", where=self.path,
                              fix="only ROS2 (CDR) MCAP files are supported") from err
        stats = summary.statistics
        counts: dict[str, int] = {}
        types: dict[str, str] = {}
        for channel_id, channel in summary.channels.items():
            schema = summary.schemas.get(channel.schema_id)
            counts[channel.topic] = counts.get(channel.topic, 0) + stats.channel_message_counts.get(channel_id, 0)
            types[channel.topic] = normalise_msgtype(schema.name) if schema else "(no schema)"
            if channel.message_encoding == "cdr" and schema is not None:
                self._cdr_topics.add(channel.topic)
        return [Channel(topic, types[topic], counts[topic],
                        rate_hz(counts[topic], stats.message_start_time, stats.message_end_time))
                for topic in sorted(counts)]

    def _close(self) -> None:
        if self._stream is not None:
            self._stream.close()
        self._stream = self._reader = None

    def _read(self, topic: str) -> Iterator[tuple[int, object]]:
        if topic not in self._cdr_topics:
            raise SourceError(f"topic {topic} is not ROS2 CDR-encoded", where=self.path,
                              fix="only ROS2 (CDR) messages can be ingested; pick another topic")
        try:
            for schema, _channel, message in self._reader.iter_messages(topics=[topic]):
                yield message.log_time, self._store.deserialize_cdr(message.data, normalise_msgtype(schema.name))
        except SourceError:
            raise
        except Exception as err:
            raise SourceError(f"reading {topic} failed: {reason(err)}", where=self.path, fix=FIX_DAMAGED) from err
