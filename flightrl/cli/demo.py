"""`flightrl demo`: the main job, end to end, on the embedded sample flight.

    sample flight (ROS2 MCAP bag) → ingest → validate → train DDPG, tune PID and PID+FF, teach a DAgger student
    on top of the tracker → eval them all (and the tracker) on the same seeds → export the actor to ONNX → rerun
    recordings

The sample flight (``flightrl.sample_flight``) is rendered once into the cache and reused. The core
(sample, ingest, validate) must work; every later step runs through its own ``flightrl`` sub-command,
exactly as a user would type it, and is skipped, with the reason printed, while that sub-command is
not built yet. Everything lands under ``--out``; ``demo_summary.json`` there lists what was written.
"""

from __future__ import annotations

import argparse
import importlib
import json
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from flightrl.errors import ConfigError

HELP = "run the whole pipeline on the embedded sample flight (ingest, validate, train, eval, view)"
DESCRIPTION = (
    "The main job, end to end, on the embedded sample flight: render the sample flight (a ROS2 bag "
    "with MCAP storage, kept in a cache), ingest it into a LeRobot dataset, validate it, record it for "
    "rerun, train DDPG, tune a PID and a PID+FF, and teach a student by the full-state oracle (DAgger) on it, evaluate "
    "them all and the model-based tracker on the same seeds, and export the actor to ONNX. Each later step runs its own `flightrl` sub-command and is skipped, with the reason, while "
    "that sub-command is not built. Everything lands under --out; demo_summary.json lists it."
)

MARKER = ".flightrl_demo"
"""A file that marks a folder as the demo's own, so a rerun may replace what it wrote there."""
SUMMARY = "demo_summary.json"


@dataclass(frozen=True)
class DemoBudget:
    """How big each step is: the full demo, or --quick for tests and a first look."""

    seconds: float = 60.0
    """Length of the sample flight (the default of ``flightrl.sample_flight``, kept out of this import for --help)."""
    train_steps: int = 20_000
    eval_every: int = 0
    """Env steps between evaluations during training (0 = at the end only)."""
    train_eval_episodes: int = 3
    eval_episodes: int = 3
    eval_episode_steps: int | None = None
    """Steps per evaluation episode (None = one lap of the path)."""
    eval_wind: str = "continuous"
    eval_path: str = "square"


QUICK = DemoBudget(seconds=4.0, train_steps=300, train_eval_episodes=1, eval_episodes=1, eval_episode_steps=150)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="demo_out", help="folder for the demo's dataset, runs, plots and recordings")
    p.add_argument("--quick", action="store_true", help=f"a {QUICK.seconds:g} s flight and tiny budgets (tests)")
    # SUPPRESS: these defaults depend on --quick, so argparse must not print "(default: None)".
    p.add_argument("--seconds", type=float, default=argparse.SUPPRESS,
                   help=f"length of the sample flight (default {DemoBudget.seconds:g}; {QUICK.seconds:g} with --quick)")
    p.add_argument("--steps", type=int, default=argparse.SUPPRESS,
                   help=f"DDPG training steps (default {DemoBudget.train_steps}; {QUICK.train_steps} with --quick)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sample flight, training and evaluation")
    p.add_argument("--cache", default=argparse.SUPPRESS, help="where the sample flight is rendered and kept "
                                                             "(default ~/.cache/flightrl/sample_flight_v2)")
    p.add_argument("--data-only", action="store_true",
                   help="only the sample flight, dataset and its rerun recording: no training, evaluation or export")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


@dataclass
class StepResult:
    name: str
    status: str
    """done | skipped | failed."""
    detail: str = ""
    outputs: list[str] = field(default_factory=list)
    seconds: float = 0.0


def budget_from(args) -> DemoBudget:
    base = QUICK if args.quick else DemoBudget()
    seconds = getattr(args, "seconds", base.seconds)
    steps = getattr(args, "steps", base.train_steps)
    if seconds <= 0 or steps <= 0:
        raise ConfigError(f"--seconds {seconds} and --steps {steps} must be positive", where="--seconds/--steps",
                          fix="pass e.g. --seconds 60 --steps 20000, or --quick")
    return replace(base, seconds=seconds, train_steps=steps)


