"""`flightrl reproduce`: the paper's experiment matrix, tables and plots."""

HELP = "run the paper's experiment matrix (RLc 1-12 against tuned PID) and regenerate its tables"
DESCRIPTION = (
    "Run the paper's experiment matrix on DATASET_DIR as Ray tasks: tune the PID baseline, train RLc 1-8 "
    "(no wind and continuous wind x reward modes 1-4), continue the best of them into RLc 9-12 (transfer "
    "learning, modes 5-7), and test every controller on the square path under single, continuous and "
    "mixed interference (plus a circle and the recorded motion for generalisation) on identical seeds. "
    "Writes OUT/trials/<name>/ per trial, OUT/tables/ (Tables 6-8 and 11-13 as markdown and CSV, the "
    "paper's numbers beside ours), OUT/plots/ and OUT/report.md. A rerun skips finished trials. Exit "
    "status 1 when a trial still failed after its retries (report.md lists it)."
)


def add_arguments(p):
    p.add_argument("--dataset", required=True, metavar="DATASET_DIR", help="a flightrl dataset (`flightrl ingest`)")
    p.add_argument("--out", required=True, metavar="DIR", help="the output folder (a rerun continues it)")
    from flightrl.train.reproduce import BUDGETS

    sizes = "; ".join(f"{b.name}: RLc 1-8 {b.train_steps:,} env steps, RLc 9-12 {b.transfer_steps:,} more, "
                      f"{b.test_episodes} test episodes" for b in BUDGETS.values())
    p.add_argument("--budget", choices=list(BUDGETS), default="smoke",
                   help=f"smoke: minutes (CI); small: under an hour on 2 cores; paper: the paper's scale ({sizes})")
    p.add_argument("--address", default=None, metavar="RAY_ADDRESS",
                   help="join this Ray cluster (the dataset and --out must be on a shared filesystem); "
                        "default: a local Ray on this machine")
    p.add_argument("--num-cpus", type=int, default=None, metavar="N",
                   help="cores of the local Ray, i.e. trials in parallel (default: all)")
    p.add_argument("--max-retries", type=int, default=2, help="retries of a failed trial before it is reported")
    p.add_argument("--seed", type=int, default=0, help="training seed of every trial")


def run(args) -> int:
    from flightrl.errors import ConfigError
    from flightrl.train.reproduce import ReproduceConfig, reproduce

    if args.address and args.num_cpus:
        raise ConfigError("--num-cpus sizes a local Ray; a cluster has its own", where="--num-cpus",
                          fix="drop --num-cpus when you pass --address")
    if args.num_cpus is not None and args.num_cpus < 1:
        raise ConfigError(f"--num-cpus must be at least 1, got {args.num_cpus}", where="--num-cpus",
                          fix="give a positive number")
    result = reproduce(ReproduceConfig(dataset=str(args.dataset), out=str(args.out), budget=args.budget,
                                       address=args.address, num_cpus=args.num_cpus, max_retries=args.max_retries,
                                       seed=args.seed))
    for wind, o in result.outcome.items():
        if o["winner"] is not None:
            print(f"{wind:>10}: PID {o['pid_total_error_m']:.1f} m, best RL (RLc {o['best_rl']}) "
                  f"{o['best_rl_total_error_m']:.1f} m → {o['winner'].upper()} wins (paper: {o['paper_winner'].upper()})")
    print(f"wrote {result.out / 'report.md'}, {result.out / 'tables'}, {result.out / 'plots'}"
          + (f" ({len(result.skipped)} trials already done, skipped)" if result.skipped else ""))
    if result.failed:
        print(f"{len(result.failed)} trial(s) failed: " + "; ".join(f"{k}: {v}" for k, v in result.failed.items()))
        return 1
    return 0
