"""The embedded sample flight: a small, synthetic but realistic ROS2 bag that `flightrl demo` ingests.

No public recording holds a gimbal camera, gimbal angles and detections in one file, so flightrl
renders one. The scene follows docs/DESIGN.md exactly, so every value in the bag is known:

- the ground (z = 0) is a procedural texture: grass, dirt patches, an asphalt road with lane lines,
  a gravel path and a few bushes, so that the perspective warp of a moving camera is visible (its
  colours are a `GroundStyle`: ``meadow`` here; `flightrl.fleet_flights` renders the others);
- an **H landing pad** (a dark disc with a wide white rim and a big white H, 1.5 m across; the
  paper's target, §3.2, is 1.1 m) wanders slowly over the ground;
- the drone hovers at ~10 m; wind makes its position drift (an Ornstein-Uhlenbeck process) and the
  stabiliser leaves a small high-frequency shake on the camera angles;
- a 2-axis gimbal (yaw positive right, pitch negative down, nominal −60°) is driven by an onboard
  tracker: a proportional rate command on the detected box's angular offset, applied after the
  detector's latency through a first-order rate response. Its gain is that of a working tracker
  (the pad stays within ~10 px of the centre), because the recording is also the offline data
  `flightrl train` seeds its buffer with, and flight logs worth learning from come from gimbals
  that tracked. Another **pilot** may fly instead (``SampleFlightConfig.pilot``, `make_pilot`):
  ``pid-ff``, flightrl's PID+FF controller with saved gains on exactly the observation the offline
  transitions rebuild from the recording (an expert demonstration whose actions a test can replay),
  or ``poor``, a sluggish, noisy tracker (a mediocre one); the scene is the seed's whoever flies;
- each camera frame is the ground texture warped through the pinhole homography of DESIGN.md
  (rendered at 2× and area-averaged, so far ground does not alias), plus a little sensor noise;
- the onboard detector reports the true pad box with jitter, size noise, confidence 0.6–0.95,
  misses in short runs (~7 %) and a rare low-confidence false positive elsewhere.

Topics of the bag (ROS2, MCAP storage by default):

| topic | type | content |
|---|---|---|
| ``/camera/image/compressed`` | sensor_msgs/msg/CompressedImage | JPEG frames, ``fps`` Hz |
| ``/gimbal/angles`` | geometry_msgs/msg/Vector3Stamped | (x, y, z) = (roll, pitch, yaw) in **radians**, 2×fps Hz |
| ``/gimbal/cmd_rate`` | geometry_msgs/msg/Vector3Stamped | (x, y, z) = (roll, pitch, yaw) **rate** in **rad/s** |
| ``/detections`` | vision_msgs/msg/Detection2DArray | class_id ``landing_pad``, pixel boxes, every frame |

The gimbal angles are stored in DESIGN.md's convention, only in radians: pitch negative looking down,
yaw positive turning right (clockwise seen from above), roll always 0 (the model has no roll), so
``degrees(vector.y)`` is the dataset's pitch and ``degrees(vector.z)`` its yaw, with no sign flips.
The rate commands use the same layout, signs and SI units (rad/s; roll rate always 0): one rule
for every Vector3Stamped, which is how ``flightrl.ingest.messages`` reads them (radians unless a
value exceeds 2π), so the dataset's ``action`` is ``degrees((vector.z, vector.y))`` in deg/s.
Pixel coordinates are continuous (the image spans 0…W, 0…H; its centre is (W/2, H/2)), the same as
DESIGN.md's projection formula. Everything is drawn from one seed: the same arguments give
byte-identical bags.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import cv2
import numpy as np

from flightrl.agents.pid import PIDController, PIDGains
from flightrl.dataset.metadata import GimbalInfo
from flightrl.dataset.schema import TVIS
from flightrl.env.camera import focal_px, ground_to_image_homography, project
from flightrl.env.observation import observation
from flightrl.errors import ConfigError, reason

SAMPLE_VERSION = "v2"
"""Bump when the rendering changes, so cached sample flights are regenerated."""

TRUTH_FILE = "sample_truth.json"
PAD_CLASS = "landing_pad"

IMAGE_TOPIC = "/camera/image/compressed"
GIMBAL_TOPIC = "/gimbal/angles"
COMMAND_TOPIC = "/gimbal/cmd_rate"
DETECTIONS_TOPIC = "/detections"
TOPICS = {"image": IMAGE_TOPIC, "gimbal": GIMBAL_TOPIC, "command": COMMAND_TOPIC, "detections": DETECTIONS_TOPIC}

START_TIME_NS = 1_700_000_000 * 10**9
"""Recording clock at the first frame (a fixed epoch, so the bag is reproducible)."""

PILOTS = ("tracker", "pid-ff", "poor")
"""Who can fly the sample flight's gimbal (``SampleFlightConfig.pilot``); ``tracker`` is the default."""
PILOT_FIELDS = ("pilot", "pilot_gains", "pilot_max_rate_dps", "poor_gain", "poor_noise_dps")



def vision_msgs_typestore():
    """rosbags' ROS 2 Humble typestore with vision_msgs 4.x (Detection2DArray and its parts) registered."""
    from flightrl.ingest.sources.rostypes import make_typestore

    return make_typestore(ros1=False)


