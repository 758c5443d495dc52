"""Render flightrl's synthetic sample flight as a ROS2 bag (MCAP storage) folder.

    python tools/make_sample_flight.py OUT [--seconds 60 --fps 15 --width 640 --height 320 --seed 0]

OUT must not exist; it becomes the bag folder (metadata.yaml, OUT.mcap and sample_truth.json).
See flightrl/sample_flight.py for what the flight holds.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from flightrl.errors import FlightrlError
from flightrl.sample_flight import SampleFlightConfig, render_sample_flight


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="bag folder to create (must not exist)")
    parser.add_argument("--seconds", type=float, default=SampleFlightConfig.seconds)
    parser.add_argument("--fps", type=int, default=15)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=320)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    try:
        truth = render_sample_flight(args.out, seconds=args.seconds, fps=args.fps, width=args.width,
                                     height=args.height, seed=args.seed, storage=args.storage)
    except FlightrlError as err:
        print(f"error: {err.one_line()}", file=sys.stderr)
        return 2
    frames = len(truth.stamp_ns)
    print(f"wrote {args.out}: {frames} frames {args.width}x{args.height} at {args.fps} fps, "
          f"pad visible in {truth.visible.mean():.0%}, detected in {truth.detected.mean():.0%} "
          f"({time.perf_counter() - start:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
