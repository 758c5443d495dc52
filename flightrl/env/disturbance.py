"""The recording's own camera disturbance in the replay: ``wind="recorded"`` and ``wind="fitted"``.

Both enter where the paper's wind shakes the gimbal (``sim.advance``: a rate added to the servo's,
deg/s about the yaw and pitch axes); neither pushes the airframe, whose drift is already in what the
camera measured. The series and models come from the dataset's side file
(``flightrl.dataset.disturbance``, written by ``flightrl fidelity DATASET --update``).

- ``recorded``: the measured series of one dataset episode, replayed in time from its start and
  looped when the env's episode is longer. Step t (t ≥ 1) takes the mean rate from recorded frame
  t − 1 to t, so ``path="recorded"`` with ``wind="recorded"`` replays the flight's own target and shake
  together.
- ``fitted``: a new series per episode key, a pure function of (key, step) like every random number
  of the env (``noise``): tones at the fitted frequencies with random phases, coloured noise as one
  sinusoid per band with the band's power at a random frequency inside it (so every draw holds the
  fitted power in every band), and half-sine gusts, one per fitted mean interval at a random moment
  in it, each a copy of one of the recorded gusts (its peak and duration) picked at random.

Which recorded episode (and so whose model) an env episode uses follows ``path="recorded"``'s
choice: the replayed track's episode, else ``recorded_episode``, else a uniform draw per key.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flightrl.env import noise
from flightrl.env.spectral import sinusoid_sum

DISTURBANCE_WINDS = ("recorded", "fitted")
_TONES = noise.RESET_COUNTER + 1
_NOISE = noise.RESET_COUNTER + 2
"""Counters of the fitted series' phases and frequency offsets (``spectral.sinusoid_sum``)."""
_GUST_SLOTS = noise.RESET_COUNTER + 2**40
"""Counter base of the fitted gusts: slot j draws at _GUST_SLOTS + j (channels: axis × 2 + draw)."""
MAX_GUST_LOOKBACK = 8


def is_disturbance(wind: str) -> bool:
    return wind in DISTURBANCE_WINDS


def _pad(rows: list[list[float]], width: int, fill: float = 0.0) -> np.ndarray:
    out = np.full((len(rows), width), fill)
    for i, r in enumerate(rows):
        out[i, :len(r)] = r
    return out


@dataclass(frozen=True)
class FittedBank:
    """Every episode's fitted model as arrays: (E, 2, k) per axis, components padded with zero amplitude."""

    mean: np.ndarray
    tone_hz: np.ndarray
    tone_amp: np.ndarray
    noise_hz: np.ndarray
    noise_amp: np.ndarray
    noise_width: np.ndarray
    gust_period: np.ndarray
    """(E, 2) seconds between gusts (1 where there are none: their peaks are 0)."""
    gust_peak: np.ndarray
    """(E, 2, G) the recorded gusts' peaks (deg/s, signed), padded with 0."""
    gust_duration: np.ndarray
    """(E, 2, G) their durations (s), padded with 1."""
    gust_count: np.ndarray
    """(E, 2) recorded gusts per axis (at least 1, so that a pick is defined)."""
    lookback: int
    has_gusts: bool

    @classmethod
    def from_models(cls, episodes) -> FittedBank:
        """From ``flightrl.dataset.disturbance.EpisodeDisturbance`` rows (one per dataset episode)."""
        axes = [[e.yaw, e.pitch] for e in episodes]

        def stack(name: str, fill: float = 0.0) -> np.ndarray:
            rows = [getattr(m, name) for pair in axes for m in pair]
            width = max([len(r) for r in rows] + [1])
            return _pad(rows, width, fill).reshape(len(episodes), 2, width)

        def scalar(name: str) -> np.ndarray:
            return np.array([[getattr(m, name) for m in pair] for pair in axes], dtype=np.float64)

        rate, durations = scalar("gust_rate_per_s"), stack("gust_duration_s", 1.0)
        period = np.where(rate > 0, 1.0 / np.maximum(rate, 1e-12), 1.0)
        longest = np.where(rate > 0, durations.max(-1), 0.0)
        lookback = int(min(MAX_GUST_LOOKBACK, np.ceil(np.max(longest / period, initial=0.0)) + 1))
        return cls(mean=scalar("mean_dps"), tone_hz=stack("tone_hz"), tone_amp=stack("tone_amp_dps"),
                   noise_hz=stack("noise_hz"), noise_amp=stack("noise_amp_dps"), noise_width=stack("noise_width_hz"),
                   gust_period=period, gust_peak=stack("gust_peak_dps") * (rate > 0)[..., None],
                   gust_duration=durations, gust_count=np.maximum(scalar("gust_count"), 1).astype(np.int64),
                   lookback=lookback, has_gusts=bool(np.any(rate > 0)))


