"""Where the target is on the ground, step by step (pure, batched over time and over envs).

Every path is centred on the nominal aim point (DESIGN.md) and sized by the training region
(``square_area_m2``, paper: 30 m²):

- ``square``: the paper's test path. Side √area, constant speed, starting at the south-west corner
  and running counter-clockwise (east first).
- ``random``: the paper's training start (§4.5.1), a uniform random point of the region; the
  target then drifts at a constant random velocity (speed uniform in [0, random_speed_max_mps],
  0 = static), reflecting off the region's edges, so a policy also learns to follow slow motion.
- ``circle``: radius √(area/π) (the same area), constant speed, counter-clockwise from east.
- ``figure8``: a lemniscate of Gerono spanning the square's width, at the given mean speed.
- ``recorded``: the real flight's target, reconstructed on the ground from its boxes, gimbal angles
  and altitude (``recorded_tracks``); frames where the detector lost it are interpolated.
- ``wander``: smooth random wandering for training, no dataset needed: x and y each a sum of
  ``WANDER_COMPONENTS`` sinusoids of random phase, their frequencies spread from one lap of the square to 8 times
  that, their amplitudes so that the speed's mean square is ``target_speed_mps``² (`FittedPath.wander`).
- ``fitted``: new trajectories with the recorded target's motion statistics (``FittedPath``): the
  recorded ground tracks' velocity spectrum below ``FITTED_CUTOFF_HZ`` (so the detector's jitter
  stays out), drawn as random-phase sinusoids around
  the nominal aim point: the speed's mean square is the recorded one, acceleration follows from the
  spectrum's shape, turn rate from both; `flightrl fidelity` reports them recorded against drawn.

A mix, ``"square,circle"``: each episode flies one of the named paths, drawn uniformly from its key
(``path_names``). Square, circle, figure-eight and random mix; recorded and fitted do not (each brings its own
tracks or spectrum from the dataset).

By default circle and figure-eight are never trained on: they test generalisation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightrl.dataset import schema
from flightrl.env import camera, noise, spectral

PATHS = ("square", "random", "recorded", "circle", "figure8", "fitted", "wander")
MIXABLE = ("square", "random", "circle", "figure8", "wander")
"""The paths a mix (``"square,circle"``) may name."""
FITTED_CUTOFF_HZ = 1.0
FITTED_COMPONENTS = 48
WANDER_COMPONENTS = 8
WANDER_OCTAVES = 3
"""The wander path's frequencies span 2**3 = 8 times its lowest, one lap of the square."""
_FITTED_PHASES = noise.RESET_COUNTER + 3


def path_names(spec: str) -> tuple[str, ...]:
    """The paths of an ``EnvConfig.path``: one name, or a comma-separated mix of MIXABLE ones (each once)."""
    from flightrl.errors import ConfigError, choice_error

    names = tuple(name.strip() for name in str(spec).split(","))
    for name in names:
        if name not in PATHS:
            raise choice_error("path", name, PATHS + ("a mix such as square,circle",))
    if len(names) > 1:
        bad = [name for name in names if name not in MIXABLE]
        if bad or len(set(names)) < len(names):
            raise ConfigError(f"path {spec!r} cannot be mixed: " + (f"{bad[0]} brings its own tracks from the dataset"
                              if bad else "a path is named twice"), where="path",
                              fix=f"mix distinct paths of: {', '.join(MIXABLE)}")
    return names


def square_path(t_s, *, center, side_m: float, speed_mps: float):
    """(x, y) on the square's perimeter after t_s seconds."""
    lap = 4.0 * side_m
    s = np.asarray(t_s, dtype=np.float64) * speed_mps
    s = s - lap * np.floor(s / lap)  # distance along this lap (np.mod on floats is ~30x slower)
    # Each side adds its own stretch of travel: east, north, west, south.
    east = np.minimum(s, side_m) - np.minimum(np.maximum(s - 2.0 * side_m, 0.0), side_m)
    north = np.minimum(np.maximum(s - side_m, 0.0), side_m) - np.maximum(s - 3.0 * side_m, 0.0)
    return center[0] - side_m / 2.0 + east, center[1] - side_m / 2.0 + north


def _reflect(x, lo: float, hi: float):
    """Fold an unbounded coordinate into [lo, hi] as a ball bouncing between two walls."""
    span = hi - lo
    m = (x - lo) - 2.0 * span * np.floor((x - lo) / (2.0 * span))
    return lo + np.where(m > span, 2.0 * span - m, m)


