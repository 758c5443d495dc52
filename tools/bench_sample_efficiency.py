"""Sample efficiency of seeding the replay buffer with the recorded flight (RLPD-style offline data).

For each of several seeds, trains DDPG twice with the default `flightrl train` settings: *seeded*
(minibatches half from the recorded flight, ``--offline-ratio 0.5``, whose actions the actor also
imitates where the critic prefers them, ``--bc-weight``) and *unseeded* (online only,
``--offline-ratio 0``: no recorded rows, so nothing to imitate either), and records the env steps
until the validation total error (per 657-step episode of the training conditions, fixed
validation seeds) first drops below a threshold (110 m; looser ones, ``--also``, are reported from
the same runs). Prints each run, the medians and their
ratio (target: seeded needs at most half the steps to 110 m).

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
from flightrl.train.config import TrainConfig, training_env  # noqa: E402
from flightrl.train.train import train  # noqa: E402

SAMPLE_DS = Path(tempfile.gettempdir()) / f"flightrl_sample_ds_{SAMPLE_VERSION}"


class Reached(Exception):
    """Stops a run once the threshold is met."""


def sample_dataset() -> Path:
    if not (SAMPLE_DS / "meta" / "info.json").is_file():
        from flightrl.ingest.pipeline import ingest
        from flightrl.sample_flight import sample_flight_path

        ingest(sample_flight_path(), SAMPLE_DS, progress=False)
    return SAMPLE_DS


def field_changes(items: list[str], parser, defaults=None, flag: str = "--env-set") -> dict:
    """``FIELD=VALUE`` items (``--env-set``, ``--finetune-set``) as changes of ``defaults``' dataclass (EnvConfig when
    None), each value of its field's type as its flag reads it (`flightrl.cli.options.parse_value`)."""
    from flightrl.cli import options
    from flightrl.env.config import EnvConfig

    return options.field_changes(items, defaults if defaults is not None else EnvConfig(), parser, flag)


def bench_env(env_set: dict | None = None):
    """`flightrl train`'s training conditions with ``--env-set``'s changes."""
    return dataclasses.replace(training_env(), **(env_set or {}))


def baseline_validation_error(dataset: Path, env_set: dict | None = None, kind: str = "pid-ff") -> float:
    """The validation total error of the tuned baseline ``kind`` (`flightrl eval --controller`'s, from the
    same cache) on the validation seeds a `flightrl train` run with these conditions is measured on: the
    threshold "reach the baseline's error" means."""
    from flightrl.dataset.load import open_flight
    from flightrl.train.controllers import make_controller
    from flightrl.train.evaluate import eval_env_config, evaluate
    from flightrl.train.tuning import baseline_search, tuned_gains

    flight, cfg = open_flight(dataset), TrainConfig(dataset=str(dataset), env=bench_env(env_set))
    search, feedforward = baseline_search(kind)
    result, cache, _ = tuned_gains(flight, cfg.env, search, feedforward=feedforward)
    val_config = eval_env_config(flight, cfg.env)
    controller = make_controller(kind, val_config, cfg.eval_episodes, gains=result.gains)
    (row,), _ = evaluate(flight, val_config, {kind: controller}, episodes=cfg.eval_episodes, seed=cfg.eval_seed)
    print(f"{kind} (gains {cache}): validation total error {row['total_error_m']:.1f} m per episode "
          f"({cfg.eval_episodes} episodes from seed {cfg.eval_seed})", flush=True)
    return row["total_error_m"]


