"""Put every stream of a recording on one dataset clock, and say how well they lined up.

A LeRobot dataset has one integer frame rate; a recording has a camera that runs at roughly
that rate plus gimbal, command and detection streams at their own rates and offsets. This
module decides, with pure numpy over timestamps, which camera frame each dataset tick shows and
what the other streams said at that moment:

- the **clock**: ticks every ``1 / fps`` seconds from the first frame of each episode; ``fps``
  defaults to the camera's median rate, rounded (LeRobot needs an integer);
- **image**: each tick takes the nearest camera frame; a tick whose nearest frame is further
  than the tolerance is dropped (the camera skipped frames there);
- **episodes**: a camera gap longer than ``gap_s`` ends one episode and starts the next;
- **gimbal**: angles interpolated linearly at the chosen frame's time, yaw unwrapped first so
  that 179° → −179° passes through 180°, not through 0°;
- **aircraft** (where the source has the aircraft's attitude): roll, pitch, yaw interpolated the
  same way (yaw unwrapped, like the gimbal's);
- **command**: the command in effect for most of the step that follows the frame: the latest one
  at or before the frame's time plus half a dataset period, if no older than its tolerance (a rate
  command is a set-point held until the next one). A tracker commands after it sees a frame (the
  sample flight's 0.3 of a frame later), so this pairs each observation with what was done about it,
  as the env's step and the offline transitions pair them; the latest command at or before the
  frame itself would be the answer to the frame before;
- **detections**: the detection of the same camera frame (stamps within 1 ms), else the nearest
  one within the tolerance; otherwise the tick has none.

All streams are matched at the chosen *frame's* time (what the image shows), not at the tick's.
The per-stream report (``StreamSync``) is printed by ``flightrl ingest`` and saved in
``meta/flightrl.json``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from flightrl.dataset.metadata import StreamSync, SyncInfo
from flightrl.errors import SourceError
from flightrl.ingest.records import AttitudeRecord, CommandRecord, DetectionRecord, GimbalRecord

SAME_FRAME_S = 1e-3
"""A detection stamped within this of a camera frame came from that frame."""


@dataclass
class SyncConfig:
    fps: float | None = None
    """Dataset frame rate; None: the camera's median rate, rounded to an integer."""
    tolerance_s: float | None = None
    """Image and detection match tolerance; None: half the camera's median frame period."""
    gap_s: float | None = None
    """A camera gap longer than this starts a new episode; None: max(1 s, 5 camera periods)."""
    command_tolerance_s: float | None = None
    """How old a held command may be; None: 1.5 command periods, at least ``tolerance_s``."""


@dataclass
class SyncResult:
    """One row per dataset frame (kept tick), in time order, plus the report."""

    fps: int
    tolerance_s: float
    gap_s: float
    tick_time: np.ndarray
    """(N,) float64: the tick's time on the recording clock."""
    frame_index: np.ndarray
    """(N,) int64: which camera frame (index in the order the source yields them)."""
    frame_time: np.ndarray
    """(N,) float64: that frame's time."""
    episode: np.ndarray
    """(N,) int64: episode index, 0, 1, ... in time order."""
    angles: np.ndarray | None
    """(N, 2) float64 yaw (unwrapped), pitch in degrees; None without a gimbal stream."""
    command: np.ndarray | None
    """(N, 2) float64 yaw, pitch rate in deg/s (0 where no command was valid); None without commands."""
    command_valid: np.ndarray | None
    """(N,) bool: a command within its tolerance existed at this frame."""
    detection_index: np.ndarray | None
    """(N,) int64 index into the detection records, −1 where none matched; None without detections."""
    streams: dict[str, StreamSync] = field(default_factory=dict)
    aircraft: np.ndarray | None = None
    """(N, 3) float64 aircraft roll, pitch, yaw (unwrapped) in degrees; None without an attitude stream."""
    video_offset: dict | None = None
    """The video–log offset used (given or estimated), for a flight log paired with a video."""

    @property
    def num_frames(self) -> int:
        return len(self.tick_time)

    @property
    def num_episodes(self) -> int:
        return int(self.episode.max()) + 1 if len(self.episode) else 0

    def episode_slices(self) -> list[slice]:
        """Row ranges of each episode (rows are sorted by episode)."""
        starts = np.flatnonzero(np.diff(self.episode, prepend=-1))
        stops = np.append(starts[1:], len(self.episode))
        return [slice(int(a), int(b)) for a, b in zip(starts, stops, strict=True)]

    def info(self) -> SyncInfo:
        return SyncInfo(fps=float(self.fps), tolerance_s=self.tolerance_s, gap_s=self.gap_s, streams=self.streams,
                        video_offset=self.video_offset)


