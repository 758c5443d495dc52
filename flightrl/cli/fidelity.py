"""`flightrl fidelity DATASET`: how faithful the replay is to the flight it came from (SPEC §13)."""

HELP = "measure a recording's own camera disturbance and compare the replay with the recording (SPEC §13)"
DESCRIPTION = (
    "Measure the camera's disturbance from the dataset's frames (optical flow outside the target box, a "
    "RANSAC rotation per frame pair, minus the recorded gimbal motion: deg/s about the yaw and pitch axes) "
    "and fit its model (tones, coloured noise, gusts). --update stores both in the dataset "
    "(meta/flightrl_disturbance.npz and .json), which the env's wind='recorded' and wind='fitted' need. "
    "Then compare: the disturbance spectrum recorded against wind='fitted' draws (power per band), the "
    "recorded gimbal commands replayed open loop through the env's gimbal model against the recorded angles "
    "(RMS, p95; and a fitted model), detector miss runs and jitter against the env's emulation, and the "
    "target's motion against path='fitted'. Without --update an existing measurement is used, else one is "
    "made (and not stored)."
)


def add_arguments(p):
    p.add_argument("dataset", metavar="DATASET_DIR", help="a flightrl dataset (`flightrl ingest`)")
    p.add_argument("--update", action="store_true",
                   help="measure the disturbance afresh and store it in the dataset (the env's wind recorded | fitted read it)")
    p.add_argument("--json", metavar="FILE", default=None, help="write the report as one JSON object (SPEC §13)")
    p.add_argument("--plots", metavar="DIR", default=None, help="write the report's figures (PNG) here")
    p.add_argument("--seeds", type=int, default=10, help="fitted draws compared per episode (env seeds 0 … N-1)")


def run(args) -> int:
    from pathlib import Path

    from flightrl.dataset.disturbance import load_disturbance, require_disturbance, save_disturbance
    from flightrl.dataset.load import open_flight
    from flightrl.errors import ConfigError
    from flightrl.fidelity.report import build_report, measure_dataset

    if args.seeds < 1:
        raise ConfigError(f"--seeds must be at least 1, got {args.seeds}", where="--seeds", fix="give a positive number")
    flight = open_flight(args.dataset)
    found = None if args.update else load_disturbance(flight.root)
    if found is not None:
        found = require_disturbance(flight, "the report")  # checks it matches the dataset's episodes
        print(f"using the stored disturbance ({flight.root / 'meta'})")
    else:
        print(f"measuring the disturbance of {flight.num_episodes} episode(s) from their frames ...")
        found = measure_dataset(flight)
        if args.update:
            for path in save_disturbance(flight.root, found):
                print(f"wrote {path}")
    report, figures = build_report(flight, found, seeds=args.seeds)
    print(format_summary(report))
    if args.json:
        from flightrl.fileio import write_json_atomic

        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(args.json, _finite(report), indent=1)
        print(f"wrote {args.json}")
    if args.plots:
        from flightrl.fidelity.plots import write_plots

        written = write_plots(report, figures, args.plots, flight.root.name)
        print(f"wrote {len(written)} plots to {args.plots}")
    return 0


def _finite(value):
    """The report with NaN and infinities as null (strict JSON)."""
    import math

    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def format_summary(report: dict) -> str:
    """The report's headline numbers, a few lines."""
    d = report["disturbance"]
    lines = [f"disturbance RMS yaw {d['rms_dps'][0]:.2f}, pitch {d['rms_dps'][1]:.2f} deg/s; dominant "
             + "; ".join(f"{axis} " + (", ".join(f"{f:.2f}" for f in hz[:3]) or "-") + " Hz"
                         for axis, hz in zip(("yaw", "pitch"), d["dominant_hz"], strict=True))]
    edges = d["band_power"]["edges_hz"]
    bands = "  ".join(f"{lo:g}-{hi:g} Hz" for lo, hi in zip(edges[:-1], edges[1:], strict=True))
    lines.append(f"band power, fitted / recorded ({bands}):")
    for axis, ratio in zip(("yaw", "pitch"), d["band_power"]["ratio"], strict=True):
        lines.append(f"  {axis:>5}: " + "  ".join("-" if r != r else f"{r:.2f}" for r in ratio))
    g = report.get("gimbal_replay")
    if g:
        m, f = g["model"], g["fitted"]
        lines.append(f"gimbal replay (env default, tau {m['tau_s']:.3f} s): RMS {g['rms_deg'][0]:.2f}/{g['rms_deg'][1]:.2f}"
                     f" deg, p95 {g['p95_deg'][0]:.2f}/{g['p95_deg'][1]:.2f} deg (yaw/pitch); fitted tau "
                     f"{f['model']['tau_s']:.3f} s: RMS {f['rms_deg'][0]:.2f}/{f['rms_deg'][1]:.2f} deg"
                     + ("" if g["default_fits"] else "  -> the default does not fit: "
                        f"--response-tau-s {f['model']['tau_s']:.3g} --max-accel-dps2 {f['model']['max_accel_dps2']:.0f}"))
    for key, title, sides, items in _VERSUS:
        if report.get(key):
            lines.append(_versus(title, report[key][sides[0]], report[key][sides[1]], items))
    return "\n".join(lines)


_VERSUS = (
    ("detection", "detection (recorded vs emulated)", ("recorded", "emulated"),
     (("miss rate", "miss_rate", 100.0, ".1f", "%"), ("mean miss run", "miss_run_mean", 1.0, ".2f", " frames"),
      ("jitter", "jitter", 1.0, ".4f", ""))),
    ("path", "target (recorded vs path fitted)", ("recorded", "fitted"),
     (("speed", "speed_mean_mps", 1.0, ".2f", " m/s"), ("accel RMS", "accel_rms_mps2", 1.0, ".2f", " m/s²"),
      ("turn rate RMS", "turn_rate_rms_dps", 1.0, ".0f", " deg/s"))),
)
"""The summary's comparison lines: report section, title, the two sides, (name, key, scale, format, unit)."""


def _versus(title: str, a: dict, b: dict, items) -> str:
    """'title: name A vs B unit, ...' for each (name, key, scale, format, unit)."""
    return f"{title}: " + ", ".join(f"{name} {scale * a[key]:{fmt}} vs {scale * b[key]:{fmt}}{unit}"
                                    for name, key, scale, fmt, unit in items)
