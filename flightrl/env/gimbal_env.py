"""GimbalTrackEnv: one replay environment, a thin gymnasium shell around ``sim``.

The dynamics live in ``sim`` (and the pure modules it calls); this class holds one episode's
state as Python floats and runs those equations with ``xp=SCALAR``. At reset it draws the whole
episode's world inputs (target path, wind, detector draws) in one numpy call from the episode
key, so a step costs no numpy call but building the observation.

    env = gymnasium.make("flightrl/GimbalTrack-v0", dataset=DIR, reward_mode="4", wind="continuous",
                         path="square")
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

from flightrl.dataset.load import open_flight
from flightrl.env import noise
from flightrl.env.config import EnvConfig, make_config
from flightrl.env.mathops import SCALAR
from flightrl.env.metrics import pixel_error
from flightrl.env.observation import OBS_HIGH, OBS_LOW
from flightrl.env.sim import World, advance, initial_state, observe, sense

_INPUT_CHUNK = 64
"""Steps of world inputs drawn at a time by the single env."""


def resolve_config(flight, config: EnvConfig | None, reward_mode, wind, path, overrides: dict) -> EnvConfig:
    """The env's config: ``config`` (or defaults), then the named arguments and overrides, then the dataset."""
    named = {k: v for k, v in (("reward_mode", reward_mode), ("wind", wind), ("path", path)) if v is not None}
    return make_config(flight, config, **named, **overrides)


