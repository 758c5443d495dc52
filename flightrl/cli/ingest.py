"""`flightrl ingest SOURCE --out DATASET_DIR`: a flight recording into a LeRobot v3.0 dataset
(`flightrl ingest SRC [SRC ...] | DIR --out DATASET_DIR [--append] [--jobs N] [--address RAY]`: many, as Ray
tasks, `flightrl.ingest.fleet`)."""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from flightrl.ingest.pipeline import IngestOptions

HELP = "convert a flight recording into a LeRobot v3.0 dataset"
DESCRIPTION = """\
Convert a flight recording (ROS1 .bag, ROS2 bag folder, .mcap, a video with a telemetry
CSV / DJI .SRT, a GoPro MP4 with its own GPMF telemetry, or a flight log - PX4 .ulg, ArduPilot
.bin, MAVLink .tlog - with --video) into a LeRobot v3.0 dataset: the gimbal camera as video,
gimbal angles, the tracked target's box and the gimbal rate command (and the aircraft's
attitude where the source has it), resampled onto one clock.

A flight log's clock is not the video's: --video-offset SECONDS is the log's time at the
video's first frame; --video-offset auto estimates it by matching the camera's motion in the
video with the log's, and refuses (naming --video-offset) when the match is weak.

Topics are found by message type; the flags or a --profile YAML name them instead. The dataset
is written beside --out and moved into place only when complete; an existing dataset is
replaced only with --overwrite. Prints how well each stream lined up with the camera.

--detector yolo --int8 runs a static INT8 copy of the model: about 1.5x faster on the CPU (a
yolov8n-sized model: 29 vs 19 frames/s on 2 cores), with boxes and scores shifted slightly. The
first ingest with given weights calibrates the copy on 16 frames spread over its flight (tens of
seconds) and caches it under --int8-cache; later ingests with the same weights and any flight
reuse it (delete the cached file to recalibrate). The log says which happened.

Many flights: name several recordings, or a folder (every .bag, ROS2 bag folder, .mcap, video,
and flight log with a video of the same name beside it, found under it), and each flight is
ingested, then all are combined with lerobot's own aggregate_datasets into one dataset whose
every frame carries its flight's id. A flight that fails is named with its reason and the
others still land (exit 1); --append adds flights to an existing dataset, skipping those
already in it (same sha256), and replaces it only when the new one is complete. The flights
run as Ray tasks, --jobs at a time (one per core by default; a local Ray is started, or
--address joins a cluster); --jobs 1 ingests them one after another without Ray."""

DETECTORS = ("log", "pad", "yolo", "track", "none")


