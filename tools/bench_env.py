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


def track(obs: np.ndarray) -> np.ndarray:
    """A proportional tracker (yaw toward err_x, pitch against err_y): episodes last to the horizon."""
    return np.clip(np.stack([2.0 * obs[..., 0], -2.0 * obs[..., 1]], -1), -1.0, 1.0).astype(np.float32)


def track_one(obs: np.ndarray) -> np.ndarray:
    """``track`` for one env, in Python floats (numpy's per-call cost would dwarf the env's step)."""
    yaw, pitch = 2.0 * float(obs[0]), -2.0 * float(obs[1])
    return np.array((min(max(yaw, -1.0), 1.0), min(max(pitch, -1.0), 1.0)), dtype=np.float32)


def single_sps(env, seconds: float, tracking: bool = False) -> float:
    actions = np.random.default_rng(0).uniform(-1, 1, (4096, *env.action_space.shape)).astype(np.float32)
    obs, _ = env.reset(seed=0)
    steps, start = 0, time.process_time()
    while time.process_time() - start < seconds:
        for a in actions:
            obs, _, terminated, truncated, _ = env.step(track_one(obs) if tracking else a)
            if terminated or truncated:
                obs, _ = env.reset()
        steps += len(actions)
    return steps / (time.process_time() - start)


def vector_sps(envs, seconds: float, tracking: bool = False) -> float:
    n = envs.num_envs
    actions = np.random.default_rng(0).uniform(-1, 1, (8, *envs.action_space.shape)).astype(np.float32)
    obs, _ = envs.reset(seed=0)
    envs.step(actions[0])  # warm-up (first-call allocations)
    steps, start = 0, time.process_time()
    while time.process_time() - start < seconds:
        for a in actions:
            obs, *_ = envs.step(track(obs) if tracking else a)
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
        single = lambda: gymnasium.make("flightrl/GimbalTrack-v0", **kwargs)  # noqa: E731
        vector = lambda: gymnasium.make_vec("flightrl/GimbalTrack-v0", num_envs=args.envs,  # noqa: E731
                                            vectorization_mode="vector_entry_point", **kwargs)
        ours = single_sps(single(), args.seconds)
        ours_tracking = single_sps(single(), args.seconds, tracking=True)
        pendulum = single_sps(gymnasium.make("Pendulum-v1"), args.seconds)
        ours_vec = vector_sps(vector(), args.seconds)
        ours_vec_tracking = vector_sps(vector(), args.seconds, tracking=True)
        pendulum_vec = vector_sps(gymnasium.make_vec("Pendulum-v1", num_envs=args.envs, vectorization_mode="sync"),
                                  args.seconds)

    def row(name: str, sps: float, note: str = "") -> None:
        print(f"{name:<58} {sps:>12,.0f} steps/s  {note}")

    def target(sps: float, goal: float) -> str:
        return f"target {goal:,.0f}: {'ok' if sps >= goal else 'BELOW'}"

    print(f"wind={args.wind} path={args.path}; CPU time of this process; autoresets included")
    row("single GimbalTrack-v0 (gymnasium.make), random actions", ours, target(ours, 30_000))
    row("single GimbalTrack-v0 (gymnasium.make), tracking policy", ours_tracking, "(policy time included)")
    row("single Pendulum-v1 (gymnasium.make), random actions", pendulum, f"ours/pendulum {ours / pendulum:.2f}")
    row(f"vector GimbalTrack-v0 x{args.envs} (vector_entry_point), random", ours_vec, target(ours_vec, 2_000_000))
    row(f"vector GimbalTrack-v0 x{args.envs} (vector_entry_point), tracking", ours_vec_tracking,
        "(policy time included)")
    row(f"vector Pendulum-v1 x{args.envs} (sync: no vector entry point), random", pendulum_vec,
        f"ours/pendulum {ours_vec / pendulum_vec:.1f}")
    print(f"vector / single (ours, random): {ours_vec / ours:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