# --- small pure functions --------------------------------------------------------------------


def median_rate(times: np.ndarray) -> float:
    """Median message rate in Hz of sorted timestamps (0 when fewer than two distinct)."""
    dt = np.diff(np.asarray(times, dtype=np.float64))
    dt = dt[dt > 0]
    return float(1.0 / np.median(dt)) if len(dt) else 0.0


def split_episodes(times: np.ndarray, gap_s: float) -> np.ndarray:
    """Episode index of each sorted timestamp: a gap longer than ``gap_s`` starts a new one."""
    return np.concatenate([[0], np.cumsum(np.diff(times) > gap_s)]).astype(np.int64)


def nearest_index(times: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Index of the nearest of sorted ``times`` to each query (ties go to the earlier one)."""
    right = np.clip(np.searchsorted(times, query), 1, len(times) - 1)
    left = right - 1
    take_right = np.abs(times[right] - query) < np.abs(query - times[left])
    return np.where(take_right, right, left) if len(times) > 1 else np.zeros(len(query), np.int64)


def previous_index(times: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Index of the latest of sorted ``times`` at or before each query; −1 where there is none."""
    return np.searchsorted(times, query, side="right") - 1


def interpolate_angles(times: np.ndarray, yaw_deg: np.ndarray, pitch_deg: np.ndarray,
                       query: np.ndarray) -> np.ndarray:
    """(len(query), 2) yaw, pitch at the query times: linear, yaw unwrapped, ends held."""
    yaw = np.unwrap(yaw_deg, period=360.0)
    return np.stack([np.interp(query, times, yaw), np.interp(query, times, pitch_deg)], axis=1)


def stream_report(messages: int, dt: np.ndarray, matched: np.ndarray, stale: np.ndarray | None = None,
                  ) -> StreamSync:
    """Report of one stream: ``dt`` is each kept tick's |time offset| to the message it used
    (NaN where there was none); ``matched`` marks offsets within the tolerance; ``stale``
    marks unmatched ticks that still got a value (interpolated across a gap or held)."""
    dt = np.abs(np.asarray(dt, dtype=np.float64))
    used = dt[np.isfinite(dt)]
    stale = np.zeros_like(matched) if stale is None else stale & ~matched
    n = len(matched)
    return StreamSync(
        messages=int(messages), matched=int(matched.sum()),
        match_rate=float(matched.mean()) if n else 0.0,
        dt_median_s=float(np.median(used)) if len(used) else 0.0,
        dt_p95_s=float(np.percentile(used, 95)) if len(used) else 0.0,
        dt_max_s=float(used.max()) if len(used) else 0.0,
        stale=int(stale.sum()), missing=int((~matched & ~stale).sum()),
    )


# --- the clock ---------------------------------------------------------------------------------


def build_clock(frame_times: np.ndarray, fps: int, tolerance_s: float, gap_s: float):
    """Ticks per episode and the nearest frame of each; ticks without a frame within tolerance dropped.

    ``frame_times`` sorted. Returns (tick_time, frame position in ``frame_times``, episode,
    ticks made in total).
    """
    episode_of_frame = split_episodes(frame_times, gap_s)
    ticks, episodes = [], []
    for ep in range(int(episode_of_frame[-1]) + 1):
        seg = frame_times[episode_of_frame == ep]
        # Ticks from the episode's first frame to its last, inclusive (a hair of slack for rounding).
        n = int(np.floor((seg[-1] - seg[0]) * fps + 1e-6)) + 1
        ticks.append(seg[0] + np.arange(n) / fps)
        episodes.append(np.full(n, ep, np.int64))
    tick_time, episode = np.concatenate(ticks), np.concatenate(episodes)
    nearest = nearest_index(frame_times, tick_time)
    dt = np.abs(frame_times[nearest] - tick_time)
    # A tick may only take a frame of its own episode; the nearest always is (gaps exceed tolerance).
    keep = (dt <= tolerance_s + 1e-9) & (episode_of_frame[nearest] == episode)
    made = len(tick_time)
    # Renumber episodes that lost every tick, so indices stay 0, 1, 2, ...
    _, episode = np.unique(episode[keep], return_inverse=True)
    return tick_time[keep], nearest[keep], episode.astype(np.int64), made


def match_aircraft(aircraft: Sequence[AttitudeRecord], frame_time: np.ndarray, tolerance: float):
    """(N, 3) roll, pitch, yaw (unwrapped) at the frames' times, and the stream's report."""
    a = sorted(aircraft, key=lambda r: r.t)
    at = np.array([r.t for r in a])
    yaw = np.unwrap(np.array([r.yaw_deg for r in a]), period=360.0)
    values = np.stack([np.interp(frame_time, at, np.array([r.roll_deg for r in a])),
                       np.interp(frame_time, at, np.array([r.pitch_deg for r in a])),
                       np.interp(frame_time, at, yaw)], axis=1)
    dt = at[nearest_index(at, frame_time)] - frame_time
    matched = np.abs(dt) <= tolerance + 1e-9
    inside = (frame_time >= at[0]) & (frame_time <= at[-1])
    return values, stream_report(len(a), dt, matched, stale=inside)


def command_time(frame_time, fps: float):
    """When a frame's command is read: the middle of the step the frame starts (module docstring)."""
    return frame_time + 0.5 / fps


def synchronize(image_times: Sequence[float] | np.ndarray, *, gimbal: Sequence[GimbalRecord] = (),
                commands: Sequence[CommandRecord] = (), detections: Sequence[DetectionRecord] = (),
                aircraft: Sequence[AttitudeRecord] = (), config: SyncConfig | None = None,
                where: str = "image topic") -> SyncResult:
    """Align gimbal, command and detection records to the camera frames on one dataset clock."""
    config = config or SyncConfig()
    raw_times = np.asarray(image_times, dtype=np.float64)
    if len(raw_times) == 0:
        raise SourceError("no camera frames", where=where, fix="choose the camera topic with --image-topic")
    order = np.argsort(raw_times, kind="stable")  # sources yield in log order; stamps may jitter
    frame_times = raw_times[order]

    camera_rate = median_rate(frame_times)
    fps = config.fps if config.fps is not None else round(camera_rate)
    if not fps or fps <= 0 or abs(fps - round(fps)) > 1e-6:
        raise SourceError(
            f"cannot choose a frame rate (camera median rate {camera_rate:.3f} Hz, fps {fps})", where=where,
            fix="pass --fps with a positive integer rate")
    fps = int(round(fps))
    camera_period = 1.0 / camera_rate if camera_rate > 0 else 1.0 / fps
    tolerance = config.tolerance_s if config.tolerance_s is not None else 0.5 * camera_period
    gap_s = config.gap_s if config.gap_s is not None else max(1.0, 5.0 * camera_period)

    tick_time, pos, episode, ticks_made = build_clock(frame_times, fps, tolerance, gap_s)
    frame_time = frame_times[pos]
    image_dt = frame_time - tick_time
    kept = np.ones(len(tick_time), bool)
    streams = {"image": stream_report(len(frame_times), image_dt, kept)}
    # Ticks dropped for want of a frame count as missing image ticks.
    streams["image"].missing = int(ticks_made - len(tick_time))
    streams["image"].match_rate = float(len(tick_time) / ticks_made)

    angles = None
    if len(gimbal):
        g = sorted(gimbal, key=lambda r: r.t)
        gt = np.array([r.t for r in g])
        angles = interpolate_angles(gt, np.array([r.yaw_deg for r in g]), np.array([r.pitch_deg for r in g]),
                                    frame_time)
        near = nearest_index(gt, frame_time)
        dt = gt[near] - frame_time
        matched = np.abs(dt) <= tolerance + 1e-9
        inside = (frame_time >= gt[0]) & (frame_time <= gt[-1])  # interpolated, not held at an end
        streams["gimbal"] = stream_report(len(g), dt, matched, stale=inside)

    command = command_valid = None
    if len(commands):
        c = sorted(commands, key=lambda r: r.t)
        ct = np.array([r.t for r in c])
        rates = np.array([[r.yaw_rate_dps, r.pitch_rate_dps] for r in c], dtype=np.float64)
        cmd_tol = config.command_tolerance_s
        if cmd_tol is None:
            rate = median_rate(ct)
            cmd_tol = max(tolerance, 1.5 / rate) if rate > 0 else tolerance
        during = command_time(frame_time, fps)
        prev = previous_index(ct, during + 1e-9)
        has_prev = prev >= 0
        age = np.where(has_prev, during - ct[np.maximum(prev, 0)], np.nan)
        command_valid = has_prev & (age <= cmd_tol + 1e-9)
        command = np.where(command_valid[:, None], rates[np.maximum(prev, 0)], 0.0)
        streams["command"] = stream_report(len(c), age, command_valid, stale=has_prev)

    detection_index = None
    if len(detections):
        d_order = np.argsort([r.t for r in detections], kind="stable")
        dt_times = np.array([detections[i].t for i in d_order])
        near = nearest_index(dt_times, frame_time)
        dt = dt_times[near] - frame_time
        # Same frame (≤ 1 ms) always counts, even when the tolerance is set tighter than that.
        matched = (np.abs(dt) <= max(tolerance, SAME_FRAME_S) + 1e-9)
        detection_index = np.where(matched, d_order[near], -1).astype(np.int64)
        streams["detections"] = stream_report(len(detections), np.where(matched, dt, np.nan), matched)

    aircraft_values = None
    if len(aircraft):
        aircraft_values, streams["aircraft"] = match_aircraft(aircraft, frame_time, tolerance)

    return SyncResult(fps=fps, tolerance_s=float(tolerance), gap_s=float(gap_s), tick_time=tick_time,
                      frame_index=order[pos].astype(np.int64), frame_time=frame_time, episode=episode,
                      angles=angles, command=command, command_valid=command_valid,
                      detection_index=detection_index, streams=streams, aircraft=aircraft_values)


def finite_difference_rates(tick_time: np.ndarray, angles: np.ndarray, episode: np.ndarray) -> np.ndarray:
    """(N, 2) deg/s: central differences of the (unwrapped) angles within each episode, one-sided
    at its ends; 0 for an episode of one frame."""
    rates = np.zeros_like(angles, dtype=np.float64)
    for ep in np.unique(episode):
        rows = np.flatnonzero(episode == ep)
        if len(rows) >= 2:
            rates[rows] = np.gradient(angles[rows], tick_time[rows], axis=0)
    return rates


STALE_NOTE_SHARE = 0.1
"""A stream whose values are held or interpolated across gaps on more than this share of the frames is said."""


def stale_notes(streams: dict[str, StreamSync]) -> list[str]:
    """One line per stream whose values were held or interpolated across gaps on many frames: a sparse log
    (two telemetry rows a minute apart still "cover" the video) deserves a word, not silence."""
    notes = []
    for role, s in streams.items():
        frames = s.matched + s.stale + s.missing
        if frames and s.stale > STALE_NOTE_SHARE * frames:
            notes.append(f"{role}: {s.stale} of {frames} frames have no sample within the tolerance (the nearest up "
                         f"to {s.dt_max_s:.2f} s away): their values are held or interpolated across the gaps; check "
                         "the log's rate, or its time offset (--video-offset)")
    return notes


def format_report(streams: dict[str, StreamSync], topics: dict[str, str | None] | None = None) -> str:
    """The sync report as an aligned text table, one stream per row."""
    header = f"{'stream':<11}{'topic':<34}{'msgs':>7}{'matched':>9}{'rate':>8}" \
             f"{'|dt| med':>10}{'p95':>9}{'max':>9}{'stale':>7}{'missing':>9}"
    lines = [header]
    for role, s in streams.items():
        topic = (topics or {}).get(role) or "-"
        topic = topic if len(topic) <= 32 else "…" + topic[-31:]
        lines.append(f"{role:<11}{topic:<34}{s.messages:>7}{s.matched:>9}{s.match_rate:>8.1%}"
                     f"{s.dt_median_s * 1e3:>8.1f}ms{s.dt_p95_s * 1e3:>7.1f}ms{s.dt_max_s * 1e3:>7.1f}ms"
                     f"{s.stale:>7}{s.missing:>9}")
    return "\n".join(lines)
