"""Offline-to-online: env steps to a validation error when an offline run is finetuned, against online-only training.

For each seed: an offline run on the recording alone (``flightrl train --algo OFFLINE_ALGO --offline-only``,
``--offline-updates`` updates, validated every 1,000 with its best/ kept), then

- **finetune**: ``flightrl train --algo FINETUNE_ALGO --finetune --init OFFLINE_RUN`` (the warm-up acts with the
  offline policy; the recording stays in the mix at ``--offline-ratio`` 0.5, decaying over 5k env steps, as in
  ``flightrl train``'s defaults), and
- **online only**: ``flightrl train`` with ``--offline-ratio 0`` (the README's online-only arm),

each until the validation total error (8 episodes, every ``--eval-every`` env steps) first drops below the
threshold (the same watcher as tools/bench_sample_efficiency.py). The offline updates take no env step; their
count, wall time and best validation are printed apart.

    .venv/bin/python tools/bench_finetune.py --jobs 2                                 # seeds 0-2, IQL -> TD3
    .venv/bin/python tools/bench_finetune.py --jobs 2 --offline-algo td3bc --finetune-algo td3bc
    # issue 16's figure: from an expert recording (flown by PID+FF) to PID+FF's own validation error, 5 seeds
    .venv/bin/python tools/bench_finetune.py --dataset EXPERT --env-set response_tau_s=0.15 --threshold pid-ff \
        --offline-algo bc --seeds 5 --jobs 2 --online-max-steps 200000

``--threshold pid-ff`` is the tuned PID+FF's validation error in the same conditions (its gains from the cache
`flightrl eval --controller pid-ff` uses, tuned on the training conditions). A run that never gets there counts
as infinitely many steps (shown as ">limit"), so a median over such runs is a bound, not a figure.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import math
import multiprocessing
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tools.bench_peers import OFFLINE as PEER_LEARNERS  # noqa: E402
from tools.bench_sample_efficiency import (  # noqa: E402
    baseline_validation_error,
    bench_env,
    field_changes,
    sample_dataset,
    shown,
    steps_to_thresholds,
)

OFFLINE = PEER_LEARNERS | {"ddpg": ("ddpg", {})}
"""--offline-algo → (flightrl --algo, AgentConfig changes): bench_peers' learners (``bc`` is TD3+BC with α 0,
behaviour cloning) and plain DDPG."""


def offline_run(dataset: Path, seed: int, algo: str, updates: int, work: Path,
                env_set: dict | None = None, policy_memory: bool = False, policy_drift: bool = False
                ) -> tuple[Path, float, float]:
    """Train ``algo`` on the recording alone: (run folder, best validation error, wall s)."""
    from flightrl.agents.config import AgentConfig
    from flightrl.train.config import TrainConfig
    from flightrl.train.train import train

    out = work / f"offline_{algo}_seed{seed}"
    flightrl_algo, agent_changes = OFFLINE[algo]
    cfg = TrainConfig(dataset=str(dataset), out=str(out), algo=flightrl_algo, offline_only=True, steps=updates,
                      seed=seed, eval_every=1000, checkpoint_every=updates, env=bench_env(env_set),
                      agent=AgentConfig(**agent_changes), policy_memory=policy_memory, policy_drift=policy_drift)
    start = time.perf_counter()
    result = train(cfg, progress=False)
    return out, result.best_eval["total_error_m"], time.perf_counter() - start


def finetune_arm(dataset: Path, seed: int, args: argparse.Namespace, thresholds: list[float], work: Path):
    """The offline run, then its finetuning: (offline (best, wall), (reached, best, wall))."""
    source, offline_best, offline_wall = offline_run(dataset, seed, args.offline_algo, args.offline_updates, work,
                                                     args.env_set, args.policy_memory, args.policy_drift)
    from flightrl.agents.config import AgentConfig

    changes = {} if args.offline_ratio_decay_steps is None else {"offline_ratio_decay_steps": args.offline_ratio_decay_steps}
    online = steps_to_thresholds(dataset, seed, args.offline_ratio, thresholds, args.max_steps, args.eval_every, work,
                                 label="_finetune", env_set=args.env_set, algo=args.finetune_algo, finetune=True,
                                 init=str(source), policy_memory=args.policy_memory, policy_drift=args.policy_drift,
                                 agent=AgentConfig(critic_only_updates=args.critic_only_updates, **args.finetune_set),
                                 **{**args.train_set, **changes})
    return (offline_best, offline_wall), online


def parse_args() -> argparse.Namespace:
    """The command line, each ``--*-set`` turned into its dataclass's changes."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", type=Path, default=None, help="a flightrl dataset (default: the sample flight)")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--threshold", default="110",
                   help="validation total error per episode (m) to reach, or a tuned baseline's name (pid-ff, pid): "
                        "its own validation error in the same conditions (tuned on the training conditions, cached)")
    p.add_argument("--also", type=float, nargs="*", default=[150.0], help="looser thresholds, from the same runs")
    p.add_argument("--offline-algo", default="iql", choices=tuple(OFFLINE))
    p.add_argument("--offline-updates", type=int, default=5000)
    p.add_argument("--finetune-algo", default="ddpg", choices=("ddpg", "td3bc", "iql", "calql"))
    p.add_argument("--offline-ratio", type=float, default=0.5, help="the recording's share while finetuning")
    p.add_argument("--offline-ratio-decay-steps", type=int, default=None,
                   help="finetuning: env steps over which that share falls to 0 (0: kept, as Cal-QL's paper does; "
                        "default: flightrl train's)")
    p.add_argument("--max-steps", type=int, default=40_000)
    p.add_argument("--eval-every", type=int, default=2_500)
    p.add_argument("--online-max-steps", type=int, default=None,
                   help="the online-only arm's limit (default: --max-steps); it usually needs more")
    p.add_argument("--env-set", action="append", default=[], metavar="FIELD=VALUE",
                   help="change an EnvConfig field of the training, validation and baseline conditions "
                        "(e.g. response_tau_s=0.15, the sample-flight renderer's gimbal lag)")
    p.add_argument("--critic-only-updates", type=int, default=0,
                   help="finetuning: the first this many updates train the critic alone (AgentConfig.critic_only_updates)")
    p.add_argument("--finetune-set", action="append", default=[], metavar="FIELD=VALUE",
                   help="an AgentConfig field of the finetuning agent, e.g. cql_alpha=0.5")
    p.add_argument("--train-set", action="append", default=[], metavar="FIELD=VALUE",
                   help="a TrainConfig field of both arms' online runs, e.g. utd_ratio=8 (updates per vector step)")
    p.add_argument("--arms", nargs="+", default=["finetune", "online only"], choices=["finetune", "online only"],
                   help="the arms to run (e.g. only finetune, to compare with an earlier run's online-only steps)")
    p.add_argument("--flights", default=None, metavar="A,B",
                   help="train, validate and tune the baseline on these flights of a many-flight dataset only")
    p.add_argument("--policy-memory", action="store_true", help="both arms' policies get the memory inputs")
    p.add_argument("--policy-drift", action="store_true", help="both arms' policies get the drift inputs")
    p.add_argument("--jobs", type=int, default=1, help="runs at once, one process each (one torch thread each)")
    args = p.parse_args()
    args.env_set = field_changes(args.env_set, p)
    from flightrl.agents.config import AgentConfig
    from flightrl.train.config import TrainConfig

    args.finetune_set = field_changes(args.finetune_set, p, AgentConfig(), "--finetune-set")
    args.train_set = field_changes(args.train_set, p, TrainConfig(dataset="", out=""), "--train-set")
    if args.flights:
        from flightrl.env.flights import parse_flight_weights

        args.env_set["flight_weights"] = parse_flight_weights(args.flights, None, None)
    return args


