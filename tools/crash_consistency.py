"""Crash consistency (issue 17): ``kill -9`` at random points of ingest, train and reproduce, then look.

    .venv/bin/python tools/crash_consistency.py                       # 20 trials of each, seed 0
    .venv/bin/python tools/crash_consistency.py --kinds ingest --trials 5

Each trial starts the real command (``python -m flightrl ...``, its own session), kills it with SIGKILL
at a time drawn uniformly from 0 to 1.1 × an uninterrupted run's duration (measured first), and checks:

- **ingest** (half the trials replace an old dataset with ``--overwrite``): afterwards ``--out`` is
  absent (a fresh one), the old dataset untouched, or the new one complete and sound (``validate``);
  then the same ingest again (``--overwrite``) must succeed, write a sound dataset of the new
  recording, and leave nothing hidden beside ``--out`` (what the killed one left is removed);
- **append** (``ingest NEW --append`` onto a one-flight dataset): afterwards ``--out`` is the old dataset or
  the complete two-flight one, both sound, never absent or broken; the same ``--append`` again must exit 0
  with both flights (skipping the new one where it landed) and leave nothing hidden beside ``--out``;
- **train**: afterwards the run folder is absent or holds its config.json; ``--resume`` (or a fresh run
  when absent) must finish, its last checkpoint bit-identical to an uninterrupted run's, best/ present,
  metrics.csv without a step twice, and no half-written checkpoint, temporary file or hidden folder left;
- **reproduce** (smoke budget, on a Ray cluster this script holds, ``--address``): kills come in chains of five (each restart continuing what the killed
  one left) closed by one run to completion; after every kill each trial with ``done.json`` must hold
  readable results; the completed reproduction must have every trial done, its tables, report and
  summary, and no litter. A killed driver's trials are waited for (Ray ends a dead job's workers) before
  the next run; processes left in a killed command's session are listed, then ended by pid.

The figures are printed and written to ``--report`` (JSON): trials, where the kill landed, the state
found, and every problem.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
PYTHON = sys.executable

DURATIONS: dict[str, float] = {}
"""Seconds an uninterrupted run of each kind took here (the kill times are drawn up to 1.1 × it)."""
TRAIN_FLAGS = ["--steps", "240", "--num-envs", "2", "--eval-every", "80", "--eval-episodes", "1",
               "--checkpoint-every", "60", "--batch-size", "16", "--learning-starts", "40", "--hidden", "16", "16",
               "--episode-steps", "40", "--no-progress"]


# ---- running and killing -----------------------------------------------------------------------------


RAY_START_FAILED = "Ray did not start"
"""Ray waits 30 s for its raylet; on an overloaded machine that is too short. Such a run is retried
(and counted in ``RETRIES``): it says nothing about flightrl's crash consistency."""
RETRIES = {"ray_start": 0}


def run(args: list[str], timeout: float = 1800) -> tuple[int, str, float]:
    for _ in range(5):
        started = time.perf_counter()
        done = subprocess.run([PYTHON, "-m", "flightrl", *args], cwd=ROOT, capture_output=True, text=True,
                              timeout=timeout)
        if RAY_START_FAILED not in done.stderr:
            break
        RETRIES["ray_start"] += 1
    return done.returncode, done.stderr, time.perf_counter() - started


