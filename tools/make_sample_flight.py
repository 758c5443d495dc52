"""Render flightrl's synthetic sample flight as a ROS2 bag (MCAP storage) folder.

    python tools/make_sample_flight.py OUT [--seconds 60 --fps 15 --width 640 --height 320 --seed 0]
    python tools/make_sample_flight.py OUT --pilot pid-ff --gains RUN/pid.json
    python tools/make_sample_flight.py OUT --pilot poor

OUT must not exist; it becomes the bag folder (metadata.yaml, OUT.mcap and sample_truth.json).
See flightrl/sample_flight.py for what the flight holds.

Pilots (who commands the gimbal; the scene, wind and detector noise are the seed's, whoever flies):
  tracker  the onboard proportional tracker (default; the flight `flightrl demo` ingests)
  pid-ff   flightrl's PID+FF controller with the gains of --gains, on the observation the dataset
           will hold (the box `flightrl ingest` records, held while lost, rates from the angles,
           the previous action), its action × the recorded max rate being the commanded rate
  poor     a sluggish, noisy tracker: a mediocre demonstrator that still keeps the pad in view
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from flightrl.errors import FlightrlError
from flightrl.sample_flight import PILOTS, SampleFlightConfig, render_sample_flight


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="bag folder to create (must not exist)")
    parser.add_argument("--seconds", type=float, default=SampleFlightConfig.seconds)
    parser.add_argument("--fps", type=int, default=15)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=320)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    parser.add_argument("--pilot", choices=PILOTS, default=SampleFlightConfig.pilot,
                        help="who commands the gimbal (see above; default: %(default)s)")
    parser.add_argument("--gains", metavar="FILE",
                        help="for --pilot pid-ff: a JSON file of PID gains, e.g. the pid.json that "
                             "`flightrl train --controller pid-ff --out RUN` writes (RUN/pid.json)")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    try:
        cfg = SampleFlightConfig(seconds=args.seconds, fps=args.fps, width=args.width, height=args.height,
                                 seed=args.seed, pilot=args.pilot, pilot_gains=args.gains)
        truth = render_sample_flight(args.out, storage=args.storage, config=cfg)
    except FlightrlError as err:
        print(f"error: {err.one_line()}", file=sys.stderr)
        return 2
    frames = len(truth.stamp_ns)
    print(f"wrote {args.out}: {frames} frames {args.width}x{args.height} at {args.fps} fps, flown by {args.pilot}, "
          f"pad visible in {truth.visible.mean():.0%}, detected in {truth.detected.mean():.0%} "
          f"({time.perf_counter() - start:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
