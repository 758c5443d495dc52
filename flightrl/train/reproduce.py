"""``flightrl reproduce``: the paper's experiment matrix (SPEC §6) as Ray tasks, then its tables and plots.

Reading order:

1. `Budget` and `BUDGETS`: how long each trial trains and how many test episodes it runs;
2. `matrix`: the trials. ``pid`` tunes the PID baseline (`flightrl train --controller pid`'s CMA-ES search;
   tables made before it ran the older random-refine search) and ``pid-ff`` the strongest classical
   baseline when it was added, the same PID with feed-forward (``--controller pid-ff``), and ``kalman`` the
   model-based tracker (``--controller kalman``; the paper had neither row); ``rlc01`` … ``rlc08`` train DDPG under no
   wind / continuous wind × reward modes 1-4 (paper Table 5); ``rlc09`` … ``rlc12`` continue from
   the best of those (transfer learning, paper Table 10) with modes 5-7;
3. `run_trial`: one trial, in a Ray worker: train (or tune), then evaluate the result on every test
   condition (`TESTS`, `GENERALISATION`, and `FIDELITY_TESTS` where the dataset holds its measured
   disturbance) on identical seeds, and write ``done.json`` last;
4. `reproduce`: the driver. Stage 1 runs ``pid``, ``pid-ff``, ``kalman`` and RLc 1-8 in parallel, `choose_transfer_bases`
   picks the models to transfer from, stage 2 runs RLc 9-12, then `write_tables` and `write_plots`
   turn the trials' ``results.json`` into the paper's Tables 6-8 and 11-13 (markdown, CSV, PNG) with
   the paper's numbers beside ours, and ``report.md`` says whether the paper's outcome held.

Every trial lives in ``OUT/trials/<name>/``: ``trial.json`` (its spec), ``run/`` (the `flightrl
train` run folder: config, checkpoint or pid.json), ``results.json`` (``eval --json`` objects, one
per test condition), ``rollouts/`` (episode 0 of each condition, for the response plots) and
``done.json``. A rerun skips trials with ``done.json``; a trial without it starts afresh.

Fair comparison: every controller is tested in the same env config (`test_env_config`: train's
default conditions with the test's wind and path, the reward mode irrelevant to the dynamics) on
the same seeds (``TEST_SEED + i``), so the wind and target sequences are identical step for step.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightrl.configs import with_overrides
from flightrl.errors import ConfigError
from flightrl.fileio import holding_out_lock, write_json_atomic, write_text_atomic
from flightrl.raytasks import RAY_FIX, start_ray
from flightrl.train import paper

TRIALS_DIR = "trials"
DONE_FILE = "done.json"
RESULTS_FILE = "results.json"
SPEC_FILE = "trial.json"
ATTEMPTS_FILE = "attempts.txt"
RUN_DIR = "run"

# The paper's test (square path) under its three interferences, and the generalisation tests: paths
# no controller trained on (training is on the random path) and the target's recorded motion.
INTERFERENCES = ("single", "continuous", "mixed")
TESTS = tuple((wind, "square") for wind in INTERFERENCES)
GENERALISATION = (("continuous", "circle"), ("continuous", "recorded"))
FIDELITY_TESTS = (("recorded", "recorded"), ("fitted", "square"))
"""Also tested where the dataset holds its measured disturbance (`flightrl fidelity --update`): the flight's own
shake with its own target, and shake drawn from its fitted model on the square."""


def generalisation_tests(root) -> tuple[tuple[str, str], ...]:
    """GENERALISATION, and FIDELITY_TESTS when the dataset at ``root`` has a measured disturbance."""
    from flightrl.dataset.disturbance import MODEL_FILE

    return GENERALISATION + (FIDELITY_TESTS if (Path(root) / MODEL_FILE).is_file() else ())
CLASSICAL = {"pid": "PID", "pid-ff": "PID+FF", "kalman": "Kalman tracker"}
MEASURED_AGAINST = ("pid-ff", "kalman")
"""The classical controllers besides the paper's PID that every RL model is also measured against."""
"""The classical trials and their labels: the paper's baseline, and the same PID with feed-forward (the
strongest classical baseline, issue 16: every learned model is also compared against it)."""
TEST_SEED = 50_000
"""First test seed (env i gets TEST_SEED + i): never a training (0…), tuning (2024…) or validation (10⁶) seed."""