def _processes(field: int, value: int) -> list[int]:
    """Pids whose /proc/PID/stat field (after the command name: 1 ppid, 2 process group) is ``value``."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[field]) == value:
                found.append(int(entry))
    return found


def _group_members(pgid: int) -> list[int]:
    return _processes(2, pgid)


def _children(ppid: int) -> list[int]:
    return _processes(1, ppid)


def killed_run(args: list[str], at_s: float) -> dict:
    """Start ``flightrl ARGS`` in a session of its own, SIGKILL it ``at_s`` seconds in (unless it ended
    first), then wait for its children to go; those that stay (Ray's agents) are listed and killed by pid."""
    proc = subprocess.Popen([PYTHON, "-m", "flightrl", *args], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        rc = proc.wait(at_s)
        return {"killed": False, "rc": rc, "stderr": proc.stderr.read()[-2000:], "lingering": []}
    except subprocess.TimeoutExpired:
        pass
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 20
    while _group_members(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.5)
    lingering = _group_members(proc.pid)
    names = []
    for pid in lingering:
        try:
            names.append(Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " ")[:80])
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    return {"killed": True, "rc": None, "stderr": proc.stderr.read()[-2000:], "lingering": names}


def hidden_beside(out: Path) -> list[str]:
    from flightrl.fileio import hidden_prefix

    prefix = hidden_prefix(out)
    return sorted(n for n in os.listdir(out.parent) if n.startswith(prefix)) if out.parent.is_dir() else []


def traceback_in(stderr: str) -> bool:
    return "Traceback (most recent call last)" in stderr


# ---- ingest ---------------------------------------------------------------------------------------------


def dataset_source(out: Path) -> str | None:
    try:
        return json.loads((out / "meta" / "flightrl.json").read_text())["flights"][0]["source"]["sha256"]
    except (OSError, ValueError, KeyError):
        return None


def two_recordings(work: Path) -> tuple[Path, Path]:
    """(the new recording, a ROS1 bag of 60 frames; the old one, an MCAP file of 20 frames), written to ``work``."""
    from tests import bagfactory

    new = bagfactory.write_ros1_bag(work / "new.bag", bagfactory.make_flight(60, width=64, height=48, seed=1, commands=False)).path
    old_src = bagfactory.write_mcap(work / "old.mcap", bagfactory.make_flight(20, width=64, height=48, seed=2, commands=False)).path
    return new, old_src


def ingest_trials(work: Path, trials: int, rng: random.Random) -> list[dict]:
    from flightrl.dataset.validate import validate_dataset

    new, old_src = two_recordings(work)
    old = work / "old_dataset"
    assert run(["ingest", str(old_src), "--out", str(old), "--no-progress"])[0] == 0
    reference = work / "reference"
    rc, err, duration = run(["ingest", str(new), "--out", str(reference), "--no-progress"])
    assert rc == 0, err
    rc, err, duration = run(["ingest", str(new), "--out", str(work / "timing"), "--no-progress"])  # warm
    DURATIONS["ingest"] = duration
    new_sha, old_sha = dataset_source(reference), dataset_source(old)
    results = []
    for trial in range(trials):
        out = work / f"ingest{trial}" / "ds"
        out.parent.mkdir()
        overwrite = trial % 2 == 1
        if overwrite:
            shutil.copytree(old, out)
        at = rng.uniform(0, 1.1 * duration)
        killed = killed_run(["ingest", str(new), "--out", str(out), "--no-progress",
                             *(["--overwrite"] if overwrite else [])], at)
        source = dataset_source(out) if out.exists() else None
        state = "absent" if not out.exists() else "old" if source == old_sha else \
            "complete" if source == new_sha and validate_dataset(out).ok else "broken"
        problems = []
        if state == "broken" or (state == "absent" and overwrite) or (state == "old" and not overwrite):
            problems.append(f"after the kill --out is {state}")
        if traceback_in(killed["stderr"]):
            problems.append("traceback before the kill")
        litter = hidden_beside(out)
        rc, err, took = run(["ingest", str(new), "--out", str(out), "--no-progress", "--overwrite"])
        duration = took  # the machine's load changes: the next kill is drawn over the latest full run
        problems += next_ingest_problems("ingest", rc, err, out, lambda ds: dataset_source(ds) == new_sha)
        record_trial("ingest", results, out, trial=trial, overwrite=overwrite, kill_at_s=round(at, 2), **killed,
                     state=state, litter_after_kill=litter, problems=problems)
    return results


def next_ingest_problems(what: str, rc: int, err: str, out: Path, holds_the_new: Callable[[Path], bool]) -> list[str]:
    """What is wrong after the ingest that follows a killed one: its exit, its dataset, litter beside ``out``."""
    from flightrl.dataset.validate import validate_dataset

    problems = []
    if rc != 0:
        problems.append(f"the next {what} exited {rc}: {err.strip().splitlines()[-1:]}")
    elif not holds_the_new(out) or not validate_dataset(out).ok:
        problems.append(f"the next {what}'s dataset is not sound, or not what it ingested")
    if hidden_beside(out):
        problems.append(f"litter after the next run: {hidden_beside(out)}")
    return problems


def dataset_sources(out: Path) -> set[str] | None:
    """The sha256 of every flight in the dataset at ``out`` (None where there is none)."""
    try:
        return {f["source"]["sha256"] for f in json.loads((out / "meta" / "flightrl.json").read_text())["flights"]}
    except (OSError, ValueError, KeyError, TypeError):
        return None


def append_trials(work: Path, trials: int, rng: random.Random) -> list[dict]:
    """``ingest NEW --out DS --append`` onto a one-flight dataset, killed: DS must be the old dataset or the
    complete two-flight one, never absent or broken; the same --append again must land (or skip) cleanly."""
    from flightrl.dataset.validate import validate_dataset

    new, old_src = two_recordings(work)
    base = work / "base_dataset"
    assert run(["ingest", str(old_src), "--out", str(base), "--no-progress"])[0] == 0
    flags = ["ingest", str(new), "--append", "--no-progress"]
    reference = work / "reference"
    shutil.copytree(base, reference)
    rc, err, duration = run([*flags, "--out", str(reference)])
    assert rc == 0, err
    old_set, new_set = dataset_sources(base), dataset_sources(reference)
    assert len(new_set) == 2 and old_set < new_set, (old_set, new_set)
    DURATIONS["append"] = duration
    results = []
    for trial in range(trials):
        out = work / f"append{trial}" / "ds"
        out.parent.mkdir()
        shutil.copytree(base, out)
        at = rng.uniform(0, 1.1 * duration)
        killed = killed_run([*flags, "--out", str(out)], at)
        sources = dataset_sources(out) if out.exists() else None
        sound = sources is not None and validate_dataset(out).ok
        state = "absent" if not out.exists() else "old" if sound and sources == old_set else \
            "complete" if sound and sources == new_set else "broken"
        problems = [f"after the kill --out is {state}"] if state in ("absent", "broken") else []
        if traceback_in(killed["stderr"]):
            problems.append("traceback before the kill")
        litter = hidden_beside(out)
        rc, err, took = run([*flags, "--out", str(out)])
        duration = took if state == "old" else duration  # a skip is no measure of a full append
        problems += next_ingest_problems("--append", rc, err, out, lambda ds: dataset_sources(ds) == new_set)
        record_trial("append", results, out, trial=trial, kill_at_s=round(at, 2), **killed, state=state,
                     litter_after_kill=litter, problems=problems)
    return results


# ---- train ----------------------------------------------------------------------------------------------


UNUSED_BY_TRAINING = ("rng.torch_global",)
"""The torch global RNG state a checkpoint saves: training draws from its own generators, and two identical
uninterrupted runs already save different global states (whatever else in the process drew from it)."""


def final_tensors(run_dir: Path) -> dict:
    from safetensors.numpy import load_file

    step = (run_dir / "checkpoints" / "latest").read_text().strip()
    tensors = load_file(str(run_dir / "checkpoints" / step / "model.safetensors"))
    return {k: v for k, v in tensors.items() if k not in UNUSED_BY_TRAINING}


def run_litter(run_dir: Path) -> list[str]:
    names = [p.relative_to(run_dir).as_posix() for p in run_dir.rglob("*")
             if p.name.endswith(".tmp") or p.name in ("best.tmp", "best.old")]
    return sorted(names) + hidden_beside(run_dir)


def train_trials(work: Path, trials: int, rng: random.Random) -> list[dict]:
    import numpy as np

    from tests.factory import make_dataset

    dataset = make_dataset(work / "train_ds", episodes=(40,), width=48, height=32, fps=10)
    flags = ["train", "--dataset", str(dataset), *TRAIN_FLAGS]
    reference = work / "train_reference"
    rc, err, _ = run([*flags, "--out", str(reference)])
    assert rc == 0, err
    # Timed on a second run: the first one also compiles and caches (a cold start is several times slower).
    rc, err, duration = run([*flags, "--out", str(work / "train_timing")])
    assert rc == 0, err
    DURATIONS["train"] = duration
    want = final_tensors(reference)
    results = []
    for trial in range(trials):
        out = work / f"train{trial}" / "run"
        out.parent.mkdir()
        at = rng.uniform(0, 1.1 * duration)
        killed = killed_run([*flags, "--out", str(out)], at)
        state = "absent" if not out.exists() else "run" if (out / "config.json").is_file() else "broken"
        problems = [f"after the kill the run folder is {state}"] if state == "broken" else []
        if traceback_in(killed["stderr"]):
            problems.append("traceback before the kill")
        litter = run_litter(out) if out.exists() else hidden_beside(out)
        rc, err, _ = run([*flags, "--out", str(out), *(["--resume"] if out.exists() else [])])
        if rc != 0:
            problems.append(f"the resumed run exited {rc}: {err.strip().splitlines()[-1:]}")
        else:
            got = final_tensors(out)
            if sorted(got) != sorted(want) or any(not np.array_equal(got[k], want[k]) for k in want):
                problems.append("the resumed run's last checkpoint differs from an uninterrupted run's")
            if not (out / "best" / "model.safetensors").is_file():
                problems.append("no best/ after the resumed run")
            steps = [line.split(",")[0] for line in (out / "metrics.csv").read_text().splitlines()[1:]]
            if len(steps) != len(set(steps)):
                problems.append("metrics.csv holds a step twice")
            if run_litter(out):
                problems.append(f"litter after the resumed run: {run_litter(out)}")
        record_trial("train", results, out, trial=trial, kill_at_s=round(at, 2), **killed, state=state,
                     litter_after_kill=litter, problems=problems)
    return results


# ---- reproduce ------------------------------------------------------------------------------------------


def finished_trials_readable(out: Path) -> list[str]:
    """Problems of the trials that say they are done: each must hold readable, complete results."""
    problems = []
    for done in sorted(out.glob("trials/*/done.json")):
        try:
            json.loads(done.read_text())
            rows = json.loads((done.parent / "results.json").read_text())
            if not rows:
                problems.append(f"{done.parent.name}: done with no results")
        except (OSError, ValueError) as err:
            problems.append(f"{done.parent.name}: done but unreadable ({err})")
    return problems


def start_cluster() -> tuple[str, int]:
    """A local Ray cluster held by this process for every reproduce run (``--address``): a driver's own
    local Ray waits only 30 s for its raylet, too short on an overloaded machine. (gcs address, raylet pid)"""
    import ray

    for attempt in range(5):
        try:
            info = ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
            break
        except Exception:  # noqa: BLE001 - the same startup timeout; try again
            if attempt == 4:
                raise
            time.sleep(10)
    raylet = next(pid for pid in _children(os.getpid()) if "raylet" in _cmdline(pid))
    return info.address_info["gcs_address"], raylet


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " ")
    except OSError:
        return ""


