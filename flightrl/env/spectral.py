"""Spectra and random-phase sinusoid sums: what the fitted disturbance and the fitted target path share.

``welch`` estimates a power spectral density; ``components`` turns one into at most ``max_components``
bands, each a sinusoid of the band's power; ``sinusoid_sum`` draws a series from such components
as a pure function of (episode key, time), so a fitted series is reproducible step by step in the
single and the vector env alike (``noise``): each component's phase and its frequency inside its
band come from the key.
"""

from __future__ import annotations

import numpy as np

from flightrl.env import noise


def welch(x: np.ndarray, fps: float, nperseg: int) -> tuple[np.ndarray, np.ndarray]:
    """One-sided power spectral density of ``x`` (..., n) by Welch's method: Hann, at least half overlap, per-segment
    mean out.

    ``sum(psd) * df`` is the variance of ``x``. Returns (frequencies in Hz, psd in units²/Hz).
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[-1]
    nperseg = int(min(nperseg, n))
    # Half-overlapping segments spread evenly from the first sample to the last, so no tail is left out.
    count = int(np.ceil((n - nperseg) / max(nperseg // 2, 1))) + 1
    starts = np.round(np.linspace(0, n - nperseg, count)).astype(int)
    window = np.hanning(nperseg + 2)[1:-1]  # no zero end points
    segs = np.stack([x[..., s:s + nperseg] for s in starts], -2)
    segs = (segs - segs.mean(-1, keepdims=True)) * window
    power = np.abs(np.fft.rfft(segs, axis=-1)) ** 2 / (fps * np.sum(window ** 2))
    power[..., 1:] *= 2.0
    if nperseg % 2 == 0:
        power[..., -1] /= 2.0
    return np.fft.rfftfreq(nperseg, 1.0 / fps), power.mean(-2)


def tukey(n: int, taper: float) -> np.ndarray:
    """A window flat but for a cosine taper over ``taper`` of its length (half at each end)."""
    w = np.ones(n)
    edge = int(np.floor(taper * (n - 1) / 2.0))
    if edge > 0:
        k = np.arange(edge)
        w[:edge] = 0.5 * (1.0 - np.cos(np.pi * (k + 0.5) / edge))
        w[n - edge:] = w[:edge][::-1]
    return w


def periodogram(x: np.ndarray, fps: float, taper: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """One-sided PSD of the whole of ``x`` (..., n), mean out, through a Tukey window that tapers only ``taper``
    of it: every sample counts (an event at an end too), and ``sum(psd) * df`` is about the variance."""
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[-1]
    w = tukey(n, taper)
    power = np.abs(np.fft.rfft((x - x.mean(-1, keepdims=True)) * w, axis=-1)) ** 2 / (fps * np.sum(w ** 2))
    power[..., 1:] *= 2.0
    if n % 2 == 0:
        power[..., -1] /= 2.0
    return np.fft.rfftfreq(n, 1.0 / fps), power


def components(freq: np.ndarray, psd: np.ndarray, max_components: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centre Hz, amplitude, width Hz) of the spectrum above 0 Hz as at most ``max_components`` bands.

    Bands group the bins geometrically (as wide as one bin at the low end, wider up the spectrum), so
    low frequencies, where a few bins hold much of the power, keep many components. Each band's power
    is ``amplitude² / 2``, the variance of a sinusoid of that amplitude; its width spans its bins.
    """
    df = float(freq[1] - freq[0])
    psd, freq = psd[1:], freq[1:]
    n = len(psd)
    edges = np.unique(np.round(np.geomspace(1, n + 1, max_components + 1)).astype(int)) - 1
    edges[-1] = n
    power = np.add.reduceat(psd, edges[:-1]) * df
    count = np.diff(edges)
    centre = np.add.reduceat(freq, edges[:-1]) / count
    return centre, np.sqrt(2.0 * power), count * df


def sinusoid_sum(amp: np.ndarray, hz: np.ndarray, width, key, counter: int, t_s) -> np.ndarray:
    """Σ_k amp_k cos(2π (hz_k + δ_k) t + φ_k) over the last axis, φ and δ ∈ [−width_k/2, width_k/2) from ``key``.

    ``amp``, ``hz`` (..., A, K) with ``...`` the shape of ``key`` (one env: none; N envs: (N,)) or
    broadcast to it; ``width`` (the band each frequency may move in) broadcasts with ``hz``; ``t_s``
    (seconds) broadcasts with ``key``.
    Returns (..., A). Component (a, k) of key κ always draws the same phase and offset (counter,
    channel 2(aK + k) and the next).
    """
    key = np.asarray(key, dtype=np.uint64)
    n_axes, n = amp.shape[-2], amp.shape[-1]
    u = _draws(key, counter, 2 * n_axes * n).reshape(*key.shape, n_axes, n, 2)
    hz = hz + (u[..., 1] - 0.5) * np.asarray(width)
    t = np.asarray(t_s, dtype=np.float64)[..., None, None]
    return np.sum(amp * np.cos(2.0 * np.pi * (hz * t + u[..., 0])), -1)


_DRAWS: dict = {}
_DRAWS_KEPT = 4
"""Two counters (tones, noise) of the current keys, and the keys before: a few MB for thousands of envs."""


def _draws(key: np.ndarray, counter: int, size: int) -> np.ndarray:
    """``noise.uniform(key, counter, 0 … size − 1)``, remembered for the last few keys: an episode's phases are
    the same at every step, and hashing them again each step of a wide vector env costs more than the rest."""
    tag = (counter, size, key.shape, key.tobytes())
    found = _DRAWS.get(tag)
    if found is None:
        found = noise.uniform(key[..., None], counter, np.arange(size, dtype=np.uint64))
        if len(_DRAWS) >= _DRAWS_KEPT:
            _DRAWS.pop(next(iter(_DRAWS)))
        _DRAWS[tag] = found
    return found
