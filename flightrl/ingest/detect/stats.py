"""How the detector behaved on a flight: the numbers the replay env's detector model draws from.

All figures are in the dataset's normalised units (box centre and size as fractions of the
image width/height) and computed per episode, so no difference spans two flight segments.

Centre jitter separates noise from motion with second differences: for a centre that moves
smoothly (locally linear) plus white noise of std σ, ``c[t+1] − 2 c[t] + c[t−1]`` is left with
noise of variance (1 + 4 + 1) σ² = 6 σ², so σ = rms(second difference) / √6. Only runs of three
consecutive visible frames contribute.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from flightrl.dataset.metadata import DetectionStats
from flightrl.dataset.schema import TCONF, TH, TVIS, TW, TX, TY


def run_lengths(mask: np.ndarray) -> np.ndarray:
    """Lengths of the runs of True in a 1-D boolean array."""
    padded = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return edges[1::2] - edges[::2]


def center_jitter(centers: np.ndarray, visible: np.ndarray) -> tuple[float, int]:
    """(sum of squared second differences / 6 per axis, count) of one episode's visible runs."""
    both = visible[2:] & visible[1:-1] & visible[:-2]
    second = centers[2:] - 2 * centers[1:-1] + centers[:-2]
    second = second[both]
    return float((second**2).sum() / 6.0), second.size


def detection_stats(
    target: np.ndarray, episode_bounds: Sequence[tuple[int, int]] | None = None
) -> DetectionStats:
    """Summary of an (N, 6) ``observation.target`` array (columns schema.TX … TVIS).

    ``episode_bounds``: half-open (start, stop) frame ranges of the episodes; None = one episode.
    """
    target = np.asarray(target, np.float64)
    frames = len(target)
    if frames == 0:
        return DetectionStats()
    bounds = list(episode_bounds) if episode_bounds is not None else [(0, frames)]
    visible = target[:, TVIS] > 0.5

    squares, count, miss_runs = 0.0, 0, []
    for start, stop in bounds:
        seen = visible[start:stop]
        s, n = center_jitter(target[start:stop][:, [TX, TY]], seen)
        squares, count = squares + s, count + n
        miss_runs.extend(run_lengths(~seen).tolist())

    seen_rows = target[visible]

    def mean_std(column: int) -> tuple[float, float]:
        if len(seen_rows) == 0:
            return 0.0, 0.0
        return float(seen_rows[:, column].mean()), float(seen_rows[:, column].std())

    (w_mean, w_std), (h_mean, h_std), (c_mean, c_std) = mean_std(TW), mean_std(TH), mean_std(TCONF)
    return DetectionStats(
        frames=frames,
        visible_frames=int(visible.sum()),
        miss_rate=float(1.0 - visible.mean()),
        center_jitter=float(np.sqrt(squares / count)) if count else 0.0,
        box_width_mean=w_mean,
        box_width_std=w_std,
        box_height_mean=h_mean,
        box_height_std=h_std,
        confidence_mean=c_mean,
        confidence_std=c_std,
        mean_miss_run=float(np.mean(miss_runs)) if miss_runs else 0.0,
    )
