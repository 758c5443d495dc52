"""What a source yields: typed, time-stamped records, one stream role each.

Sources (``flightrl.ingest.sources``) turn a recording into these; sync aligns them on the
dataset clock; the writer never sees a ROS message. Times are seconds on the recording's own
clock (header stamp where present and sane, else log time), as float64.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class ImageRecord:
    t: float
    """Seconds on the recording clock."""
    data: bytes | np.ndarray
    """Encoded bytes (JPEG/PNG, decode lazily) or a decoded H×W×3 uint8 RGB array."""
    encoding: str = "rgb8"
    """'jpeg' / 'png' for encoded bytes; 'rgb8' for an already decoded array."""


@dataclass(frozen=True)
class GimbalRecord:
    t: float
    yaw_deg: float
    pitch_deg: float
    roll_deg: float = 0.0


@dataclass(frozen=True)
class AttitudeRecord:
    """The aircraft's attitude (flightrl signs: roll right wing down positive, pitch nose up positive,
    yaw a compass heading, clockwise positive), degrees."""

    t: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float


@dataclass(frozen=True)
class AltitudeRecord:
    """The aircraft's height above its take-off ground (relative altitude), metres: the hover height."""

    t: float
    altitude_m: float


@dataclass(frozen=True)
class CommandRecord:
    t: float
    yaw_rate_dps: float
    pitch_rate_dps: float


@dataclass(frozen=True)
class Box:
    """One detection in pixels of the source image (top-left origin)."""

    cx: float
    cy: float
    w: float
    h: float
    confidence: float = 1.0
    class_id: str = ""


@dataclass(frozen=True)
class DetectionRecord:
    t: float
    boxes: tuple[Box, ...] = field(default_factory=tuple)
    image_size: tuple[int, int] | None = None
    """(width, height) the pixel boxes refer to, when the source knows it."""


@dataclass(frozen=True)
class TopicInfo:
    name: str
    msgtype: str
    count: int
    rate_hz: float
    role: str | None = None
    """image | gimbal | detections | command | aircraft | altitude | None: what ingest would use it for."""
    why: str = ""


class Source(Protocol):
    """A recording opened for reading. Used as a context manager; streams never load all in RAM."""

    path: str
    format: str  # rosbag1 | rosbag2 | mcap | video | gpmf | ulog | dataflash | tlog

    def __enter__(self) -> Source: ...
    def __exit__(self, *exc) -> None: ...
    def topics(self) -> list[TopicInfo]: ...
    def selection(self) -> dict[str, str | None]:
        """Stream role → topic chosen (auto-detected or overridden); image is never None."""
        ...
    def images(self) -> Iterator[ImageRecord]: ...
    def gimbal(self) -> list[GimbalRecord]: ...
    def commands(self) -> list[CommandRecord]: ...
    def detections(self) -> list[DetectionRecord]: ...
    # Optional, where a source has them (flight logs, GPMF): ``aircraft() -> list[AttitudeRecord]``,
    # ``altitude() -> list[AltitudeRecord]`` with ``altitude_name`` (the topic or column it came from),
    # ``warnings: list[str]`` (a cut log...), ``angles_kind`` ("measured" | "commanded").