# --------------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SampleFlightConfig:
    """Everything that shapes the sample flight; the seed draws all the randomness."""

    seconds: float = 60.0
    fps: int = 15
    width: int = 640
    height: int = 320
    seed: int = 0

    hfov_deg: float = 80.0
    """Horizontal field of view (the dataset default, so ingest needs no flag)."""
    altitude_m: float = 10.0
    nominal_pitch_deg: float = -60.0
    pad_diameter_m: float = 1.5
    """The paper's H icon is 110 cm across; 1.5 m (a common pad size) keeps it ~50 px wide at 640 px."""
    pad_amplitude_m: tuple[float, float] = (2.0, 1.2)
    """Half-extent of the pad's slow Lissajous wander along x (east) and y (north)."""
    pad_periods_s: tuple[float, float] = (16.0, 11.0)

    drift_std_m: tuple[float, float, float] = (0.5, 0.5, 0.15)
    """Stationary std of the wind-driven hover drift along x, y, z."""
    drift_time_constant_s: float = 4.0
    shake_deg: float = 0.12
    """Amplitude of each of the three sinusoids (2–7 Hz) of residual camera shake, per axis."""

    tracker_gain: float = 6.0
    """Rate command per degree of angular error (1/s). v1 used 1.2, a sluggish loop: a policy cloned from
    it scored 601 m on validation (the tuned PID ~100) and seeding from it slowed learning (README)."""
    tracker_min_confidence: float = 0.5
    max_rate_dps: float = 60.0
    """The tracker's command limit (the pid-ff pilot's is its output limit × pilot_max_rate_dps)."""
    rate_time_constant_s: float = 0.15
    """First-order lag of the gimbal's rate response to a command."""
    pitch_limits_deg: tuple[float, float] = (-110.0, 70.0)
    gimbal_rate_factor: int = 2
    """Gimbal angles are published (and simulated) this many times per camera frame."""

    miss_start_p: float = 0.04
    """Chance per frame that a run of misses starts; with miss_continue_p the miss rate is ~7 %."""
    miss_continue_p: float = 0.5
    false_positive_p: float = 0.01
    center_jitter_px: float = 1.2
    """Std of the white part of the box-centre jitter; a slow bias of center_bias_px adds to it."""
    center_bias_px: float = 0.8
    size_noise: float = 0.03
    """Relative std of the reported box width and height."""
    detector_latency_frames: float = 0.3
    """Detection (and the rate command that answers it) follows its image by this share of a frame
    period: a fast onboard detector, done well before the next frame."""
    image_latency_s: float = 0.02

    pilot: str = "tracker"
    """Who commands the gimbal (`PILOTS`): ``tracker`` the onboard proportional law above; ``pid-ff`` flightrl's
    PID+FF controller on the observation the dataset will hold, gains from ``pilot_gains``; ``poor`` a sluggish,
    noisy tracker (a mediocre demonstrator, ``poor_gain`` and ``poor_noise_dps``)."""
    pilot_gains: str | None = None
    """pid-ff: a JSON file of PID gains: the pid.json of `flightrl train --controller pid-ff --out RUN`, a
    cached one under ~/.cache/flightrl/pid/, or a bare `PIDGains` dict."""
    pilot_max_rate_dps: float = GimbalInfo.max_rate_dps
    """The rate of a pid-ff action of 1: what `flightrl ingest` records as the gimbal's maximum rate and divides
    the commands by, so the dataset's action is the pilot's own (not ``max_rate_dps``, the tracker's clip)."""
    poor_gain: float = 1.2
    """The poor pilot's gain (1/s): v1's sluggish tracker, a fifth of ``tracker_gain``."""
    poor_noise_dps: float = 4.0
    """Std of the white noise on the poor pilot's commands (deg/s), drawn from its own stream of the seed."""

    texture_m_per_px: float = 0.04
    texture_size_m: float = 72.0
    supersample: int = 2
    jpeg_quality: int = 85
    sensor_noise: float = 2.0
    """Std of per-pixel sensor noise (grey levels)."""

    @property
    def frames(self) -> int:
        return int(round(self.seconds * self.fps))

    def check(self) -> None:
        if self.frames < 2:
            raise ConfigError(f"a sample flight of {self.seconds} s at {self.fps} fps has under 2 frames",
                              where="--seconds/--fps", fix="ask for at least 2 frames")
        if self.width < 32 or self.height < 32 or self.width % 2 or self.height % 2:
            raise ConfigError(f"image size {self.width}×{self.height} is not usable", where="--width/--height",
                              fix="use even sizes of at least 32 pixels (the video encoder needs even sizes)")
        if self.pilot not in PILOTS:
            raise ConfigError(f"unknown pilot {self.pilot!r}", where="--pilot", fix=f"choose one of: {', '.join(PILOTS)}")
        if self.pilot == "pid-ff" and not self.pilot_gains:
            raise ConfigError("the pid-ff pilot needs its gains", where="--gains",
                              fix="pass --gains FILE: the pid.json of `flightrl train --controller pid-ff --out RUN`")
        if self.pilot != "pid-ff" and self.pilot_gains:
            raise ConfigError(f"only the pid-ff pilot flies on gains, not the {self.pilot} pilot", where="--gains",
                              fix="add --pilot pid-ff, or leave out --gains")


# --------------------------------------------------------------------------------------------------
# The truth every test can check the bag against
# --------------------------------------------------------------------------------------------------


@dataclass
class SampleTruth:
    """Per-frame ground truth of a rendered sample flight (arrays indexed by camera frame)."""

    config: dict
    f_px: float
    topics: dict[str, str]
    stamp_ns: np.ndarray
    """Header stamp of each camera frame (recording clock, ns)."""
    pad_box_px: np.ndarray
    """(N, 4) true pad box cx, cy, w, h in continuous pixels: the bounds of the projected pad rim."""
    pad_center_px: np.ndarray
    """(N, 2) projection of the pad's centre (not quite the box centre under perspective)."""
    visible: np.ndarray
    """(N,) the pad's box centre is in the image and at least half its box is inside."""
    detected: np.ndarray
    """(N,) the onboard detector reported the pad (not counting false positives)."""
    detection_box_px: np.ndarray
    """(N, 4) the reported pad box (NaN where missed)."""
    gimbal_yaw_deg: np.ndarray
    gimbal_pitch_deg: np.ndarray
    """Camera angles at each frame (DESIGN.md convention), as rendered and as published."""
    drone_xyz: np.ndarray
    """(N, 3) camera position in the world frame (m)."""
    pad_xy: np.ndarray
    """(N, 2) pad centre on the ground (m)."""
    pad_heading_deg: float = 0.0
    """Rotation of the H about the vertical axis (counter-clockwise seen from above)."""
    version: str = SAMPLE_VERSION

    @property
    def t(self) -> np.ndarray:
        """Seconds since the first frame."""
        return (self.stamp_ns - self.stamp_ns[0]) / 1e9

    def to_dict(self) -> dict:
        data = {}
        for f in fields(self):
            value = getattr(self, f.name)
            data[f.name] = value.tolist() if isinstance(value, np.ndarray) else value
        return data

    def save(self, path: Path) -> Path:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return Path(path)

    @classmethod
    def load(cls, path: Path) -> SampleTruth:
        """Read ``sample_truth.json`` (a path to the file, or to the bag folder holding it)."""
        path = Path(path)
        if path.is_dir():
            path = path / TRUTH_FILE
        data = json.loads(path.read_text())
        kinds = {"stamp_ns": np.int64, "visible": bool, "detected": bool}
        for key, value in data.items():
            if isinstance(value, list):
                data[key] = np.array(value, dtype=kinds.get(key, np.float64))
        return cls(**data)


# --------------------------------------------------------------------------------------------------
# The scene: pure functions of the config and a random generator
# --------------------------------------------------------------------------------------------------