def wait_for_trial_workers(raylet: int, timeout: float = 120) -> int:
    """Wait until the cluster runs no trial of a killed driver (Ray ends a dead job's workers); returns how
    many seconds that took, so a next run never shares a trial folder with a worker of the last one."""
    started = time.monotonic()
    while any(_cmdline(pid).startswith("ray::run_trial") for pid in _children(raylet)):
        if time.monotonic() - started > timeout:
            break
        time.sleep(0.5)
    return round(time.monotonic() - started)


def reproduce_trials(work: Path, trials: int, rng: random.Random, chain: int = 5) -> list[dict]:
    import ray

    try:
        return _reproduce_trials(work, trials, rng, chain, *start_cluster())
    finally:
        ray.shutdown()


def _reproduce_trials(work: Path, trials: int, rng: random.Random, chain: int, address: str,
                      raylet: int) -> list[dict]:
    from tests.factory import make_dataset

    dataset = make_dataset(work / "repro_ds", episodes=(40,), width=48, height=32, fps=10)
    flags = ["reproduce", "--dataset", str(dataset), "--budget", "smoke", "--address", address]
    reference = work / "repro_reference"
    rc, err, duration = run([*flags, "--out", str(reference)])
    assert rc == 0, err
    rc, err, duration = run([*flags, "--out", str(work / "repro_timing")])  # timed warm, as the others
    assert rc == 0, err
    DURATIONS["reproduce"] = duration
    results = []
    for first in range(0, trials, chain):
        out = work / f"repro{first}" / "out"
        out.parent.mkdir()
        for trial in range(first, min(first + chain, trials)):
            # A restart skips the trials already done: the k-th kill of a chain is drawn over what is left.
            at = rng.uniform(0, 1.1 * duration * (1 - (trial - first) / (chain + 1)))
            killed = killed_run([*flags, "--out", str(out)], at)
            killed["workers_ended_after_s"] = wait_for_trial_workers(raylet)
            problems = finished_trials_readable(out) if out.exists() else []
            if traceback_in(killed["stderr"]):
                problems.append("traceback before the kill")
            results.append({"trial": trial, "kill_at_s": round(at, 2), **killed,
                            "state": "absent" if not out.exists() else
                            f"{len(list(out.glob('trials/*/done.json')))} trials done",
                            "litter_after_kill": hidden_beside(out), "problems": problems})
            trial_done("reproduce", results)
        rc, err, _ = run([*flags, "--out", str(out)])
        closing = results[-1]["problems"]
        if rc != 0:
            closing.append(f"the completing run exited {rc}: {err.strip().splitlines()[-1:]}")
        else:
            summary = json.loads((out / "summary.json").read_text())
            if summary["failed"] or len(list(out.glob("trials/*/done.json"))) != 13:
                closing.append(f"the completed reproduction has failed trials: {summary['failed']}")
            if not (out / "report.md").is_file() or not list((out / "tables").glob("*.md")):
                closing.append("the completed reproduction has no report or tables")
            closing += finished_trials_readable(out)
            stray = [p.relative_to(out).as_posix() for p in out.rglob("*")
                     if p.name.endswith(".tmp") or p.name.startswith(".") or p.name in ("best.tmp", "best.old")]
            if stray or hidden_beside(out):
                closing.append(f"litter after the completing run: {stray + hidden_beside(out)}")
        results[-1]["completed_chain"] = rc == 0
        trial_done("reproduce", results)
        shutil.rmtree(out.parent, ignore_errors=True)
    return results


