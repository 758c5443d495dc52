"""One step of the replay world, shared line for line by the single env and the vector env.

The world is: a drone hovering at (0, 0, altitude) and drifting in the wind (``wind``), its gimbal
(``gimbal``), a target moving on the ground (``target``), a detector boxing it (``detection``),
and the reward (``rewards``). ``SimState`` holds the state as floats (single env, ``xp=SCALAR``)
or as arrays of N envs (vector env, ``xp=numpy``); ``advance`` and ``sense`` update it in place.

Everything random in an episode is a function of its key (``noise``): ``World.plan`` turns keys
into per-episode choices (random start, gust directions, recorded episode) and
``World.step_inputs`` into per-step ones (target position, wind force, detector draws), as
arrays over steps (single env, at reset) or over envs (vector env, every step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from flightrl.env import camera, disturbance, noise, rewards, target, wind
from flightrl.env.config import EnvConfig
from flightrl.env.detection import DetectorNoise, detector_missing, jitter, target_in_image
from flightrl.env.flights import FlightTable, choose
from flightrl.env.geometry import aim_point, gimbal_pose
from flightrl.env.gimbal import gimbal_step, response_alpha, response_alphas
from flightrl.env.mathops import ARRAY
from flightrl.env.observation import observation
from flightrl.errors import DatasetError


@dataclass(frozen=True)
class SimParams:
    """The numbers ``advance`` and ``sense`` need, resolved once from an EnvConfig."""

    dt: float
    alpha: float
    # altitude, f_px and noise are one flight's (floats), or per env (arrays) in a vector env of many flights
    max_rate_change: float
    max_rate: float
    pitch_min: float
    pitch_max: float
    altitude: float
    hover_substeps: int
    hover_dt: float
    mass: float
    stiffness: float
    damping: float
    jitter_gain: float
    f_px: float
    width: int
    height: int
    half_pad: float
    engage_radius: float
    hold_radius: float
    hold_steps: int
    noise: DetectorNoise
    mode: str
    weights: rewards.RewardWeights
    terminate_on_engage: bool
    terminate_on_out_of_frame: bool
    camera_disturbance: bool = False
    """wind recorded | fitted: the gimbal's jitter is the step's disturbance input, not the wind force's."""

    @classmethod
    def from_config(cfg: type, config: EnvConfig, detector_noise: DetectorNoise) -> SimParams:
        c = config
        substeps = wind.hover_substeps(c.dt)
        return cfg(dt=c.dt, hover_substeps=substeps, hover_dt=c.dt / substeps, alpha=response_alpha(c.dt, c.response_tau_s), max_rate_change=c.max_accel_dps2 * c.dt,
                   max_rate=c.max_rate_dps, pitch_min=c.pitch_limits_deg[0], pitch_max=c.pitch_limits_deg[1],
                   altitude=c.altitude_m, mass=c.drone_mass_kg, stiffness=c.hold_stiffness_n_per_m,
                   damping=c.hold_damping_n_s_per_m, jitter_gain=c.gimbal_jitter_dps_per_n,
                   f_px=float(camera.focal_px(c.width, c.hfov_deg)), width=c.width, height=c.height,
                   half_pad=c.pad_size_m / 2.0, engage_radius=c.engage_radius_m, hold_radius=c.hold_radius_m,
                   hold_steps=c.hold_steps, noise=detector_noise, mode=c.reward_mode,
                   weights=rewards.REWARD_TABLE[c.reward_mode], terminate_on_engage=bool(c.terminate_on_engage),
                   terminate_on_out_of_frame=bool(c.terminate_on_out_of_frame),
                   camera_disturbance=disturbance.is_disturbance(c.wind))


_NO_MOTION = np.zeros(2)
_NEVER = np.iinfo(np.int64).max // 2
"""A gust start no step reaches (pads the gust schedule of a mix's path with fewer gusts)."""