@dataclass(frozen=True)
class Budget:
    """How big the reproduction is. ``paper`` is the paper's scale; the others fit a laptop or CI."""

    name: str
    train_steps: int
    """env steps of RLc 1-8"""
    transfer_steps: int
    """env steps of RLc 9-12 (continuing from their base model)"""
    test_episodes: int
    """episodes per test condition (env i gets TEST_SEED + i)"""
    test_episode_steps: int | None = None
    """steps per test episode; None: one lap of the path (the paper's test)"""
    overrides: dict[str, Any] = field(default_factory=dict)
    """changes to every trial's `flightrl train` config, as dotted `TrainConfig` fields (``"agent.hidden"``)"""


BUDGETS = {
    # CI: every part runs (tiny networks, a few hundred steps, 2 short test episodes); minutes on 2 cores.
    "smoke": Budget("smoke", train_steps=120, transfer_steps=60, test_episodes=2, test_episode_steps=40,
                    overrides={"env.episode_steps": 40, "num_envs": 2, "agent.hidden": (16, 16), "batch_size": 32,
                               "learning_starts": 40, "eval_episodes": 1, "tuning.episodes": 2,
                               "tuning.episode_steps": 40, "tuning.budget": 16, "tuning.population": 8,
                               "tuning.random_samples": 3, "tuning.refine_rounds": 0}),
    # Under an hour on 2 cores (20 min measured on 2 shared cores): policies that track, far from converged.
    "small": Budget("small", train_steps=60_000, transfer_steps=30_000, test_episodes=4,
                    overrides={"agent.hidden": (64, 64), "batch_size": 128, "eval_episodes": 4, "tuning.episodes": 8}),
    # The paper's scale: 7.5 M iterations for the transfer models (§4.6, Figure 31). It gives no number
    # for RLc 1-8; its Figures 22-23 run well past 0.5 M steps, so 2.5 M each is our reading.
    "paper": Budget("paper", train_steps=2_500_000, transfer_steps=7_500_000, test_episodes=20,
                    overrides={"eval_episodes": 4}),
}

PAPER_TRAINING = {"env.path": "random", "agent.bc_weight": 0.0, "eval_every": 0, "torch_threads": 1}
"""How every trial's training differs from ``flightrl train``'s: the paper trains on a randomly placed target
(§4.5.1) and tests on the square, whatever `flightrl train`'s own default training path is; its DDPG does not
imitate the recording (with the Q-filtered imitation, 7 of RLc 1-8 scored 3-6 m worse on the square here:
random-path training, 60k steps, sample flight v2; README); one validation at the end, one core per trial."""


# ---- the matrix ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrialSpec:
    """One Ray task: train (or tune) one controller, then test it."""

    name: str
    """folder name under OUT/trials: 'pid', 'pid-ff', 'kalman' or 'rlc01' … 'rlc12'"""
    controller: str
    """'pid', 'pid-ff', 'kalman' or 'ddpg'"""
    wind: str = "continuous"
    """training wind"""
    reward_mode: str = "4"
    rlc: int | None = None
    """the paper's model number"""
    init: str | None = None
    """the trial whose model this one continues from (transfer learning)"""
    steps: int = 0
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def rlc_name(number: int) -> str:
    return f"rlc{number:02d}"


def base_matrix(budget: Budget, seed: int = 0) -> list[TrialSpec]:
    """Stage 1: the tuned PID, PID+FF and Kalman tracker, and RLc 1-8 (paper Table 5)."""
    trials = [TrialSpec(name, name, seed=seed) for name in CLASSICAL]
    for number in range(1, 9):
        wind, mode = paper.MODELS[number]
        trials.append(TrialSpec(rlc_name(number), "ddpg", wind, mode, number, steps=budget.train_steps, seed=seed))
    return trials