def claim_out_folder(out: Path) -> None:
    """Use ``out`` only if it is new, empty or an earlier demo's folder (emptied): never clobber a user's files."""
    if out.exists() and not out.is_dir():
        raise ConfigError("is a file, not a folder", where=out, fix="choose another --out folder")
    if out.is_dir() and any(out.iterdir()) and not (out / MARKER).exists():
        raise ConfigError("folder holds files the demo did not write", where=out,
                          fix="choose a new or empty --out folder (the demo replaces what it wrote there)")
    if (out / MARKER).exists():  # an earlier demo's results: start clean, so nothing stale is reported
        for child in out.iterdir():
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                child.unlink()
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("written by `flightrl demo`; a rerun replaces this folder's contents\n")


def not_built_reason(command: str) -> str | None:
    """Why ``flightrl COMMAND`` cannot run yet (its module still calls ``not_built``), or None."""
    try:
        module = importlib.import_module(f"flightrl.cli.{command}")
    except ImportError as err:
        return f"flightrl.cli.{command} does not import ({err})"
    if "not_built" in module.run.__code__.co_names:
        return f"`flightrl {command}` is not built yet"
    return None


def run_command(name: str, argv: list[str], outputs: list[Path], *, debug: bool) -> StepResult:
    """One later step: ``flightrl ARGV`` in this process, or skipped while that sub-command is not built."""
    from flightrl.cli import main

    reason = not_built_reason(argv[0])
    if reason:
        return StepResult(name, "skipped", reason)
    print(f"\n$ flightrl {' '.join(argv)}", flush=True)
    started = time.perf_counter()
    try:
        rc = main(argv)
    except Exception as err:  # a bug in a later step must not hide what the earlier ones made
        if debug:
            raise
        return StepResult(name, "failed", f"{type(err).__name__}: {err}", seconds=time.perf_counter() - started)
    seconds = time.perf_counter() - started
    made = [str(p) for p in outputs if p.exists()]
    if rc != 0:
        return StepResult(name, "failed", f"exit status {rc}", made, seconds)
    return StepResult(name, "done", f"flightrl {argv[0]}", made, seconds)


def run(args) -> int:
    from flightrl.dataset.validate import validate_dataset
    from flightrl.ingest.pipeline import IngestOptions, ingest
    from flightrl.sample_flight import SampleTruth, sample_flight_path

    budget = budget_from(args)
    out = Path(args.out)
    claim_out_folder(out)
    debug = getattr(args, "debug", False)
    steps: list[StepResult] = []

    # --- the core: sample flight → dataset → checked -------------------------------------------
    started = time.perf_counter()
    bag = sample_flight_path(getattr(args, "cache", None), seconds=budget.seconds, seed=args.seed)
    truth = SampleTruth.load(bag)
    steps.append(StepResult("sample flight", "done", f"{len(truth.stamp_ns)} frames, ROS2 bag (MCAP)",
                            [str(bag)], time.perf_counter() - started))
    print(f"sample flight: {bag}", flush=True)

    dataset = out / "dataset"
    result = ingest(bag, dataset, IngestOptions(detector="log", overwrite=True, repo_id="local/flightrl_demo",
                                                progress=not args.no_progress))
    stats = result.metadata.detector.stats
    steps.append(StepResult("ingest", "done", f"{result.frames} frames, {result.episodes} episode(s), target "
                            f"visible in {stats.visible_frames}/{stats.frames}", [str(dataset)], result.seconds))
    print(f"dataset: {dataset} ({steps[-1].detail})", flush=True)

    started = time.perf_counter()
    report = validate_dataset(dataset)
    steps.append(StepResult("validate", "done" if report.ok else "failed", report.summary(), [],
                            time.perf_counter() - started))
    if not report.ok:
        print(report.to_text(), file=sys.stderr)
        return finish(out, steps)

    # --- later steps, each through its own sub-command -----------------------------------------
    ds, runs = str(dataset), out / "runs"
    recording = out / "dataset.rrd"
    steps.append(run_command("view dataset", ["view", ds, "--out", str(recording)], [recording], debug=debug))
    if args.data_only:
        return finish(out, steps)
    steps += train_and_evaluate(out, ds, runs, args.seed, budget, debug)
    return finish(out, steps)


