"""Start-up time of the ``flightrl`` command, as a user runs it: whole processes, wall clock.

    .venv/bin/python tools/bench_startup.py [--repeat 5] [--dataset DIR] [--only help,view,eval]

Targets (issue 19, 2 cores): ``flightrl --help`` ≤ 0.5 s; ``flightrl view`` of a 300-frame
dataset episode ≤ 3 s (start-up and work together); ``flightrl eval`` start-up ≤ 1.5 s (a
one-step IBVS evaluation: the imports, opening the dataset and building the env, next to nothing
run). Each figure is the median of ``--repeat`` runs of a fresh process, beside import-only
baselines (``python -c pass``, ``import torch``, ``import lerobot.datasets`` ...) run the same
way in the same session, so a busy machine shows in the baselines too. Without --dataset the
sample flight is rendered for 20 s at 15 fps (300 frames, 640×320; cached under
~/.cache/flightrl) and ingested into a temporary folder first.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
FLIGHTRL = str(BIN / "flightrl") if (BIN / "flightrl").exists() else None

TARGETS_S = {"help": 0.5, "view": 3.0, "eval": 1.5}
IMPORTS = ("pass", "import numpy", "import gymnasium", "import av", "import pyarrow.parquet", "import rerun",
           "import torch", "import lerobot.datasets", "import flightrl")


def flightrl(*args: str) -> list[str]:
    return [FLIGHTRL, *args] if FLIGHTRL else [sys.executable, "-m", "flightrl", *args]


def wall(cmd: list[str], repeat: int, cwd: Path) -> tuple[float, float]:
    """(median, min) wall seconds of ``cmd`` run ``repeat`` times as a fresh process; raises if it fails."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
        times.append(time.perf_counter() - start)
        if done.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stdout}\n{done.stderr}")
    return statistics.median(times), min(times)


def sample_dataset(tmp: Path) -> Path:
    """The sample flight's first 20 s (300 frames) ingested into ``tmp/sample_300``."""
    sys.path.insert(0, str(REPO))
    from flightrl.sample_flight import sample_flight_path

    bag = sample_flight_path(seconds=20.0)
    out = tmp / "sample_300"
    subprocess.run(flightrl("ingest", str(bag), "--out", str(out), "--no-progress"), check=True,
                   capture_output=True)
    return out


def row(name: str, median: float, best: float, target: float | None = None) -> str:
    line = f"  {name:<64} {median:6.2f} s  (min {best:5.2f})"
    if target is not None:
        verdict = "ok" if median <= target else "OVER"
        line += f"   target ≤ {target:.1f} s: {median / target:4.2f}× {verdict}"
    return line


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeat", type=int, default=5, help="runs per command (the median is reported)")
    p.add_argument("--dataset", type=Path, default=None, help="a dataset with a 300-frame episode 0")
    p.add_argument("--only", default="imports,help,view,eval", help="comma list of: imports, help, view, eval")
    args = p.parse_args()
    parts = set(args.only.split(","))
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}, "
          f"median of {args.repeat} fresh processes")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if "imports" in parts:
            print("import-only baselines (python -c ...):")
            for stmt in IMPORTS:
                print(row(stmt, *wall([sys.executable, "-c", stmt], args.repeat, tmp)))
        if "help" in parts:
            print("flightrl --help:")
            print(row("flightrl --help", *wall(flightrl("--help"), args.repeat, tmp), TARGETS_S["help"]))
            for sub in ("view", "eval", "train", "ingest"):
                print(row(f"flightrl {sub} --help", *wall(flightrl(sub, "--help"), args.repeat, tmp)))
        dataset = None
        if parts & {"view", "eval"}:
            dataset = (args.dataset or sample_dataset(tmp)).resolve()
        if "view" in parts:
            print(f"flightrl view ({dataset.name}, episode 0):")
            out = tmp / "view.rrd"
            print(row("flightrl view DATASET --episode 0 --out F.rrd",
                      *wall(flightrl("view", str(dataset), "--episode", "0", "--out", str(out)), args.repeat, tmp),
                      TARGETS_S["view"]))
        if "eval" in parts:
            print("flightrl eval start-up:")
            print(row("flightrl eval --help", *wall(flightrl("eval", "--help"), args.repeat, tmp)))
            cmd = flightrl("eval", "--dataset", str(dataset), "--controller", "ibvs", "--episodes", "1",
                           "--episode-steps", "1")
            print(row("flightrl eval --controller ibvs --episodes 1 --episode-steps 1", *wall(cmd, args.repeat, tmp),
                      TARGETS_S["eval"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