def transfer_matrix(budget: Budget, bases: dict[int, int], seed: int = 0) -> list[TrialSpec]:
    """Stage 2: RLc 9-12 (paper Table 10), each continuing from ``bases[number]``."""
    trials = []
    for number in sorted(bases):
        wind, mode = paper.MODELS[number]
        trials.append(TrialSpec(rlc_name(number), "ddpg", wind, mode, number, init=rlc_name(bases[number]),
                                steps=budget.transfer_steps, seed=seed))
    return trials


def choose_transfer_bases(totals: dict[int, dict[str, float]]) -> dict[int, int]:
    """Which RLc each transfer model starts from, by the paper's rule (§4.6).

    The paper compared the errors of Tables 6-8 within each training environment and kept the two
    best of each: RLc 2 and 4 (no wind), RLc 6 and 7 (continuous wind); the mode-5 models (RLc 9, 11)
    start from the best, RLc 10 (mode 7) and RLc 12 (mode 6) from the second best. "Best" here: the
    lowest sum of total error over the three interferences (single + continuous + mixed). Applied to
    the paper's own numbers this rule picks exactly the paper's 2, 4, 6, 7 (RLc 7 has no Table 8 row,
    so its sum there is over Tables 6-7, and it is still second). ``totals``: RLc → {interference:
    total error}; a model missing (failed) is never chosen.
    """
    bases = {}
    for group, (best_for, second_for) in {(1, 2, 3, 4): (9, 10), (5, 6, 7, 8): (11, 12)}.items():
        ranked = sorted((sum(totals[n].values()), n) for n in group if n in totals and totals[n])
        if ranked:
            bases[best_for] = ranked[0][1]
            bases[second_for] = ranked[min(1, len(ranked) - 1)][1]
    return bases


def paper_bases() -> dict[int, int]:
    """`choose_transfer_bases` on the paper's numbers (for the report and the tests)."""
    totals = {}
    for n in range(1, 9):
        rows = {i: paper.paper_row(i, str(n)) for i in INTERFERENCES}
        totals[n] = {i: r[2] for i, r in rows.items() if r is not None}
    # RLc 7 and 8 lack Table 8 rows: compare every model on the interferences they all have in its group.
    for group in ((1, 2, 3, 4), (5, 6, 7, 8)):
        common = set.intersection(*(set(totals[n]) for n in group))
        for n in group:
            totals[n] = {i: totals[n][i] for i in common}
    return choose_transfer_bases(totals)


# ---- one trial ---------------------------------------------------------------------------------------


def train_config(spec: TrialSpec, budget: Budget, dataset: str, run_dir: Path, init_dir: Path | None):
    """The `flightrl train` config of a trial: its defaults, the paper's training, the budget's overrides."""
    from flightrl.train.config import TrainConfig

    steps = max(spec.steps, 1)
    trial = {"dataset": dataset, "out": str(run_dir), "controller": spec.controller, "steps": steps,
             "seed": spec.seed, "checkpoint_every": steps, "init": str(init_dir) if init_dir else None,
             "env.wind": spec.wind, "env.reward_mode": spec.reward_mode}
    return with_overrides(TrainConfig(), {**PAPER_TRAINING, **budget.overrides, **trial})


def test_env_config(flight, budget: Budget, wind: str, path: str):
    """The env every controller is tested in for (wind, path): identical for all, so the comparison is fair."""
    from flightrl.train.config import training_env
    from flightrl.train.evaluate import eval_env_config

    overrides: dict[str, Any] = {"wind": wind, "path": path}
    if budget.test_episode_steps is not None:
        overrides["episode_steps"] = budget.test_episode_steps
    return eval_env_config(flight, training_env(), **overrides)


def controller_label(spec: TrialSpec) -> str:
    return CLASSICAL.get(spec.controller, f"RLc {spec.rlc}")


