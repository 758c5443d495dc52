"""`flightrl train`: train a DDPG policy (or tune a PID) in the replay environment."""

HELP = "train DDPG (or tune PID gains) in the replay environment built from a dataset"
DESCRIPTION = (
    "Train a DDPG policy in the replay environment built from DATASET_DIR, its replay buffer seeded "
    "with the recorded flight, or (--controller pid) search PID gains on the same conditions. Writes "
    "RUN_DIR/config.json, metrics.csv, checkpoints/ and best/ (the policy of the lowest validation error, "
    "which eval and export use by default; pid.json for PID); `flightrl eval --policy RUN_DIR` "
    "evaluates either. Defaults are the README's core result: reward mode 4, continuous wind, "
    "training on the square path (circle and figure8 stay unseen for evaluation)."
)


def add_arguments(p):
    from flightrl.train.train import TrainConfig, default_ddpg, default_env

    t, e, d = TrainConfig(), default_env(), default_ddpg()
    p.add_argument("--dataset", required=True, metavar="DATASET_DIR", help="a flightrl dataset (`flightrl ingest`)")
    p.add_argument("--out", required=True, metavar="RUN_DIR", help="the run folder (must not exist unless --resume)")
    p.add_argument("--controller", choices=("ddpg", "pid"), default=t.controller,
                   help="train a DDPG policy, or search PID gains")
    p.add_argument("--reward-mode", default=e.reward_mode, help="table2 | 1 … 7 (SPEC §3)")
    p.add_argument("--wind", default=e.wind, help="none | single | continuous | mixed")
    p.add_argument("--path", default=e.path,
                   help="training target motion: random (paper: random start) | square | circle | figure8 | recorded")
    p.add_argument("--paper-episodes", action="store_true",
                   help="end training episodes at the first engage in modes table2/1-4 (paper §4.5.1); "
                        "default: only when the target leaves the frame or at the time limit")
    p.add_argument("--steps", type=int, default=t.steps, help="env steps in all (all envs together)")
    p.add_argument("--seed", type=int, default=t.seed)
    p.add_argument("--offline-ratio", type=float, default=d.offline_ratio,
                   help="share of each minibatch drawn from the recorded flight (0 = online only)")
    p.add_argument("--offline-ratio-decay", type=int, default=d.offline_ratio_decay_steps, metavar="STEPS",
                   help="env steps over which the offline ratio decays to 0 (0 = never)")
    p.add_argument("--learning-starts", type=int, default=d.learning_starts, metavar="TRANSITIONS",
                   help="random actions and no updates until the buffers hold this many transitions, the recorded "
                        "flight's included (so seeded runs start sooner)")
    p.add_argument("--bc-warmstart", type=int, default=d.bc_warmstart_steps, metavar="UPDATES",
                   help="behaviour-cloning updates on the recorded flight before RL")
    p.add_argument("--bc-weight", type=float, default=d.bc_weight,
                   help="Q-filtered behaviour cloning: the actor also imitates the recorded actions the critic "
                        "rates above its own, while batches hold recorded rows (0 = off)")
    p.add_argument("--num-envs", type=int, default=t.num_envs, help="envs stepped together")
    p.add_argument("--utd-ratio", type=int, default=d.utd_ratio, help="gradient updates per vector step")
    p.add_argument("--gamma", type=float, default=d.gamma,
                   help="discount factor (default %(default)s: a horizon of ~20 steps; see the README's result)")
    p.add_argument("--eval-every", type=int, default=t.eval_every, metavar="STEPS",
                   help="env steps between evaluations on validation seeds (0 = at the end only); "
                        "each new lowest error rewrites RUN_DIR/best/")
    p.add_argument("--eval-episodes", type=int, default=t.eval_episodes)
    p.add_argument("--checkpoint-every", type=int, default=t.checkpoint_every, metavar="STEPS")
    p.add_argument("--init", metavar="RUN_DIR", default=None,
                   help="start from this run's actor and critic: its best/ policy, else its latest checkpoint "
                        "(transfer learning, paper §4.6)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its latest checkpoint")
    p.add_argument("--no-obs-delta", action="store_true",
                   help="give the policy the 11 observations only, not their change since the last step")
    p.add_argument("--rerun", metavar="FILE.rrd", default=None,
                   help="log an evaluation episode of the trained policy to this rerun file (needs flightrl.viz)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def config_from_args(args):
    import dataclasses

    from flightrl.train.train import TrainConfig, default_ddpg, default_env

    env = dataclasses.replace(default_env(), reward_mode=str(args.reward_mode), wind=args.wind, path=args.path)
    if args.paper_episodes:
        env = dataclasses.replace(env, terminate_on_engage=None)  # None: by reward mode (SPEC §3)
    ddpg = dataclasses.replace(default_ddpg(), offline_ratio=args.offline_ratio,
                               offline_ratio_decay_steps=args.offline_ratio_decay,
                               learning_starts=args.learning_starts, bc_warmstart_steps=args.bc_warmstart,
                               bc_weight=args.bc_weight, utd_ratio=args.utd_ratio, gamma=args.gamma, seed=args.seed)
    return TrainConfig(dataset=str(args.dataset), out=str(args.out), controller=args.controller, steps=args.steps,
                       seed=args.seed, num_envs=args.num_envs, obs_delta=not args.no_obs_delta,
                       eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                       checkpoint_every=args.checkpoint_every, init=args.init, env=env, ddpg=ddpg)


def run(args) -> int:
    from flightrl.train.train import train

    cfg = config_from_args(args)
    result = train(cfg, resume=args.resume, progress=not args.no_progress)
    if cfg.controller == "pid":
        r = result.last_eval
        print(f"tuned PID gains {r['gains']}: total error {r['total_error_m']:.1f} m per scoring episode "
              f"(untuned {r['untuned_error_m']:.1f} m, {result.updates} candidates, {result.wall_s:.0f} s); "
              f"wrote {result.run_dir}")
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
    """One square-path episode of the trained policy beside IBVS, to a rerun file (flightrl.viz)."""
    try:
        from flightrl.viz.record import log_policy_episode
    except ImportError as err:  # rerun or the viz module missing: training itself is done
        print(f"note: --rerun {path} skipped ({err})")
        return
    print(f"wrote {log_policy_episode(run_dir, cfg.dataset, path)}")
