"""The long tier of the fuzz suite (issue 17): thousands of seeded mutations of every input flightrl reads.

    .venv/bin/python tools/fuzz.py --cases 10000                 # every family, round robin, seed 0
    .venv/bin/python tools/fuzz.py --cases 600 --families csv srt
    .venv/bin/python tools/fuzz.py --family mcap --only 17       # one case again, its failure in full

The cases and what each must show are `tests.fuzzing`'s (the quick tier, tests/test_fuzz.py, runs a few
hundred of the same). Cases run one at a time in a worker process; the parent gives each ``--timeout``
seconds and kills the worker on a hang (then starts a new one), so a case stuck in C code counts as a
hang rather than stopping the run. The summary (cases, tracebacks, hangs, outputs left at --out,
datasets written that validate rejects, validator misses, multi-line errors) is printed and written,
with every failing case's mutation and output, to ``--report`` (JSON).
"""

from __future__ import annotations

import argparse
import collections
import json
import multiprocessing as mp
import os
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests import fuzzing  # noqa: E402

KINDS = {"traceback": "tracebacks", "hang": "hangs", "litter": "outputs left", "output left": "outputs left",
         "exit 0 but no": "outputs left", "invalid dataset": "invalid datasets written",
         "validator missed": "validator misses", "error is": "multi-line errors", "error longer": "multi-line errors",
         "exit status": "other exit status"}


def kind_of(failure: str) -> str:
    return next((k for prefix, k in KINDS.items() if failure.startswith(prefix)), "other")


def worker(conn, bases_dir: str, scratch: str, timeout_s: float) -> None:
    tempfile.tempdir = scratch  # the parent clears it after a kill
    bases = fuzzing.Bases(bases_dir)
    while True:
        job = conn.recv()
        if job is None:
            return
        family, seed, index = job
        conn.send(fuzzing.run_case(family, seed, index, bases, timeout_s=timeout_s).to_dict())


class Pool:
    """One worker process, restarted after a hang."""

    def __init__(self, bases_dir: Path, timeout_s: float):
        self.bases_dir, self.timeout_s = str(bases_dir), timeout_s
        self.ctx = mp.get_context("spawn")
        self.proc = None

    def start(self) -> None:
        self.scratch = tempfile.mkdtemp(prefix="fuzz-worker-")
        self.conn, child = self.ctx.Pipe()
        self.proc = self.ctx.Process(target=worker, args=(child, self.bases_dir, self.scratch, self.timeout_s),
                                     daemon=True)
        self.proc.start()

    def run(self, family: str, seed: int, index: int, first: bool) -> dict:
        if self.proc is None:
            self.start()
        self.conn.send((family, seed, index))
        # The worker's own alarm fires at timeout_s; the parent waits longer (a first case builds the bases).
        limit = self.timeout_s * 2 + (600 if first else 30)
        if self.conn.poll(limit):
            try:
                return self.conn.recv()
            except EOFError:
                pass
        dead = not self.proc.is_alive()
        self.stop()
        failure = "traceback: the worker process died (signal or crash)" if dead else f"hang: no result in {limit:.0f} s"
        return {"family": family, "seed": seed, "index": index, "mutation": "?", "rc": None, "stderr": "",
                "failures": [failure], "seconds": limit}

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.join()
            self.proc = None
            shutil.rmtree(self.scratch, ignore_errors=True)

    def close(self) -> None:
        if self.proc is not None and self.proc.is_alive():
            self.conn.send(None)
            self.proc.join(30)
        self.stop()


def summarise(results: list[dict], wall_s: float) -> dict:
    by_kind = collections.Counter(kind_of(f) for r in results for f in r["failures"])
    per_family = collections.defaultdict(lambda: collections.Counter())
    for r in results:
        fam = per_family[r["family"]]
        fam["cases"] += 1
        fam[f"exit {r['rc']}"] += 1
        fam["failing"] += bool(r["failures"])
    return {"cases": len(results), "failing_cases": sum(bool(r["failures"]) for r in results),
            **{k: by_kind.get(k, 0) for k in ("tracebacks", "hangs", "outputs left", "invalid datasets written",
                                               "validator misses", "multi-line errors", "other exit status", "other")},
            "wall_s": round(wall_s, 1), "per_family": {k: dict(v) for k, v in sorted(per_family.items())}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", type=int, default=10_000, help="cases in all, spread round robin over the families")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--families", nargs="+", default=list(fuzzing.FAMILIES), choices=fuzzing.FAMILIES)
    p.add_argument("--start", type=int, default=0, help="first case index of each family")
    p.add_argument("--family", choices=fuzzing.FAMILIES, help="with --only: the family of the one case")
    p.add_argument("--only", type=int, help="run this one case index (of --family) in this process")
    p.add_argument("--timeout", type=float, default=120.0, help="seconds a case may take")
    p.add_argument("--bases", type=Path, default=Path(tempfile.gettempdir()) / "flightrl-fuzz-bases",
                   help="where the valid base inputs are built (once) and kept")
    p.add_argument("--report", type=Path, default=Path("fuzz_report.json"))
    args = p.parse_args(argv)

    if args.only is not None:
        outcome = fuzzing.run_case(args.family or args.families[0], args.seed, args.only, fuzzing.Bases(args.bases),
                                   timeout_s=args.timeout)
        print(json.dumps(outcome.to_dict(), indent=1))
        return 0 if outcome.ok else 1

    # Stopped by Ctrl-C or SIGTERM (a background run ignores SIGINT): the report is finished, the worker ended.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    cases = fuzzing.plan(args.cases, tuple(args.families), args.start)
    pool, results, started = Pool(args.bases, args.timeout), [], time.perf_counter()
    try:
        for i, (family, index) in enumerate(cases):
            result = pool.run(family, args.seed, index, first=i == 0)
            results.append(result)
            for failure in result["failures"]:
                print(f"FAIL {family} #{index} ({result['mutation']}): {failure.splitlines()[0][:300]}", flush=True)
            if (i + 1) % 100 == 0 or i + 1 == len(cases):
                s = summarise(results, time.perf_counter() - started)
                print(f"{i + 1}/{len(cases)} cases, {s['failing_cases']} failing, {s['wall_s']:.0f} s", flush=True)
                write_report(args.report, args, s, results)
    except KeyboardInterrupt:
        print(f"interrupted after {len(results)} cases", file=sys.stderr)
    finally:
        pool.close()
    summary = summarise(results, time.perf_counter() - started)
    write_report(args.report, args, summary, results)
    print(json.dumps({k: v for k, v in summary.items() if k != "per_family"}))
    return 0 if summary["failing_cases"] == 0 else 1


def write_report(path: Path, args, summary: dict, results: list[dict]) -> None:
    data = {"seed": args.seed, "families": args.families, "summary": summary,
            "failures": [r for r in results if r["failures"]]}
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


if __name__ == "__main__":
    sys.exit(main())
