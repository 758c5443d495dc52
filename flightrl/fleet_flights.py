"""Many different sample flights (issue 15 item 5): a fleet for tests and benchmarks, with no data shipped.

The sample flight's renderer (`flightrl.sample_flight`) draws one scene from one seed. ``render_fleet``
draws ``n`` variations of it from one seed and writes each in one of the formats ``flightrl ingest``
reads, mixed:

| format | written as | with |
|---|---|---|
| ``ros1`` | ``NAME.bag`` | rosbags' ROS1 writer, Noetic types (vision_msgs 4.x layout) |
| ``ros2_mcap`` | ``NAME/`` (``metadata.yaml`` + ``NAME.mcap``) | rosbags' ROS2 writer, as the sample flight |
| ``ros2_sqlite3`` | ``NAME/`` (``metadata.yaml`` + ``NAME.db3``) | the same, sqlite3 storage (not in the default mix) |
| ``mcap`` | ``NAME.mcap`` | the ``mcap`` writer, ROS2 CDR messages and ``ros2msg`` schemas |
| ``video_csv`` | ``NAME.mp4`` + ``NAME.csv`` | PyAV (H.264) and the telemetry CSV of ``flightrl.ingest.sources.video`` |

What varies from flight to flight (`FlightVariation`): the seed (ground texture, wind, pad path,
detector noise), the ground's colours (`GROUND_STYLES`), the pad's size, the hover altitude, the onboard
tracker's gain and rate lag, and the wind's strength. What a fleet shares: duration, image size and fps
(one dataset holds one camera size and one rate). Each flight's variation is written beside it as
``NAME.flight.json`` and returned, so a test can check the dataset's per-flight metadata against it.

Every flight also records its height above the ground, as a real one does: the bags on MAVROS's
``/mavros/global_position/rel_alt`` (std_msgs/Float64, metres, one a frame), the CSV in an
``altitude_m`` column. Same seed, same bytes.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import heapq
import json
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flightrl import sample_flight as sf
from flightrl.errors import ConfigError

FORMATS = ("ros1", "ros2_mcap", "mcap", "video_csv")
"""The default mix: every format a fleet is written in, in turn."""
ALL_FORMATS = (*FORMATS, "ros2_sqlite3")
VARIATION_SUFFIX = ".flight.json"
ALTITUDE_TOPIC = "/mavros/global_position/rel_alt"
ALTITUDE_MSGTYPE = "std_msgs/msg/Float64"
FLEET_MSGTYPES = {**sf.MSGTYPES, ALTITUDE_TOPIC: ALTITUDE_MSGTYPE}

RANGES = {"altitude_m": (6.0, 16.0), "pad_diameter_m": (1.0, 2.0), "tracker_gain": (3.0, 9.0),
          "rate_time_constant_s": (0.08, 0.25), "wind": (0.3, 2.0)}
"""What each varied quantity is drawn from (uniformly): around the sample flight's own values."""


@dataclass(frozen=True)
class FlightVariation:
    """What makes one fleet flight differ from the sample flight; saved beside it as ``NAME.flight.json``."""

    name: str
    format: str
    """One of ``ALL_FORMATS``."""
    seed: int
    """Draws the ground texture, the wind, the pad's path and heading and the detector's noise."""
    ground: str
    """A `GROUND_STYLES` name."""
    altitude_m: float
    pad_diameter_m: float
    tracker_gain: float
    """The onboard tracker's rate command per degree of error (1/s)."""
    rate_time_constant_s: float
    """The gimbal's first-order lag behind the tracker's command."""
    wind: float
    """Scale of the sample flight's wind-driven hover drift (1: the sample flight's)."""
    seconds: float
    fps: int
    width: int
    height: int

    @property
    def file_name(self) -> str:
        """The recording's name in the fleet folder (a ROS2 bag is a folder; a video's CSV is beside it)."""
        return self.name + {"ros1": ".bag", "mcap": ".mcap", "video_csv": ".mp4"}.get(self.format, "")

    def config(self) -> sf.SampleFlightConfig:
        """The sample flight's config with this variation applied.

        Images narrower than 320 px get a coarser ground texture (still finer than the rendered ground
        pixel): building the texture is most of a small flight's rendering time.
        """
        base = sf.SampleFlightConfig()
        return dataclasses.replace(
            base, seconds=self.seconds, fps=self.fps, width=self.width, height=self.height, seed=self.seed,
            altitude_m=self.altitude_m, pad_diameter_m=self.pad_diameter_m, tracker_gain=self.tracker_gain,
            rate_time_constant_s=self.rate_time_constant_s,
            drift_std_m=tuple(self.wind * s for s in base.drift_std_m),
            texture_m_per_px=base.texture_m_per_px * max(1.0, 320 / self.width))

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=1) + "\n"

    @classmethod
    def load(cls, path: str | Path) -> FlightVariation:
        return cls(**json.loads(Path(path).read_text()))