def fitted_rates(bank: FittedBank, row, key, t_s) -> np.ndarray:
    """(..., 2) yaw, pitch rates (deg/s) of the fitted model of episode row(s) ``row`` at times ``t_s`` (s).

    ``key`` and ``row`` have one shape (one env: scalars; N envs: (N,)), ``t_s`` broadcasts with it.
    """
    tones = sinusoid_sum(bank.tone_amp[row], bank.tone_hz[row], 0.0, key, _TONES, t_s)
    colour = sinusoid_sum(bank.noise_amp[row], bank.noise_hz[row], bank.noise_width[row], key, _NOISE, t_s)
    t = np.asarray(t_s, dtype=np.float64)[..., None]
    return bank.mean[row] + tones + colour + gust_rates(bank, row, np.asarray(key, dtype=np.uint64), t)


def gust_rates(bank: FittedBank, row, key, t) -> np.ndarray:
    """(..., 2) the fitted gusts active at times ``t`` (..., 1) s: slot j = ⌊t / period⌋ and the few before it,
    each holding one recorded gust (picked by the key) starting at a random moment of its slot."""
    period = bank.gust_period[row]  # (..., 2)
    if not bank.has_gusts:
        return np.zeros(np.broadcast_shapes(t.shape, period.shape))
    peaks, durations, count = bank.gust_peak[row], bank.gust_duration[row], bank.gust_count[row]
    slot_now = np.floor(t / period).astype(np.int64)
    which = np.arange(peaks.shape[-1])
    total = np.zeros(np.broadcast_shapes(t.shape, period.shape))
    for back in range(bank.lookback):
        slot = slot_now - back
        u = _slot_draws(key, slot)  # (..., 2, 2): start in the slot, which recorded gust
        picked = which == np.minimum((u[..., 1] * count).astype(np.int64), count - 1)[..., None]
        peak, duration = np.sum(peaks * picked, -1), np.sum(durations * picked, -1)
        duration = np.maximum(np.minimum(duration, (bank.lookback - 1) * period), 1e-9)  # what the lookback sees
        since = t - (slot + u[..., 0]) * period
        active = (since >= 0.0) & (since < duration)
        total = total + np.where(active, peak * np.sin(np.pi * np.clip(since / duration, 0.0, 1.0)), 0.0)
    return total


_SLOT_DRAWS: dict = {}
_SLOT_CHANNELS = np.arange(4, dtype=np.uint64).reshape(2, 2)


def _slot_draws(key: np.ndarray, slot: np.ndarray) -> np.ndarray:
    """The two uniforms per axis of gust slot(s) ``slot`` (…, 2) of episode(s) ``key``, remembered while the slots last."""
    tag = (key.shape, key.tobytes(), slot.tobytes())
    found = _SLOT_DRAWS.get(tag)
    if found is None:
        counter = (np.int64(_GUST_SLOTS) + slot).astype(np.uint64)
        found = noise.uniform(key[..., None, None], counter[..., None], _SLOT_CHANNELS)
        if len(_SLOT_DRAWS) >= 4 * MAX_GUST_LOOKBACK:
            _SLOT_DRAWS.pop(next(iter(_SLOT_DRAWS)))
        _SLOT_DRAWS[tag] = found
    return found


@dataclass(frozen=True)
class RecordedTable:
    """Every episode's measured series, padded: (E, L, 2), with each one's length."""

    series: np.ndarray
    lengths: np.ndarray
    frames_per_step: float
    """Recorded samples per env step: dataset fps × env dt (1 at the dataset's own rate)."""

    @classmethod
    def from_disturbance(cls, d, env_dt: float) -> RecordedTable:
        parts = [d.series(ep) for ep in range(len(d.bounds))]
        longest = max([len(p) for p in parts] + [1])
        series = np.zeros((len(parts), longest, 2))
        for i, p in enumerate(parts):
            if len(p):
                series[i, :len(p)] = p
        lengths = np.maximum([len(p) for p in parts], 1)
        return cls(series=series, lengths=np.asarray(lengths, dtype=np.int64), frames_per_step=d.fps * env_dt)

    def rates(self, row, t) -> np.ndarray:
        """(..., 2) the recorded rate of episode row(s) ``row`` at env step(s) ``t``: sample t − 1, looped."""
        t = np.asarray(t)
        if self.frames_per_step == 1.0:
            sample = t.astype(np.int64) - 1
        else:
            sample = np.floor((t - 1) * self.frames_per_step + 1e-9).astype(np.int64)
        return self.series[row, np.mod(sample, self.lengths[row])]
