"""`flightrl eval`: compare controllers on identical seeds, paths and disturbances."""

HELP = "evaluate a trained policy or the tuned PID on identical seeds (SPEC §10 metrics)"
DESCRIPTION = (
    "Run each controller (every --policy RUN_DIR, every --controller baseline) on the same seeds, "
    "target path and wind sequence, one whole path per episode (nothing ends an episode early), and "
    "print X, Y and total error (m, the paper's Tables 6-8) with mean pixel error, engaged fraction, "
    "out-of-frame events and control effort, each as mean ± 95% CI over episodes. `--controller pid` "
    "without a run folder tunes PID gains by CMA-ES on the training conditions (tuning seeds 2024…, cached in "
    "~/.cache/flightrl/pid); `pid-ff` adds feed-forward of the measured gimbal rate and the commanded rate; "
    "`pid-legacy` is the older random-refine search (the README's first tuned-PID rows). "
    "A DDPG run is evaluated with its best policy (RUN_DIR/best/, chosen on validation seeds during "
    "training) unless --checkpoint latest; the table and JSON say which was used. "
    "`--perception pad|yolo` flies each controller a second time on the same seeds with perception in the loop: "
    "every step each env's camera view is rendered from the dataset, the detector and a tracker run on it, and "
    "the controller sees the perceived box instead of the emulated detection (slow; the table says the frames/s)."
)


def add_arguments(p):
    from flightrl.train.controllers import BASELINES
    from flightrl.train.run_dir import POLICY_CHOICES

    p.add_argument("--policy", action="append", default=[], metavar="RUN_DIR",
                   help="a `flightrl train` run folder (DDPG or tuned PID); repeat to compare")
    p.add_argument("--checkpoint", choices=POLICY_CHOICES, default="best",
                   help="which policy of a DDPG run: best = RUN_DIR/best/, the lowest validation error seen "
                        "in training (the latest checkpoint if the run has none yet); latest = the last "
                        "checkpoint, where training stopped")
    p.add_argument("--controller", action="append", default=[], choices=BASELINES,
                   help="a baseline without a run folder (pid, pid-ff, pid-legacy: tuned on the training conditions "
                        "and cached; kalman: the model-based tracker, a drift observer, a Kalman filter on the target and a one-step "
                        "aim, its 3 numbers tuned the same way; ibvs; oracle: a lower bound, not a controller, it reads the replay world's true state and "
                        "aims one step ahead, so only the wind's next random draw is unknown to it); repeat for several")
    p.add_argument("--dataset", required=True, metavar="DATASET_DIR")
    p.add_argument("--wind", action="append", default=None,
                   help="none | single | continuous | mixed | recorded | fitted (the last two: the dataset's measured "
                        "disturbance, `flightrl fidelity --update`; default continuous); repeat for several")
    p.add_argument("--path", action="append", default=None,
                   help="square | circle | figure8 | random | recorded | fitted (default square); repeat for several")
    p.add_argument("--episodes", type=int, default=5, help="episodes per controller (env i gets seed + i)")
    p.add_argument("--seed", type=int, default=0, help="first episode seed")
    p.add_argument("--episode-steps", type=int, default=None, help="steps per episode (default: one lap of the path)")
    p.add_argument("--gimbal-lag", type=float, default=None, metavar="TAU",
                   help="test on a gimbal whose lag is TAU s while every controller keeps its own model of the lag "
                        "(the training conditions'): a gimbal slower or faster than its spec sheet")
    p.add_argument("--json", metavar="FILE", default=None, help="write the results as a JSON list of objects")
    p.add_argument("--plots", metavar="DIR", default=None, help="write response and error-distribution PNGs here")
    p.add_argument("--perception", choices=("pad", "yolo"), default=None,
                   help="also fly each controller on what this detector sees in the rendered camera view (box "
                        "features held while the tracker has no box), beside the emulated-detection run; metrics "
                        "stay the env's ground truth")
    p.add_argument("--weights", metavar="FILE.onnx", default=None, help="the YOLO model for --perception yolo")
    p.add_argument("--no-progress", action="store_true", help="no progress bar over the perceived frames")
    from flightrl.cli.options import add_flight_flags

    add_flight_flags(p, "are flown in the test", "every flight of the dataset")
    p.add_argument("--held-out", action="store_true",
                   help="test on the flights the first --policy run never trained on (weight 0 in its config)")
    p.add_argument("--per-flight", action="store_true",
                   help="besides the table over all test flights, one table per flight (same seeds)")


