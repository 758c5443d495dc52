"""Replay environment configuration: one dataclass, every field documented, saved with every run.

``EnvConfig`` fields left at ``None`` come from the dataset (fps, image size, field of view,
altitude, pitch limits) or from other fields (episode length, whether an engage ends the
episode); ``make_config`` fills them in and checks every name and number, so an env, a saved
run and a report all hold the same resolved values.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from flightrl.env.flights import resolve_flight_weights
from flightrl.env.rewards import REWARD_MODES, ends_on_engage
from flightrl.env.target import path_names, square_side
from flightrl.env.wind import WIND_MODES, hold_damping
from flightrl.errors import ConfigError, DatasetError, choice_error


@dataclass
class EnvConfig:
    # --- the experiment (SPEC §3-§5) ---
    reward_mode: str = "4"
    """Reward table row: table2 | 1 … 7 (SPEC §3)."""
    wind: str = "continuous"
    """Disturbance: none | single | continuous | mixed (SPEC §4) | recorded | fitted (the dataset's measured
    camera shake replayed, or drawn from its fitted model; `flightrl fidelity DATASET --update` measures it)."""
    path: str = "square"
    """Target motion: square | random | recorded | circle | figure8 (SPEC §5) | fitted (new tracks with the recorded
    target's motion spectrum) | wander (smooth random motion at about target_speed_mps, for training) | a mix such as
    square,circle (each episode flies one of them, drawn uniformly)."""
    episode_steps: int | None = None
    """Truncation (steps); None → one lap of the square path at target_speed_mps."""
    terminate_on_engage: bool | None = None
    """End the episode on engage; None → by reward mode (table2/1-4 end, 5-7 go on: SPEC §3)."""
    terminate_on_out_of_frame: bool = True
    """End the episode when the target leaves the image (training); eval sets False and counts the events."""

    # --- camera and hover (None → the dataset's flight metadata) ---
    fps: float | None = None
    """Control rate (Hz): one step per camera frame; None → the dataset's fps."""
    width: int | None = None
    """Image width (px); None → the dataset's camera."""
    height: int | None = None
    """Image height (px); None → the dataset's camera."""
    hfov_deg: float | None = None
    """Horizontal field of view (deg); None → the dataset's camera metadata."""
    altitude_m: float | None = None
    """Hover height above the target's ground (m); None → the dataset's flight metadata."""

    # --- flights (SPEC §12: a dataset of many flights) ---
    flight_weights: dict[str, float] | None = None
    """Chance that an episode flies each of the dataset's flights, keyed by file name, stem, path or flight id
    (shell patterns allowed); flights no key names weigh 0. None → every flight equally. Resolved to every
    flight's id (`flightrl.env.flights`)."""
    flight_geometry: bool | None = None
    """Each episode flies at its own flight's altitude and field of view (False: every flight at altitude_m and
    hfov_deg); None → True unless altitude_m or hfov_deg is given."""

    # --- gimbal (SPEC §1) ---
    max_rate_dps: float = 120.0
    """Rate at action ±1 (deg/s); typical gimbals slew 100-200 deg/s."""
    response_tau_s: float = 0.05
    """Time constant of the gimbal's rate response (s): it settles in tens of ms."""
    lag_spread: float = 1.0
    """Domain randomisation of the gimbal's lag: each episode's response_tau_s is drawn log-uniformly from
    [τ/k, τ·k] (k this factor; 1: every episode has τ). The controllers' models (PID+FF's feed-forward, the tracker,
    the policy's memory and drift inputs) keep τ: they do not know the episode's lag, as on a gimbal whose lag is
    only known roughly."""
    max_accel_dps2: float = 1500.0
    """Largest change of rate per second (deg/s²): the motors' torque limit."""
    pitch_limits_deg: tuple[float, float] | None = None
    """Pitch hard stops (deg); None → the dataset's gimbal limits (SPEC default −110 … +70)."""
    nominal_pitch_deg: float = -60.0
    """Start pitch; oblique so yaw and pitch both move the aim point (DESIGN.md)."""
    nominal_yaw_deg: float = 0.0
    """Start yaw (deg, 0 = the drone's heading, north)."""

    # --- target and the engage rule ---
    square_area_m2: float = 30.0
    """Area of the training region and the square path (paper: 30 m²)."""
    target_speed_mps: float = 0.5
    """Target speed on the square, circle and figure-eight paths (m/s)."""
    random_speed_max_mps: float = 0.3
    """The random path's drift speed is uniform in [0, this] (m/s); 0 = a static target."""
    pad_size_m: float = 1.0
    """Side of the target's square footprint (m): gives the detector's box size."""
    engage_radius_m: float = 0.1
    """Engaged when the aim point is this close to the target (m): the paper's 0.1 m continuous-engage rule."""
    hold_radius_m: float = 0.1
    """Modes 5-7: a step counts towards the hold bonus when the error is below this (m)."""
    hold_steps: int = 500
    """Modes 5-7: consecutive held steps that earn the +10 bonus."""
    recorded_episode: int | None = None
    """Path ``recorded`` (and wind recorded | fitted): the dataset episode to replay; None → a random one each reset."""

    # --- wind (SPEC §4) ---
    wind_force_n: float = 5.0
    """Continuous wind: force uniform in [−F, F] N on X, Y, Z every step (paper: 5 N)."""
    gust_force_n: float = 10.0
    """Single wind: force of each gust (N), in a random horizontal direction."""
    gust_duration_s: float = 0.5
    """Single wind: length of each gust (s)."""
    drone_mass_kg: float = 1.5
    """Airframe mass (kg)."""
    hold_stiffness_n_per_m: float = 15.0
    """Position-hold spring (N/m): a steady 5 N drifts 0.33 m."""
    hold_damping_ratio: float = 1.0
    """Position-hold damping ratio (1 = critical: recovers in ~1.5 s without overshoot)."""
    gimbal_jitter_dps_per_n: float = 1.0
    """Gimbal jitter rate per newton of wind (deg/s per N): the stabiliser's residual."""
    disturbance_scale: float = 1.0
    """Wind recorded | fitted: the measured camera disturbance times this (1 = as recorded)."""

    # --- detector ---
    detection_noise: bool = True
    """Centre jitter and miss runs drawn from the dataset's DetectionStats; False = a perfect detector."""

    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form notes saved with the config (never read by the env)."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (tuples become lists)."""
        from flightrl.configs import to_dict

        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EnvConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(f"unknown env config keys {unknown}", where="env config",
                              fix=f"use only: {', '.join(sorted(names))}")
        data = dict(data)
        if data.get("pitch_limits_deg") is not None:
            data["pitch_limits_deg"] = tuple(float(x) for x in data["pitch_limits_deg"])
        return cls(**data)

    # Derived numbers, valid on a resolved config (make_config).
    @property
    def dt(self) -> float:
        return 1.0 / self.fps

    @property
    def square_side_m(self) -> float:
        return square_side(self.square_area_m2)

    @property
    def hold_damping_n_s_per_m(self) -> float:
        return hold_damping(self.drone_mass_kg, self.hold_stiffness_n_per_m, self.hold_damping_ratio)


def _metadata(dataset_meta):
    """FlightMetadata from FlightMetadata or FlightData."""
    return getattr(dataset_meta, "metadata", dataset_meta)


def make_config(dataset_meta, base: EnvConfig | None = None, **overrides) -> EnvConfig:
    """A resolved, checked EnvConfig: ``base`` (or the defaults), then ``overrides``, then the dataset's values.

    ``dataset_meta``: the dataset's FlightMetadata (or a FlightData). Unknown names raise
    ConfigError listing the choices.
    """
    names = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ConfigError(f"unknown env option(s) {unknown}", where="env keyword arguments",
                          fix=f"use only: {', '.join(sorted(names - {'extra'}))}")
    cfg = dataclasses.replace(base or EnvConfig(), **overrides)
    cfg.reward_mode = str(cfg.reward_mode)
    if cfg.reward_mode not in REWARD_MODES:
        raise choice_error("reward mode", cfg.reward_mode, REWARD_MODES)
    if cfg.wind not in WIND_MODES:
        raise choice_error("wind", cfg.wind, WIND_MODES)
    cfg.path = ",".join(path_names(cfg.path))

    meta = _metadata(dataset_meta)
    if cfg.flight_geometry is None:
        cfg.flight_geometry = cfg.altitude_m is None and cfg.hfov_deg is None
    cfg.flight_weights = resolve_flight_weights(cfg.flight_weights, meta.records())
    if cfg.fps is None:
        cfg.fps = float(meta.sync.fps)
    if cfg.width is None:
        cfg.width = int(meta.camera.width)
    if cfg.height is None:
        cfg.height = int(meta.camera.height)
    if cfg.hfov_deg is None:
        cfg.hfov_deg = float(meta.camera.hfov_deg)
    if cfg.altitude_m is None:
        cfg.altitude_m = float(meta.altitude_m)
    if cfg.pitch_limits_deg is None:
        cfg.pitch_limits_deg = (float(meta.gimbal.pitch_min_deg), float(meta.gimbal.pitch_max_deg))
    cfg.pitch_limits_deg = tuple(float(x) for x in cfg.pitch_limits_deg)
    if cfg.terminate_on_engage is None:
        cfg.terminate_on_engage = ends_on_engage(cfg.reward_mode)
    if cfg.episode_steps is None:
        lap_s = 4.0 * cfg.square_side_m / cfg.target_speed_mps
        cfg.episode_steps = max(1, round(lap_s * cfg.fps))
    _check_numbers(cfg)
    if cfg.detection_noise and meta.detector.stats.visible_frames == 0:
        raise DatasetError("the dataset has no detections, so its detector's noise cannot be replayed",
                           where="meta/flightrl.json detector.stats",
                           fix="ingest with a detector (--detector log|pad|yolo), or pass detection_noise=False")
    return cfg


def _check_numbers(cfg: EnvConfig) -> None:
    def bad(name: str, why: str, fix: str):
        return ConfigError(f"{name}={getattr(cfg, name)!r} {why}", where=name, fix=fix)

    for name in ("fps", "hfov_deg", "altitude_m", "max_rate_dps", "max_accel_dps2", "square_area_m2",
                 "pad_size_m", "engage_radius_m", "drone_mass_kg", "hold_stiffness_n_per_m", "gust_duration_s"):
        if not getattr(cfg, name) > 0:
            raise bad(name, "must be positive", "give a number > 0")
    for name in ("response_tau_s", "target_speed_mps", "random_speed_max_mps", "wind_force_n", "gust_force_n",
                 "hold_radius_m", "hold_damping_ratio", "gimbal_jitter_dps_per_n", "disturbance_scale"):
        if not getattr(cfg, name) >= 0:
            raise bad(name, "must not be negative", "give a number >= 0")
    if not cfg.lag_spread >= 1:
        raise bad("lag_spread", "must be at least 1", "give 1 for a fixed lag, or e.g. 2 for τ/2 … 2τ")
    if cfg.target_speed_mps == 0 and set(path_names(cfg.path)) & {"square", "circle", "figure8", "wander"}:
        raise bad("target_speed_mps", f"must be positive for path {cfg.path!r}", "give a speed > 0")
    if not 0 < cfg.hfov_deg < 180:
        raise bad("hfov_deg", "must be inside (0, 180)", "give the camera's horizontal field of view in degrees")
    if cfg.episode_steps < 1 or cfg.hold_steps < 1 or cfg.width < 1 or cfg.height < 1:
        raise ConfigError("episode_steps, hold_steps, width and height must be at least 1", where="env config",
                          fix="give positive integers")
    lo, hi = cfg.pitch_limits_deg
    if not lo < cfg.nominal_pitch_deg <= hi or cfg.nominal_pitch_deg >= 0:
        raise bad("nominal_pitch_deg", f"must look down (< 0) inside the pitch limits {lo} … {hi}",
                  "give a pitch such as -60")
    # The position hold integrates in substeps of at most 0.1 s (wind.hover_substeps); semi-implicit
    # Euler stays stable there while c·h/m and ω·h are below 2.
    h = min(cfg.dt, 0.1)
    if cfg.hold_damping_n_s_per_m / cfg.drone_mass_kg * h >= 2.0 or \
            math.sqrt(cfg.hold_stiffness_n_per_m / cfg.drone_mass_kg) * h >= 2.0:
        raise ConfigError("the position hold is too stiff to integrate in 0.1 s steps", where="hold_stiffness_n_per_m",
                          fix="lower hold_stiffness_n_per_m or hold_damping_ratio, or raise drone_mass_kg")