def draw_variations(n: int, seed: int, *, formats: Sequence[str] = FORMATS, seconds: float = 3.0,
                    width: int = 160, height: int = 80, fps: int = 10) -> list[FlightVariation]:
    """``n`` flights drawn from ``seed``; formats taken in turn, so every one appears once n ≥ len(formats)."""
    if n < 1:
        raise ConfigError(f"a fleet of {n} flights", where="n", fix="ask for at least one flight")
    unknown = sorted(set(formats) - set(ALL_FORMATS))
    if unknown or not formats:
        raise ConfigError(f"unknown flight format(s) {unknown or 'none given'}", where="formats",
                          fix=f"choose from: {', '.join(ALL_FORMATS)}")
    rng = np.random.default_rng(seed)
    styles = sorted(sf.GROUND_STYLES)
    out = []
    for i in range(n):
        drawn = {key: round(float(rng.uniform(lo, hi)), 3) for key, (lo, hi) in RANGES.items()}
        out.append(FlightVariation(name=f"flight{i:03d}", format=formats[i % len(formats)],
                                   seed=int(rng.integers(2**31)), ground=styles[int(rng.integers(len(styles)))],
                                   seconds=seconds, fps=fps, width=width, height=height, **drawn))
    return out


def render_fleet(n: int, out_dir: str | Path, seed: int = 0, *, formats: Sequence[str] = FORMATS,
                 seconds: float = 3.0, width: int = 160, height: int = 80, fps: int = 10) -> list[FlightVariation]:
    """Render ``n`` varied flights into the new folder ``out_dir``; returns their variations.

    The folder is written beside ``out_dir`` and moved into place when complete, so a crash never leaves
    a fleet with flights missing (a test would read that as an ingest that dropped them).
    """
    out_dir = Path(out_dir)
    if out_dir.exists():
        raise ConfigError("the output folder exists already", where=out_dir,
                          fix="remove it or choose another folder (fleets are never overwritten)")
    variations = draw_variations(n, seed, formats=formats, seconds=seconds, width=width, height=height, fps=fps)
    for variation in variations:
        variation.config().check()
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir.parent, prefix=f".{out_dir.name}.") as tmp:
        work = Path(tmp) / out_dir.name
        work.mkdir()
        for variation in variations:
            render_flight(variation, work)
        work.rename(out_dir)
    return variations


def render_flight(variation: FlightVariation, folder: Path) -> Path:
    """One flight of ``variation`` in its format in ``folder``, its ``NAME.flight.json`` beside it."""
    cfg = variation.config()
    sim = sf.simulate_flight(cfg)
    renderer = sf.FrameRenderer(cfg, sim.pad_heading_deg, sf.GROUND_STYLES[variation.ground])
    path = folder / variation.file_name
    if variation.format == "video_csv":
        _write_video_csv(path, cfg, sim, renderer)
    else:
        _write_bag(path, variation.format, cfg, sim, renderer)
    (folder / (variation.name + VARIATION_SUFFIX)).write_text(variation.to_json())
    return path


# --- writing a flight --------------------------------------------------------------------------------


def _altitude_messages(sim: sf.SimulatedFlight, typestore) -> Iterator[tuple[int, str, object]]:
    """The camera's height above the ground at each frame, as MAVROS's rel_alt (log time = its stamp)."""
    Float64 = typestore.types[ALTITUDE_MSGTYPE]
    for t, z in zip(sim.frame_t, sim.camera_xyz[:, 2], strict=True):
        yield sf.START_TIME_NS + int(round(t * 1e9)), ALTITUDE_TOPIC, Float64(data=float(z))