def value_noise(shape: tuple[int, int], cells: int, rng: np.random.Generator) -> np.ndarray:
    """Smooth noise in [0, 1]: a random grid of about ``cells`` cells across, upsampled bicubically."""
    grid = rng.random((max(cells * shape[0] // shape[1], 2), max(cells, 2))).astype(np.float32)
    return np.clip(cv2.resize(grid, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC), 0.0, 1.0)


def fractal_noise(shape: tuple[int, int], rng: np.random.Generator, octaves=(4, 12, 40, 150)) -> np.ndarray:
    """Sum of value-noise octaves (coarse patches to fine grain), normalised to [0, 1]."""
    total = sum(value_noise(shape, c, rng) / np.float32(i + 1) for i, c in enumerate(octaves))
    return (total - total.min()) / (total.max() - total.min() + 1e-9)


@dataclass(frozen=True)
class GroundStyle:
    """The colours of the procedural ground: the layout (road, path, bushes) is the same in every style,
    so varied flights differ in what the detector and the env's ground texture see, not in the geometry."""

    grass_dark: tuple[int, int, int] = (38, 74, 30)
    grass_light: tuple[int, int, int] = (104, 138, 56)
    dirt: tuple[int, int, int] = (128, 108, 78)
    dirt_threshold: float = 0.68
    """Share of the low-frequency noise below which there is no dirt: lower, more dirt."""
    bush_dark: tuple[int, int, int] = (24, 52, 22)
    bush_light: tuple[int, int, int] = (48, 86, 36)
    bushes: int = 40


GROUND_STYLES = {
    "meadow": GroundStyle(),
    "dry_grass": GroundStyle(grass_dark=(112, 100, 52), grass_light=(176, 160, 92), dirt=(140, 116, 80),
                             dirt_threshold=0.6, bush_dark=(58, 66, 30), bush_light=(90, 96, 48), bushes=25),
    "sand": GroundStyle(grass_dark=(170, 150, 112), grass_light=(214, 196, 154), dirt=(150, 128, 96),
                        dirt_threshold=0.55, bush_dark=(80, 86, 50), bush_light=(112, 118, 70), bushes=12),
    "ploughed": GroundStyle(grass_dark=(70, 52, 36), grass_light=(118, 92, 64), dirt=(60, 96, 40),
                            dirt_threshold=0.62, bushes=30),
}
"""Ground styles by name; ``meadow`` is the sample flight's own."""


def ground_texture(cfg: SampleFlightConfig, rng: np.random.Generator, style: GroundStyle = GROUND_STYLES["meadow"]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """RGB ground image and the 3×3 matrix from texture pixels (cv2 indices) to world (x, y, 1).

    The texture is centred on the nominal aim point and north-up: column → +x, row → −y.
    """
    size = int(round(cfg.texture_size_m / cfg.texture_m_per_px))
    res = cfg.texture_m_per_px
    centre = np.array([0.0, cfg.altitude_m / math.tan(math.radians(-cfg.nominal_pitch_deg))])
    left, top = centre[0] - cfg.texture_size_m / 2, centre[1] + cfg.texture_size_m / 2
    world_from_tex = np.array([[res, 0.0, left + 0.5 * res], [0.0, -res, top - 0.5 * res], [0.0, 0.0, 1.0]])

    def px(x, y):  # world metres → integer texture pixel, for cv2 drawing
        return int(round((x - left) / res)), int(round((top - y) / res))

    # Grass: two greens mixed by coarse noise, with fine grain for texture.
    shape = (size, size)
    mix = fractal_noise(shape, rng)[..., None]
    grain = value_noise(shape, 600, rng)[..., None]
    img = (1 - mix) * np.float32(style.grass_dark) + mix * np.float32(style.grass_light) + (grain - 0.5) * 22

    # Dirt patches: thresholded low-frequency noise, soft-edged.
    dirt = np.clip((value_noise(shape, 7, rng) - np.float32(style.dirt_threshold)) * 8, 0, 1)[..., None]
    img = (1 - dirt) * img + dirt * (np.float32(style.dirt) + (grain - 0.5) * 30)
    img = np.clip(img, 0, 255).astype(np.uint8)

    # An asphalt road running roughly north-south left of the pad's area, with edge and centre lines.
    road_x, half_w = centre[0] - 9.0, 3.0
    y_lo, y_hi = centre[1] - 40, centre[1] + 40
    road = np.array([px(road_x - half_w, y_lo), px(road_x + half_w, y_lo), px(road_x + half_w, y_hi),
                     px(road_x - half_w, y_hi)], np.int32)
    asphalt = np.clip(np.float32([82, 82, 88]) + (value_noise(shape, 300, rng)[..., None] - 0.5) * 26, 0, 255)
    road_mask = np.zeros(shape, np.uint8)
    cv2.fillPoly(road_mask, [road], 255, cv2.LINE_AA)
    alpha = (road_mask.astype(np.float32) / 255)[..., None]
    img = ((1 - alpha) * img + alpha * asphalt).astype(np.uint8)
    line_px = max(int(round(0.15 / res)), 1)
    for dx in (-half_w + 0.3, half_w - 0.3):
        cv2.line(img, px(road_x + dx, y_lo), px(road_x + dx, y_hi), (225, 225, 215), line_px, cv2.LINE_AA)
    for y in np.arange(y_lo, y_hi, 6.0):  # dashed centre line: 3 m dash, 3 m gap
        cv2.line(img, px(road_x, y), px(road_x, y + 3.0), (230, 205, 70), line_px, cv2.LINE_AA)

    # A diagonal gravel path and a few straight field markings right of the pad's area.
    cv2.line(img, px(centre[0] + 4, centre[1] - 30), px(centre[0] + 22, centre[1] + 30), (150, 140, 120),
             int(1.2 / res), cv2.LINE_AA)
    for k in range(3):
        y = centre[1] + 3.0 + 4.0 * k
        cv2.line(img, px(centre[0] + 6.0, y), px(centre[0] + 14.0, y), (210, 215, 200), line_px, cv2.LINE_AA)

    # Bushes: dark green blobs with a lighter top.
    for _ in range(style.bushes):
        bx, by = rng.uniform(-30, 30) + centre[0], rng.uniform(-30, 30) + centre[1]
        if abs(bx - centre[0]) < 4 and abs(by - centre[1]) < 3.5:
            continue  # keep the pad's own area clear of clutter
        radius = int(rng.uniform(0.4, 1.2) / res)
        cv2.circle(img, px(bx, by), radius, style.bush_dark, -1, cv2.LINE_AA)
        cv2.circle(img, px(bx - 0.15, by + 0.15), int(radius * 0.6), style.bush_light, -1, cv2.LINE_AA)
    return img, world_from_tex


def pad_texture(pixels: int = 256) -> np.ndarray:
    """RGBA image of the landing pad: a dark disc with a wide white rim and a big white H (alpha = the disc)."""
    img = np.zeros((pixels, pixels, 4), np.uint8)
    c, r = pixels / 2, pixels / 2
    shift = 4  # cv2 sub-pixel drawing: coordinates in 1/16 pixel
    s = 1 << shift

    def circle(radius, colour):
        cv2.circle(img, (int((c - 0.5) * s), int((c - 0.5) * s)), int(radius * s), colour, -1, cv2.LINE_AA, shift)

    # Bold shapes only: thin lines would not survive 40-odd pixels of image and JPEG.
    circle(r, (235, 235, 235, 255))      # white rim
    circle(r * 0.84, (40, 42, 48, 255))  # dark pad
    bar, height, gap = 0.11 * pixels, 0.46 * pixels, 0.30 * pixels  # the H: two posts and a bar
    for x0 in (c - gap / 2 - bar, c + gap / 2):
        cv2.rectangle(img, (int(x0), int(c - height / 2)), (int(x0 + bar), int(c + height / 2)),
                      (245, 245, 245, 255), -1, cv2.LINE_AA)
    cv2.rectangle(img, (int(c - gap / 2 - 1), int(c - bar / 2)), (int(c + gap / 2 + 1), int(c + bar / 2)),
                  (245, 245, 245, 255), -1, cv2.LINE_AA)
    return img


def pad_rim(centre_xy: np.ndarray, diameter_m: float, points: int = 72) -> np.ndarray:
    """(N, points, 3) world points on the rim of the pad centred at ``centre_xy`` (N, 2)."""
    a = np.linspace(0.0, 2 * np.pi, points, endpoint=False)
    rim = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], -1) * diameter_m / 2
    centre = np.concatenate([centre_xy, np.zeros((len(centre_xy), 1))], -1)
    return centre[:, None, :] + rim[None]


def pad_path(t: np.ndarray, cfg: SampleFlightConfig, phases: np.ndarray) -> np.ndarray:
    """(N, 2) pad centre on the ground: a slow Lissajous wander around the nominal aim point."""
    centre_y = cfg.altitude_m / math.tan(math.radians(-cfg.nominal_pitch_deg))
    (ax, ay), (tx, ty) = cfg.pad_amplitude_m, cfg.pad_periods_s
    x = ax * np.sin(2 * np.pi * t / tx + phases[0])
    y = ay * np.sin(2 * np.pi * t / ty + phases[1])
    return np.stack([x, centre_y + y], -1)


def hover_drift(n: int, dt: float, cfg: SampleFlightConfig, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) wind-driven drift of the hover position: an Ornstein-Uhlenbeck process per axis."""
    std = np.asarray(cfg.drift_std_m)
    keep = math.exp(-dt / cfg.drift_time_constant_s)
    kick = std * math.sqrt(1 - keep**2)
    out = np.zeros((n, 3))
    for k in range(1, n):
        out[k] = keep * out[k - 1] + kick * rng.standard_normal(3)
    return out


def camera_shake(t: np.ndarray, cfg: SampleFlightConfig, rng: np.random.Generator) -> np.ndarray:
    """(N, 2) residual (yaw, pitch) shake in degrees: three 2–7 Hz sinusoids per axis."""
    freq = rng.uniform(2.0, 7.0, (3, 2))
    phase = rng.uniform(0, 2 * np.pi, (3, 2))
    return cfg.shake_deg * np.sin(2 * np.pi * freq[None] * t[:, None, None] + phase[None]).sum(1)


def box_of_points(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(..., 4) box cx, cy, w, h bounding the points along the last axis."""
    u0, u1, v0, v1 = u.min(-1), u.max(-1), v.min(-1), v.max(-1)
    return np.stack([(u0 + u1) / 2, (v0 + v1) / 2, u1 - u0, v1 - v0], -1)


def box_visible(box: np.ndarray, width: int, height: int, in_front: np.ndarray) -> np.ndarray:
    """The box centre is in the image, at least half the box is inside and the pad is in front."""
    cx, cy, w, h = np.moveaxis(box, -1, 0)
    inside_w = np.clip(np.minimum(cx + w / 2, width) - np.maximum(cx - w / 2, 0), 0, None)
    inside_h = np.clip(np.minimum(cy + h / 2, height) - np.maximum(cy - h / 2, 0), 0, None)
    share = inside_w * inside_h / np.maximum(w * h, 1e-9)
    return in_front & (cx >= 0) & (cx < width) & (cy >= 0) & (cy < height) & (share >= 0.5)


# --------------------------------------------------------------------------------------------------
# The onboard detector's noise: drawn up front, so its statistics can be tested on their own
# --------------------------------------------------------------------------------------------------


@dataclass
class OnboardDetectorDraws:
    """Per-frame draws of the rendered flight's onboard detector (misses, box noise, false positives).

    Not ``flightrl.env.detection.DetectorNoise``, the replay environment's noise model fitted to a
    dataset's detection statistics: this one makes the boxes the sample bag logs.
    """

    missed: np.ndarray
    """(N,) bool: misses come in runs (a two-state Markov chain)."""
    center_offset_px: np.ndarray
    """(N, 2) a slow bias (AR(1)) plus white jitter."""
    size_scale: np.ndarray
    """(N, 2) multiplicative noise on width and height."""
    confidence: np.ndarray
    """(N,) in [0.6, 0.95], slowly varying."""
    false_positive: np.ndarray
    """(N,) bool: a spurious box elsewhere this frame."""
    fp_box_unit: np.ndarray
    """(N, 4) where the spurious box is: cx, cy in [0, 1] of the image, w, h as a scale of the pad box."""
    fp_confidence: np.ndarray


def draw_detector_noise(n: int, cfg: SampleFlightConfig, rng: np.random.Generator) -> OnboardDetectorDraws:
    missed = np.zeros(n, bool)
    u = rng.random(n)
    for k in range(n):
        missed[k] = u[k] < (cfg.miss_continue_p if k and missed[k - 1] else cfg.miss_start_p)
    bias = np.zeros((n, 2))
    slow = rng.standard_normal((n, 2))
    for k in range(1, n):
        bias[k] = 0.9 * bias[k - 1] + math.sqrt(1 - 0.81) * slow[k]
    offset = cfg.center_bias_px * bias + cfg.center_jitter_px * rng.standard_normal((n, 2))
    size_scale = 1.0 + cfg.size_noise * rng.standard_normal((n, 2))
    conf_walk = np.zeros(n)
    steps = rng.standard_normal(n)
    for k in range(1, n):
        conf_walk[k] = 0.8 * conf_walk[k - 1] + 0.6 * steps[k]
    confidence = np.clip(0.83 + 0.05 * conf_walk + 0.02 * rng.standard_normal(n), 0.6, 0.95)
    fp = rng.random(n) < cfg.false_positive_p
    fp_box = np.column_stack([rng.uniform(0.1, 0.9, (n, 2)), rng.uniform(0.6, 1.3, (n, 2))])
    fp_conf = rng.uniform(0.3, 0.55, n)
    return OnboardDetectorDraws(missed, offset, size_scale, confidence, fp, fp_box, fp_conf)


def detect(true_box: np.ndarray, visible: bool, noise: OnboardDetectorDraws, k: int, width: int, height: int
           ) -> tuple[np.ndarray | None, list[tuple[np.ndarray, float]]]:
    """Frame k's detections: (the pad's reported box or None, [(box, confidence), ...] all boxes)."""
    boxes: list[tuple[np.ndarray, float]] = []
    pad_box = None
    if visible and not noise.missed[k]:
        cx, cy = true_box[:2] + noise.center_offset_px[k]
        w, h = true_box[2:] * noise.size_scale[k]
        x0, x1 = np.clip([cx - w / 2, cx + w / 2], 0, width)  # detectors report boxes clipped to the image
        y0, y1 = np.clip([cy - h / 2, cy + h / 2], 0, height)
        pad_box = np.array([(x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0])
        boxes.append((pad_box, float(noise.confidence[k])))
    if noise.false_positive[k]:
        size = np.maximum(true_box[2:], 8.0) * noise.fp_box_unit[k, 2:]
        boxes.append((np.array([noise.fp_box_unit[k, 0] * width, noise.fp_box_unit[k, 1] * height, *size]),
                      float(noise.fp_confidence[k])))
    return pad_box, boxes


# --------------------------------------------------------------------------------------------------
# The pilots: what commands the gimbal at each camera frame
# --------------------------------------------------------------------------------------------------


@dataclass
class PilotView:
    """What a pilot knows when it commands the gimbal at camera frame ``k``."""

    k: int
    boxes: list[tuple[np.ndarray, float]]
    """This frame's detections (box cx, cy, w, h in pixels; confidence), as the bag logs them."""
    yaw_deg: float
    pitch_deg: float
    """The gimbal angles at this frame, as published."""
    command_t: np.ndarray
    command_dps: np.ndarray
    """The commands of the frames before this one and their stamps, (k,) and (k, 2)."""
    frame_t: np.ndarray
    """(k + 1,) times of the frames so far."""


class TrackerPilot:
    """The onboard proportional tracker (module docstring) on the most confident box above its threshold;
    with ``noise`` ((N, 2) deg/s, one row a frame) added to each command, the poor pilot."""

    def __init__(self, cfg: SampleFlightConfig, gain: float, noise: np.ndarray | None = None):
        self.cfg, self.gain, self.noise = cfg, gain, noise
        self.f = focal_px(cfg.width, cfg.hfov_deg)

    def __call__(self, view: PilotView) -> np.ndarray:
        cfg, f = self.cfg, self.f
        tracked = [(c, b) for b, c in view.boxes if c >= cfg.tracker_min_confidence]
        cmd = np.zeros(2)
        if tracked:
            best = max(tracked, key=lambda cb: cb[0])[1]
            err_yaw = math.degrees(math.atan((best[0] - cfg.width / 2) / f))
            err_pitch = math.degrees(math.atan((best[1] - cfg.height / 2) / f))
            # DESIGN.md: right of centre → increase yaw; below centre → decrease pitch.
            cmd = np.clip(self.gain * np.array([err_yaw, -err_pitch]), -cfg.max_rate_dps, cfg.max_rate_dps)
        if self.noise is not None:
            cmd = np.clip(cmd + self.noise[view.k], -cfg.max_rate_dps, cfg.max_rate_dps)
        return cmd


class PIDPilot:
    """flightrl's PID(+FF) controller flying the gimbal on the observation the offline transitions will rebuild
    from this recording (`flightrl.env.transitions`), frame by frame:

    - the box is the one `flightrl ingest --detector log` will record: ingest's own target tracker on the
      logged boxes, normalised by the image size, held while lost (zeros before the first sighting);
    - the rates are the angle differences over one frame (0 at the first), over ``pilot_max_rate_dps``;
    - the previous action is the dataset's action of the previous frame: ingest gives each frame the command
      in effect over the step that follows it (`flightrl.ingest.sync.command_time`), which, a command answering
      its frame after the detector's 0.3 of a frame, is the one issued for the previous frame.

    Its action × ``pilot_max_rate_dps`` is the commanded rate; the dataset divides it back to the action.
    """

    def __init__(self, cfg: SampleFlightConfig, gains: PIDGains):
        from flightrl.ingest.detect.tracker import TargetTracker

        self.cfg = cfg
        self.controller = PIDController(gains, dt=1.0 / cfg.fps)
        self.target = TargetTracker()  # what TargetSource uses with no --target-class
        self.held = np.zeros(4)
        self.prev_angles: np.ndarray | None = None

    def __call__(self, view: PilotView) -> np.ndarray:
        cfg = self.cfg
        row = self._target_row(view.boxes)
        visible = bool(row[TVIS] > 0)
        if visible:
            self.held = row[:4].astype(np.float64)
        angles = np.array([view.yaw_deg, view.pitch_deg])
        rates = np.zeros(2) if self.prev_angles is None else (angles - self.prev_angles) * cfg.fps
        self.prev_angles = angles
        prev_action = self._recorded_action(view, view.k - 1)
        obs = observation(2.0 * self.held[0] - 1.0, 2.0 * self.held[1] - 1.0, self.held[2], self.held[3], visible,
                          view.yaw_deg, view.pitch_deg, rates[0], rates[1], prev_action[0], prev_action[1],
                          pitch_limits_deg=cfg.pitch_limits_deg, max_rate_dps=cfg.pilot_max_rate_dps)
        return self.controller.act(obs)[0].astype(np.float64) * cfg.pilot_max_rate_dps

    def _target_row(self, boxes: list[tuple[np.ndarray, float]]) -> np.ndarray:
        """The dataset's ``observation.target`` row of this frame (`flightrl.ingest.pipeline.TargetSource`)."""
        from flightrl.ingest.pipeline import normalised_target, plausible_box
        from flightrl.ingest.records import Box

        size = (self.cfg.width, self.cfg.height)
        logged = [Box(cx=float(b[0]), cy=float(b[1]), w=float(b[2]), h=float(b[3]), confidence=c, class_id=PAD_CLASS)
                  for b, c in boxes]
        return normalised_target(self.target.update([b for b in logged if plausible_box(b, size)], size), size)

    def _recorded_action(self, view: PilotView, j: int) -> np.ndarray:
        """The dataset's action at frame ``j``: ingest's command for it, in [−1, 1] (0 before the first)."""
        from flightrl.ingest.sync import command_time

        if j < 0:
            return np.zeros(2)
        issued = np.flatnonzero(view.command_t <= command_time(view.frame_t[j], self.cfg.fps) + 1e-9)
        if not len(issued):
            return np.zeros(2)
        return np.clip(view.command_dps[issued[-1]] / self.cfg.pilot_max_rate_dps, -1.0, 1.0)


def load_pilot_gains(path: str | os.PathLike) -> PIDGains:
    """PID gains from a JSON file: a run's (or the tuning cache's) pid.json, whose ``gains`` they are, or a bare
    `PIDGains` dict. Every way it can fail is one `ConfigError` naming the file and the fix."""
    fix = "pass --gains FILE: the pid.json of `flightrl train --controller pid-ff --out RUN`"
    try:
        data = json.loads(Path(path).read_text())
        gains = PIDGains.from_dict(data["gains"] if isinstance(data, dict) and "gains" in data else data)
        _check_gains(gains)
    except OSError as err:
        raise ConfigError(f"the gains file cannot be read ({err.strerror or reason(err)})", where=path,
                          fix=f"check the path, or {fix}") from err
    except (ValueError, TypeError, KeyError, AttributeError) as err:
        raise ConfigError(f"the gains file holds no PID gains ({reason(err)})", where=path, fix=fix) from err
    return gains


def _check_gains(gains: PIDGains) -> None:
    """Two finite numbers a gain (yaw, pitch) and finite scalars, or the controller fails frames later, in numpy's
    words (``ValueError`` naming the field)."""
    for name in ("kp", "ki", "kd", "k_rate", "k_command"):
        pair = getattr(gains, name)
        if not (isinstance(pair, tuple) and len(pair) == 2 and all(math.isfinite(x) for x in pair)):
            raise ValueError(f"{name} needs two finite numbers (yaw, pitch), not {pair!r}")
    for name in ("derivative_tau_s", "output_limit", "servo_tau_s"):
        value = getattr(gains, name)
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
            raise ValueError(f"{name} needs a finite number of at least 0, not {value!r}")


def make_pilot(cfg: SampleFlightConfig):
    """The pilot ``cfg.pilot`` names: a callable from a `PilotView` to the commanded (yaw, pitch) rate, deg/s."""
    if cfg.pilot == "pid-ff":
        return PIDPilot(cfg, load_pilot_gains(cfg.pilot_gains))
    if cfg.pilot == "poor":  # its own stream of the seed: the scene stays the one every pilot flies
        noise = cfg.poor_noise_dps * np.random.default_rng([cfg.seed, 3]).standard_normal((cfg.frames, 2))
        return TrackerPilot(cfg, cfg.poor_gain, noise)
    return TrackerPilot(cfg, cfg.tracker_gain)


# --------------------------------------------------------------------------------------------------
# The flight: hover, pad, tracker and gimbal, simulated on the gimbal's clock
# --------------------------------------------------------------------------------------------------


@dataclass
class SimulatedFlight:
    """Everything the bag holds, before rendering: per gimbal tick and per camera frame."""

    tick_t: np.ndarray
    """(M,) gimbal tick times (s since the first frame); every gimbal_rate_factor-th tick is a frame."""
    tick_yaw_deg: np.ndarray
    tick_pitch_deg: np.ndarray
    frame_t: np.ndarray
    camera_xyz: np.ndarray
    yaw_deg: np.ndarray
    pitch_deg: np.ndarray
    pad_xy: np.ndarray
    pad_box: np.ndarray
    pad_center: np.ndarray
    visible: np.ndarray
    pad_detection: np.ndarray
    detections: list[list[tuple[np.ndarray, float]]]
    command_t: np.ndarray
    command_dps: np.ndarray
    """(N, 2) yaw rate, pitch rate commanded after frame k (stamped command_t[k])."""
    pad_heading_deg: float = 0.0


def simulate_flight(cfg: SampleFlightConfig) -> SimulatedFlight:
    rng = np.random.default_rng(cfg.seed)
    n, sub = cfg.frames, cfg.gimbal_rate_factor
    dt = 1.0 / (cfg.fps * sub)
    tick_t = np.arange(n * sub) * dt
    frame_ticks = np.arange(n) * sub
    f = focal_px(cfg.width, cfg.hfov_deg)

    drift = hover_drift(len(tick_t), dt, cfg, rng)
    cam_xyz = np.array([0.0, 0.0, cfg.altitude_m]) + drift
    shake = camera_shake(tick_t, cfg, rng)
    pad_xy = pad_path(tick_t[frame_ticks], cfg, rng.uniform(0, 2 * np.pi, 2))
    pad_heading = float(rng.uniform(-30, 30))
    noise = draw_detector_noise(n, cfg, rng)
    pilot = make_pilot(cfg)

    yaw, pitch = np.zeros(len(tick_t)), np.zeros(len(tick_t))
    # The flight starts with the camera aimed at the pad (the operator found it); then the tracker holds it.
    to_pad = np.append(pad_xy[0], 0.0) - cam_xyz[0]
    gimbal_angles = np.degrees([math.atan2(to_pad[0], to_pad[1]), math.atan2(to_pad[2], math.hypot(*to_pad[:2]))])
    rate = np.zeros(2)
    active_cmd, pending = np.zeros(2), []  # commands wait out the detector's latency
    pad_box, pad_center, visible = np.zeros((n, 4)), np.zeros((n, 2)), np.zeros(n, bool)
    pad_detection = np.full((n, 4), np.nan)
    detections, command_t, command = [], np.zeros(n), np.zeros((n, 2))
    rim = pad_rim(pad_xy, cfg.pad_diameter_m)
    centre3 = np.concatenate([pad_xy, np.zeros((n, 1))], -1)

    for tick in range(len(tick_t)):
        yaw[tick], pitch[tick] = gimbal_angles + shake[tick]
        if tick % sub == 0:  # a camera frame: see the pad, detect it, command the gimbal
            k = tick // sub
            u, v, front = project(rim[k], cam_xyz[tick], yaw[tick], pitch[tick], f, cfg.width, cfg.height)
            pad_box[k] = box_of_points(u, v)
            cu, cv_, _ = project(centre3[k], cam_xyz[tick], yaw[tick], pitch[tick], f, cfg.width, cfg.height)
            pad_center[k] = cu, cv_
            visible[k] = box_visible(pad_box[k], cfg.width, cfg.height, bool(front.all()))
            found, boxes = detect(pad_box[k], visible[k], noise, k, cfg.width, cfg.height)
            if found is not None:
                pad_detection[k] = found
            detections.append(boxes)
            cmd = pilot(PilotView(k, boxes, yaw[tick], pitch[tick], command_t[:k], command[:k],
                                  tick_t[frame_ticks[:k + 1]]))
            command_t[k], command[k] = tick_t[tick] + cfg.detector_latency_frames / cfg.fps, cmd
            pending.append((command_t[k], cmd))
        # Gimbal dynamics up to the next tick: the latest command whose latency has passed drives the rate.
        while pending and pending[0][0] <= tick_t[tick] + 1e-9:
            active_cmd = pending.pop(0)[1]
        rate += (active_cmd - rate) * (1 - math.exp(-dt / cfg.rate_time_constant_s))
        gimbal_angles = gimbal_angles + rate * dt
        gimbal_angles[1] = np.clip(gimbal_angles[1], *cfg.pitch_limits_deg)

    return SimulatedFlight(
        tick_t=tick_t, tick_yaw_deg=yaw, tick_pitch_deg=pitch, frame_t=tick_t[frame_ticks],
        camera_xyz=cam_xyz[frame_ticks], yaw_deg=yaw[frame_ticks], pitch_deg=pitch[frame_ticks], pad_xy=pad_xy,
        pad_box=pad_box, pad_center=pad_center, visible=visible, pad_detection=pad_detection,
        detections=detections, command_t=command_t, command_dps=command, pad_heading_deg=pad_heading)


# --------------------------------------------------------------------------------------------------
# Rendering: ground and pad warped through the pinhole homography
# --------------------------------------------------------------------------------------------------


def _to_cv_pixels(scale: float) -> np.ndarray:
    """From DESIGN.md's continuous pixels (centre of pixel j at j + 0.5) to cv2 indices of a ``scale``× image."""
    return np.array([[scale, 0.0, -0.5], [0.0, scale, -0.5], [0.0, 0.0, 1.0]])


class FrameRenderer:
    """Renders camera frames of one scene (the ground texture and the pad are built once)."""

    def __init__(self, cfg: SampleFlightConfig, pad_heading_deg: float = 0.0,
                 style: GroundStyle = GROUND_STYLES["meadow"]):
        self.cfg = cfg
        self.f_px = focal_px(cfg.width, cfg.hfov_deg)
        self.ground, self.world_from_ground = ground_texture(cfg, np.random.default_rng([cfg.seed, 1]), style)
        pad = pad_texture()
        self.pad_rgb, self.pad_alpha = pad[..., :3], pad[..., 3].astype(np.float32) / 255
        # Pad texture pixels → pad-centred metres (x right, y up in the texture), rotated by the heading.
        m_per_px = self.cfg.pad_diameter_m / pad.shape[0]
        half = self.cfg.pad_diameter_m / 2
        c, s = math.cos(math.radians(pad_heading_deg)), math.sin(math.radians(pad_heading_deg))
        local = np.array([[m_per_px, 0.0, 0.5 * m_per_px - half], [0.0, -m_per_px, half - 0.5 * m_per_px], [0, 0, 1]])
        self.pad_from_tex = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ local

    def render(self, cam_xyz, yaw_deg: float, pitch_deg: float, pad_xy, rng: np.random.Generator) -> np.ndarray:
        """One RGB frame (height × width × 3, uint8)."""
        cfg, ss = self.cfg, self.cfg.supersample
        size = (cfg.width * ss, cfg.height * ss)
        image_from_world = _to_cv_pixels(ss) @ ground_to_image_homography(
            cam_xyz, yaw_deg, pitch_deg, self.f_px, cfg.width, cfg.height)
        frame = cv2.warpPerspective(self.ground, image_from_world @ self.world_from_ground, size,
                                    flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT).astype(np.float32)
        to_pad = np.array([[1.0, 0.0, pad_xy[0]], [0.0, 1.0, pad_xy[1]], [0.0, 0.0, 1.0]]) @ self.pad_from_tex
        self._composite_pad(frame, image_from_world @ to_pad)
        frame = cv2.resize(frame, (cfg.width, cfg.height), interpolation=cv2.INTER_AREA)
        noisy = frame + cfg.sensor_noise * rng.standard_normal(frame.shape, dtype=np.float32)
        return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)

    def _composite_pad(self, frame: np.ndarray, image_from_pad: np.ndarray) -> None:
        """Alpha-blend the warped pad into ``frame`` in place, only over the pad's own bounding box."""
        n = self.pad_rgb.shape[0]
        corners = image_from_pad @ np.array([[0, n, n, 0], [0, 0, n, n], [1, 1, 1, 1]], np.float64)
        if np.any(corners[2] <= 0):
            return  # the pad is behind the camera
        u, v = corners[0] / corners[2], corners[1] / corners[2]
        x0, y0 = max(int(np.floor(u.min())) - 1, 0), max(int(np.floor(v.min())) - 1, 0)
        x1, y1 = min(int(np.ceil(u.max())) + 2, frame.shape[1]), min(int(np.ceil(v.max())) + 2, frame.shape[0])
        if x0 >= x1 or y0 >= y1:
            return  # outside the image
        roi = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]]) @ image_from_pad
        size = (x1 - x0, y1 - y0)
        pad = cv2.warpPerspective(self.pad_rgb, roi, size, flags=cv2.INTER_LINEAR).astype(np.float32)
        alpha = cv2.warpPerspective(self.pad_alpha, roi, size, flags=cv2.INTER_LINEAR)[..., None]
        region = frame[y0:y1, x0:x1]
        region[:] = region * (1 - alpha) + pad * alpha