def steps_to_thresholds(dataset: Path, seed: int, offline_ratio: float, thresholds: list[float], max_steps: int,
                        eval_every: int, work: Path, label: str = "", env_set: dict | None = None,
                        **changes) -> tuple[dict[float, float], float, float]:
    """({threshold: env steps until the validation total error first fell below it (inf if never)},
    best error seen, wall s). The run stops once the lowest threshold is reached. ``changes``: other
    `TrainConfig` fields (``algo``, ``finetune``, ``init``: tools/bench_finetune.py), ``label`` names the run,
    ``env_set`` changes the training (and so validation) conditions."""
    cfg = TrainConfig(dataset=str(dataset), out=str(work / f"seed{seed}_offline{offline_ratio}{label}"), steps=max_steps,
                      seed=seed, eval_every=eval_every, checkpoint_every=max_steps, offline_ratio=offline_ratio,
                      env=bench_env(env_set), **changes)
    best = math.inf
    reached = dict.fromkeys(thresholds, math.inf)

    def watch(state):
        nonlocal best
        if state["evaluated"] and state["last_eval"] is not None:
            best = min(best, state["last_eval"]["total_error_m"])
            for threshold in thresholds:
                if best < threshold and math.isinf(reached[threshold]):
                    reached[threshold] = state["env_step"]
            if best < min(thresholds):
                raise Reached

    start = time.perf_counter()
    with contextlib.suppress(Reached):
        train(cfg, progress=False, callback=watch)
    return reached, best, time.perf_counter() - start


def shown(steps: float, max_steps: int) -> str:
    return f"{steps:.0f}" if math.isfinite(steps) else f">{max_steps}"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", type=Path, default=None, help="a flightrl dataset (default: the sample flight)")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--first-seed", type=int, default=0,
                   help="seeds first-seed … first-seed + seeds − 1 "
                        "(a fresh range checks a setting chosen on another)")
    p.add_argument("--threshold", type=float, default=110.0,
                   help="validation total error per episode (m) to reach, the figure of the ratio "
                        "(the tuned PID scores ~90 on the sample)")
    p.add_argument("--also", type=float, nargs="*", default=[200.0, 150.0],
                   help="looser thresholds whose crossings the same runs report too (where seeding helps)")
    p.add_argument("--max-steps", type=int, default=120_000)
    p.add_argument("--eval-every", type=int, default=2_500,
                   help="env steps between validations: the resolution of the measured steps")
    p.add_argument("--jobs", type=int, default=1, help="runs at once, one process each (one torch thread each)")
    p.add_argument("--quick", action="store_true", help="2 seeds, threshold 200 m, at most 40k steps")
    args = p.parse_args()
    if args.quick:
        args.seeds, args.threshold, args.max_steps = 2, 200.0, 40_000
    dataset = args.dataset or sample_dataset()
    thresholds = sorted({args.threshold, *(t for t in args.also if t > args.threshold)}, reverse=True)
    results: dict[str, list[dict[float, float]]] = {"seeded": [], "unseeded": []}
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    runs = [(seed, label, ratio) for seed in seeds for label, ratio in (("seeded", 0.5), ("unseeded", 0.0))]
    with tempfile.TemporaryDirectory(prefix="bench_sample_eff_") as tmp, \
            concurrent.futures.ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(steps_to_thresholds, dataset, seed, ratio, thresholds, args.max_steps,
                               args.eval_every, Path(tmp)): (seed, label) for seed, label, ratio in runs}
        for future in concurrent.futures.as_completed(futures):
            seed, label = futures[future]
            reached, best, wall = future.result()
            results[label].append(reached)
            steps = ", ".join(f"< {t:g} m: {shown(reached[t], args.max_steps)}" for t in thresholds)
            print(f"seed {seed} {label:9s} env steps to {steps} (best {best:.1f} m, {wall:.0f} s)", flush=True)
    print(f"over seeds {seeds.start}-{seeds.stop - 1}:")
    for t in thresholds:
        medians = {}
        for label, runs_of in results.items():
            steps = sorted(r[t] for r in runs_of)
            medians[label] = statistics.median(steps)
            print(f"  < {t:g} m {label:9s} env steps, sorted: {', '.join(shown(x, args.max_steps) for x in steps)}")
        seeded, unseeded = medians["seeded"], medians["unseeded"]
        ratio = seeded / unseeded if math.isfinite(unseeded) and unseeded > 0 else float("nan")
        target = " (target <= 0.5)" if t == args.threshold else ""
        print(f"  < {t:g} m median env steps: seeded {seeded:.0f}, unseeded {unseeded:.0f}, "
              f"ratio seeded/unseeded {ratio:.2f}{target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
