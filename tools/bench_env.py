"""Benchmark: replay env steps per second, single and vector, beside gymnasium's Pendulum-v1.

    .venv/bin/python tools/bench_env.py [--dataset DIR] [--envs 4096] [--seconds 3]

Targets (issue 4): the vector env ≥ 2 million steps/s with 4096 envs, the single env ≥ 30 000
steps/s, both without rendering, random actions (drawn before timing), autoresets included.
Every figure is measured in the same run, so the ratios hold on a busy machine as well, and as
CPU time of this process (``time.process_time``): on a shared machine wall time counts the
waits for a core too; on an idle one the two agree. Without --dataset a small synthetic dataset
is written to a temporary folder first.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import gymnasium
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import flightrl  # noqa: E402,F401  (registers flightrl/GimbalTrack-v0)


def single_sps(env, seconds: float) -> float:
    actions = np.random.default_rng(0).uniform(-1, 1, (4096, 2)).astype(np.float32)
    env.reset(seed=0)
    steps, start = 0, time.process_time()
    while time.process_time() - start < seconds:
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
        steps += len(actions)
    return steps / (time.process_time() - start)


def vector_sps(envs, seconds: float) -> float:
    n = envs.num_envs
    actions = np.random.default_rng(0).uniform(-1, 1, (8, n, 2)).astype(np.float32)
    envs.reset(seed=0)
    envs.step(actions[0])  # warm-up (first-call allocations)
    steps, start = 0, time.process_time()
    while time.process_time() - start < seconds:
        for a in actions:
            envs.step(a)
        steps += len(actions) * n
    return steps / (time.process_time() - start)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path, help="a flightrl dataset (default: write a small synthetic one)")
    parser.add_argument("--envs", type=int, default=4096)
    parser.add_argument("--seconds", type=float, default=3.0, help="time per measurement")
    parser.add_argument("--wind", default="continuous")
    parser.add_argument("--path", default="square")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        dataset = args.dataset
        if dataset is None:
            from tests.factory import make_dataset

            dataset = make_dataset(Path(tmp) / "ds", episodes=(40,), width=96, height=64, fps=10)
        from flightrl.dataset.load import load_flight

        flight = load_flight(dataset)
        kwargs = {"dataset": flight, "wind": args.wind, "path": args.path}
        ours = single_sps(gymnasium.make("flightrl/GimbalTrack-v0", **kwargs), args.seconds)
        pendulum = single_sps(gymnasium.make("Pendulum-v1"), args.seconds)
        ours_vec = vector_sps(gymnasium.make_vec("flightrl/GimbalTrack-v0", num_envs=args.envs,
                                                 vectorization_mode="vector_entry_point", **kwargs), args.seconds)
        pendulum_vec = vector_sps(gymnasium.make_vec("Pendulum-v1", num_envs=args.envs, vectorization_mode="sync"),
                                  args.seconds)

    print(f"wind={args.wind} path={args.path} random actions, autoreset included")
    print(f"single  GimbalTrack-v0 (gymnasium.make)          {ours:>12,.0f} steps/s   target 30,000: "
          f"{'ok' if ours >= 30_000 else 'BELOW'}")
    print(f"single  Pendulum-v1    (gymnasium.make)          {pendulum:>12,.0f} steps/s   ours/pendulum "
          f"{ours / pendulum:.2f}")
    print(f"vector  GimbalTrack-v0 x{args.envs} (vector_entry_point) {ours_vec:>12,.0f} steps/s   target "
          f"2,000,000: {'ok' if ours_vec >= 2_000_000 else 'BELOW'}")
    print(f"vector  Pendulum-v1    x{args.envs} (sync: no vector entry point) {pendulum_vec:>12,.0f} steps/s   "
          f"ours/pendulum {ours_vec / pendulum_vec:.1f}")
    print(f"vector / single (ours) {ours_vec / ours:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
