"""`flightrl train`: train a DDPG policy (or tune a PID) in the replay environment.

Every flag but the last three comes from a field of `flightrl.train.config.TrainConfig` (or of
the env, agent and PID-search configs inside it), with that field's docstring as its help: a new
setting is a new field, and `flightrl.cli.options` makes its flag.
"""

import argparse
import dataclasses

from flightrl.cli.options import (
    Section,
    add_config_flags,
    add_flight_flags,
    config_from_args,
    flight_weights_from,
)

HELP = "train DDPG (or tune PID gains) in the replay environment built from a dataset"
DESCRIPTION = (
    "Train a DDPG policy in the replay environment built from DATASET_DIR, its replay buffer seeded "
    "with the recorded flight, or (--controller pid) search PID gains on the same conditions. Writes "
    "RUN_DIR/config.json, metrics.csv, checkpoints/ and best/ (the policy of the lowest validation error, "
    "which eval and export use by default; pid.json for PID); `flightrl eval --policy RUN_DIR` "
    "evaluates either. Defaults are the README's core result: reward mode 4, continuous wind, "
    "training on the square path (circle and figure8 stay unseen for evaluation). Offline RL: "
    "--algo td3bc|iql|calql --offline-only learns from the recorded transitions alone (no env step; the replay env "
    "only validates), and --finetune --init OFFLINE_RUN continues such a run online. --algo dagger trains a "
    "student of the observation alone on the actions of the full-state oracle (a teacher that reads the replay "
    "world's true state) in the states the student visits; with --residual kalman it learns a correction on top "
    "of the tuned tracker."
)
SECTIONS = (
    Section("env", "replay environment (defaults from the dataset where none)", skip=("extra",)),
    Section("agent", "agent (DDPG/TD3; TD3+BC, IQL, Cal-QL and DAgger with --algo)", skip=("seed",)),  # the run's --seed seeds the agent too
    Section("tuning", "PID gain search (--controller pid | pid-ff)", prefix="tuning-"),
)


def add_arguments(p):
    from flightrl.train.config import TrainConfig

    add_config_flags(p, TrainConfig(), SECTIONS)
    p.add_argument("--paper-episodes", action="store_const", const=None, dest="config:env.terminate_on_engage",
                   default=argparse.SUPPRESS,
                   help="end training episodes at the first engage in modes table2/1-4 (paper §4.5.1); the same "
                        "as --terminate-on-engage auto")
    p.add_argument("--no-critic-layernorm", action="store_const", const=False, dest="config:agent.critic_layernorm",
                   default=argparse.SUPPRESS, help="the same as --critic-layernorm false (the flag before auto)")
    add_flight_flags(p, "train on (and are validated and PID-tuned on)", "every flight of the dataset")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its latest checkpoint")
    p.add_argument("--rerun", metavar="FILE.rrd", default=None,
                   help="log an evaluation episode of the trained policy (or the tuned controller) to this rerun "
                        "file; `flightrl view RUN_DIR` shows it again")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from flightrl.train.config import TrainConfig
    from flightrl.train.train import train

    cfg = config_from_args(args, TrainConfig())
    weights = flight_weights_from(args)
    if weights is not None:
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, flight_weights=weights))
    result = train(cfg, resume=args.resume, progress=not args.no_progress)
    if cfg.controller != "ddpg":
        print(f"tuned {cfg.controller.upper()} gains, {result.last_eval['summary']}; wrote {result.run_dir}")
        if args.rerun:
            _log_rerun(result.run_dir, cfg, args.rerun)
        return 0
    line = f"trained {result.env_steps} env steps, {result.updates} updates in {result.wall_s:.0f} s; wrote {result.run_dir}"
    if result.last_eval:
        line += f" (validation total error {result.last_eval['total_error_m']:.1f} m per episode)"
    print(line)
    best = result.best_eval
    if best:
        print(f"best policy: {best['folder']} (env step {best['env_step']}, validation total error "
              f"{best['total_error_m']:.1f} m per episode); eval and export use it unless --checkpoint latest")
    if args.rerun:
        _log_rerun(result.run_dir, cfg, args.rerun)
    return 0


def _log_rerun(run_dir, cfg, path) -> None:
    """One square-path episode of the trained policy (or tuned controller) beside IBVS, to a rerun file
    (flightrl.viz)."""
    try:
        from flightrl.train.episodes import log_policy_episode
    except ImportError as err:  # rerun or the viz module missing: training itself is done
        print(f"note: --rerun {path} skipped ({err})")
        return
    print(f"wrote {log_policy_episode(run_dir, cfg.dataset, path)}")