class GimbalTrackEnv(gymnasium.Env):
    """Keep a drone gimbal camera's target at the image centre, in wind, on a replayed flight.

    ``dataset``: a flightrl dataset folder or a FlightData. ``reward_mode``, ``wind``, ``path``
    and any EnvConfig field as keyword override the ``config`` (None: EnvConfig's defaults:
    mode "4", continuous wind, square path). Observation: 11 float32 (``observation.OBS_NAMES``);
    action: yaw and pitch rate in [−1, 1] × ``max_rate_dps``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, dataset, reward_mode: str | None = None, wind: str | None = None, path: str | None = None,
                 render_mode: str | None = None, config: EnvConfig | None = None, **overrides):
        self.flight = open_flight(dataset)
        self.config = resolve_config(self.flight, config, reward_mode, wind, path, overrides)
        self.world = World(self.config, self.flight, where=str(getattr(self.flight, "root", "dataset")))
        self.params = self.world.params
        self.metadata = {**self.metadata, "render_fps": self.config.fps}
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            from flightrl.errors import choice_error

            raise choice_error("render mode", render_mode, self.metadata["render_modes"])
        self.render_mode = render_mode
        self.observation_space = spaces.Box(OBS_LOW, OBS_HIGH, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._key = None
        self._plan = None
        self._inputs: list[list[float]] = []  # per step: target x, y, wind fx, fy, fz, detector draws
        self._state = None
        self._renderer = None
        self._renderer_episode = None

    # -- gymnasium API ---------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # The first episode's key comes from np_random; each next one follows from the last (noise.py).
        self._key = noise.key_from_rng(self.np_random) if seed is not None or self._key is None \
            else noise.next_key(self._key)
        self._plan = plan = self.world.plan(self._key)
        self.params = self.world.params_of(plan, self._key)
        self._inputs = []
        self._draw_inputs(0)
        s = initial_state(float(plan.yaw0), float(plan.pitch0), int(plan.horizon), SCALAR)
        tx, ty, _, _, _, miss, ju, jv, _, _ = self._inputs[0]
        sense(s, tx, ty, miss, ju, jv, self.params, SCALAR)
        self._state = s
        return observe(s, self.params), self._info()

    def _draw_inputs(self, upto: int) -> None:
        """Extend the episode's world inputs (as Python floats) to cover step ``upto``, a chunk at a time:
        most training episodes end long before the horizon, so drawing all of it at reset is waste."""
        start = len(self._inputs)
        steps = np.arange(start, max(upto + 1, start + _INPUT_CHUNK))
        inputs = self.world.step_inputs(self._key, self._plan, steps)
        self._inputs.extend(np.array(inputs).T.tolist())

    def step(self, action):
        s = self._state
        if s.t + 1 >= len(self._inputs):
            self._draw_inputs(s.t + 1)
        r, terminated, truncated = advance(s, float(action[0]), float(action[1]), self._inputs[s.t + 1], self.params,
                                           SCALAR)
        return observe(s, self.params), float(r), bool(terminated), bool(truncated), self._info()

    def _info(self) -> dict:
        s, p = self._state, self.params
        # One array for all vector-valued entries (then views of it): numpy calls dominate a step's cost.
        v = np.array((s.aim_x - s.target_x, s.aim_y - s.target_y, s.target_x, s.target_y, s.aim_x, s.aim_y, s.fx,
                      s.fy, s.fz, s.cmd_yaw_dps, s.cmd_pitch_dps, s.dx, s.dy, p.altitude + s.dz))
        return {
            "aim_error_m": v[0:2],
            "dist_m": s.dist,
            "pixel_error": pixel_error(s.u, s.v, s.front, p.width, p.height, SCALAR),
            "engaged": s.engaged,
            "out_of_frame": s.left_frame,
            "in_frame": s.in_frame,
            "visible": s.visible,
            "target_xy": v[2:4],
            "aim_xy": v[4:6],
            "wind_force": v[6:9],
            "command_dps": v[9:11],
            "yaw_deg": s.yaw,
            "pitch_deg": s.pitch,
            "drone_pos": v[11:14],
            "hold_count": s.hold_count,
            "step": s.t,
        }

    # -- rendering -------------------------------------------------------------------------------------

    def render_state(self):
        """The camera pose and target for ``flightrl.env.render`` (wind drift and shake are in the pose)."""
        from flightrl.env.render import RenderState

        return RenderState.of_sim(self._state, self.params.altitude, self.config.pad_size_m)

    def render_episode(self) -> int:
        """The dataset episode whose frames (and flight's camera) draw this episode's view."""
        return render_episode(self.world, self._plan.episode if self._plan is not None else 0)

    @property
    def recorded_episode(self) -> int | None:
        """The dataset episode this episode replays (path ``recorded``), else None."""
        return recorded_episode(self.world, None if self._plan is None else self._plan.episode)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        episode = self.render_episode()
        if self._renderer is None or self._renderer_episode != episode:
            self._renderer, self._renderer_episode = scene_renderer(self.flight, self.config, episode), episode
        return self._renderer.render(self.render_state())


def recorded_episode(world: World, plan_episode) -> int | None:
    """The dataset episode an episode with this plan index replays (path ``recorded``), else None."""
    if world.config.path != "recorded" or plan_episode is None:
        return None
    return world.tracks[int(plan_episode)].episode


def render_episode(world: World, plan_episode) -> int:
    """The dataset episode whose frames draw an episode's view: the replayed track's (path ``recorded``), the
    drawn episode's in a dataset of many flights (its flight's ground), else episode 0."""
    if world.config.path == "recorded":
        return int(world.tracks[int(plan_episode)].episode)
    return int(plan_episode) if world.flights.count > 1 else 0


def episode_camera(flight, config: EnvConfig, episode: int = 0) -> tuple[float, float]:
    """(field of view in degrees, altitude in metres) an episode drawn from dataset episode ``episode`` flies
    with: its own flight's where the config keeps each flight's geometry, else the config's."""
    if config.flight_geometry and flight is not None:
        record = flight.episode_record(episode)
        return float(record.camera.hfov_deg), float(record.altitude_m)
    return float(config.hfov_deg), float(config.altitude_m)


def scene_renderer(flight, config: EnvConfig, episode: int = 0):
    """The renderer of the env's camera view (``render()``), its ground and target from dataset episode ``episode``."""
    from flightrl.env.render import SceneRenderer

    hfov_deg, altitude_m = episode_camera(flight, config, episode)
    return SceneRenderer(flight, config.width, config.height, hfov_deg, altitude_m=altitude_m, episode=episode)
