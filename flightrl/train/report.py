"""Tables of evaluation results: what ``flightrl eval`` prints (the paper's Tables 6-8 plus SPEC §10 metrics)."""

from __future__ import annotations

from typing import Any


def format_table(results: list[dict[str, Any]]) -> str:
    """A table like the paper's Tables 6-8 (X, Y, total error in metres) plus the other SPEC §10 metrics,
    each as mean ± 95 % CI over episodes. A row flown with perception in the loop (``eval --perception``) says
    its detection beside the controller (``[emulated]``, ``[perception: pad]``), and how fast it perceived."""
    columns = (("X error (m)", "x_total_error_m", "{:.1f}"), ("Y error (m)", "y_total_error_m", "{:.1f}"),
               ("total (m)", "total_error_m", "{:.1f}"), ("pixel err", "mean_pixel_error", "{:.1f}"),
               ("engaged", "engaged_fraction", "{:.3f}"), ("out of frame", "out_of_frame_events", "{:.1f}"),
               ("effort (deg)", "control_effort", "{:.0f}"))
    names = [r["controller"] + (f"  [{r['detection']}]" if "detection" in r else "") for r in results]
    name_width = max([len("controller")] + [len(name) for name in names])
    cells = [[(fmt + " ± " + fmt).format(r[key], r[f"{key}_ci95"]) for _, key, fmt in columns] for r in results]
    widths = [max(len(title), *(len(row[i]) for row in cells)) for i, (title, _, _) in enumerate(columns)]
    first = results[0]
    lines = [f"wind {first['wind']}, path {first['path']}, {first['episodes']} episodes × {first['steps']} steps, "
             f"seeds {first['seed']}…{first['seed'] + first['episodes'] - 1} (mean ± 95% CI per episode)"
             + (f", {first['flights']}" if "flights" in first else ""),
             "  ".join(["controller".ljust(name_width), *(t.rjust(w) for (t, _, _), w in zip(columns, widths, strict=True))])]
    for name, row in zip(names, cells, strict=True):
        lines.append("  ".join([name.ljust(name_width), *(c.rjust(w) for c, w in zip(row, widths, strict=True))]))
    for r in {r["controller"]: r for r in results if "checkpoint" in r}.values():  # once, perceived or not
        lines.append(f"{r['controller']}: {r['checkpoint']} policy, env step {r['checkpoint_step']}")
    for r in {r["controller"]: r for r in results if "privileged" in r}.values():
        lines.append(f"{r['controller']}: a bound, not a controller: it reads the replay world's {r['privileged']} "
                     "(flightrl.agents.oracle)")
    for r in results:
        if "perception_fps" in r:
            lines.append(f"{r['controller']} [{r['detection']}]: {r['perception_frames']} frames perceived in "
                         f"{r['perception_s']:.1f} s, {r['perception_fps']:.1f} frames/s (render {r['render_s']:.1f} s, "
                         f"detect {r['detect_s']:.1f} s)")
    return "\n".join(lines)