def random_path(t_s, *, center, side_m: float, start_xy, velocity_xy):
    """(x, y) of a target starting at start_xy (…, 2), moving at velocity_xy (…, 2), reflected in the region."""
    t_s = np.asarray(t_s, dtype=np.float64)
    half = side_m / 2.0
    x = _reflect(start_xy[..., 0] + velocity_xy[..., 0] * t_s, center[0] - half, center[0] + half)
    y = _reflect(start_xy[..., 1] + velocity_xy[..., 1] * t_s, center[1] - half, center[1] + half)
    return x, y


def random_start(u_x, u_y, u_heading, u_speed, *, center, side_m: float, max_speed_mps: float):
    """Start point and velocity of the ``random`` path from four uniforms in [0, 1)."""
    start = np.stack([center[0] + (u_x - 0.5) * side_m, center[1] + (u_y - 0.5) * side_m], -1)
    heading, speed = 2.0 * np.pi * u_heading, u_speed * max_speed_mps
    return start, np.stack([speed * np.cos(heading), speed * np.sin(heading)], -1)


def circle_path(t_s, *, center, radius_m: float, speed_mps: float):
    angle = np.asarray(t_s, dtype=np.float64) * (speed_mps / radius_m)
    return center[0] + radius_m * np.cos(angle), center[1] + radius_m * np.sin(angle)


def _figure8_length(half_width: float) -> float:
    phi = np.linspace(0.0, 2.0 * np.pi, 2001)
    x, y = half_width * np.sin(phi), half_width * np.sin(phi) * np.cos(phi)
    return float(np.sum(np.hypot(np.diff(x), np.diff(y))))


def figure8_path(t_s, *, center, side_m: float, speed_mps: float):
    """Lemniscate of Gerono, x = a sin φ, y = a sin φ cos φ, a = side/2, φ advancing at the mean speed."""
    a = side_m / 2.0
    phi = np.asarray(t_s, dtype=np.float64) * (2.0 * np.pi * speed_mps / _figure8_length(a))
    return center[0] + a * np.sin(phi), center[1] + a * np.sin(phi) * np.cos(phi)


def square_side(area_m2: float) -> float:
    return math.sqrt(area_m2)


@dataclass
class RecordedTrack:
    """One dataset episode's target on the ground, with the pose the gimbal started in."""

    episode: int
    xy: np.ndarray
    """(frames, 2) ground position, metres (drone at the origin, hovering at the altitude)."""
    start_yaw_deg: float
    start_pitch_deg: float


def reconstruct_ground_track(target: np.ndarray, state: np.ndarray, *, altitude_m: float, hfov_deg: float,
                             width: int, height: int) -> np.ndarray | None:
    """(frames, 2) ground positions of the boxed target through camera.pixel_ray_to_ground, or None.

    Frames without a box, or whose ray misses the ground, are interpolated linearly between the
    nearest good frames (held at the ends). None when fewer than 2 frames are usable.
    """
    f_px = camera.focal_px(width, hfov_deg)
    u, v = target[:, schema.TX] * width, target[:, schema.TY] * height
    cam = np.broadcast_to(np.array([0.0, 0.0, altitude_m]), (len(target), 3))
    xy, hits = camera.pixel_ray_to_ground(u, v, cam, state[:, 0], state[:, 1], f_px, width, height)
    good = np.flatnonzero((target[:, schema.TVIS] > 0) & hits)
    if len(good) < 2:
        return None
    frames = np.arange(len(target))
    return np.stack([np.interp(frames, good, xy[good, 0]), np.interp(frames, good, xy[good, 1])], -1)


def recorded_tracks(flight, *, altitude_m: float | None = None, hfov_deg: float | None = None) -> list[RecordedTrack]:
    """The ground tracks of every dataset episode with at least two usable boxes, each reconstructed at its own
    flight's altitude and field of view (``flight.episode_record``) unless ``altitude_m`` / ``hfov_deg`` are given."""
    tracks = []
    for ep in range(flight.num_episodes):
        rows = flight.episode(ep)
        record = flight.episode_record(ep)
        xy = reconstruct_ground_track(flight.target[rows], flight.state[rows],
                                      altitude_m=record.altitude_m if altitude_m is None else altitude_m,
                                      hfov_deg=record.camera.hfov_deg if hfov_deg is None else hfov_deg,
                                      width=flight.width, height=flight.height)
        if xy is not None:
            yaw, pitch = (float(a) for a in flight.state[rows][0])
            tracks.append(RecordedTrack(ep, xy, yaw, pitch))
    return tracks