def train_and_evaluate(out: Path, ds: str, runs: Path, seed: int, budget: DemoBudget, debug: bool) -> list[StepResult]:
    """Train and tune every controller on the dataset ``ds``, evaluate them together and export the DDPG actor."""
    steps: list[StepResult] = []
    ddpg, pid, pid_ff = runs / "ddpg", runs / "pid", runs / "pid_ff"
    seed = str(seed)
    train = ["--dataset", ds, "--seed", seed, "--eval-every", str(budget.eval_every),
             "--eval-episodes", str(budget.train_eval_episodes), "--no-progress"]
    episode_rrd = out / "ddpg_episode.rrd"  # one square-path episode of the policy beside a baseline
    steps.append(run_command("train DDPG", ["train", "--out", str(ddpg), "--controller", "ddpg",
                                            "--steps", str(budget.train_steps), "--rerun", str(episode_rrd),
                                            *train], [ddpg, episode_rrd], debug=debug))
    steps.append(run_command("tune PID", ["train", "--out", str(pid), "--controller", "pid", *train], [pid],
                             debug=debug))
    # The strongest classical baseline: the same PID plus feed-forward (README, "The strongest classical baseline").
    steps.append(run_command("tune PID+FF", ["train", "--out", str(pid_ff), "--controller", "pid-ff", *train],
                             [pid_ff], debug=debug))

    # A student taught by the full-state oracle, a correction on top of the tracker (README, "Learned from the
    # oracle"): the one learned policy that beats the tracker, on the path it trained on.
    dagger = runs / "dagger"
    steps.append(run_command("train DAgger", ["train", "--out", str(dagger), "--algo", "dagger", "--residual", "kalman",
                                              "--policy-memory", "--policy-drift", "--steps", str(budget.train_steps),
                                              *train], [dagger], debug=debug))

    # All controllers in one evaluation: identical seeds, path and wind sequence (SPEC §10).
    controllers = [arg for run_dir in (ddpg, dagger, pid, pid_ff) if run_dir.exists()
                   for arg in ("--policy", str(run_dir))]
    for kind, run_dir in (("pid", pid), ("pid-ff", pid_ff)):
        if not run_dir.exists():
            controllers += ["--controller", kind]  # eval tunes its own baseline
    # the model-based tracker (README, "How low can the error go"), tuned by eval on the same conditions
    controllers += ["--controller", "kalman"]
    eval_json, plots = out / "eval.json", out / "plots"
    evaluation = ["eval", *controllers, "--dataset", ds, "--wind", budget.eval_wind, "--path", budget.eval_path,
                  "--episodes", str(budget.eval_episodes), "--seed", seed, "--json", str(eval_json), "--plots", str(plots)]
    if budget.eval_episode_steps:
        evaluation += ["--episode-steps", str(budget.eval_episode_steps)]
    steps.append(run_command("eval", evaluation, [eval_json, plots], debug=debug))

    if ddpg.exists():
        onnx = out / "policy.onnx"
        steps.append(run_command("export ONNX", ["export", str(ddpg), "--onnx", str(onnx)], [onnx], debug=debug))
    else:
        steps.append(StepResult("export ONNX", "skipped", "no trained DDPG run"))
    return steps


def finish(out: Path, steps: list[StepResult]) -> int:
    """Print what was done and written where, save it as demo_summary.json; 1 if any step failed."""
    summary = out / SUMMARY
    summary.write_text(json.dumps({"steps": [asdict(s) for s in steps]}, indent=2) + "\n")
    print(f"\nflightrl demo: {out}")
    for s in steps:
        where = ", ".join(s.outputs)
        took = f"{s.seconds:6.1f} s" if s.status != "skipped" else " " * 8
        print(f"  {s.status:<8} {s.name:<14} {took}  {s.detail}{f' → {where}' if where else ''}")
    print(f"  summary: {summary}")
    results = out / "eval.json"
    if results.is_file():  # the headline: the paper's total tracking error, per controller
        for row in json.loads(results.read_text()):
            print(f"  {row['controller']:<14} total error {row['total_error_m']:.1f} m, mean pixel error "
                  f"{row['mean_pixel_error']:.1f} px, control effort {row['control_effort']:.0f}° "
                  f"({row['wind']} wind, {row['path']} path, {row['episodes']} episode(s))")
        print("  (the demo trains DDPG briefly; `flightrl train` with its defaults is the README's result)")
    failed = [s.name for s in steps if s.status == "failed"]
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0
