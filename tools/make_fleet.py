"""Render a fleet of varied sample flights in mixed formats, for tests and benchmarks of many-flight ingest.

    python tools/make_fleet.py --flights 20 --out DIR --seed 0 [--seconds S] [--size WxH] [--fps F]
                               [--formats ros1,ros2_mcap,mcap,video_csv]

DIR must not exist. Each flight is NAME.bag, NAME/ (a ROS2 bag), NAME.mcap or NAME.mp4 + NAME.csv, with
NAME.flight.json beside it saying how it varies (altitude, pad, ground, tracker, wind); every flight of a
fleet has the same duration, image size and fps. `flightrl ingest DIR --out DS` ingests them all.
See flightrl/fleet_flights.py.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from flightrl.errors import FlightrlError
from flightrl.fleet_flights import ALL_FORMATS, FORMATS, render_fleet


def size(text: str) -> tuple[int, int]:
    """'160x80' → (160, 80)."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{text!r} is not WIDTHxHEIGHT, e.g. 160x80") from err
    return width, height


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--flights", type=int, required=True, help="how many flights")
    parser.add_argument("--out", type=Path, required=True, help="folder to create (must not exist)")
    parser.add_argument("--seed", type=int, default=0, help="draws every flight's variation and scene")
    parser.add_argument("--seconds", type=float, default=3.0, help="duration of each flight")
    parser.add_argument("--size", type=size, default=(160, 80), metavar="WxH", help="image size (even numbers)")
    parser.add_argument("--fps", type=int, default=10)
    parser.add_argument("--formats", default=",".join(FORMATS),
                        help=f"formats taken in turn, from {', '.join(ALL_FORMATS)} (default: %(default)s)")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    try:
        variations = render_fleet(args.flights, args.out, args.seed, formats=args.formats.split(","),
                                  seconds=args.seconds, width=args.size[0], height=args.size[1], fps=args.fps)
    except FlightrlError as err:
        print(f"error: {err.one_line()}", file=sys.stderr)
        return 2
    counts = {fmt: sum(v.format == fmt for v in variations) for fmt in dict.fromkeys(v.format for v in variations)}
    print(f"wrote {args.out}: {len(variations)} flights ({', '.join(f'{n} {f}' for f, n in counts.items())}), "
          f"{args.seconds:g} s {args.size[0]}x{args.size[1]} at {args.fps} fps each "
          f"({time.perf_counter() - start:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