# --------------------------------------------------------------------------------------------------
# Writing the bag
# --------------------------------------------------------------------------------------------------


def _stamp(typestore, ns: int):
    Time = typestore.types["builtin_interfaces/msg/Time"]
    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


def _header(typestore, ns: int, frame_id: str):
    Header = typestore.types["std_msgs/msg/Header"]
    seq = {"seq": 0} if "seq" in Header.__dataclass_fields__ else {}  # a ROS1 header counts its messages
    return Header(**seq, stamp=_stamp(typestore, ns), frame_id=frame_id)


def _vector3_stamped(typestore, ns: int, frame_id: str, x: float, y: float, z: float):
    T = typestore.types
    return T["geometry_msgs/msg/Vector3Stamped"](
        header=_header(typestore, ns, frame_id), vector=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z))


def _detection_array(typestore, ns: int, boxes: list[tuple[np.ndarray, float]]):
    T = typestore.types
    zero_pose = T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                                         orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
        covariance=np.zeros(36, np.float64))
    detections = []
    for box, confidence in boxes:
        hypothesis = T["vision_msgs/msg/ObjectHypothesisWithPose"](
            hypothesis=T["vision_msgs/msg/ObjectHypothesis"](class_id=PAD_CLASS, score=confidence), pose=zero_pose)
        bbox = T["vision_msgs/msg/BoundingBox2D"](
            center=T["vision_msgs/msg/Pose2D"](position=T["vision_msgs/msg/Point2D"](x=float(box[0]), y=float(box[1])),
                                               theta=0.0),
            size_x=float(box[2]), size_y=float(box[3]))
        detections.append(T["vision_msgs/msg/Detection2D"](
            header=_header(typestore, ns, "camera"), results=[hypothesis], bbox=bbox, id=""))
    return T["vision_msgs/msg/Detection2DArray"](header=_header(typestore, ns, "camera"), detections=detections)