class SimState:
    """The world's state (floats, or arrays of N envs) and the outputs of the last step."""

    __slots__ = (
        "t", "horizon",
        # gimbal: angles (deg), servo rates and measured rates (deg/s)
        "yaw", "pitch", "yaw_rate", "pitch_rate", "meas_yaw_rate", "meas_pitch_rate",
        # hover drift from (0, 0, altitude) (m) and its rate (m/s)
        "dx", "dy", "dz", "vx", "vy", "vz",
        # detector: miss chain, target in the image, the observation's held box features
        "missing", "in_frame", "visible", "err_x", "err_y", "box_w", "box_h",
        # the previous action, the aim error, the hold counter
        "prev_yaw_cmd", "prev_pitch_cmd", "dist", "hold_count",
        # outputs of the last step, for info and render_state
        "target_x", "target_y", "aim_x", "aim_y", "u", "v", "front", "engaged", "left_frame",
        "fx", "fy", "fz", "cmd_yaw_dps", "cmd_pitch_dps", "jitter_yaw_dps", "jitter_pitch_dps",
    )

    def copy_rows_from(self, other: SimState, rows: np.ndarray) -> None:
        """Vector env: write ``other`` (the state of a few envs) into rows ``rows`` of this one."""
        for name in self.__slots__:
            getattr(self, name)[rows] = getattr(other, name)


class Plan(NamedTuple):
    """Per-episode choices, drawn from the episode key (fields are (...) or (..., k) arrays)."""

    horizon: np.ndarray
    start_xy: np.ndarray
    velocity_xy: np.ndarray
    episode: np.ndarray
    """Index into World.tracks (path ``recorded``), else the dataset episode whose disturbance (wind recorded |
    fitted) and flight the episode takes (0 for a one-flight dataset without them)."""
    yaw0: np.ndarray
    pitch0: np.ndarray
    gust_starts: np.ndarray
    gust_cos: np.ndarray
    gust_sin: np.ndarray
    flight: np.ndarray
    """The flight the episode flies (index into World.flights): its altitude, camera and detection noise."""
    path: np.ndarray
    """The path the episode flies (index into World.paths): 0 unless ``EnvConfig.path`` is a mix."""


class StepInputs(NamedTuple):
    """What the world brings at a step, independent of the policy."""

    target_x: np.ndarray
    target_y: np.ndarray
    fx: np.ndarray
    fy: np.ndarray
    fz: np.ndarray
    miss_draw: np.ndarray
    jitter_u: np.ndarray
    jitter_v: np.ndarray
    dist_yaw: np.ndarray
    """wind recorded | fitted: the camera's disturbance rate (deg/s) about the yaw axis (else 0)."""
    dist_pitch: np.ndarray


