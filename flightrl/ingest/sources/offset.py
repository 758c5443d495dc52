"""``--video-offset auto``: the video–log clock offset from the camera's own motion.

The camera's rotation rate is measured twice and the two are slid against each other:

- **from the video**: frame-to-frame image motion (Shi–Tomasi corners tracked with pyramidal
  Lucas–Kanade, a RANSAC similarity transform per frame pair, OpenCV). The image centre's shift
  over the focal length and the in-plane rotation give the camera's angular speed over each
  frame interval, deg/s.
- **from the log**: the camera's orientation (a stabilised gimbal's roll and pitch, its yaw
  plus the aircraft's heading; the aircraft's attitude where there is no gimbal), differenced
  over the same interval: ``|ω|² = φ̇² + θ̇² + ψ̇² − 2 φ̇ ψ̇ sin θ`` (Z-Y-X Euler rates).

The offset S (log time = video time + S) maximises the normalised cross-correlation of the
two speeds: every placement of the video inside the log on a grid of a quarter frame period
(FFT), then a fine search around the best (a fortieth of a period) with a parabola through the
peak. The estimate is trusted only when the correlation is at least ``MIN_CORRELATION`` and
beats the best placement elsewhere (further than ``max(1 s, 10 periods)``) by ``MIN_MARGIN``;
otherwise ingest warns, naming ``--video-offset``, and does not guess.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightrl.ingest.sources.flightlog import LogContent, aircraft_yaw_at

MIN_CORRELATION = 0.6
MIN_MARGIN = 0.1
MAX_VIDEO_S = 120.0
"""Only the video's first two minutes are measured (plenty to lock the offset, and bounded cost)."""
MAX_WIDTH = 320
GRID = 4
"""Coarse grid steps per frame period."""
DEFAULT_HFOV_DEG = 80.0


@dataclass
class OffsetEstimate:
    offset_s: float
    correlation: float
    runner_up: float
    """Best correlation of a placement away from the peak (an ambiguity measure)."""
    search_range_s: tuple[float, float]
    step_s: float
    samples: int
    signal: str
    """What the log's rotation came from."""
    trusted: bool
    reason: str = ""

    def info(self) -> dict:
        """The sync report's entry (``meta/flightrl.json`` → sync.video_offset)."""
        return {"offset_s": round(self.offset_s, 6), "source": "estimated" if self.trusted else "estimate rejected",
                "correlation": round(self.correlation, 4), "runner_up_correlation": round(self.runner_up, 4),
                "search_range_s": [round(v, 3) for v in self.search_range_s], "step_s": self.step_s,
                "samples": self.samples, "signal": self.signal, "trusted": self.trusted, "reason": self.reason}

    def warning(self) -> str:
        low, high = self.search_range_s
        return (f"--video-offset auto: {self.reason} (best {self.offset_s:+.3f} s, correlation {self.correlation:.2f}, "
                f"next best {self.runner_up:.2f}, searched {low:+.1f}…{high:+.1f} s); not used: pass --video-offset "
                "SECONDS")


# --- the two signals -----------------------------------------------------------------------------


def image_rotation_rate(frames, *, hfov_deg: float | None = None, max_seconds: float = MAX_VIDEO_S):
    """(interval start times, angular speed deg/s) from consecutive frames (``(t, rgb)`` pairs).

    A pair without enough tracked corners gives NaN.
    """
    import cv2

    starts, rates = [], []
    prev = prev_t = None
    focal = None
    for t, rgb in frames:
        if t > max_seconds:
            break
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        scale = min(1.0, MAX_WIDTH / gray.shape[1])
        if scale < 1.0:
            gray = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        if focal is None:
            focal = (gray.shape[1] / 2) / math.tan(math.radians(hfov_deg or DEFAULT_HFOV_DEG) / 2)
        if prev is not None and t > prev_t:
            starts.append(prev_t)
            rates.append(_pair_rate(prev, gray, focal) / (t - prev_t))
        prev, prev_t = gray, t
    return np.asarray(starts, dtype=np.float64), np.asarray(rates, dtype=np.float64)


