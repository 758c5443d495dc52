"""Spectra and the fitted disturbance model: tones + coloured noise + gusts (``AxisModel``).

``fit_axis(x, fps)`` fits one axis of a measured disturbance series, in three steps:

1. **Tones**: peaks of the Welch spectrum ``TONE_RATIO`` times above its running median, their
   frequency refined on the zero-padded periodogram of the whole series, each fitted as a sinusoid
   by least squares and taken out;
2. **Gusts**: runs where the rest's 0.5 s moving average leaves its robust spread by more than
   ``GUST_SIGMAS`` (at least ``GUST_MIN_S`` long); each is fitted as a half-sine pulse (start,
   length and peak by least squares near the run) and taken out;
3. **Coloured noise**: the periodogram of what is left, as at most ``MAX_COMPONENTS`` bands, each
   one sinusoid of the band's power at a random frequency inside it (``flightrl.env.disturbance``).

A gust-sized excursion cut by the series' start or end is no gust and no noise: the span fitted
(``stationary_span``, chosen per episode over both axes) leaves it out.

Band powers (``band_powers`` of the whole series' ``spectral.periodogram``) and dominant frequencies
are the numbers `flightrl fidelity` compares.
"""

from __future__ import annotations

import math

import numpy as np

from flightrl.dataset.disturbance import QUANTILES, AxisModel
from flightrl.env import spectral

GUST_WINDOW_S = 0.5
GUST_SIGMAS = 4.0
GUST_MIN_S = 0.25
TONE_RATIO = 6.0
MAX_TONES = 4
MAX_COMPONENTS = 64
BAND_EDGES_HZ = (0.1, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0)


def band_edges(fps: float) -> list[float]:
    """Band edges (Hz) from 0.1 Hz to the Nyquist frequency: 0.1, 0.5, 1, 2, 4, 8 … below fps / 2, then fps / 2."""
    nyquist = fps / 2.0
    return [e for e in BAND_EDGES_HZ if e < nyquist * 0.95] + [nyquist]


