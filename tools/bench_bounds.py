"""How low the error can go, and what gets a controller there: the tuned baselines beside the full-state oracle.

    python tools/bench_bounds.py --dataset DS --wind continuous --wind mixed --episodes 10 [--policy RUN ...]

On the same test seeds as `flightrl eval` (seed 0…, one full lap per episode), every path and wind asked for:

- ``pid-ff``: the tuned PID + feed-forward (`flightrl eval --controller pid-ff`, from the cache; tuned under the
  first ``--wind``, as eval tunes it), the baseline;
- ``kalman``: the model-based tracker (`flightrl.agents.tracker`, tuned and cached the same way);
- ``kalman, no drift``: the same tracker with its drift observer switched off (jitter gain 0: it takes the
  camera to sit at its hover point): what estimating the drift is worth;
- ``oracle``: the full-state oracle (`flightrl.agents.oracle`): only the wind's next draw is unknown to it;
- ``oracle, no drift``: the same, but taking the camera to sit at its hover point;
- every ``--policy RUN`` (a `flightrl train` run folder), as `flightrl eval` loads it.

``--perfect-detector`` tests the same controllers (as tuned) without the detector's jitter and misses: how much
of the gap between a controller and the oracle is the detector's.

``--true-lag TAU`` tests on a gimbal whose lag is TAU s while every controller keeps the model of the training
conditions (PID+FF's feed-forward, the tracker's servo model, a policy's memory and drift inputs, a residual's
base): a gimbal slower or faster than its spec sheet. The oracle reads the true lag, as it reads all the state.
``--lag-spread K`` tunes the baselines under the domain randomisation `flightrl train --lag-spread K` trains with
(each tuning episode draws its lag from [τ/K, τ·K]); the test episodes keep one lag.
``--model-lag TAU`` tunes the baselines for a gimbal of that lag and gives their models that lag: what they do once
the lag has been identified (with ``--true-lag`` the same, an exact model; policies keep their own runs' models, so
it excludes ``--policy``).

``--train-path PATH`` tunes the baselines on another path or a mix of paths (``square,circle``), the one the
policies compared with them trained on (default square).

Printed: total error per episode (m, mean ± 95% CI) and its ratio to ``pid-ff`` (issue 16's target: ≤ 0.8).
``--json FILE`` writes `flightrl eval --json`'s rows (for `tools/paired.py`); ``--plot FILE.png`` draws them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flightrl.agents.oracle import FullStateOracle  # noqa: E402
from flightrl.agents.pid import PIDController  # noqa: E402
from flightrl.agents.tracker import KalmanTracker, TrackerModel  # noqa: E402
from flightrl.dataset.load import open_flight  # noqa: E402
from flightrl.env.config import make_config  # noqa: E402
from flightrl.train.config import training_env  # noqa: E402
from flightrl.train.controllers import load_run_controller  # noqa: E402
from flightrl.train.evaluate import eval_env_config, evaluate  # noqa: E402
from flightrl.train.tracker_tuning import tuned_tracker  # noqa: E402
from flightrl.train.tuning import baseline_search, tuned_gains  # noqa: E402


def tuned(flight, train_env):
    """(PID+FF's gains, the tracker's numbers), tuned on ``train_env`` as `flightrl eval` tunes them (cached)."""
    tuning, _ = baseline_search("pid-ff")
    return tuned_gains(flight, train_env, tuning, feedforward=True)[0].gains, tuned_tracker(flight, train_env)[0].gains


def controllers(gains, env_config, episodes: int, policies: list[str]) -> dict:
    pid_ff, tracker = gains
    model = TrackerModel.for_env(env_config)
    blind = dataclasses.replace(model, drift=dataclasses.replace(model.drift, jitter_gain=0.0))
    out = {"pid-ff": PIDController(pid_ff, env_config.dt, episodes),
           "kalman": KalmanTracker(tracker, model, episodes),
           "kalman, no drift": KalmanTracker(tracker, blind, episodes),
           "oracle": FullStateOracle(),
           "oracle, no drift": FullStateOracle(knows_drift=False)}
    for run in policies:
        out[f"policy:{Path(run).name}"] = load_run_controller(run, episodes, env_config)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", required=True)
    p.add_argument("--wind", action="append", default=None, help="default continuous; repeat for several")
    p.add_argument("--path", action="append", default=None, help="default square, circle, figure8")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--policy", action="append", default=[], metavar="RUN_DIR")
    p.add_argument("--perfect-detector", action="store_true",
                   help="test without the detector's noise (no jitter, no misses); the controllers stay as tuned")
    p.add_argument("--true-lag", type=float, default=None, metavar="TAU",
                   help="test on a gimbal with this lag (s); the controllers keep the training conditions' model")
    p.add_argument("--model-lag", type=float, default=None, metavar="TAU",
                   help="tune the baselines for, and give their models, this gimbal lag (s): an identified lag")
    p.add_argument("--lag-spread", type=float, default=1.0, metavar="K",
                   help="tune the baselines with the gimbal lag randomised in [tau/K, tau*K] (flightrl train --lag-spread)")
    p.add_argument("--train-path", default="square", metavar="PATH",
                   help="the path the baselines are tuned on (flightrl train --path; a mix such as square,circle)")
    p.add_argument("--json", metavar="FILE")
    p.add_argument("--plot", metavar="FILE.png", help="also draw the totals as grouped bars")
    args = p.parse_args(argv)
    flight = open_flight(args.dataset)
    rows = []
    winds = args.wind or ["continuous"]
    # the baselines are tuned on the training conditions under the first wind, as `flightrl eval` tunes them
    if args.model_lag is not None and args.policy:
        p.error("--model-lag retunes the baselines only (a policy keeps its run's model): evaluate policies without it")
    conditions = dict(wind=winds[0], lag_spread=args.lag_spread, path=args.train_path)
    if args.model_lag is not None:
        conditions["response_tau_s"] = args.model_lag
    train_env = make_config(flight, dataclasses.replace(training_env(), **conditions))
    gains = tuned(flight, train_env)
    for wind in winds:
        for path in args.path or ["square", "circle", "figure8"]:
            # what the controllers model (one lag, the training conditions'), and the gimbal they are tested on
            model_env = eval_env_config(flight, train_env, wind=wind, path=path,
                                        detection_noise=not args.perfect_detector, lag_spread=1.0)
            test_env = model_env if args.true_lag is None else \
                eval_env_config(flight, model_env, response_tau_s=args.true_lag)
            results, _ = evaluate(flight, test_env, controllers(gains, model_env, args.episodes, args.policy),
                                  episodes=args.episodes, seed=args.seed)
            base = results[0]["total_error_m"]
            lag = "" if args.true_lag is None else f", gimbal lag {args.true_lag:g} s"
            print(f"\nwind {wind}, path {path}{lag}, {args.episodes} episodes from seed {args.seed}")
            for r in results:
                print(f"  {r['controller']:18s} {r['total_error_m']:6.1f} ± {r['total_error_m_ci95']:4.1f} m   "
                      f"× pid-ff {r['total_error_m'] / base:.3f}")
            rows += results
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    if args.plot:
        from flightrl.train.plots import plot_totals

        title = "how low the error can go" + (" (perfect detector)" if args.perfect_detector else "")
        if args.true_lag is not None:  # the bound is not the point then: the mismatch is
            title = f"gimbal lag {args.true_lag:g} s, the models' {train_env.response_tau_s:g} s"
            title += f", tuned with lag spread {args.lag_spread:g}" if args.lag_spread > 1 else ""
        print(f"wrote {plot_totals(rows, args.plot, title=title)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