def _pair_rate(prev: np.ndarray, gray: np.ndarray, focal: float) -> float:
    """Degrees the camera turned between two frames (NaN when the motion cannot be measured)."""
    import cv2

    corners = cv2.goodFeaturesToTrack(prev, maxCorners=300, qualityLevel=0.01, minDistance=6)
    if corners is None or len(corners) < 8:
        return math.nan
    moved, status, _ = cv2.calcOpticalFlowPyrLK(prev, gray, corners, None, winSize=(21, 21), maxLevel=3)
    good = status.reshape(-1) == 1
    if good.sum() < 8:
        return math.nan
    matrix, _ = cv2.estimateAffinePartial2D(corners[good], moved[good], method=cv2.RANSAC,
                                            ransacReprojThreshold=2.0)
    if matrix is None:
        return math.nan
    h, w = prev.shape
    centre = np.array([w / 2, h / 2, 1.0])
    shift = matrix @ centre - centre[:2]
    turn = math.atan2(matrix[1, 0], matrix[0, 0])
    return math.degrees(math.hypot(math.hypot(*shift) / focal, turn))


def camera_angles(log: LogContent):
    """(t, roll, pitch, yaw unwrapped) of the camera in the world from the log, and what they are."""
    if log.gimbal:
        t = np.array([g.t for g in log.gimbal])
        yaw = np.unwrap([g.yaw_deg for g in log.gimbal], period=360.0)
        what = "gimbal angles"
        if log.aircraft:
            yaw = yaw + aircraft_yaw_at(log.aircraft, t)
            what = "gimbal angles plus the aircraft's yaw"
        return t, np.array([g.roll_deg for g in log.gimbal]), np.array([g.pitch_deg for g in log.gimbal]), yaw, what
    if log.aircraft:
        t = np.array([a.t for a in log.aircraft])
        return (t, np.array([a.roll_deg for a in log.aircraft]), np.array([a.pitch_deg for a in log.aircraft]),
                np.unwrap([a.yaw_deg for a in log.aircraft], period=360.0),
                "the aircraft's attitude (a camera fixed to the airframe)")
    return None


def angular_speed(t, roll, pitch, yaw, starts: np.ndarray, period: float) -> np.ndarray:
    """|ω| in deg/s over [start, start + period] from Z-Y-X Euler angles (degrees) sampled at ``t``."""
    def at(q):
        return np.interp(q, t, roll), np.interp(q, t, pitch), np.interp(q, t, yaw)

    r0, p0, y0 = at(starts)
    r1, p1, y1 = at(starts + period)
    dr, dp, dy = (r1 - r0) / period, (p1 - p0) / period, (y1 - y0) / period
    sin_pitch = np.sin(np.radians((p0 + p1) / 2))
    return np.sqrt(np.maximum(dr * dr + dp * dp + dy * dy - 2 * dr * dy * sin_pitch, 0.0))


# --- the search -------------------------------------------------------------------------------


def ncc_valid(long: np.ndarray, short: np.ndarray) -> np.ndarray:
    """Pearson correlation of ``short`` with every window of ``long`` of its length (FFT)."""
    n = len(short)
    s = short - short.mean()
    s_norm = np.sqrt((s * s).sum())
    size = 1 << int(math.ceil(math.log2(len(long) + n)))
    num = np.fft.irfft(np.fft.rfft(long, size) * np.conj(np.fft.rfft(s, size)), size)[:len(long) - n + 1]
    sums = np.concatenate([[0.0], np.cumsum(long)])
    squares = np.concatenate([[0.0], np.cumsum(long * long)])
    window = sums[n:] - sums[:-n]
    var = (squares[n:] - squares[:-n]) - window * window / n
    denom = np.sqrt(np.maximum(var, 0.0)) * s_norm
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(denom > 1e-9, num / denom, 0.0)


def log_speed_at(angles, starts: np.ndarray, period: float) -> np.ndarray:
    """``angular_speed`` at interval starts, NaN for intervals not inside the log's span."""
    t = angles[0]
    speed = angular_speed(*angles[:4], starts, period)
    return np.where((starts >= t[0]) & (starts + period <= t[-1]), speed, np.nan)


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 8:
        return 0.0
    a, b = a[ok] - a[ok].mean(), b[ok] - b[ok].mean()
    denom = math.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / denom) if denom > 1e-12 else 0.0