def run_trial(spec: dict[str, Any], out: str, dataset: str, budget_name: str) -> dict[str, Any]:
    """Run one trial (a Ray task; also callable directly): train or tune, test, write ``done.json`` last.

    A trial folder without ``done.json`` is the leftover of a killed attempt: it is cleared and the
    trial starts afresh (every attempt is counted in ``attempts.txt``).
    """
    import torch

    from flightrl.dataset.load import open_flight
    from flightrl.train.controllers import load_run_controller
    from flightrl.train.evaluate import evaluate
    from flightrl.train.train import train

    torch.set_num_threads(1)  # one core per trial: Ray runs as many trials as there are cores
    trial = TrialSpec(**spec)
    budget = BUDGETS[budget_name]
    trial_dir = Path(out) / TRIALS_DIR / trial.name
    done = trial_dir / DONE_FILE
    if done.is_file():
        return json.loads(done.read_text())
    attempts = count_attempt(trial_dir)
    shutil.rmtree(trial_dir / RUN_DIR, ignore_errors=True)  # `train` refuses a non-empty run folder
    shutil.rmtree(trial_dir / "rollouts", ignore_errors=True)
    (trial_dir / RESULTS_FILE).unlink(missing_ok=True)
    _write_json(trial_dir / SPEC_FILE, trial.to_dict() | {"budget": budget_name, "dataset": dataset})

    started = time.perf_counter()
    run_dir = trial_dir / RUN_DIR
    init_dir = Path(out) / TRIALS_DIR / trial.init / RUN_DIR if trial.init else None
    result = train(train_config(trial, budget, dataset, run_dir, init_dir), progress=False)
    train_s = time.perf_counter() - started

    flight = open_flight(dataset)
    rows = []
    for wind, path in TESTS + generalisation_tests(dataset):
        env_config = test_env_config(flight, budget, wind, path)
        controller = load_run_controller(run_dir, budget.test_episodes, env_config)
        found, rollouts = evaluate(flight, env_config, {controller_label(trial): controller},
                                   episodes=budget.test_episodes, seed=TEST_SEED)
        rows += found
        save_rollout(rollouts[controller_label(trial)], trial_dir / "rollouts" / f"{wind}_{path}.npz")
    _write_json(trial_dir / RESULTS_FILE, rows)
    summary = {"name": trial.name, "attempts": attempts, "train_s": train_s, "wall_s": time.perf_counter() - started,
               "env_steps": result.env_steps, "pid": os.getpid()}
    _write_json(done, summary)  # last: the trial counts as finished only now
    return summary


def count_attempt(trial_dir: Path) -> int:
    trial_dir.mkdir(parents=True, exist_ok=True)
    path = trial_dir / ATTEMPTS_FILE
    attempts = int(path.read_text() or 0) + 1 if path.is_file() else 1
    path.write_text(str(attempts))
    return attempts


def save_rollout(r, path: Path) -> None:
    """Episode 0 of a test (every array of the Rollout), enough to redraw its response plot."""
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f.name: getattr(r, f.name)[:1] for f in dataclasses.fields(r) if f.name != "dt"}
    np.savez_compressed(path, dt=np.float64(r.dt), **arrays)


def load_rollout(path: Path):
    from flightrl.train.evaluate import Rollout

    with np.load(path) as data:
        return Rollout(**{k: data[k] for k in data.files if k != "dt"}, dt=float(data["dt"]))


# ---- the driver -----------------------------------------------------------------------------------------


@dataclass
class ReproduceConfig:
    dataset: str
    out: str
    budget: str = "smoke"
    address: str | None = None
    """a Ray cluster to join (``ray.init(address=...)``); None: a local Ray on this machine's cores"""
    num_cpus: int | None = None
    """local Ray's cores (trials in parallel); None: all of them"""
    max_retries: int = 2
    """retries of a trial whose worker died or raised, before it is reported as failed"""
    seed: int = 0


@dataclass
class ReproduceResult:
    out: Path
    finished: list[str]
    failed: dict[str, str]
    """trial name → why (after all retries)"""
    skipped: list[str]
    """trials already done before this run"""
    bases: dict[int, int]
    outcome: dict[str, dict[str, Any]]
    files: list[Path]