MSGTYPES = {IMAGE_TOPIC: "sensor_msgs/msg/CompressedImage", GIMBAL_TOPIC: "geometry_msgs/msg/Vector3Stamped",
            COMMAND_TOPIC: "geometry_msgs/msg/Vector3Stamped", DETECTIONS_TOPIC: "vision_msgs/msg/Detection2DArray"}
"""The message type of each topic, in the order the bag's connections are made."""


def render_frames(cfg: SampleFlightConfig, sim: SimulatedFlight, renderer: FrameRenderer) -> Iterator[np.ndarray]:
    """Each camera frame (RGB) in turn, with the flight's own sensor noise; one at a time, so a long flight
    never holds its images in memory, and every format written from the flight shows the same pixels."""
    frame_rng = np.random.default_rng([cfg.seed, 2])
    for k in range(len(sim.frame_t)):
        yield renderer.render(sim.camera_xyz[k], sim.yaw_deg[k], sim.pitch_deg[k], sim.pad_xy[k], frame_rng)


def flight_messages(cfg: SampleFlightConfig, sim: SimulatedFlight, renderer: FrameRenderer, typestore
                    ) -> Iterator[tuple[int, str, object]]:
    """(log time ns, topic, message) of the whole flight in log-time order, as a recorder writes them.

    ``typestore`` builds the messages (ROS2 Humble, or ROS1 Noetic, whose headers carry a ``seq``), so one
    flight can be written in every bag format. Each message has its log time (arrival); images arrive
    ``image_latency_s`` after their stamp, detections and commands after the detector's latency.
    """
    ns = lambda seconds: START_TIME_NS + int(round(seconds * 1e9))  # noqa: E731
    queue: list[tuple[int, int, str, object]] = []
    for k, t in enumerate(sim.tick_t):
        # ROS Vector3Stamped as (roll, pitch, yaw) in radians, DESIGN.md signs: see the module docstring.
        msg = _vector3_stamped(typestore, ns(t), "gimbal", 0.0, math.radians(sim.tick_pitch_deg[k]),
                               math.radians(sim.tick_yaw_deg[k]))
        queue.append((ns(t) + 2_000_000, 1, GIMBAL_TOPIC, msg))
    for k, t in enumerate(sim.frame_t):
        queue.append((ns(t + cfg.detector_latency_frames / cfg.fps), 2, DETECTIONS_TOPIC,
                      _detection_array(typestore, ns(t), sim.detections[k])))
        yaw_rate, pitch_rate = np.radians(sim.command_dps[k])  # (roll, pitch, yaw) rates, rad/s, as the angles
        queue.append((ns(sim.command_t[k]), 3, COMMAND_TOPIC,
                      _vector3_stamped(typestore, ns(sim.command_t[k]), "gimbal", 0.0, float(pitch_rate),
                                       float(yaw_rate))))
    queue.sort(key=lambda item: (item[0], item[1]))
    CompressedImage = typestore.types["sensor_msgs/msg/CompressedImage"]
    pending = iter(queue)
    nxt = next(pending, None)
    for k, rgb in enumerate(render_frames(cfg, sim, renderer)):
        t = sim.frame_t[k]
        log_ns = ns(t + cfg.image_latency_s)
        while nxt is not None and nxt[0] < log_ns:  # what arrived before this frame
            yield nxt[0], nxt[2], nxt[3]
            nxt = next(pending, None)
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
        assert ok, "OpenCV failed to encode a JPEG"
        yield log_ns, IMAGE_TOPIC, CompressedImage(header=_header(typestore, ns(t), "camera"), format="jpeg",
                                                   data=np.frombuffer(jpeg.tobytes(), np.uint8))
    while nxt is not None:
        yield nxt[0], nxt[2], nxt[3]
        nxt = next(pending, None)