class World:
    """The static part of the world (config, dataset tracks) and the key → inputs maps."""

    def __init__(self, config: EnvConfig, flight=None, where: str = "dataset"):
        self.config = c = config
        self.flights = FlightTable.build(c, flight)
        self.noise = self.flights.noise[0]
        self.params = SimParams.from_config(c, self.noise)
        """The first flight's; ``flights.params_for`` gives each episode's."""
        self.side_m = c.square_side_m
        self.paths = target.path_names(c.path)
        self.gust_steps = max(1, round(c.gust_duration_s * c.fps))
        self.tracks: list[target.RecordedTrack] = []
        self.fitted_path = None
        if c.path in ("recorded", "fitted"):
            tracks = self._recorded_tracks(flight, where)
            if c.path == "fitted":
                self.fitted_path = target.FittedPath.from_tracks(tracks, c.fps)
            else:
                self.tracks = tracks
        self.wander_path = target.FittedPath.wander(self.side_m, c.target_speed_mps) if "wander" in self.paths \
            else None
        if c.path == "recorded":
            if c.recorded_episode is not None and c.recorded_episode not in [t.episode for t in self.tracks]:
                raise DatasetError(f"episode {c.recorded_episode} has no usable target boxes",
                                   where="recorded_episode",
                                   fix=f"choose one of: {', '.join(str(t.episode) for t in self.tracks)}")
            longest = max(len(t.xy) for t in self.tracks)
            self.track_xy = np.stack([np.pad(t.xy, ((0, longest - len(t.xy)), (0, 0)), mode="edge")
                                      for t in self.tracks])
            self.track_len = np.array([len(t.xy) for t in self.tracks])
            self.track_horizon = np.minimum(self.track_len - 1, c.episode_steps)
            self.track_yaw0 = np.array([t.start_yaw_deg for t in self.tracks])
            self.track_pitch0 = np.clip([t.start_pitch_deg for t in self.tracks], *c.pitch_limits_deg)
            self.track_episode = np.array([t.episode for t in self.tracks], dtype=np.int64)
            self.track_cdf = self.flights.chooser(self.track_episode, "an episode with a boxed target")
        episodes = len(self.flights.episode_flight)
        self.episode_cdf = self.flights.chooser(np.arange(episodes), "episodes") if self.flights.count > 1 else None
        self.gusts = wind.has_gusts(c.wind)
        self.continuous = wind.has_continuous(c.wind)
        self.recorded_rates = self.fitted_bank = None
        if disturbance.is_disturbance(c.wind):
            self._load_disturbance(flight, where)
        # Gust moments are fixed by the path and horizon; only their directions are drawn. (paths, gusts): a path
        # of a mix with fewer gusts pads its row with moments no episode reaches.
        schedules = [self._gust_schedule(c.episode_steps, path) for path in self.paths]
        self.gust_schedules = np.full((len(schedules), max(len(g) for g in schedules)), _NEVER, dtype=np.int64)
        for row, schedule in zip(self.gust_schedules, schedules, strict=True):
            row[:len(schedule)] = schedule
        # Square, circle and figure-eight are the same every episode of a flight: computed once per path and
        # flight's centre, (paths, flights, 2, steps), looked up per step.
        self.fixed_path = None
        if set(self.paths) <= {"square", "circle", "figure8"}:
            t = np.arange(c.episode_steps + 1)
            self.fixed_path = np.stack([np.stack([np.stack(self._path_xy(path, None, t, None, (xy[0], xy[1])))
                                                  for xy in self.flights.center]) for path in self.paths])
        if self.tracks:
            self.track_gusts = np.stack([self._gust_schedule(h) for h in self.track_horizon])

    @property
    def per_episode_params(self) -> bool:
        """Whether episodes differ in their SimParams (several flights, or a randomised lag)."""
        return self.flights.count > 1 or self.config.lag_spread > 1

    def params_of(self, plan: Plan, key) -> SimParams:
        """The SimParams of the episodes with these plans and keys: their flight's altitude, camera and detection
        noise (`FlightTable.params_for`), and with ``lag_spread`` their own gimbal lag (floats for one env)."""
        params = self.flights.params_for(self.params, plan.flight)
        c = self.config
        if c.lag_spread <= 1:
            return params
        u = noise.uniform(key, noise.DOMAIN_COUNTER, noise.LAG_DRAW)
        tau = c.response_tau_s * np.power(c.lag_spread, 2.0 * u - 1.0)
        alpha = response_alphas(c.dt, tau)
        return replace(params, alpha=float(alpha) if np.ndim(key) == 0 else alpha)

    @property
    def center(self) -> tuple[float, float]:
        """The nominal aim point of the first flight (every flight's, for a dataset of one): where paths centre."""
        return float(self.flights.center[0, 0]), float(self.flights.center[0, 1])

    def _recorded_tracks(self, flight, where: str) -> list[target.RecordedTrack]:
        path = self.config.path
        if flight is None:
            raise DatasetError(f"path {path!r} needs a dataset", where=where, fix="pass dataset=DIR")
        flown = self.flights.weight[self.flights.episode_flight] > 0  # held-out flights lend no track
        tracks = [t for t in target.recorded_tracks(flight) if flown[t.episode]]
        if not tracks:
            raise DatasetError(f"path {path!r} needs an episode with at least 2 frames where the target is boxed; "
                               "this dataset has none", where=where,
                               fix="ingest with a detector (--detector log|pad|yolo), or choose another path")
        return tracks

    def _load_disturbance(self, flight, where: str) -> None:
        """wind recorded | fitted: the dataset's measured series or fitted models, and which row each track uses."""
        from flightrl.dataset.disturbance import require_disturbance

        c = self.config
        if flight is None:
            raise DatasetError(f"wind {c.wind!r} needs a dataset", where=where, fix="pass dataset=DIR")
        found = require_disturbance(flight, f"wind {c.wind!r}")
        if c.wind == "recorded":
            self.recorded_rates = disturbance.RecordedTable.from_disturbance(found, c.dt)
        else:
            self.fitted_bank = disturbance.FittedBank.from_models(found.episodes)
        self.disturbance_rows = len(found.bounds)
        if c.recorded_episode is not None and not 0 <= c.recorded_episode < self.disturbance_rows:
            raise DatasetError(f"episode {c.recorded_episode} is not in the dataset", where="recorded_episode",
                               fix=f"choose one of 0 … {self.disturbance_rows - 1}")

    def disturbance_row(self, plan: Plan):
        """The dataset episode whose disturbance an episode replays (path recorded: its track's episode)."""
        if self.config.path == "recorded":
            return self.track_episode[plan.episode]
        return plan.episode

    def _gust_schedule(self, horizon: int, path: str | None = None) -> np.ndarray:
        c = self.config
        return wind.gust_starts(path or c.path, int(horizon), c.fps, self.gust_steps, side_m=self.side_m,
                                speed_mps=c.target_speed_mps)

    def _path_of(self, key, shape):
        """Index into ``paths`` of the episodes keyed ``key``: uniform over a mix, its own draw; else 0."""
        if len(self.paths) == 1:
            return np.zeros(shape, dtype=np.int64) if shape else 0
        u = noise.uniform(key, noise.DOMAIN_COUNTER, noise.PATH_PICK)
        which = np.minimum((u * len(self.paths)).astype(np.int64), len(self.paths) - 1)
        return which if shape else int(which)

    def plan(self, key) -> Plan:
        """Per-episode choices for episode key(s) ``key`` (shape (...)); fields the path or wind do not use are 0."""
        c = self.config
        key = np.asarray(key, dtype=np.uint64)
        shape = key.shape
        gusts = self.gust_schedules.shape[-1] if self.gusts else 0
        # the dataset episode whose disturbance (and flight) this episode takes; path recorded: its track's
        picks_episode = c.path != "recorded" and (disturbance.is_disturbance(c.wind) or self.flights.count > 1)
        needs_draws = gusts or "random" in self.paths or c.path == "recorded" or picks_episode
        u = noise.reset_uniforms(key, gusts) if needs_draws else None
        path = self._path_of(key, shape)
        if c.path == "recorded":
            if c.recorded_episode is not None:
                episode = np.full(shape, [t.episode for t in self.tracks].index(c.recorded_episode))
            else:
                episode = choose(u[..., noise.EPISODE_PICK], len(self.tracks), self.track_cdf)
            horizon, yaw0, pitch0 = self.track_horizon[episode], self.track_yaw0[episode], self.track_pitch0[episode]
            starts = self.track_gusts[episode]
            flight = self.flights.episode_flight[self.track_episode[episode]]
        elif shape:
            episode = np.zeros(shape, dtype=np.int64)
            horizon = np.full(shape, c.episode_steps)
            yaw0, pitch0 = np.full(shape, c.nominal_yaw_deg), np.full(shape, c.nominal_pitch_deg)
            starts = self.gust_schedules[path]
        else:  # one env (the single env's reset: cheap constants)
            episode, horizon, yaw0, pitch0 = 0, c.episode_steps, c.nominal_yaw_deg, c.nominal_pitch_deg
            starts = self.gust_schedules[path]
        if picks_episode:
            episode = np.full(shape, c.recorded_episode) if c.recorded_episode is not None else \
                choose(u[..., noise.EPISODE_PICK], len(self.flights.episode_flight), self.episode_cdf)
        if c.path != "recorded":
            flight = self.flights.episode_flight[episode]
        start, velocity = self._random_start(u, flight, shape)
        if gusts:
            heading = 2.0 * np.pi * u[..., noise.RESET_CHANNELS:]
            gust_cos, gust_sin = np.cos(heading), np.sin(heading)
        else:
            gust_cos = gust_sin = np.zeros(np.shape(starts))
        return Plan(horizon, start, velocity, episode, yaw0, pitch0, starts, gust_cos, gust_sin, flight, path)

    def _random_start(self, u, flight, shape):
        """Path ``random``: the target's start point and velocity, in the episode's flight's region; else zeros."""
        c = self.config
        if "random" not in self.paths:
            return (np.zeros(shape + (2,)),) * 2 if shape else (_NO_MOTION, _NO_MOTION)
        center = self.flights.center[flight]
        return target.random_start(u[..., noise.START_X], u[..., noise.START_Y], u[..., noise.HEADING],
                                   u[..., noise.SPEED], center=(center[..., 0], center[..., 1]), side_m=self.side_m,
                                   max_speed_mps=c.random_speed_max_mps)

    def target_xy(self, plan: Plan, t, key=None, center=None):
        """The target's ground position at step(s) t, from the path's pure function (``fitted``: of the key too),
        around ``center`` (default: the nominal aim point of the plan's flight); in a mix, each episode's path."""
        if center is None and self.config.path != "recorded":
            xy = self.flights.center[0 if plan is None else plan.flight]
            center = (xy[..., 0], xy[..., 1])
        if len(self.paths) == 1:
            return self._path_xy(self.paths[0], plan, t, key, center)
        if np.ndim(plan.path) == 0:  # one env
            return self._path_xy(self.paths[int(plan.path)], plan, t, key, center)
        every = np.stack([np.stack(self._path_xy(path, plan, t, key, center)) for path in self.paths])
        envs = np.arange(len(plan.path))
        return every[plan.path, 0, envs], every[plan.path, 1, envs]

    def _path_xy(self, path: str, plan: Plan | None, t, key, center):
        """(x, y) at step(s) t on one path (square, circle, figure8: ``plan`` may be None)."""
        c = self.config
        t_s = np.asarray(t) * c.dt
        if path == "square":
            tx, ty = target.square_path(t_s, center=center, side_m=self.side_m, speed_mps=c.target_speed_mps)
        elif path == "random":
            tx, ty = target.random_path(t_s, center=center, side_m=self.side_m, start_xy=plan.start_xy,
                                        velocity_xy=plan.velocity_xy)
        elif path == "circle":
            tx, ty = target.circle_path(t_s, center=center, radius_m=math.sqrt(c.square_area_m2 / math.pi),
                                        speed_mps=c.target_speed_mps)
        elif path == "figure8":
            tx, ty = target.figure8_path(t_s, center=center, side_m=self.side_m, speed_mps=c.target_speed_mps)
        elif path == "fitted":
            tx, ty = self.fitted_path.xy(key, t_s, center=center)
        elif path == "wander":
            tx, ty = self.wander_path.xy(key, t_s, center=center)
        else:  # recorded
            frame = np.minimum(t, self.track_len[plan.episode] - 1)
            xy = self.track_xy[plan.episode, frame]
            tx, ty = xy[..., 0], xy[..., 1]
        return tx, ty

    def step_inputs(self, key, plan: Plan, t) -> StepInputs:
        """The world's inputs at step(s) t: key/plan of one env with t (T,), or of N envs with t (N,)."""
        c = self.config
        t = np.asarray(t)
        if self.fixed_path is not None and np.max(t) < self.fixed_path.shape[-1]:
            tx, ty = self.fixed_path[plan.path, plan.flight, 0, t], self.fixed_path[plan.path, plan.flight, 1, t]
        else:
            tx, ty = self.target_xy(plan, t, key)
        u = noise.step_uniforms(key, t)
        zeros = np.zeros(t.shape)
        if self.continuous:
            force = wind.continuous_force(u[..., noise.WIND_X:noise.WIND_Z + 1], c.wind_force_n)
            fx, fy, fz = force[..., 0], force[..., 1], force[..., 2]
        else:
            fx, fy, fz = zeros, np.zeros(t.shape), np.zeros(t.shape)  # three arrays: the state owns each
        if self.gusts:
            gx, gy = wind.gust_force(t, plan.gust_starts, self.gust_steps, plan.gust_cos, plan.gust_sin,
                                     c.gust_force_n)
            fx, fy = fx + gx, fy + gy
        dist_yaw, dist_pitch = self._disturbance(key, plan, t)
        return StepInputs(tx, ty, fx, fy, fz, u[..., noise.MISS], u[..., noise.JITTER_U],
                          u[..., noise.JITTER_V], dist_yaw, dist_pitch)

    def _disturbance(self, key, plan: Plan, t):
        """(yaw, pitch) camera disturbance rates at step(s) t: zeros but for wind recorded | fitted."""
        if self.recorded_rates is None and self.fitted_bank is None:
            return np.zeros(t.shape), np.zeros(t.shape)
        row = self.disturbance_row(plan)
        if self.recorded_rates is not None:
            rates = self.recorded_rates.rates(row, t)
        else:
            rates = disturbance.fitted_rates(self.fitted_bank, row, key, t * self.config.dt)
        rates = rates * self.config.disturbance_scale
        return rates[..., 0], rates[..., 1]


