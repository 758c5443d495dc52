"""Evaluation figures (matplotlib PNG), after the paper's Figures 25-30.

- `plot_response`: the X and Y response against time along the path: the target's coordinate and
  each controller's aim point, one episode (the same seed for every controller).
- `plot_error_distribution`: the distribution of the per-step aim error (m) of each controller over
  all episodes, and each controller's total error per episode.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flightrl.train.evaluate import Rollout


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only, never a window
    import matplotlib.pyplot as plt

    return plt


def plot_response(rollouts: dict[str, Rollout], path: str | Path, *, title: str = "", episode: int = 0) -> Path:
    """Target x/y and aim x/y against time for each controller (one episode); returns the PNG path."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    first = next(iter(rollouts.values()))
    t = first.time_s
    for axis, (ax, name) in enumerate(zip(axes, ("X", "Y"), strict=True)):
        ax.plot(t, first.target_xy[episode, :, axis], color="black", linewidth=2.0, label="target")
        for label, r in rollouts.items():
            ax.plot(r.time_s, r.aim_xy[episode, :, axis], linewidth=1.0, label=f"aim ({label})")
        ax.set_ylabel(f"{name} (m)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title or "X and Y response")
    fig.tight_layout()
    return _save(fig, path, plt)


def plot_error_distribution(rollouts: dict[str, Rollout], path: str | Path, *, title: str = "") -> Path:
    """Histogram of per-step aim error (m) and per-episode total error for each controller."""
    plt = _pyplot()
    fig, (hist_ax, box_ax) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [2, 1]})
    distances = {k: np.hypot(r.aim_error_m[..., 0], r.aim_error_m[..., 1]).ravel() for k, r in rollouts.items()}
    top = max(float(np.nanpercentile(d, 99)) for d in distances.values())
    bins = np.linspace(0.0, max(top, 1e-6), 60)
    for label, d in distances.items():
        hist_ax.hist(d, bins=bins, histtype="step", linewidth=1.5, density=True, label=label)
    hist_ax.set_xlabel("aim error per step (m)")
    hist_ax.set_ylabel("density")
    hist_ax.legend(fontsize=8)
    hist_ax.grid(alpha=0.3)
    totals = [np.abs(r.aim_error_m).sum(axis=(1, 2)) for r in rollouts.values()]
    box_ax.boxplot(totals, tick_labels=list(rollouts))
    box_ax.set_ylabel("total error per episode (m)")
    box_ax.tick_params(axis="x", labelrotation=20, labelsize=8)
    box_ax.grid(alpha=0.3)
    fig.suptitle(title or "error distribution")
    fig.tight_layout()
    return _save(fig, path, plt)


def plot_totals(rows: list[dict], path: str | Path, *, title: str = "") -> Path:
    """Grouped bars: each controller's mean total error per episode (± 95% CI) in each (wind, path) test, from
    ``eval --json`` rows; one group a test, one colour a controller."""
    plt = _pyplot()
    tests = list(dict.fromkeys((r["wind"], r["path"]) for r in rows))
    names = list(dict.fromkeys(r["controller"] for r in rows))
    found = {(r["wind"], r["path"], r["controller"]): r for r in rows}
    fig, ax = plt.subplots(figsize=(max(6.0, 1.6 * len(tests) + 2), 4))
    width = 0.8 / len(names)
    for i, name in enumerate(names):
        got = [found.get((*test, name)) for test in tests]
        x = np.arange(len(tests)) + (i - (len(names) - 1) / 2) * width
        ax.bar(x, [r["total_error_m"] if r else np.nan for r in got], width,
               yerr=[r.get("total_error_m_ci95", 0.0) if r else 0.0 for r in got], capsize=2, label=name)
    ax.set_xticks(np.arange(len(tests)), [f"{path}\n{wind}" for wind, path in tests], fontsize=8)
    ax.set_ylabel("total error per episode (m)")
    ax.legend(fontsize=8, ncol=min(len(names), 3))
    ax.grid(alpha=0.3, axis="y")
    fig.suptitle(title or "total error per episode")
    fig.tight_layout()
    return _save(fig, path, plt)


def _save(fig, path: str | Path, plt) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