def add_arguments(p) -> None:
    from flightrl.ingest.sources import add_override_arguments

    p.add_argument("source", nargs="+", help="a ROS1 .bag, a ROS2 bag folder, an .mcap file, a video file, or a "
                                             "flight log (.ulg, .bin, .tlog) with --video; several, or a folder "
                                             "of them, for a dataset of many flights")
    p.add_argument("--out", required=True, metavar="DATASET_DIR", help="dataset folder to create")
    p.add_argument("--repo-id", metavar="local/NAME", help="LeRobot repo id (default: local/<name of --out>)")
    p.add_argument("--fps", type=int, metavar="N",
                   help="dataset frame rate (default: the camera's median rate, rounded)")
    add_override_arguments(p)  # --image-topic --gimbal-topic --detections-topic --command-topic
    #                            --telemetry --video --video-offset --angle-units --profile
    p.add_argument("--detector", choices=DETECTORS, default=None,
                   help="where the target boxes come from: log (the recording's Detection2DArray), pad "
                        "(landing pads of the common styles), yolo (ONNX model, --weights), track (any target: "
                        "follows --init-box), none (default: log if the recording has detections, else none)")
    p.add_argument("--init-box", nargs=4, type=float, metavar=("X", "Y", "W", "H"), default=None,
                   help="for --detector track: the target's box on one frame, in pixels (top-left corner, width, "
                        "height); it is followed forward and backward through the flight")
    p.add_argument("--init-time", type=float, metavar="S", default=0.0,
                   help="for --detector track: seconds from the flight's first frame to the frame --init-box is "
                        "drawn on (default 0)")
    p.add_argument("--pad-fast", action="store_true",
                   help="for --detector pad: look for whole pads at 480 pixels wide, not 960: about 1.5x as "
                        "fast, about 5 points less recall (mostly small pads)")
    p.add_argument("--pad-every-frame", action="store_true",
                   help="for --detector pad: search every frame whole; by default a pad once found is followed "
                        "(searched in a window around it one frame in 5, its look matched in the others) and the "
                        "whole frame is searched every 8 frames while none is followed (16 once none has been "
                        "for 60 frames), every 60 while one is: about a tenth of the CPU, an ingest about 3x as "
                        "fast on 2 cores, as many pads found")
    p.add_argument("--weights", metavar="FILE.onnx", help="YOLO model exported to ONNX, for --detector yolo")
    p.add_argument("--int8", action="store_true",
                   help="run --detector yolo as a static INT8 copy of --weights: ~1.5x faster on the CPU, "
                        "boxes and scores shift slightly; calibrated on 16 frames of this flight the first time "
                        "(tens of seconds), then cached and reused for these weights")
    p.add_argument("--int8-cache", metavar="DIR",
                   help="folder of cached INT8 models (default: ~/.cache/flightrl/int8, $XDG_CACHE_HOME respected)")
    p.add_argument("--classes", nargs="+", metavar="C", help="detector classes to keep (names or ids)")
    p.add_argument("--target-class", metavar="C",
                   help="class of the target to track (default: the most confident box's class)")
    p.add_argument("--fixed-angles", nargs=2, type=float, metavar=("YAW", "PITCH"), default=None,
                   help="gimbal angles in degrees for a recording without any (default: 0 -90, looking "
                        "straight down)")
    p.add_argument("--hfov", type=float, metavar="DEG", help="camera horizontal field of view (default: 80)")
    p.add_argument("--altitude", type=float, metavar="M", help="hover height above the target (default: 10)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --out")
    p.add_argument("--append", action="store_true",
                   help="add the flights to the dataset at --out (made if missing), skipping those already in it "
                        "(by sha256); the old dataset stays as it was until the new one is complete")
    p.add_argument("--jobs", type=int, metavar="N",
                   help="many flights: flights ingested at once, as Ray tasks (default: one per core, or per CPU "
                        "of the --address cluster); 1 ingests them one after another in this process, without Ray")
    p.add_argument("--address", metavar="RAY",
                   help="many flights: join this Ray cluster (ray.init address, e.g. 10.0.0.5:6379) instead of "
                        "starting a local Ray; every node needs flightrl and must see the recordings and --out at the "
                        "same paths")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def options_from_args(args) -> IngestOptions:
    """The flags as ``IngestOptions``: one field a flag, the topic flags over a --profile."""
    from flightrl.dataset import schema
    from flightrl.ingest.pipeline import IngestOptions
    from flightrl.ingest.sources import TopicOverrides

    return IngestOptions(
        topics=TopicOverrides.from_args(args), fps=args.fps, detector=args.detector, weights=args.weights,
        classes=args.classes, target_class=args.target_class, int8=args.int8, int8_cache=args.int8_cache,
        init_box=tuple(args.init_box) if args.init_box else None, init_time=args.init_time, pad_fast=args.pad_fast,
        pad_every_frame=args.pad_every_frame,
        fixed_angles=tuple(args.fixed_angles) if args.fixed_angles else schema.DEFAULT_FIXED_ANGLES_DEG,
        hfov_deg=args.hfov, altitude_m=args.altitude, repo_id=args.repo_id, overwrite=args.overwrite,
        progress=not args.no_progress,
    )


def check_track(detector: str | None, init_box, init_time: float) -> None:
    """--init-box belongs to --detector track, which cannot do without it."""
    from flightrl.errors import ConfigError

    if detector == "track" and not init_box:
        raise ConfigError("--detector track needs the target's box on one frame", where="--init-box",
                          fix="pass --init-box X Y W H (pixels, top-left corner) and --init-time S for its frame")
    if init_box and detector != "track":
        raise ConfigError("--init-box starts the tracker, but --detector track was not given", where="--init-box",
                          fix="add --detector track, or leave out --init-box")
    if init_box and not (init_box[2] > 0 and init_box[3] > 0):
        raise ConfigError(f"--init-box {' '.join(f'{v:g}' for v in init_box)} has no area", where="--init-box",
                          fix="pass X Y W H with a width and a height above 0")
    if init_time < 0:
        raise ConfigError(f"--init-time {init_time:g} is before the flight", where="--init-time",
                          fix="pass seconds from the first frame, 0 or more")