def initial_state(yaw0, pitch0, horizon, xp=ARRAY) -> SimState:
    """The state at the start of an episode (before ``sense``): gimbal at rest, no drift, target not yet seen."""
    s = SimState()
    zero = yaw0 * 0.0
    s.t = np.zeros(np.shape(yaw0), dtype=np.int64) if xp is ARRAY else 0
    s.horizon = np.array(horizon) if xp is ARRAY else horizon  # own copy: rows are overwritten on autoreset
    s.yaw, s.pitch = yaw0 + zero, pitch0 + zero
    for name in ("yaw_rate", "pitch_rate", "meas_yaw_rate", "meas_pitch_rate", "dx", "dy", "dz", "vx", "vy", "vz",
                 "err_x", "err_y", "box_w", "box_h", "prev_yaw_cmd", "prev_pitch_cmd", "dist", "target_x",
                 "target_y", "aim_x", "aim_y", "u", "v", "fx", "fy", "fz", "cmd_yaw_dps", "cmd_pitch_dps",
                 "jitter_yaw_dps", "jitter_pitch_dps"):
        setattr(s, name, zero + 0.0)  # each its own array: the vector env writes rows into them in place
    for name in ("missing", "visible", "front", "engaged", "left_frame"):
        setattr(s, name, zero > 0.0)
    s.in_frame = zero == 0.0  # so that a target starting outside the image is no "leaving" event
    s.hold_count = np.zeros(np.shape(yaw0), dtype=np.int64) if xp is ARRAY else 0
    return s