def coarse_search(starts, video, angles, period: float):
    """(candidate offsets, correlations) on a grid of period / GRID over every full placement."""
    t, roll, pitch, yaw = angles
    step = period / GRID
    video = np.where(np.isfinite(video), video, np.nanmean(video))
    span_video = starts[-1] - starts[0]
    grid = np.arange(t[0], t[-1] - period + 1e-9, step)
    speed = angular_speed(t, roll, pitch, yaw, grid, period)
    offsets, scores = [], []
    n = len(video)
    if t[-1] - period - t[0] >= span_video:  # the video fits in the log: slide the video along it
        for phase in range(GRID):
            long = speed[phase::GRID]
            if len(long) < n:
                continue
            r = ncc_valid(long, video)
            offsets.append(grid[phase::GRID][:len(r)] - starts[0])
            scores.append(r)
    else:  # a log shorter than the video: slide the log along the video
        for phase in range(GRID):
            short = speed[phase::GRID]
            if len(short) < 8 or len(short) > n:
                continue
            r = ncc_valid(video, short)
            offsets.append(grid[phase] - starts[:len(r)])
            scores.append(r)
    if not offsets:
        return np.empty(0), np.empty(0)
    offsets, scores = np.concatenate(offsets), np.concatenate(scores)
    order = np.argsort(offsets)
    return offsets[order], scores[order]


def estimate_offset(starts: np.ndarray, video_rate: np.ndarray, angles, period: float,
                    signal: str = "log angles") -> OffsetEstimate:
    """The offset S (log = video + S) whose log rotation best matches the video's (module docstring)."""
    t = angles[0]
    none = OffsetEstimate(0.0, 0.0, 0.0, (float(t[0] - starts[-1]) if len(t) else 0.0,
                                          float(t[-1] - starts[0]) if len(t) else 0.0),
                          period / GRID, len(starts), signal, False)
    if len(starts) < 16 or np.sum(np.isfinite(video_rate)) < 16 or np.nanstd(video_rate) < 1e-6:
        none.reason = "the video shows too little measurable camera motion"
        return none
    if len(t) < 4 or t[-1] - t[0] < 4 * period:
        none.reason = "the log's angles span too little time"
        return none
    offsets, scores = coarse_search(starts, video_rate, angles, period)
    if not len(offsets):
        none.reason = "the log and the video cannot overlap"
        return none
    best = int(np.argmax(scores))
    fine = offsets[best] + np.linspace(-period / GRID, period / GRID, 21)
    fine_scores = np.array([_pearson(video_rate, log_speed_at(angles, starts + s, period)) for s in fine])
    k = int(np.argmax(fine_scores))
    offset = float(fine[k])
    if 0 < k < len(fine) - 1:  # a parabola through the peak and its neighbours
        a, b, c = fine_scores[k - 1:k + 2]
        curve = a - 2 * b + c
        if curve < 0:
            offset += 0.5 * (a - c) / curve * (fine[1] - fine[0])
    correlation = float(fine_scores[k])
    away = np.abs(offsets - offset) > max(1.0, 10 * period)
    runner_up = float(scores[away].max()) if away.any() else 0.0
    estimate = OffsetEstimate(float(offset), correlation, runner_up, (float(offsets[0]), float(offsets[-1])),
                              period / GRID, len(starts), signal, True)
    if correlation < MIN_CORRELATION:
        estimate.trusted, estimate.reason = False, f"weak correlation (below {MIN_CORRELATION})"
    elif correlation - runner_up < MIN_MARGIN:
        estimate.trusted, estimate.reason = False, "ambiguous: another offset correlates almost as well"
    return estimate


def estimate_for_source(log: LogContent, video, *, hfov_deg: float | None = None) -> OffsetEstimate:
    """Estimate the offset of ``log`` against an opened ``VideoSource``."""
    angles = camera_angles(log)
    frames = ((r.t, r.data) for r in video.images())
    starts, rates = image_rotation_rate(frames, hfov_deg=hfov_deg)
    period = float(np.median(np.diff(starts))) if len(starts) > 1 else 1.0 / (video.fps or 30.0)
    if angles is None:
        return OffsetEstimate(0.0, 0.0, 0.0, (0.0, 0.0), period / GRID, len(starts), "none", False,
                              "the log has no gimbal or aircraft angles to match the video's motion")
    *series, signal = angles
    return estimate_offset(starts, rates, tuple(series), period, signal)