def run(args) -> int:
    import json
    from pathlib import Path

    from flightrl.dataset.load import open_flight
    from flightrl.errors import ConfigError
    from flightrl.train import evaluate as ev
    from flightrl.train.report import format_table

    if not args.policy and not args.controller:
        raise ConfigError("nothing to evaluate", where="flightrl eval",
                          fix="pass --policy RUN_DIR and/or --controller pid|pid-ff|pid-legacy|kalman|ibvs|oracle")
    if args.episodes < 1:
        raise ConfigError(f"--episodes must be at least 1, got {args.episodes}", where="--episodes", fix="give a positive number")
    detector = _perception_detector(args)
    flight = open_flight(args.dataset)
    winds, paths = args.wind or ["continuous"], args.path or ["square"]
    base = _training_conditions(args, flight, winds[0])
    tests = _test_flights(args, flight, base)
    results = []
    for wind in winds:
        for path in paths:
            for label, weights in tests:
                overrides = {"wind": wind, "path": path, "flight_weights": weights}
                if args.episode_steps:
                    overrides["episode_steps"] = args.episode_steps
                env_config = ev.eval_env_config(flight, base, **overrides)
                controllers = _controllers(args, flight, base, env_config)  # their models: env_config's
                if args.gimbal_lag is not None:  # the gimbal they fly differs from what they model
                    env_config = ev.eval_env_config(flight, env_config, response_tau_s=args.gimbal_lag, lag_spread=1.0)
                perception, bar = _perception(args, detector, flight, env_config, len(controllers))
                rows, rollouts = ev.evaluate(flight, env_config, controllers, episodes=args.episodes,
                                             seed=args.seed, perception=perception)
                for row in rows if args.gimbal_lag is not None else ():
                    row["gimbal_lag_s"] = args.gimbal_lag
                if bar is not None:
                    bar.close()
                for row in rows if label is not None else ():
                    row["flights"] = label
                    row["one_flight"] = weights is not None and sum(w > 0 for w in weights.values()) == 1  # --per-flight
                print(format_table(rows))
                print()
                results += rows
            if args.plots:
                from flightrl.train.plots import plot_error_distribution, plot_response

                out = Path(args.plots)
                label = f"wind {wind}, path {path}, seed {args.seed}"
                plot_response(rollouts, out / f"response_{wind}_{path}.png", title=f"X and Y response ({label})")
                plot_error_distribution(rollouts, out / f"errors_{wind}_{path}.png", title=f"aim error ({label})")
    if args.plots:
        print(f"wrote plots to {args.plots}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=1))
        print(f"wrote {args.json}")
    return 0


def _test_flights(args, flight, base) -> list[tuple[str | None, dict | None]]:
    """The test's flights as (label, EnvConfig flight_weights): every flight, those the flags name, or those the
    run held out (``--held-out``), then with ``--per-flight`` each of them alone. A dataset of one flight: [(None, None)]."""
    from flightrl.cli.options import flight_weights_from
    from flightrl.env.flights import flight_names, resolve_flight_weights
    from flightrl.errors import ConfigError

    records = flight.metadata.records()
    weights = resolve_flight_weights(flight_weights_from(args), records)
    if args.held_out:
        if not args.policy or not base.flight_weights:
            raise ConfigError("--held-out needs a --policy run trained on some of the dataset's flights",
                              where="--held-out", fix="train with --flights or --exclude-flights, or leave out --held-out")
        trained = {fid for fid, w in base.flight_weights.items() if w > 0}
        asked = weights or {str(r.flight_id): 1.0 for r in records}
        weights = {fid: 0.0 if fid in trained else w for fid, w in asked.items()}
        if not any(weights.values()):
            raise ConfigError("the run trained on every flight of this dataset: none is held out", where="--held-out",
                              fix="train with --exclude-flights, or evaluate on another dataset")
    names = flight_names(records)
    chosen = [(n, r) for n, r in zip(names, records, strict=True) if weights is None or weights[str(r.flight_id)] > 0]
    if len(records) == 1:
        return [(None, None)]
    label = f"all {len(records)} flights" if len(chosen) == len(records) else \
        (f"{len(chosen)} held-out flights" if args.held_out else f"{len(chosen)} of {len(records)} flights")
    tests = [(label, weights)]
    if args.per_flight:
        tests += [(name, {str(r.flight_id): 1.0}) for name, r in chosen]
    return tests


def _perception_detector(args):
    """``--perception``'s detector (None without it), made before any work so a missing --weights fails at once."""
    from flightrl.errors import ConfigError
    from flightrl.ingest.detect import make_detector

    if args.weights and args.perception != "yolo":
        raise ConfigError("--weights is the model of --perception yolo", where="--weights",
                          fix="add --perception yolo, or leave out --weights")
    if args.perception is None:
        return None
    # Each step's frames are every env's, not one flight's in order: the pad detector searches each whole.
    return make_detector(args.perception, weights=args.weights, pad_every_frame=True)  # yolo without --weights: an error naming it


def _perception(args, detector, flight, env_config, controllers: int):
    """The perception hook for one (wind, path) and its progress bar over the perceived frames, or (None, None)."""
    if detector is None:
        return None, None
    import sys

    from tqdm import tqdm

    from flightrl.train.perception import Perception

    frames = controllers * args.episodes * (int(env_config.episode_steps) + 1)  # the reset's frame and each step's
    bar = tqdm(total=frames, unit="frame", desc=f"perception {detector.name}", disable=args.no_progress,
               file=sys.stderr, dynamic_ncols=True, leave=False)
    return Perception(detector, flight, env_config, progress=bar), bar


def _training_conditions(args, flight, wind):
    """The env config the controllers were trained (or are tuned) in: the first run's, else train's defaults."""
    import dataclasses

    from flightrl.env.config import make_config
    from flightrl.train.config import training_env
    from flightrl.train.controllers import run_env_config
    from flightrl.train.run_dir import read_config

    if args.policy:
        return run_env_config(read_config(args.policy[0]))
    return make_config(flight, dataclasses.replace(training_env(), wind=wind))


def _controllers(args, flight, base, env_config) -> dict:
    from pathlib import Path

    from flightrl.train import controllers as ctl
    from flightrl.train.run_dir import read_config
    from flightrl.train.tuning import PID_BASELINES

    controllers = {}
    for run_dir in args.policy:
        saved = read_config(run_dir)
        kind = saved.get("controller", "?")
        kind = saved.get("algo", kind) if kind == "ddpg" else kind  # a learned policy is named by its algorithm
        name = f"{kind}:{Path(run_dir).name}"
        while name in controllers:
            name += "'"
        controllers[name] = ctl.load_run_controller(run_dir, args.episodes, env_config, checkpoint=args.checkpoint)
    for kind in dict.fromkeys(args.controller):
        gains = _tuned_baseline(kind, flight, base) if kind in (*PID_BASELINES, "kalman") else None
        controllers[kind] = ctl.make_controller(kind, env_config, args.episodes, gains=gains)
    return controllers


def _tuned_baseline(kind: str, flight, base):
    """A PID baseline's gains or the tracker's numbers, tuned on the training conditions ``base`` (or read from
    the cache)."""
    from flightrl.train.tuning import baseline_search, tuned_gains

    if kind == "kalman":
        from flightrl.train.tracker_tuning import tuned_tracker

        result, cache, cached = tuned_tracker(flight, base)
    else:
        tuning, feedforward = baseline_search(kind)
        result, cache, cached = tuned_gains(flight, base, tuning, feedforward=feedforward)
    print(f"{kind} gains {'from the cache' if cached else 'tuned'} ({cache}): {result.summary()}")
    return result.gains