def run(args) -> int:
    from flightrl.errors import ConfigError
    from flightrl.ingest.pipeline import ingest
    from flightrl.ingest.sync import format_report, stale_notes

    if args.fps is not None and args.fps <= 0:
        raise ConfigError(f"--fps must be a positive integer, got {args.fps}", where="--fps",
                          fix="pass e.g. --fps 30, or leave it out to use the camera's rate")
    if args.hfov is not None and not 1.0 <= args.hfov < 180.0:
        raise ConfigError(f"--hfov {args.hfov} is not a field of view", where="--hfov",
                          fix="pass the horizontal field of view in degrees, between 1 and 180")
    if args.altitude is not None and args.altitude <= 0:
        raise ConfigError(f"--altitude {args.altitude} must be above the ground", where="--altitude",
                          fix="pass the hover height in metres, e.g. --altitude 10")
    if args.int8:
        from flightrl.ingest.detect import check_int8

        check_int8(args.detector)
    check_track(args.detector, args.init_box, args.init_time)
    for flag in ("pad_fast", "pad_every_frame"):
        option = "--" + flag.replace("_", "-")
        if getattr(args, flag) and args.detector != "pad":
            raise ConfigError(f"{option} is an option of the pad detector, which was not chosen", where=option,
                              fix=f"add --detector pad, or leave out {option}")
    if args.detector == "yolo" and not args.weights:
        raise ConfigError("--detector yolo needs a model", where="--weights",
                          fix="pass --weights FILE.onnx (a YOLO model exported to ONNX)")

    if many_flights(args.source, args.append):
        return run_many(args)
    result = ingest(args.source[0], args.out, options_from_args(args))
    meta = result.metadata
    print(format_report(meta.sync.streams, meta.topics))
    for line in stale_notes(meta.sync.streams):
        print(f"note: {line}", file=sys.stderr)
    print_source_notes(meta)
    angles = f"{meta.gimbal.angles_source} angles"
    visible = meta.detector.stats.visible_frames
    detector = meta.detector.name + (" int8" if meta.detector.settings.get("precision") == "int8" else "")
    print(f"wrote {result.out}: {result.frames} frames, {result.episodes} episode(s) at {int(meta.sync.fps)} fps, "
          f"{meta.camera.width}×{meta.camera.height}, {angles}, {meta.gimbal.action_source} actions, "
          f"{'aircraft attitude (' + str(meta.aircraft.get('message')) + '), ' if meta.aircraft else ''}"
          f"target visible in {visible}/{result.frames} frames ({detector}), "
          f"{result.seconds:.1f} s", file=sys.stdout)
    return 0


def print_source_notes(meta) -> None:
    """The video offset used and what the source said about its choices (stdout, after the report)."""
    offset = meta.sync.video_offset
    if offset:
        extra = ""
        if offset.get("source") == "estimated":
            low, high = offset["search_range_s"]
            extra = f", correlation {offset['correlation']:.2f}, searched {low:+.1f}…{high:+.1f} s"
        print(f"video offset {offset['offset_s']:+.3f} s ({offset['source']}{extra}): log time = video time + offset")
    for note in meta.source.notes:
        print(f"note: {note}")


def many_flights(sources: list[str], append: bool) -> bool:
    """Several recordings, a folder that is not a ROS2 bag, or --append: the many-flight ingest."""
    from pathlib import Path

    one = Path(sources[0])
    return len(sources) > 1 or append or (one.is_dir() and not (one / "metadata.yaml").is_file())


def run_many(args) -> int:
    """`flightrl ingest SRC [SRC ...] | DIR --out DS [--append]`: exit 0 every flight landed (or was
    already there), 1 some failed (the others landed; each failure named with its reason)."""
    from flightrl.ingest.fleet import ingest_many

    result = ingest_many(args.source, args.out, options_from_args(args), append=args.append, jobs=args.jobs,
                         address=args.address)
    landed, skipped, failed = (result.with_status(s) for s in ("landed", "skipped", "failed"))
    if result.metadata is not None:
        meta = result.metadata
        print(f"wrote {result.out}: {len(meta.records())} flight(s) ({len(landed)} new), "
              f"{sum(e.frames for e in meta.episodes)} frames, {len(meta.episodes)} episode(s) at "
              f"{int(meta.sync.fps)} fps, {meta.camera.width}×{meta.camera.height}")
    elif skipped and not failed:
        print(f"{result.out}: unchanged, every flight is already in it ({len(skipped)} skipped)")
    else:
        print(f"{result.out}: not written, no flight landed")
    if failed:
        print(f"failed: {len(failed)} of {len(result.outcomes)} flight(s):", file=sys.stderr)
        for outcome in failed:
            print(f"  {outcome.recording.path}: {outcome.reason}", file=sys.stderr)
        return 1
    return 0