def write_ros2_bag(path: Path, messages: Iterable[tuple[int, str, object]], typestore, storage: str = "mcap",
                   msgtypes: dict[str, str] = MSGTYPES) -> None:
    """A ROS2 bag folder at ``path`` (rosbags' writer; ``mcap`` or ``sqlite3`` storage) of ``messages``
    (log time ns, topic, message), one connection per topic of ``msgtypes``."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = {topic: writer.add_connection(topic, msgtype, typestore=typestore)
                 for topic, msgtype in msgtypes.items()}
        for log_ns, topic, msg in messages:
            writer.write(conns[topic], log_ns, typestore.serialize_cdr(msg, msgtypes[topic]))


def render_sample_flight(out_path: str | Path, *, seconds: float = SampleFlightConfig.seconds, fps: int = 15,
                         width: int = 640, height: int = 320, seed: int = 0, storage: str = "mcap",
                         config: SampleFlightConfig | None = None) -> SampleTruth:
    """Render the sample flight as a ROS2 bag folder at ``out_path`` (+ ``sample_truth.json`` inside it).

    ``config`` overrides every other keyword when given. The folder is written next to ``out_path``
    and moved into place when complete, so a crash never leaves half a bag.
    """
    out_path = Path(out_path)
    if storage not in ("mcap", "sqlite3"):
        raise ConfigError(f"unknown bag storage {storage!r}", where="storage", fix="choose one of: mcap, sqlite3")
    if out_path.exists():
        raise ConfigError("the output folder exists already", where=out_path,
                          fix="remove it or choose another folder (bags are never overwritten)")
    cfg = config or SampleFlightConfig(seconds=seconds, fps=fps, width=width, height=height, seed=seed)
    cfg.check()
    sim = simulate_flight(cfg)
    renderer = FrameRenderer(cfg, sim.pad_heading_deg)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_path.parent, prefix=f".{out_path.name}.") as tmp:
        bag = Path(tmp) / out_path.name  # the same folder name, so metadata.yaml names the right files
        typestore = vision_msgs_typestore()
        write_ros2_bag(bag, flight_messages(cfg, sim, renderer, typestore), typestore, storage)
        truth = SampleTruth(
            config=truth_config(cfg), f_px=float(renderer.f_px), topics=dict(TOPICS),
            stamp_ns=START_TIME_NS + np.rint(sim.frame_t * 1e9).astype(np.int64),
            pad_box_px=sim.pad_box, pad_center_px=sim.pad_center, visible=sim.visible,
            detected=~np.isnan(sim.pad_detection[:, 0]), detection_box_px=sim.pad_detection,
            gimbal_yaw_deg=sim.yaw_deg, gimbal_pitch_deg=sim.pitch_deg, drone_xyz=sim.camera_xyz,
            pad_xy=sim.pad_xy, pad_heading_deg=sim.pad_heading_deg)
        truth.save(bag / TRUTH_FILE)
        bag.rename(out_path)
    return truth


def truth_config(cfg: SampleFlightConfig) -> dict:
    """The config as the truth file records it. A tracker flight leaves out the pilot's fields, so it keeps the
    bytes it had before pilots existed (the bag folder's sha256 is the dataset's flight id)."""
    data = asdict(cfg)
    if cfg.pilot == "tracker":
        for name in PILOT_FIELDS:
            del data[name]
    return data


def default_cache_dir() -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "flightrl" / f"sample_flight_{SAMPLE_VERSION}"


def sample_flight_path(cache_dir: str | Path | None = None, *, seconds: float = SampleFlightConfig.seconds,
                       fps: int = 15, width: int = 640, height: int = 320, seed: int = 0) -> Path:
    """The bag folder of the sample flight with these settings, rendered into ``cache_dir`` if not there yet.

    The default cache is ``~/.cache/flightrl/sample_flight_v2/`` (``$XDG_CACHE_HOME`` respected).
    Rendering the default 60 s flight takes about 15 seconds.
    """
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    bag = cache / f"sample_{width}x{height}_{fps}fps_{seconds:g}s_seed{seed}"

    def complete() -> bool:
        return (bag / TRUTH_FILE).is_file() and (bag / "metadata.yaml").is_file()

    if complete():
        return bag
    if bag.exists():  # an incomplete folder (renders move complete folders into place): render it afresh
        shutil.rmtree(bag)
    try:
        render_sample_flight(bag, seconds=seconds, fps=fps, width=width, height=height, seed=seed)
    except (ConfigError, OSError):
        if not complete():
            raise
        # another process rendered the same flight meanwhile: the bags are identical, use theirs
    return bag


__all__ = [
    "COMMAND_TOPIC", "DETECTIONS_TOPIC", "GIMBAL_TOPIC", "GROUND_STYLES", "IMAGE_TOPIC", "MSGTYPES", "PAD_CLASS",
    "PILOTS", "TOPICS", "TRUTH_FILE", "FrameRenderer", "GroundStyle", "OnboardDetectorDraws", "PIDPilot",
    "PilotView", "SampleFlightConfig", "SampleTruth", "TrackerPilot", "default_cache_dir", "draw_detector_noise",
    "flight_messages", "load_pilot_gains", "make_pilot", "render_frames", "render_sample_flight",
    "sample_flight_path", "simulate_flight", "truth_config", "vision_msgs_typestore", "write_ros2_bag",
]