def sense(s: SimState, tx, ty, miss_draw, jitter_u, jitter_v, p: SimParams, xp=ARRAY) -> None:
    """Camera, aim point and detector at the current pose; sets the observation's box features and the error."""
    cam_z = p.altitude + s.dz
    pose = gimbal_pose(s.yaw, s.pitch, xp)
    s.aim_x, s.aim_y = aim_point(s.dx, s.dy, cam_z, pose, xp)
    u, v, box_w, box_h, front, in_frame = target_in_image(tx, ty, s.dx, s.dy, cam_z, pose, p.half_pad, p.f_px,
                                                          p.width, p.height, xp)
    s.missing = detector_missing(s.missing, miss_draw, p.noise, xp)
    visible = in_frame & xp.logical_not(s.missing)
    # The observation holds the last detection while the target is lost (DESIGN.md).
    s.err_x = xp.where(visible, 2.0 * (u / p.width + jitter(jitter_u, p.noise)) - 1.0, s.err_x)
    s.err_y = xp.where(visible, 2.0 * (v / p.height + jitter(jitter_v, p.noise)) - 1.0, s.err_y)
    s.box_w = xp.where(visible, box_w / p.width, s.box_w)
    s.box_h = xp.where(visible, box_h / p.height, s.box_h)
    s.left_frame = s.in_frame & xp.logical_not(in_frame)
    s.in_frame, s.visible, s.front = in_frame, visible, front
    s.target_x, s.target_y, s.u, s.v = tx, ty, u, v
    ex, ey = s.aim_x - tx, s.aim_y - ty
    s.dist = xp.sqrt(ex * ex + ey * ey)
    s.engaged = s.dist < p.engage_radius