def claim_out_folder(out: Path, settings: dict[str, Any]) -> None:
    """Create OUT, or check that a rerun continues the same reproduction (finished trials are reused)."""
    marker = out / "reproduce.json"
    if marker.is_file():
        saved = json.loads(marker.read_text())
        changed = [f"{k}: {saved.get(k)!r} before, {v!r} now" for k, v in settings.items() if saved.get(k) != v]
        if changed:
            raise ConfigError(f"this folder holds another reproduction ({'; '.join(changed)})", where=out,
                              fix="rerun with the same --dataset, --budget and --seed, or choose another --out")
    elif out.is_dir() and any(out.iterdir()) and not (out / TRIALS_DIR).is_dir():
        raise ConfigError("the folder exists and is not a `flightrl reproduce` output", where=out,
                          fix="choose a new or empty --out")
    _write_json(marker, settings)


def run_trials(specs: list[TrialSpec], cfg: ReproduceConfig, trial_fn: Callable, log: Callable) -> tuple[list, dict]:
    """Run ``specs`` as Ray tasks (retried on worker death or exception); (finished names, failures)."""
    import ray

    remote = ray.remote(num_cpus=1, max_retries=cfg.max_retries, retry_exceptions=True)(trial_fn)
    dataset, out = str(Path(cfg.dataset).resolve()), str(Path(cfg.out).resolve())
    pending = {remote.remote(s.to_dict(), out, dataset, cfg.budget): s.name for s in specs}
    finished, failed = [], {}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        name = pending.pop(ready[0])
        try:
            summary = ray.get(ready[0])
        except Exception as err:  # every retry used up: report it, never drop it
            failed[name] = f"{type(err).__name__}: {str(err).strip().splitlines()[-1] if str(err).strip() else ''}"
            log(f"  {name}: FAILED after {cfg.max_retries + 1} attempts ({failed[name]})")
            continue
        finished.append(name)
        log(f"  {name}: done in {summary['wall_s']:.0f} s (attempt {summary['attempts']})")
    return finished, failed


@holding_out_lock  # one driver per OUT: a second `flightrl reproduce` of it fails at once
def reproduce(cfg: ReproduceConfig, *, trial_fn: Callable = run_trial, log: Callable = print) -> ReproduceResult:
    """The whole matrix (see the module docstring); ``trial_fn`` is `run_trial` or a wrapper of it (tests)."""
    from flightrl.dataset.load import open_flight

    if cfg.budget not in BUDGETS:
        raise ConfigError(f"unknown budget {cfg.budget!r}", where="--budget", fix=f"choose one of: {', '.join(BUDGETS)}")
    open_flight(cfg.dataset)  # a bad dataset fails here, with its own error, before Ray starts
    budget, out = BUDGETS[cfg.budget], Path(cfg.out)
    claim_out_folder(out, {"budget": cfg.budget, "dataset": str(Path(cfg.dataset).resolve()), "seed": cfg.seed})
    already = {p.parent.name for p in (out / TRIALS_DIR).glob(f"*/{DONE_FILE}")}
    started_ray = start_ray(cfg.address, cfg.num_cpus, fix=f"{RAY_FIX}; finished trials are kept")
    try:
        base = base_matrix(budget, cfg.seed)
        log(f"stage 1: PID, PID+FF and RLc 1-8 ({budget.train_steps} env steps each, budget {budget.name})")
        finished, failed = run_trials(base, cfg, trial_fn, log)
        results = read_results(out)
        bases = choose_transfer_bases(rlc_totals(results))
        transfer = transfer_matrix(budget, bases, cfg.seed)
        for number in range(9, 13):
            if number not in bases:
                failed[rlc_name(number)] = "not run: no finished base model to transfer from"
        log(f"stage 2: transfer learning RLc 9-12 ({budget.transfer_steps} env steps each) from "
            + ", ".join(f"RLc {n} ← RLc {b}" for n, b in sorted(bases.items())))
        more, more_failed = run_trials(transfer, cfg, trial_fn, log)
        finished, failed = finished + more, failed | more_failed
    finally:
        if started_ray:
            import ray

            ray.shutdown()
    results = read_results(out)
    files = write_tables(results, out / "tables", budget) + write_plots(out, results)
    outcome = compare_outcome(results)
    files.append(write_report(out, cfg, budget, results, bases, outcome, failed))
    _write_json(out / "summary.json", {"budget": budget.name, "bases": bases, "outcome": outcome, "failed": failed,
                                       "finished": sorted(finished), "skipped": sorted(already)})
    return ReproduceResult(out, sorted(finished), failed, sorted(already), bases, outcome, files)


