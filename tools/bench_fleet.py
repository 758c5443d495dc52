"""How fast `flightrl ingest` takes a fleet of flights as Ray tasks, as a user runs it (whole processes).

The flights are tools/bench_ingest.py's synthetic flight (960×480 JPEG at 30 fps, detections, gimbal
angles at 50 Hz, a ROS2 bag with MCAP storage), each with its frames in another order, so each has its
own sha256 (the fleet ingest skips a flight it holds already). Then, each a fresh `flightrl` process
timed by the wall clock, its whole process tree's RSS sampled while it runs:

  (a) one flight            `flightrl ingest flight_00 --out DS`            → frames/s (median of --repeat)
  (b) the fleet             `flightrl ingest flights/ --out DS --jobs J`    → frames/s, ratio to (a) (target ≥ 1.7×)
  (c) memory                peak RSS of the tree for (a), for 2 flights with --jobs J (Ray's own
                            processes, the fixed cost), and for (b): the fleet must not grow with its size

    .venv/bin/python tools/bench_fleet.py                          # 20 flights of 60 s (1,800 frames each)
    .venv/bin/python tools/bench_fleet.py --flights 4 --seconds 20 # a quick run

The RSS figure is the sum over the tree's processes: pages they share (libraries, Ray's object store)
count once per process, so it is an upper bound. The load average is printed before and after each run.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tools.bench_ingest import DISTINCT_FRAMES, FPS, HEIGHT, WIDTH, jpeg_frames, write_flight  # noqa: E402

FLIGHTRL = str(Path(sys.executable).parent / "flightrl")
TARGET_RATIO = 1.7


def write_fleet(folder: Path, flights: int, seconds: float) -> int:
    """``flights`` bags in ``folder`` (flight_00, flight_01, …), each its JPEGs rotated by its number, so
    their content differs; returns the frames of each."""
    jpegs = jpeg_frames()
    folder.mkdir(parents=True, exist_ok=True)
    frames = 0
    for k in range(flights):
        bag = folder / f"flight_{k:02d}"
        shutil.rmtree(bag, ignore_errors=True)
        frames = write_flight(bag, seconds, jpegs[k:] + jpegs[:k])
    return frames


def tree_rss(proc) -> int:
    """Bytes resident in ``proc`` and every process below it (Ray's raylet, its workers, …)."""
    import psutil

    total = 0
    for p in [proc, *proc.children(recursive=True)]:
        with contextlib.suppress(psutil.Error):  # gone between listing and reading
            total += p.memory_info().rss
    return total


def run(cmd: list[str], cwd: Path, log: Path) -> tuple[float, float, str]:
    """(wall s, peak RSS MiB of the process tree, stderr) of ``cmd`` run as a user would; raises if it fails."""
    import psutil

    with open(log, "w") as err, open(log.with_suffix(".out"), "w") as out:
        started = time.perf_counter()
        proc = psutil.Popen(cmd, cwd=cwd, stdout=out, stderr=err)
        peak = 0
        while proc.poll() is None:
            peak = max(peak, tree_rss(proc))
            time.sleep(0.2)
        wall = time.perf_counter() - started
    text = log.read_text()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {proc.returncode}:\n{text[-3000:]}")
    return wall, peak / 2**20, text


def load() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


def measure(label: str, cmd: list[str], work: Path, frames: int) -> tuple[float, float]:
    """Run one case and print its line; (frames/s, peak RSS MiB)."""
    before = load()
    wall, rss, err = run(cmd, work, work / f"{label}.log")
    flights = [float(s) for s in re.findall(r"episode\(s\), ([\d.]+) s$", err, re.MULTILINE)]
    busy = f", flights' own ingest {sum(flights):.1f} s summed" if flights else ""
    print(f"{label:<8} {frames:6d} frames {wall:7.1f} s {frames / wall:7.1f} frames/s  peak RSS {rss:7.0f} MiB  "
          f"(load {before} → {load()}{busy})")
    print(f"         {' '.join(cmd)}")
    return frames / wall, rss


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--flights", type=int, default=20, help="flights in the fleet (2 to %(default)s… 90)")
    parser.add_argument("--seconds", type=float, default=60.0, help="length of each flight")
    parser.add_argument("--jobs", type=int, default=2, help="--jobs of the fleet ingest")
    parser.add_argument("--keep", metavar="DIR", help="work in DIR and keep the bags and datasets")
    parser.add_argument("--repeat", type=int, default=3, help="runs of (a), the median taken")
    args = parser.parse_args()
    if not 2 <= args.flights <= DISTINCT_FRAMES:
        parser.error(f"--flights must be 2 to {DISTINCT_FRAMES} (each flight's frames in its own order)")
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_fleet_"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        print(f"{args.flights} synthetic flights of {args.seconds:g} s: {WIDTH}×{HEIGHT} JPEG at {FPS} fps "
              f"(ROS2 bag, MCAP storage) in {work}; {os.cpu_count()} cores, load {load()}")
        flights = work / "flights"
        each = write_fleet(flights, args.flights, args.seconds)
        small = work / "two"  # the first two flights, for Ray's fixed memory
        small.mkdir(exist_ok=True)
        for k in range(2):
            if not (small / f"flight_{k:02d}").exists():
                (small / f"flight_{k:02d}").symlink_to(flights / f"flight_{k:02d}")
        for ds in ("ds_one", "ds_two", "ds_fleet"):
            shutil.rmtree(work / ds, ignore_errors=True)
        os.sync()  # the fleet's bags just written (GBs) must not be flushing to disk during the first run
        ones = []
        for k in range(args.repeat):
            shutil.rmtree(work / "ds_one", ignore_errors=True)
            ones.append(measure(f"(a) one #{k + 1}", [FLIGHTRL, "ingest", str(flights / "flight_00"), "--out",
                                                      str(work / "ds_one"), "--no-progress"], work, each))
        one, rss_one = sorted(ones)[len(ones) // 2]
        print(f"(a) one flight, median of {len(ones)}: {one:.1f} frames/s")
        _, rss_two = measure("(c) two", [FLIGHTRL, "ingest", str(small), "--out", str(work / "ds_two"),
                                         "--jobs", str(args.jobs), "--no-progress"], work, 2 * each)
        fleet, rss_fleet = measure("(b) fleet", [FLIGHTRL, "ingest", str(flights), "--out", str(work / "ds_fleet"),
                                                 "--jobs", str(args.jobs), "--no-progress"], work,
                                   args.flights * each)
        ratio = fleet / one
        print(f"fleet / one flight = {ratio:.2f}× (target ≥ {TARGET_RATIO}×: {'met' if ratio >= TARGET_RATIO else 'NOT met'})")
        print(f"peak RSS: {args.flights} flights / 2 flights = {rss_fleet / rss_two:.2f} (flat: ≈ 1); "
              f"{args.flights} flights / one flight in-process = {rss_fleet / rss_one:.2f}")
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