# ---- the figures ----------------------------------------------------------------------------------------


PROGRESS: dict = {}
"""What the runners have found so far, written to the report after every trial (a killed script keeps it)."""


def record_trial(kind: str, results: list[dict], out: Path, **row) -> None:
    """Keep one trial's row, update the report, and remove the trial's folder."""
    results.append(row)
    trial_done(kind, results)
    shutil.rmtree(out.parent, ignore_errors=True)


def trial_done(kind: str, results: list[dict]) -> None:
    if PROGRESS.get("path") is not None:
        data = {"seed": PROGRESS["seed"], "in_progress": kind, "kinds": PROGRESS["kinds"] | {kind: {
            "summary": summarise(kind, results), "uninterrupted_run_s": round(DURATIONS.get(kind, 0), 1),
            "trials": results}}}
        PROGRESS["path"].write_text(json.dumps(data, indent=1))


def summarise(kind: str, results: list[dict]) -> dict:
    states: dict[str, int] = {}
    for r in results:
        states[r["state"]] = states.get(r["state"], 0) + 1
    return {"kind": kind, "trials": len(results), "killed": sum(r["killed"] for r in results),
            "finished_before_the_kill": sum(not r["killed"] for r in results), "states_after_kill": states,
            "litter_after_kill": sum(bool(r["litter_after_kill"]) for r in results),
            "lingering_processes": sum(len(r["lingering"]) for r in results),
            "trials_with_problems": sum(bool(r["problems"]) for r in results)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--kinds", nargs="+", default=["ingest", "append", "train", "reproduce"],
                   choices=["ingest", "append", "train", "reproduce"])
    p.add_argument("--work", type=Path, default=None, help="scratch folder (default: a new temporary one)")
    p.add_argument("--report", type=Path, default=Path("crash_report.json"))
    args = p.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="flightrl-crash-"))
    work.mkdir(parents=True, exist_ok=True)
    rng = random.Random(args.seed)
    runners = {"ingest": ingest_trials, "append": append_trials, "train": train_trials, "reproduce": reproduce_trials}
    report = {"seed": args.seed, "kinds": {}}
    PROGRESS.update(path=args.report, seed=args.seed, kinds=report["kinds"])
    for kind in args.kinds:
        started = time.perf_counter()
        (work / kind).mkdir(exist_ok=True)
        results = runners[kind](work / kind, args.trials, rng)
        summary = summarise(kind, results) | {"wall_s": round(time.perf_counter() - started)}
        report["kinds"][kind] = {"summary": summary | {"ray_start_retries": RETRIES["ray_start"]},
                                 "uninterrupted_run_s": round(DURATIONS.get(kind, 0), 1),
                                 "trials": results}
        print(json.dumps(summary), flush=True)
        for r in results:
            for problem in r["problems"]:
                print(f"  {kind} trial {r['trial']} (kill at {r['kill_at_s']} s): {problem}", flush=True)
        args.report.write_text(json.dumps(report, indent=1))
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0 if all(v["summary"]["trials_with_problems"] == 0 for v in report["kinds"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