# ---- tables, plots, report ----------------------------------------------------------------------------------


def read_results(out: Path) -> dict[str, list[dict[str, Any]]]:
    """Finished trials' results: trial name → ``eval --json`` rows (only trials with done.json)."""
    results = {}
    for done in sorted((out / TRIALS_DIR).glob(f"*/{DONE_FILE}")):
        results[done.parent.name] = json.loads((done.parent / RESULTS_FILE).read_text())
    return results


def find_row(rows: list[dict[str, Any]], wind: str, path: str) -> dict[str, Any] | None:
    return next((r for r in rows if r["wind"] == wind and r["path"] == path), None)


def rlc_totals(results: dict[str, list[dict[str, Any]]]) -> dict[int, dict[str, float]]:
    """RLc number → {interference: total error on the square path} for the finished RLc trials."""
    totals = {}
    for number in range(1, 13):
        rows = results.get(rlc_name(number))
        if rows:
            totals[number] = {w: find_row(rows, w, "square")["total_error_m"] for w in INTERFERENCES}
    return totals


TABLE_COLUMNS = ("controller", "trained_wind", "reward_mode", "x_total_error_m", "y_total_error_m", "total_error_m",
                 "total_error_m_ci95", "mean_pixel_error", "engaged_fraction", "out_of_frame_events", "control_effort",
                 "paper_x_total_error", "paper_y_total_error", "paper_total_error")


def table_rows(results, wind: str, path: str, numbers) -> list[dict[str, Any]]:
    """PID, PID+FF, the tracker, then each RLc in ``numbers`` that finished: our metrics and the paper's (their
    units)."""
    rows = []
    for key, name in [(c, c) for c in CLASSICAL] + [(str(n), rlc_name(n)) for n in numbers]:
        found = find_row(results.get(name, []), wind, path)
        if found is None:
            continue
        theirs = paper.paper_row(wind, key) if path == "square" and wind in INTERFERENCES else None
        trained_wind, mode = ("continuous", "-") if key in CLASSICAL else paper.MODELS[int(key)]
        rows.append({"controller": found["controller"], "trained_wind": trained_wind, "reward_mode": mode,
                     **{k: found[k] for k in TABLE_COLUMNS[3:11]},
                     "paper_x_total_error": theirs[0] if theirs else None,
                     "paper_y_total_error": theirs[1] if theirs else None,
                     "paper_total_error": theirs[2] if theirs else None})
    return rows


def markdown_table(title: str, rows: list[dict[str, Any]], note: str) -> str:
    head = ["controller", "trained in", "mode", "X total (m)", "Y total (m)", "total (m)", "mean px err", "engaged",
            "effort (deg)", "paper X", "paper Y", "paper total"]

    def num(v, fmt="{:.1f}"):
        return "–" if v is None else fmt.format(v)

    lines = [f"### {title}", "", note, "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    best = min((r["total_error_m"] for r in rows), default=None)
    for r in rows:
        total = f"{r['total_error_m']:.1f} ± {r['total_error_m_ci95']:.1f}"
        if r["total_error_m"] == best:
            total = f"**{total}**"
        lines.append("| " + " | ".join([
            r["controller"], r["trained_wind"], r["reward_mode"], num(r["x_total_error_m"]), num(r["y_total_error_m"]),
            total, num(r["mean_pixel_error"]), num(r["engaged_fraction"], "{:.3f}"), num(r["control_effort"], "{:.0f}"),
            num(r["paper_x_total_error"]), num(r["paper_y_total_error"]), num(r["paper_total_error"])]) + " |")
    return "\n".join(lines) + "\n"


def write_csv(path: Path, rows: list[dict[str, Any]]) -> Path:
    import csv

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=TABLE_COLUMNS)
        writer.writeheader()
        writer.writerows([{k: ("" if r[k] is None else r[k]) for k in TABLE_COLUMNS} for r in rows])
    return path