def main() -> int:
    args = parse_args()
    dataset = args.dataset or sample_dataset()
    try:
        threshold = float(args.threshold)
    except ValueError:
        threshold = baseline_validation_error(dataset, args.env_set, args.threshold)
    thresholds = sorted({threshold, *(t for t in args.also if t > threshold)}, reverse=True)
    online_max = args.online_max_steps or args.max_steps
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    results: dict[str, list[dict[float, float]]] = {"finetune": [], "online only": []}
    with tempfile.TemporaryDirectory(prefix="bench_finetune_") as tmp, \
            concurrent.futures.ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        work = Path(tmp)
        futures = {}
        for seed in seeds:
            if "finetune" in args.arms:
                futures[pool.submit(finetune_arm, dataset, seed, args, thresholds, work)] = (seed, "finetune")
            if "online only" in args.arms:
                futures[pool.submit(steps_to_thresholds, dataset, seed, 0.0, thresholds, online_max, args.eval_every,
                                    work, env_set=args.env_set, policy_memory=args.policy_memory,
                                    policy_drift=args.policy_drift, **args.train_set)] = (seed, "online only")
        for future in concurrent.futures.as_completed(futures):
            seed, label = futures[future]
            outcome = future.result()
            prefix = ""
            if label == "finetune":
                (offline_best, offline_wall), outcome = outcome
                prefix = (f"offline {args.offline_algo} {args.offline_updates} updates: best validation "
                          f"{offline_best:.1f} m ({offline_wall:.0f} s); then ")
            reached, best, wall = outcome
            results[label].append(reached)
            limit = args.max_steps if label == "finetune" else online_max
            steps = ", ".join(f"< {t:g} m: {shown(reached[t], limit)}" for t in thresholds)
            print(f"seed {seed} {label:11s} {prefix}env steps to {steps} (best {best:.1f} m, {wall:.0f} s)", flush=True)
    algos = f" ({args.offline_algo} offline, {args.finetune_algo} finetune)" if "finetune" in args.arms else ""
    print(f"over seeds {seeds.start}-{seeds.stop - 1}{algos}:")
    for t in thresholds:
        medians = {label: statistics.median(sorted(r[t] for r in runs)) for label, runs in results.items() if runs}
        for label, runs in results.items():
            if runs:
                sorted_steps = ", ".join(f"{x:.0f}" for x in sorted(r[t] for r in runs))
                print(f"  < {t:g} m {label:11s} env steps, sorted: {sorted_steps}; median {medians[label]:.0f}")
        if len(medians) == 2 and math.isfinite(medians["online only"]):
            print(f"  < {t:g} m ratio of the medians (finetune / online only): "
                  f"{medians['finetune'] / medians['online only']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
