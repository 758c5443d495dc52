"""Sample efficiency of seeding the replay buffer with the recorded flight (RLPD-style offline data).

For each of several seeds, trains DDPG twice with the default `flightrl train` settings: *seeded*
(minibatches half from the recorded flight, ``--offline-ratio 0.5``) and *unseeded* (online only,
``--offline-ratio 0``), and records the env steps until the validation total error (per 657-step
episode of the training conditions, fixed validation seeds) first drops below a threshold. Prints
each run, the medians and their ratio (target: seeded needs at most half the steps).

    .venv/bin/python tools/bench_sample_efficiency.py --jobs 2                  # seeds 0-4 × 2 runs, two at a time
    .venv/bin/python tools/bench_sample_efficiency.py --jobs 2 --first-seed 5   # fresh seeds 5-9 (a confirmation)
    .venv/bin/python tools/bench_sample_efficiency.py --quick                   # 2 seeds, looser threshold

The dataset defaults to the sample flight, ingested into /tmp/flightrl_sample_ds_<version> when missing.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import dataclasses
import math
import multiprocessing
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from flightrl.sample_flight import SAMPLE_VERSION  # noqa: E402
from flightrl.train.train import TrainConfig, default_ddpg, default_env, train  # noqa: E402

SAMPLE_DS = Path(tempfile.gettempdir()) / f"flightrl_sample_ds_{SAMPLE_VERSION}"


class Reached(Exception):
    """Stops a run once the threshold is met."""


def sample_dataset() -> Path:
    if not (SAMPLE_DS / "meta" / "info.json").is_file():
        from flightrl.ingest.pipeline import ingest
        from flightrl.sample_flight import sample_flight_path

        ingest(sample_flight_path(), SAMPLE_DS, progress=False)
    return SAMPLE_DS


def steps_to_threshold(dataset: Path, seed: int, offline_ratio: float, threshold: float, max_steps: int,
                       eval_every: int, work: Path) -> tuple[float, float, float]:
    """(env steps until validation total error < threshold (inf if never), best error seen, wall s)."""
    ddpg = dataclasses.replace(default_ddpg(), offline_ratio=offline_ratio)
    cfg = TrainConfig(dataset=str(dataset), out=str(work / f"seed{seed}_offline{offline_ratio}"), steps=max_steps,
                      seed=seed, eval_every=eval_every, checkpoint_every=max_steps, env=default_env(), ddpg=ddpg)
    best = math.inf
    reached = math.inf

    def watch(state):
        nonlocal best, reached
        if state["evaluated"] and state["last_eval"] is not None:
            best = min(best, state["last_eval"]["total_error_m"])
            if best < threshold:
                reached = state["env_step"]
                raise Reached

    start = time.perf_counter()
    with contextlib.suppress(Reached):
        train(cfg, progress=False, callback=watch)
    return reached, best, time.perf_counter() - start


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", type=Path, default=None, help="a flightrl dataset (default: the sample flight)")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--first-seed", type=int, default=0,
                   help="seeds first-seed … first-seed + seeds − 1 (a fresh range checks a setting chosen on another)")
    p.add_argument("--threshold", type=float, default=110.0,
                   help="validation total error per episode (m) to reach (the tuned PID scores ~90 on the sample)")
    p.add_argument("--max-steps", type=int, default=120_000)
    p.add_argument("--eval-every", type=int, default=2_500,
                   help="env steps between validations: the resolution of the measured steps")
    p.add_argument("--jobs", type=int, default=1, help="runs at once, one process each (one torch thread each)")
    p.add_argument("--quick", action="store_true", help="2 seeds, threshold 200 m, at most 40k steps")
    args = p.parse_args()
    if args.quick:
        args.seeds, args.threshold, args.max_steps = 2, 200.0, 40_000
    dataset = args.dataset or sample_dataset()
    results: dict[str, list[float]] = {"seeded": [], "unseeded": []}
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    runs = [(seed, label, ratio) for seed in seeds for label, ratio in (("seeded", 0.5), ("unseeded", 0.0))]
    with tempfile.TemporaryDirectory(prefix="bench_sample_eff_") as tmp, \
            concurrent.futures.ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(steps_to_threshold, dataset, seed, ratio, args.threshold, args.max_steps,
                               args.eval_every, Path(tmp)): (seed, label) for seed, label, ratio in runs}
        for future in concurrent.futures.as_completed(futures):
            seed, label = futures[future]
            steps, best, wall = future.result()
            results[label].append(steps)
            shown = f"{steps:.0f}" if math.isfinite(steps) else f">{args.max_steps}"
            print(f"seed {seed} {label:9s} env steps to < {args.threshold:g} m: {shown:>8s} "
                  f"(best {best:.1f} m, {wall:.0f} s)", flush=True)
    for label, steps in results.items():
        print(f"{label:9s} env steps, sorted: {', '.join(f'{s:.0f}' for s in sorted(steps))}")
    seeded, unseeded = statistics.median(results["seeded"]), statistics.median(results["unseeded"])
    ratio = seeded / unseeded if math.isfinite(unseeded) and unseeded > 0 else float("nan")
    print(f"median env steps: seeded {seeded:.0f}, unseeded {unseeded:.0f}, ratio seeded/unseeded {ratio:.2f} "
          f"(target <= 0.5) over seeds {seeds.start}-{seeds.stop - 1}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