def table_specs() -> list[tuple[str, str, str, tuple[int, ...]]]:
    """(file stem, title, wind, RLc numbers) of every table: the paper's 6-8 and 11-13, then generalisation."""
    specs = []
    for stage, numbers in (("base", tuple(range(1, 9))), ("transfer", tuple(range(9, 13)))):
        for wind in INTERFERENCES:
            n = paper.TABLE_NUMBER[(wind, stage)]
            what = "transfer learning, " if stage == "transfer" else ""
            specs.append((f"table{n}_{stage}_{wind}", f"Table {n}: total error, {what}{wind} interference, square path",
                          wind, numbers))
    return specs


def write_tables(results, folder: Path, budget: Budget) -> list[Path]:
    """Tables 6-8, 11-13 and the generalisation table, each as markdown and CSV; all markdown in tables.md."""
    note = (f"Ours: mean over {budget.test_episodes} test episodes (seeds {TEST_SEED}…) of the per-episode total "
            f"error, ± 95% CI; budget `{budget.name}`. Paper columns: {paper.SOURCE}: their units, "
            "their simulator, for the ranking only.")
    files, sections = [], []
    for stem, title, wind, numbers in table_specs():
        rows = table_rows(results, wind, "square", numbers)
        sections.append(markdown_table(title, rows, note))
        files.append(write_csv(folder / f"{stem}.csv", rows))
        files.append(_write_text(folder / f"{stem}.md", sections[-1]))
    tested = {(r["wind"], r["path"]) for rows in results.values() for r in rows}
    for wind, path in GENERALISATION + tuple(c for c in FIDELITY_TESTS if c in tested):
        rows = table_rows(results, wind, path, range(1, 13))
        title = f"Generalisation: {wind} wind, {path} path (no controller trained on it; no paper numbers)"
        sections.append(markdown_table(title, rows, note))
        files.append(write_csv(folder / f"generalisation_{wind}_{path}.csv", rows))
        files.append(_write_text(folder / f"generalisation_{wind}_{path}.md", sections[-1]))
    files.append(_write_text(folder / "tables.md", "\n".join(sections)))
    return files


def write_plots(out: Path, results) -> list[Path]:
    """X/Y response (episode 0, same seed for every controller) per table: the classical ones and that table's RLc."""
    from flightrl.train.plots import plot_response

    files = []
    for stem, title, wind, numbers in table_specs():
        rollouts = {}
        for name in [*CLASSICAL] + [rlc_name(n) for n in numbers]:
            path = out / TRIALS_DIR / name / "rollouts" / f"{wind}_square.npz"
            if name in results and path.is_file():
                rollouts[CLASSICAL.get(name) or f"RLc {int(name[3:])}"] = load_rollout(path)
        if rollouts:
            files.append(plot_response(rollouts, out / "plots" / f"{stem}_response.png",
                                       title=f"{title.split(':')[0]}: X and Y response, {wind} interference"))
    # The headline figure per interference (README): the classical controllers against the best of all twelve RLc.
    for wind, o in compare_outcome(results).items():
        if o["winner"] is None:
            continue
        trials = {label: name for name, label in CLASSICAL.items() if name in results}
        trials[f"RLc {o['best_rl']} (best RL)"] = rlc_name(o["best_rl"])
        rollouts = {label: load_rollout(out / TRIALS_DIR / name / "rollouts" / f"{wind}_square.npz")
                    for label, name in trials.items()}
        files.append(plot_response(rollouts, out / "plots" / f"pid_vs_best_rl_{wind}_response.png",
                                   title=f"The classical controllers against the best RL model, {wind} interference, "
                                         "square path"))
    return files