@functools.cache
def _typestore(ros1: bool):
    """ROS1 Noetic or ROS2 Humble types with vision_msgs 4.x, built once (it takes a fifth of a second)."""
    from flightrl.ingest.sources.rostypes import make_typestore

    return make_typestore(ros1=ros1, legacy_vision=False)


def _write_bag(path: Path, fmt: str, cfg, sim, renderer) -> None:
    """The flight as a ROS1 bag, a ROS2 bag folder or a plain MCAP file: the sample flight's messages and
    the altitude, merged in log-time order."""
    typestore = _typestore(ros1=fmt == "ros1")
    messages = heapq.merge(sf.flight_messages(cfg, sim, renderer, typestore), _altitude_messages(sim, typestore),
                           key=lambda m: m[0])
    if fmt == "ros1":
        _write_ros1(path, messages, typestore)
    elif fmt == "mcap":
        _write_mcap(path, messages, typestore)
    else:
        sf.write_ros2_bag(path, messages, typestore, fmt.removeprefix("ros2_"), FLEET_MSGTYPES)


def _write_ros1(path: Path, messages: Iterable[tuple[int, str, object]], typestore) -> None:
    from rosbags.rosbag1 import Writer

    with Writer(path) as writer:
        conns = {topic: writer.add_connection(topic, msgtype, typestore=typestore)
                 for topic, msgtype in FLEET_MSGTYPES.items()}
        for log_ns, topic, msg in messages:
            writer.write(conns[topic], log_ns, typestore.serialize_ros1(msg, FLEET_MSGTYPES[topic]))


def _write_mcap(path: Path, messages: Iterable[tuple[int, str, object]], typestore) -> None:
    """A plain MCAP file as ``ros2 bag record -s mcap`` leaves it: ``ros2msg`` schemas, CDR messages."""
    from mcap.writer import Writer

    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start(profile="ros2", library="flightrl")
        channels = {}
        for topic, msgtype in FLEET_MSGTYPES.items():
            schema = writer.register_schema(name=msgtype, encoding="ros2msg",
                                            data=typestore.generate_msgdef(msgtype, ros_version=2)[0].encode())
            channels[topic] = writer.register_channel(topic=topic, message_encoding="cdr", schema_id=schema)
        for log_ns, topic, msg in messages:
            writer.add_message(channels[topic], log_time=log_ns, publish_time=log_ns,
                               data=bytes(typestore.serialize_cdr(msg, FLEET_MSGTYPES[topic])))
        writer.finish()


def _write_video_csv(path: Path, cfg, sim, renderer) -> None:
    """An H.264 MP4 of the frames (frame k at k / fps on the video's clock) and ``NAME.csv`` beside it:
    the gimbal angles at every gimbal tick and the altitude there, on the same clock."""
    import av

    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=cfg.fps)
        stream.width, stream.height, stream.pix_fmt = cfg.width, cfg.height, "yuv420p"
        stream.options = {"preset": "ultrafast", "crf": "18"}
        stream.thread_count = 1  # one thread: the same bytes on every machine
        for rgb in sf.render_frames(cfg, sim, renderer):
            out.mux(stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")))
        out.mux(stream.encode())
    altitude = np.interp(sim.tick_t, sim.frame_t, sim.camera_xyz[:, 2])
    with path.with_suffix(".csv").open("w", newline="") as f:
        rows = csv.writer(f)
        rows.writerow(["time_s", "gimbal_yaw_deg", "gimbal_pitch_deg", "altitude_m"])
        for row in zip(sim.tick_t, sim.tick_yaw_deg, sim.tick_pitch_deg, altitude, strict=True):
            rows.writerow([f"{v:.6f}" for v in row])


def load_variations(folder: str | Path) -> dict[str, FlightVariation]:
    """The variations of a rendered fleet by recording path (as ``flightrl ingest`` names its sources)."""
    folder = Path(folder)
    variations = (FlightVariation.load(p) for p in sorted(folder.glob("*" + VARIATION_SUFFIX)))
    return {str(folder / v.file_name): v for v in variations}


__all__ = ["ALL_FORMATS", "ALTITUDE_TOPIC", "FORMATS", "FlightVariation", "draw_variations", "load_variations",
           "render_fleet", "render_flight"]