def lowpass(xy: np.ndarray, fps: float, cutoff_hz: float = FITTED_CUTOFF_HZ) -> np.ndarray:
    """(n, 2) with everything above ``cutoff_hz`` taken out (FFT of the track mirrored at both ends)."""
    n = len(xy)
    padded = np.concatenate([xy[::-1], xy, xy[::-1]])
    spec = np.fft.rfft(padded, axis=0)
    spec[np.fft.rfftfreq(len(padded), 1.0 / fps) > cutoff_hz] = 0.0
    return np.fft.irfft(spec, len(padded), axis=0)[n:2 * n]


@dataclass(frozen=True)
class FittedPath:
    """Path ``fitted``: x and y around the centre as sums of sinusoids with the recorded tracks' velocity spectrum."""

    hz: np.ndarray
    """(2, K) component centre frequencies (x, y)."""
    amp: np.ndarray
    """(2, K) amplitudes (m); a band's power is amp² / 2."""
    width_hz: np.ndarray
    """(2, K) each component's band: its frequency is drawn inside it."""

    @classmethod
    def from_tracks(cls, tracks: list[RecordedTrack], fps: float) -> FittedPath:
        """The recorded tracks' velocity spectrum (pooled, weighted by length) below FITTED_CUTOFF_HZ, as positions.

        Each track's spectrum is the periodogram of its whole low-passed velocity (Hann window), scaled so
        that its power is the velocity's mean square (its mean included: a track shorter than its
        own slow wander keeps its speed, in its lowest bins). A velocity component of amplitude a at
        f is a position component of amplitude a / (2π f).
        """
        longest = max(len(t.xy) for t in tracks) - 1
        grid = np.fft.rfftfreq(max(longest, 2), 1.0 / fps)
        total, weight = np.zeros((2, len(grid))), 0
        for t in tracks:
            velocity = np.diff(lowpass(t.xy, fps), axis=0) * fps
            if len(velocity) < 2:
                continue
            freq, psd = spectral.welch(velocity.T, fps, len(velocity))
            psd = np.where(freq <= FITTED_CUTOFF_HZ, psd, 0.0)
            psd[:, 0] = 0.0
            kept = psd.sum(-1) * (freq[1] - freq[0])
            psd = psd * (np.mean(velocity ** 2, 0) / np.maximum(kept, 1e-300))[:, None]
            total += np.stack([np.interp(grid, freq, psd[j]) for j in range(2)]) * len(velocity)
            weight += len(velocity)
        parts = [spectral.components(grid, total[j] / max(weight, 1), FITTED_COMPONENTS) for j in range(2)]
        keep = max(1, int(np.sum(parts[0][0] - parts[0][2] / 2 <= FITTED_CUTOFF_HZ)))
        hz = np.stack([p[0][:keep] for p in parts])
        return cls(hz=hz, amp=np.stack([p[1][:keep] for p in parts]) / (2.0 * np.pi * hz),
                   width_hz=np.stack([p[2][:keep] for p in parts]))

    @classmethod
    def wander(cls, side_m: float, speed_mps: float) -> FittedPath:
        """Path ``wander``: per axis, WANDER_COMPONENTS bands log-spaced from one lap of the square (speed / 4 side)
        over WANDER_OCTAVES octaves, each frequency drawn inside its band, each carrying an equal share of the
        speed's mean square (speed² / 2 per axis): a component of speed amplitude v at f moves v / (2π f)."""
        edges = speed_mps / (4.0 * side_m) * np.power(2.0, np.linspace(0.0, WANDER_OCTAVES, WANDER_COMPONENTS + 1))
        hz = np.sqrt(edges[:-1] * edges[1:])
        amp = speed_mps / np.sqrt(WANDER_COMPONENTS) / (2.0 * np.pi * hz)
        return cls(hz=np.stack([hz, hz]), amp=np.stack([amp, amp]), width_hz=np.stack([np.diff(edges)] * 2))

    def xy(self, key, t_s, *, center):
        """(x, y) at times ``t_s`` of the episode(s) keyed ``key`` (one key, or one per env)."""
        offset = spectral.sinusoid_sum(self.amp, self.hz, self.width_hz, key, _FITTED_PHASES, t_s)
        return center[0] + offset[..., 0], center[1] + offset[..., 1]