def compare_outcome(results) -> dict[str, dict[str, Any]]:
    """Per interference: PID's total, the best RL model's, who won, and whether that is the paper's winner;
    and where PID+FF and the Kalman tracker ran, their totals and the best RL model's ratio to each."""
    outcome = {}
    pid_rows = results.get("pid", [])
    totals = rlc_totals(results)
    for wind in INTERFERENCES:
        pid_row = find_row(pid_rows, wind, "square")
        rl = {n: t[wind] for n, t in totals.items()}
        if pid_row is None or not rl:
            outcome[wind] = {"winner": None, "paper_winner": paper.OUTCOME[wind], "agrees": None}
            continue
        best = min(rl, key=rl.get)
        winner = "pid" if pid_row["total_error_m"] <= rl[best] else "rl"
        outcome[wind] = {"pid_total_error_m": pid_row["total_error_m"], "best_rl": best,
                         "best_rl_total_error_m": rl[best], "winner": winner, "paper_winner": paper.OUTCOME[wind],
                         "agrees": winner == paper.OUTCOME[wind]}
        for name in MEASURED_AGAINST:
            row, key = find_row(results.get(name, []), wind, "square"), name.replace("-", "_")
            if row is not None:
                outcome[wind] |= {f"{key}_total_error_m": row["total_error_m"],
                                  f"best_rl_over_{key}": rl[best] / row["total_error_m"]}
    return outcome


def write_report(out: Path, cfg: ReproduceConfig, budget: Budget, results, bases, outcome, failed) -> Path:
    lines = ["# flightrl reproduce", "",
             f"Dataset `{cfg.dataset}`, budget `{budget.name}` (RLc 1-8: {budget.train_steps} env steps, RLc 9-12: "
             f"{budget.transfer_steps} more; {budget.test_episodes} test episodes per condition).", "",
             "## Outcome against the paper", "",
             "| interference | PID total (m) | best RL | best RL total (m) | winner | paper's winner | agrees "
             "| PID+FF total (m) | best RL ÷ PID+FF | Kalman tracker total (m) | best RL ÷ tracker |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for wind, o in outcome.items():
        if o["winner"] is None:
            lines.append(f"| {wind} | – | – | – | – | {o['paper_winner']} | – | – | – | – | – |")
            continue
        against = " | ".join(f"{o[f'{k}_total_error_m']:.1f} | {o[f'best_rl_over_{k}']:.2f}" if f"{k}_total_error_m" in o
                             else "– | –" for k in (name.replace("-", "_") for name in MEASURED_AGAINST))
        lines.append(f"| {wind} | {o['pid_total_error_m']:.1f} | RLc {o['best_rl']} | {o['best_rl_total_error_m']:.1f} "
                     f"| {o['winner'].upper()} | {o['paper_winner'].upper()} | {'yes' if o['agrees'] else 'no'} | {against} |")
    lines += ["", "## Transfer learning bases", "",
              "Rule (the paper's, §4.6): within each training wind, rank RLc by the sum of their total errors over "
              "Tables 6-8; RLc 9/11 (mode 5) start from the best, RLc 10 (mode 7) / RLc 12 (mode 6) from the second "
              f"best. On the paper's numbers this picks {_bases_text(paper_bases())}, as the paper did.", "",
              f"Ours: {_bases_text(bases) or 'none (base models failed)'}.", "",
              "## Trials", ""]
    for name in sorted({*results, *failed}):
        done = out / TRIALS_DIR / name / DONE_FILE
        if name in failed:
            lines.append(f"- `{name}`: **FAILED**: {failed[name]}")
        elif done.is_file():
            d = json.loads(done.read_text())
            lines.append(f"- `{name}`: done, {d['env_steps']} env steps, {d['wall_s']:.0f} s, attempt {d['attempts']}")
    lines += ["", f"Failures: {len(failed)}." if failed else "Failures: none.", "",
              "Tables: `tables/tables.md` (markdown and CSV per table); plots: `plots/`.", ""]
    return _write_text(out / "report.md", "\n".join(lines))


def _bases_text(bases: dict[int, int]) -> str:
    return ", ".join(f"RLc {n} ← RLc {b}" for n, b in sorted(bases.items()))


def _write_json(path: Path, data: Any) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_json_atomic(path, data)


def _write_text(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_text_atomic(path, text)
