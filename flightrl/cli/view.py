"""`flightrl view`: a rerun recording of a dataset episode or a run's evaluation episodes."""

from __future__ import annotations

from pathlib import Path

HELP = "show a dataset or a run's evaluation episodes in rerun"
DESCRIPTION = (
    "Write a rerun recording (.rrd) with a ready-made layout: the camera image with the target box, centre "
    "crosshair and aim error; gimbal angles and commanded rates; error and reward plots; a top-down ground view "
    "with the target's and the aim point's paths and the wind. A dataset folder shows one episode (--episode). "
    "A run folder shows its evaluation episodes (RUN_DIR/eval/episodes/, one column per controller); a trained "
    "run without saved episodes flies one now on its dataset. Open a recording later with `rerun FILE.rrd` "
    "(the viewer ships with rerun-sdk)."
)


def add_arguments(p):
    p.add_argument("path", help="a dataset folder (flightrl ingest) or a run folder (flightrl train)")
    p.add_argument("--episode", type=int, default=0, help="dataset episode to show")
    p.add_argument("--out", type=Path, default=None,
                   help="the .rrd file to write (default: <folder name>[-episode-N].rrd in the current folder)")
    p.add_argument("--spawn", action="store_true", help="open the rerun viewer on the recording once written")
    p.add_argument("--dataset", type=Path, default=None,
                   help="with a run folder: re-render the camera view from this dataset (default: the one saved "
                        "with the episodes)")
    p.add_argument("--jpeg-quality", type=int, default=75, help="JPEG quality of the logged camera frames (1-100)")
    p.add_argument("--image-stride", type=int, default=1, help="log every N-th camera frame (long flights)")
    p.add_argument("--images", choices=("jpeg", "video"), default="jpeg",
                   help="dataset frames as JPEGs (any viewer) or the dataset's own MP4 referenced as is (smallest; "
                        "the native viewer needs FFmpeg on PATH to decode H.264)")


def run(args) -> int:
    import subprocess
    import sys

    from flightrl.errors import ConfigError
    from flightrl.viz.record import check_viewable

    if not 1 <= args.jpeg_quality <= 100:
        raise ConfigError(f"JPEG quality {args.jpeg_quality} out of range", where="--jpeg-quality",
                          fix="choose 1 … 100 (75 is a good default)")
    if args.image_stride < 1:
        raise ConfigError(f"image stride {args.image_stride} must be at least 1", where="--image-stride",
                          fix="use 1 to log every frame")
    folder = Path(args.path)
    if check_viewable(folder) == "dataset":
        out = args.out or Path(f"{folder.resolve().name}-episode-{args.episode}.rrd")
        view_dataset(folder, out, args)
    else:
        out = args.out or Path(f"{folder.resolve().name}.rrd")
        view_run(folder, out, args)
    size_mb = out.stat().st_size / 1e6
    print(f"wrote {out} ({size_mb:.1f} MB); open it with: rerun {out}")
    if args.spawn:
        # The viewer binary ships inside rerun-sdk; `python -m rerun` finds it in this environment.
        subprocess.Popen([sys.executable, "-m", "rerun", str(out)])
    return 0


def view_dataset(folder: Path, out: Path, args) -> Path:
    """One dataset episode: the dataset read with pyarrow and PyAV (no lerobot import), then drawn."""
    from flightrl.dataset.load import load_flight
    from flightrl.viz.record import record_dataset_episode

    flight = load_flight(folder)
    return record_dataset_episode(flight, out, args.episode, jpeg_quality=args.jpeg_quality,
                                  image_stride=args.image_stride, images=args.images)


def view_run(folder: Path, out: Path, args) -> Path:
    """A run's saved evaluation episodes, controllers side by side, the camera view re-rendered from the
    dataset (--dataset, else the one saved with them) when it is there; a trained run without saved
    episodes flies one now (``flightrl.train.episodes``) on --dataset or the dataset of its config."""
    from flightrl.dataset.load import load_flight
    from flightrl.viz.record import (
        has_saved_episodes,
        load_eval_episodes,
        read_episodes_index,
        record_eval_episodes,
    )

    if not has_saved_episodes(folder) and (folder / "config.json").is_file():
        from flightrl.train.episodes import log_policy_episode, run_dataset

        return log_policy_episode(folder, run_dataset(folder, args.dataset), out)
    dataset = args.dataset or read_episodes_index(folder).get("dataset")
    flight = load_flight(dataset) if dataset is not None and Path(dataset).is_dir() else None
    episodes = load_eval_episodes(folder, flight=flight)
    return record_eval_episodes(out, episodes, jpeg_quality=args.jpeg_quality, image_stride=args.image_stride,
                                name=folder.name)