def segment_length(n: int, fps: float) -> int:
    """Welch segment: a power of two near a quarter of the series, 64 … 16 s of samples (at most n)."""
    longest = max(64, 2 ** round(math.log2(max(fps * 16.0, 64))))
    return int(min(n, max(64, min(longest, 2 ** int(math.log2(max(n // 2, 1)))))))


def welch(x: np.ndarray, fps: float, nperseg: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``spectral.welch`` with this module's segment length (``segment_length``) unless given."""
    return spectral.welch(x, fps, nperseg or segment_length(np.shape(x)[-1], fps))


def band_powers(freq: np.ndarray, psd: np.ndarray, edges) -> np.ndarray:
    """Power in each band [edges[i], edges[i+1]) (the last band includes its top edge): (..., bands)."""
    df = freq[1] - freq[0]
    out = []
    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        inside = (freq >= lo) & ((freq < hi) if i < len(edges) - 2 else (freq <= hi))
        out.append(np.sum(psd[..., inside], -1) * df)
    return np.stack(out, -1)


def moving_average(x: np.ndarray, width: int) -> np.ndarray:
    width = max(int(width), 1)
    padded = np.pad(x, (width // 2, width - 1 - width // 2), mode="edge")
    return np.convolve(padded, np.ones(width) / width, mode="valid")


def half_sine(n: int, start: int, length: int) -> np.ndarray:
    """A unit half-sine pulse of ``length`` samples starting at ``start``, in a series of ``n``."""
    out = np.zeros(n)
    k = np.arange(length)
    idx = start + k
    keep = (idx >= 0) & (idx < n)
    out[idx[keep]] = np.sin(np.pi * (k[keep] + 0.5) / length)
    return out


def gust_runs(x: np.ndarray, fps: float) -> tuple[list[tuple[int, int]], float]:
    """The runs (first, last sample) where the smoothed series leaves its median by GUST_SIGMAS robust spreads,
    each grown to where it falls back to half of that, and the median."""
    smooth = moving_average(x, round(GUST_WINDOW_S * fps))
    centre = float(np.median(smooth))
    spread = 1.4826 * np.median(np.abs(smooth - centre))
    if spread <= 0:
        return [], centre
    high = np.abs(smooth - centre) > GUST_SIGMAS * spread
    low = np.abs(smooth - centre) > 0.5 * GUST_SIGMAS * spread
    runs, k, n = [], 0, len(x)
    while k < n:
        if not high[k]:
            k += 1
            continue
        a, b, side = k, k, np.sign(smooth[k] - centre)
        while a > 0 and low[a - 1] and np.sign(smooth[a - 1] - centre) == side:
            a -= 1
        while b + 1 < n and low[b + 1] and np.sign(smooth[b + 1] - centre) == side:
            b += 1
        if b - a + 1 >= GUST_MIN_S * fps:
            runs.append((a, b))
        k = b + 1
    return runs, centre


def find_gusts(x: np.ndarray, fps: float) -> list[tuple[int, int, float]]:
    """(start, length, peak) of each whole gust (a ``gust_runs`` run inside the series), fitted as a half-sine."""
    runs, centre = gust_runs(x, fps)
    return [fit_pulse(x - centre, a, b - a + 1, round(GUST_WINDOW_S * fps)) for a, b in runs if a > 0 and b < len(x) - 1]


def stationary_span(x: np.ndarray, fps: float) -> slice:
    """``x`` without a gust-sized excursion cut by its start or end (a turn the recording ends in, say): half an
    event tells neither its size nor its length, and spread over a stationary model it would be noise
    the rest of the flight never had. The model is fitted to what is left."""
    runs, _ = gust_runs(np.asarray(x, dtype=np.float64), fps)
    start = max([b + 1 for a, b in runs if a == 0], default=0)
    stop = min([a for a, b in runs if b == len(x) - 1], default=len(x))
    return slice(start, max(stop, start))


def fit_pulse(x: np.ndarray, start: int, length: int, slack: int) -> tuple[int, int, float]:
    """The half-sine pulse (start, length, peak) that explains most of ``x`` near a detected run.

    The run was found on a smoothed series, so it is about ``slack`` samples wider than the gust:
    start and length are searched within that, the peak is the least-squares amplitude.
    """
    best = (0.0, start, length, 0.0)
    for s0 in range(max(0, start - slack // 2), start + slack + 1):
        for n0 in range(max(2, length - 2 * slack), min(length + slack, len(x) - s0) + 1):
            pulse = half_sine(len(x), s0, n0)
            energy = float(np.dot(pulse, pulse))
            if energy <= 0:
                continue
            dot = float(np.dot(x, pulse))
            if dot * dot / energy > best[0]:
                best = (dot * dot / energy, s0, n0, dot / energy)
    return best[1], best[2], best[3]


def sinusoid_fit(x: np.ndarray, fps: float, hz: float) -> np.ndarray:
    """The least-squares sinusoid at ``hz`` through ``x`` (its samples)."""
    t = np.arange(len(x)) / fps
    basis = np.stack([np.cos(2 * np.pi * hz * t), np.sin(2 * np.pi * hz * t)], -1)
    coef, *_ = np.linalg.lstsq(basis, x, rcond=None)
    return basis @ coef


def refine_peak(x: np.ndarray, fps: float, hz: float, halfwidth_hz: float) -> float:
    """The frequency of the periodogram's maximum within ±halfwidth of ``hz`` (zero-padded ×8, parabolic)."""
    n = len(x)
    pad = 8 * 2 ** int(math.ceil(math.log2(n)))
    spec = np.abs(np.fft.rfft((x - x.mean()) * np.hanning(n), pad))
    freq = np.fft.rfftfreq(pad, 1.0 / fps)
    inside = np.flatnonzero(np.abs(freq - hz) <= halfwidth_hz)
    if len(inside) == 0:
        return hz
    i = int(inside[np.argmax(spec[inside])])
    if 0 < i < len(spec) - 1:
        a, b, c = np.log(spec[i - 1:i + 2] + 1e-300)
        denom = a - 2 * b + c
        offset = 0.5 * (a - c) / denom if denom < 0 else 0.0
        return float(freq[i] + offset * (freq[1] - freq[0]))
    return float(freq[i])


def running_median(psd: np.ndarray, half: int) -> np.ndarray:
    return np.array([np.median(psd[max(0, i - half):i + half + 1]) for i in range(len(psd))])


def find_tones(x: np.ndarray, fps: float) -> list[tuple[float, float]]:
    """(hz, amplitude) of the spectral peaks that stand TONE_RATIO times above the background, strongest first."""
    freq, psd = welch(x, fps)
    df = freq[1] - freq[0]
    background = running_median(psd, 6)
    peaks = [i for i in range(2, len(psd) - 1)
             if psd[i] >= psd[i - 1] and psd[i] >= psd[i + 1] and psd[i] > TONE_RATIO * background[i]]
    peaks.sort(key=lambda i: -psd[i])
    tones, rest = [], np.array(x, dtype=np.float64) - np.mean(x)
    for i in peaks[:MAX_TONES]:
        hz = refine_peak(rest, fps, float(freq[i]), df)
        wave = sinusoid_fit(rest, fps, hz)
        tones.append((hz, float(np.sqrt(2.0) * np.std(wave))))
        rest = rest - wave
    return tones


def noise_components(x: np.ndarray, fps: float) -> tuple[list[float], list[float], list[float]]:
    """The coloured-noise spectrum of ``x`` as at most MAX_COMPONENTS (centre Hz, amplitude) bands, and their width.

    From the whole series' periodogram (every sample counts, as in ``band_powers``), summed into bands:
    each band's power is the recorded one."""
    centre, amp, width = spectral.components(*spectral.periodogram(x, fps), MAX_COMPONENTS)
    return centre.tolist(), amp.tolist(), width.tolist()


def gust_rate(gusts: list[tuple[int, int, float]], n: int, fps: float) -> float:
    """Gusts per second such that draws hold the recorded gusts' power: their energy inside the series over
    the mean energy of a whole one (peak² × duration / 2). With no gust cut by the series' ends it is the
    count over the duration; a gust half outside counts about half."""
    if not gusts:
        return 0.0
    inside = sum(p * p * float(np.sum(half_sine(n, start, length) ** 2)) / fps for start, length, p in gusts)
    whole = float(np.mean([0.5 * p * p * length / fps for _, length, p in gusts]))
    return inside / (n / fps) / whole if whole > 0 else 0.0


def fit_axis(x: np.ndarray, fps: float) -> AxisModel:
    """The fitted model of one axis' disturbance series (deg/s) sampled at ``fps``."""
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    mean = float(x.mean())
    rest = x - mean
    tones = find_tones(rest, fps) if n >= 64 else []
    for hz, _ in tones:
        rest = rest - sinusoid_fit(rest, fps, hz)
    gusts = find_gusts(rest, fps) if n >= 4 * GUST_WINDOW_S * fps else []
    for start, length, peak in gusts:
        rest = rest - peak * half_sine(n, start, length)
    noise_hz, noise_amp, width = noise_components(rest, fps) if n >= 16 else ([], [], [])
    edges = band_edges(fps)
    freq, psd = welch(x, fps)
    dominant = [hz for hz, _ in tones] or [float(freq[1:][np.argmax(psd[1:])])]
    freq, psd = spectral.periodogram(x, fps)  # band powers: every sample counts (Welch's Hann hides the ends)
    return AxisModel(
        mean_dps=mean, rms_dps=float(np.sqrt(np.mean(x * x))), std_dps=float(x.std()),
        quantiles_dps=np.quantile(x, QUANTILES).tolist(), dominant_hz=dominant,
        tone_hz=[hz for hz, _ in tones], tone_amp_dps=[a for _, a in tones], noise_hz=noise_hz,
        noise_amp_dps=noise_amp, noise_width_hz=width, gust_count=len(gusts),
        gust_rate_per_s=gust_rate(gusts, n, fps), gust_peak_dps=[p for _, _, p in gusts],
        gust_duration_s=[length / fps for _, length, _ in gusts],
        band_edges_hz=edges, band_power=band_powers(freq, psd, edges).tolist())