def advance(s: SimState, action_yaw, action_pitch, inputs, p: SimParams, xp=ARRAY):
    """Apply one action (in [−1, 1]) for one control period; returns (reward, terminated, truncated)."""
    tx, ty, fx, fy, fz, miss_draw, jitter_u, jitter_v, dist_yaw, dist_pitch = inputs
    action_yaw, action_pitch = xp.clip(action_yaw, -1.0, 1.0), xp.clip(action_pitch, -1.0, 1.0)
    prev_dist = s.dist
    # The airframe drifts in the wind around its hover point; the same wind shakes the gimbal.
    for _ in range(p.hover_substeps):  # one substep at 10 fps and above
        s.dx, s.vx = wind.hover_step(s.dx, s.vx, fx, dt=p.hover_dt, mass=p.mass, stiffness=p.stiffness,
                                     damping=p.damping)
        s.dy, s.vy = wind.hover_step(s.dy, s.vy, fy, dt=p.hover_dt, mass=p.mass, stiffness=p.stiffness,
                                     damping=p.damping)
        s.dz, s.vz = wind.hover_step(s.dz, s.vz, fz, dt=p.hover_dt, mass=p.mass, stiffness=p.stiffness,
                                     damping=p.damping)
    if p.camera_disturbance:  # the recording's own disturbance: no force, the camera's measured shake
        s.jitter_yaw_dps, s.jitter_pitch_dps = dist_yaw, dist_pitch
    else:
        s.jitter_yaw_dps, s.jitter_pitch_dps = wind.jitter_rates(fx, fy, p.jitter_gain)
    s.cmd_yaw_dps, s.cmd_pitch_dps = action_yaw * p.max_rate, action_pitch * p.max_rate
    yaw0, pitch0 = s.yaw, s.pitch
    s.yaw, s.pitch, s.yaw_rate, s.pitch_rate = gimbal_step(
        s.yaw, s.pitch, s.yaw_rate, s.pitch_rate, s.cmd_yaw_dps, s.cmd_pitch_dps, s.jitter_yaw_dps,
        s.jitter_pitch_dps, dt=p.dt, alpha=p.alpha, max_rate_change=p.max_rate_change, pitch_min=p.pitch_min,
        pitch_max=p.pitch_max, xp=xp)
    # What an IMU on the camera would measure: the angle change over the period.
    s.meas_yaw_rate, s.meas_pitch_rate = (s.yaw - yaw0) / p.dt, (s.pitch - pitch0) / p.dt
    s.prev_yaw_cmd, s.prev_pitch_cmd = action_yaw, action_pitch
    s.fx, s.fy, s.fz = fx, fy, fz
    s.t = s.t + 1
    sense(s, tx, ty, miss_draw, jitter_u, jitter_v, p, xp)

    s.hold_count = rewards.count_hold(s.hold_count, s.engaged & (s.dist < p.hold_radius), xp)
    r = rewards.reward(p.mode, engaged=s.engaged, out_of_frame=s.left_frame, dist=s.dist, prev_dist=prev_dist,
                       hold_count=s.hold_count, hold_steps=p.hold_steps, weights=p.weights)
    s.hold_count = rewards.restart_hold(s.hold_count, p.hold_steps, xp)
    terminated = (s.engaged & p.terminate_on_engage) | (s.left_frame & p.terminate_on_out_of_frame)
    truncated = s.t >= s.horizon
    return r, terminated, truncated


def observe(s: SimState, p: SimParams) -> np.ndarray:
    """The observation vector of the current state (DESIGN.md)."""
    return observation(s.err_x, s.err_y, s.box_w, s.box_h, s.visible, s.yaw, s.pitch, s.meas_yaw_rate,
                       s.meas_pitch_rate, s.prev_yaw_cmd, s.prev_pitch_cmd,
                       pitch_limits_deg=(p.pitch_min, p.pitch_max), max_rate_dps=p.max_rate)
