"""`flightrl fidelity --plots DIR`: the figures a user looks at (matplotlib PNG), one set per episode.

- ``disturbance_ep<N>.png``: the measured disturbance against time beside one ``wind="fitted"`` draw,
  and their power spectra (recorded; mean of the fitted draws) with the bands' power ratio;
- ``gimbal_ep<N>.png``: the recorded angles against the recorded commands replayed open loop through
  the env's default gimbal model and through the fitted one;
- ``detection_ep<N>.png``: miss-run lengths, recorded against emulated;
- ``path_ep<N>.png``: the recorded target's ground track (as rebuilt from the boxes, and below the cut
  path ``fitted`` is fitted to) beside three ``path="fitted"`` draws.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

AXES = ("yaw", "pitch")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only, never a window
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, plt) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_disturbance(fig_data: dict, fps: float, ratio, path: Path, title: str) -> Path:
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(12, 6.5), gridspec_kw={"width_ratios": [3, 2]})
    series, draw = fig_data["series"], fig_data["draw"]
    t = np.arange(1, len(series) + 1) / fps
    for j, name in enumerate(AXES):
        ax = axes[j, 0]
        ax.plot(t, series[:, j], linewidth=0.8, label="measured (recording)")
        ax.plot(t, draw[:, j], linewidth=0.8, alpha=0.75, label='wind="fitted", seed 0')
        ax.set_ylabel(f"{name} rate (deg/s)")
        ax.grid(alpha=0.3)
        spec = axes[j, 1]
        freq = fig_data["freq"]
        spec.semilogy(freq[1:], fig_data["psd"][j, 1:], label="measured")
        spec.semilogy(freq[1:], fig_data["draw_psd"][j, 1:], label="fitted (mean of draws)")
        for edge in fig_data["edges"]:
            spec.axvline(edge, color="grey", linewidth=0.5, alpha=0.5)
        labels = ", ".join(f"{r:.2f}" if np.isfinite(r) else "-" for r in ratio[j])
        spec.set_title(f"{name}: fitted / measured per band: {labels}", fontsize=8)
        spec.set_ylabel("PSD ((deg/s)²/Hz)")
        spec.grid(alpha=0.3, which="both")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[0, 1].legend(loc="upper right", fontsize=8)
    axes[1, 0].set_xlabel("time (s)")
    axes[1, 1].set_xlabel("frequency (Hz)")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path, plt)


def plot_gimbal(curves: dict, fps: float, section: dict, path: Path, title: str) -> Path:
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    t = np.arange(len(curves["recorded"])) / fps
    fitted = section["fitted"]["model"]
    for j, (ax, name) in enumerate(zip(axes, AXES, strict=True)):
        ax.plot(t, curves["recorded"][:, j], color="black", linewidth=1.6, label="recorded")
        ax.plot(t, curves["default"][:, j], linewidth=1.0,
                label=f"env default (τ {section['model']['tau_s']:.3f} s): RMS {section['rms_deg'][j]:.2f}°")
        ax.plot(t, curves["fitted"][:, j], linewidth=1.0, linestyle="--",
                label=f"fitted (τ {fitted['tau_s']:.3f} s): RMS {section['fitted']['rms_deg'][j]:.2f}°")
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path, plt)


def plot_detection(section: dict, path: Path, title: str) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for side, offset in (("recorded", -0.2), ("emulated", 0.2)):
        counts = np.asarray(section[side]["miss_run_lengths"], dtype=float)
        s = section[side]
        ax.bar(np.arange(1, len(counts) + 1) + offset, counts, width=0.4,
               label=f"{side}: miss rate {100 * s['miss_rate']:.1f}%, jitter {s['jitter']:.4f}")
    ax.set_xlabel("miss run length (frames)")
    ax.set_ylabel("runs")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path, plt)


def plot_path(fig_data: dict, section: dict, fps: float, path: Path, title: str) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 6))
    from flightrl.env.target import FITTED_CUTOFF_HZ, lowpass

    raw = fig_data["recorded"] - fig_data["recorded"].mean(0)
    rec = lowpass(raw, fps)
    ax.plot(raw[:, 0], raw[:, 1], color="grey", linewidth=0.6, alpha=0.5, label="recorded (from the boxes)")
    ax.plot(rec[:, 0], rec[:, 1], color="black", linewidth=1.6,
            label=f"recorded below {FITTED_CUTOFF_HZ:g} Hz: {section['recorded']['speed_mean_mps']:.2f} m/s mean")
    for i, draw in enumerate(fig_data["draws"]):
        ax.plot(draw[:, 0], draw[:, 1], linewidth=0.9, alpha=0.8, label=f'path="fitted", seed {i}' if i == 0 else None)
    ax.set_title(f"fitted (mean of draws): {section['fitted']['speed_mean_mps']:.2f} m/s, "
                 f"accel RMS {section['fitted']['accel_rms_mps2']:.2f} (recorded "
                 f"{section['recorded']['accel_rms_mps2']:.2f}) m/s²", fontsize=8)
    ax.set_xlabel("east (m, about the mean)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path, plt)


def write_plots(report: dict, figures: list[dict], out: str | Path, name: str) -> list[Path]:
    """Every episode's figures into ``out``; returns the PNG paths."""
    out, fps, written = Path(out), report["fps"], []
    reports = report.get("episodes") or [report | {"episode": 0}]
    for r, fig in zip(reports, figures, strict=True):
        ep = r["episode"]
        label = f"{name}, episode {ep}"
        written.append(plot_disturbance(fig["disturbance"], fps, r["disturbance"]["band_power"]["ratio"],
                                        out / f"disturbance_ep{ep}.png", f"camera disturbance: {label}"))
        if fig["gimbal"]:
            written.append(plot_gimbal(fig["gimbal"], fps, r["gimbal_replay"], out / f"gimbal_ep{ep}.png",
                                       f"open-loop gimbal replay: {label}"))
        if fig["detection"]:
            written.append(plot_detection(fig["detection"], out / f"detection_ep{ep}.png", f"detector: {label}"))
        if fig["path"]:
            written.append(plot_path(fig["path"], r["path"], fps, out / f"path_ep{ep}.png",
                                     f"target on the ground: {label}"))
    return written
