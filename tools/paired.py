"""Paired comparison of `flightrl eval --json` results against a baseline, as the README's tables show it.

    .venv/bin/python tools/paired.py eval_s0.json eval_s1.json eval_s2.json --baseline pid-ff
    .venv/bin/python tools/paired.py eval_*.json --baseline pid-ff --metric total_error_m --markdown
    .venv/bin/python tools/paired.py eval.json --baseline pid-ff --pool-flights   # eval --per-flight, pooled

Every controller of every file is compared with ``--baseline`` of the same file, wind and path: the
episodes of one eval share seeds, paths and wind step for step (flightrl.train.evaluate), so the
difference is taken per episode (paired) and its 95% confidence interval is Student's t over episodes.
Printed per (wind, path, controller): the controller's mean, the baseline's, the ratio and the paired
difference ± CI; a ratio's target (issue 16: ≤ 0.8) is shown with ``--target``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flightrl.train.evaluate import ci95_half_width  # noqa: E402


def _key(result: dict) -> tuple:
    """What makes two results comparable episode by episode: the same wind, path, seeds and test flights
    (`flightrl eval --per-flight` gives one result per flight beside the one over all of them)."""
    return result["wind"], result["path"], result["seed"], result.get("flights", "")


def comparison(ours: np.ndarray, theirs: np.ndarray, **labels) -> dict:
    """One row: the controller's mean per episode, the baseline's, their ratio and the paired difference ± CI."""
    diff = ours - theirs
    return {**labels, "value": float(ours.mean()), "baseline": float(theirs.mean()),
            "ratio": float(ours.mean() / theirs.mean()), "diff": float(diff.mean()),
            "diff_ci95": ci95_half_width(diff), "episodes": int(ours.size)}


def paired_rows(results: list[dict], baseline: str, metric: str, label: str = "") -> list[dict]:
    """One row per non-baseline result: its mean, the baseline's, ratio and the paired difference ± CI."""
    base = {_key(r): r for r in results if r["controller"] == baseline}
    rows = []
    for r in results:
        key = _key(r)
        if r["controller"] == baseline or key not in base:
            continue
        ours = np.asarray(r["per_episode"][metric], np.float64)
        theirs = np.asarray(base[key]["per_episode"][metric], np.float64)
        if ours.shape != theirs.shape:
            raise SystemExit(f"{label}: {r['controller']} has {ours.size} episodes, {baseline} {theirs.size}")
        rows.append(comparison(ours, theirs, file=label, wind=r["wind"], path=r["path"],
                               flights=r.get("flights", ""), controller=r["controller"]))
    return rows


def pooled_rows(results: list[dict], baseline: str, metric: str, label: str = "") -> list[dict]:
    """`flightrl eval --per-flight` results pooled: per (wind, path, controller), the per-episode differences
    against the baseline on the same flight and seeds, over every flight flown alone. With many flights a
    mixed test draws a flight per episode, whose spread (their altitudes differ) swamps a few episodes'
    mean; pooling the per-flight runs pairs each episode with the baseline's on its own flight."""
    groups: dict[tuple, list] = {}
    for r in results:
        if not r.get("one_flight"):
            continue
        groups.setdefault((r["wind"], r["path"], r["controller"]), []).append(r)
    base = {_key(r): r for r in results if r["controller"] == baseline and r.get("one_flight")}
    rows = []
    for (wind, path, controller), runs in groups.items():
        if controller == baseline or not all(_key(r) in base for r in runs):
            continue
        ours = np.concatenate([np.asarray(r["per_episode"][metric], np.float64) for r in runs])
        theirs = np.concatenate([np.asarray(base[_key(r)]["per_episode"][metric], np.float64) for r in runs])
        rows.append(comparison(ours, theirs, file=label, wind=wind, path=path, flights=f"{len(runs)} flights pooled",
                               controller=controller))
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("files", nargs="+", type=Path, help="`flightrl eval --json` outputs")
    p.add_argument("--baseline", required=True, help="the controller name to compare against (e.g. pid-ff)")
    p.add_argument("--metric", default="total_error_m")
    p.add_argument("--target", type=float, default=0.8, help="the ratio to reach (shown as reached / not)")
    p.add_argument("--markdown", action="store_true", help="print a markdown table")
    p.add_argument("--pool-flights", action="store_true",
                   help="one comparison per wind, path and controller over the per-flight results of "
                        "`flightrl eval --per-flight` (each episode paired on its own flight)")
    args = p.parse_args(argv)
    compare = pooled_rows if args.pool_flights else paired_rows
    rows = []
    for path in args.files:
        rows += compare(json.loads(path.read_text()), args.baseline, args.metric, path.stem)
    if not rows:
        print(f"no result to compare with {args.baseline!r}", file=sys.stderr)
        return 1
    if args.markdown:
        print(f"| wind | path | flights | run | controller | {args.metric} | {args.baseline} | ratio | "
              "paired diff ± 95% CI |")
        print("|---|---|---|---|---|---|---|---|---|")
    for r in sorted(rows, key=lambda r: (r["wind"], r["path"], r["flights"], r["file"], r["controller"])):
        reached = "reached" if r["ratio"] <= args.target else f"target {args.target:.2f}: not reached"
        if args.markdown:
            print(f"| {r['wind']} | {r['path']} | {r['flights']} | {r['file']} | {r['controller']} | {r['value']:.1f} | "
                  f"{r['baseline']:.1f} | "
                  f"{r['ratio']:.3f} | {r['diff']:+.1f} ± {r['diff_ci95']:.1f} |")
        else:
            print(f"{r['wind']:10s} {r['path']:8s} {r['flights'][:20]:20s} {r['file']:14s} {r['controller']:18s} {r['value']:7.1f} vs "
                  f"{r['baseline']:7.1f}  ratio {r['ratio']:.3f}  diff {r['diff']:+6.1f} ± {r['diff_ci95']:.1f}  "
                  f"({r['episodes']} episodes; {reached})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
