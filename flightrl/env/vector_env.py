"""GimbalTrackVectorEnv: N replay environments stepped together, one numpy call per equation.

The same ``sim`` functions as the single env, with ``xp=numpy`` over arrays of N envs: env i of
a vector env reset with seed s follows exactly the episode a GimbalTrackEnv reset with seed
s + i would (gymnasium's convention for vector seeds), step for step.

Autoreset: **same step** (``AutoresetMode.SAME_STEP``). When an env's episode ends, ``step``
returns that step's reward, terminated/truncated and info, but the *new* episode's first
observation; the observation the episode ended on is in ``info["final_obs"]`` (N, 11), which
equals the returned observation for envs that did not end, so ``info["final_obs"]`` is always
the true next observation for a replay buffer. ``info["_final_obs"]`` marks the envs that ended.
Every step is a real transition (none is spent on resetting).

    envs = gymnasium.make_vec("flightrl/GimbalTrack-v0", num_envs=4096,
                              vectorization_mode="vector_entry_point", dataset=DIR)
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from flightrl.dataset.load import open_flight
from flightrl.env import noise
from flightrl.env.config import EnvConfig
from flightrl.env.gimbal_env import recorded_episode, render_episode, resolve_config
from flightrl.env.mathops import ARRAY
from flightrl.env.metrics import pixel_error
from flightrl.env.observation import OBS_HIGH, OBS_LOW
from flightrl.env.sim import Plan, SimParams, SimState, World, advance, initial_state, observe, sense


class Privileged(NamedTuple):
    """What the world is, not what the camera sees: for bounds (`flightrl.agents.oracle`), never for a policy."""

    state: SimState
    params: SimParams
    world: World
    keys: np.ndarray
    plan: Plan


class GimbalTrackVectorEnv(VectorEnv):
    """``num_envs`` GimbalTrackEnv in one: same arguments, batched observations, rewards and infos."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int, dataset, reward_mode: str | None = None, wind: str | None = None,
                 path: str | None = None, config: EnvConfig | None = None, **overrides):
        self.flight = open_flight(dataset)
        self.config = resolve_config(self.flight, config, reward_mode, wind, path, overrides)
        self.world = World(self.config, self.flight, where=str(getattr(self.flight, "root", "dataset")))
        self.params = self.world.params
        """Every env's SimParams: one flight's numbers, or arrays of N (each env's flight) for many flights."""
        self.num_envs = int(num_envs)
        self.metadata = {**self.metadata, "render_fps": self.config.fps}
        self.single_observation_space = spaces.Box(OBS_LOW, OBS_HIGH, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._keys: np.ndarray | None = None
        self._plan: Plan | None = None
        self._state = None

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        one_seed = isinstance(seed, (int, np.integer))
        super().reset(seed=int(seed) if one_seed else None)
        n = self.num_envs
        if seed is not None:
            seeds = [int(seed) + i for i in range(n)] if one_seed else list(seed)
            if len(seeds) != n:
                from flightrl.errors import ConfigError

                raise ConfigError(f"{len(seeds)} seeds for {n} envs", where="seed", fix="give one seed per env")
            # Env i's first key as a GimbalTrackEnv reset with seed s + i draws it.
            self._keys = np.array([noise.key_from_rng(seeding.np_random(int(s))[0]) for s in seeds], dtype=np.uint64)
        elif self._keys is None:
            self._keys = noise.key_from_rng(self.np_random, n)
        else:
            self._keys = noise.next_key(self._keys)
        self._plan = Plan(*(np.array(f) for f in self.world.plan(self._keys)))
        self.params = self.world.params_of(self._plan, self._keys)
        self._state, obs = self._start(self._keys, self._plan)
        return obs, self._info()

    def _start(self, keys: np.ndarray, plan: Plan):
        """A fresh state for envs with these keys and plans, sensed at step 0, and its observation."""
        s = initial_state(plan.yaw0.astype(np.float64), plan.pitch0.astype(np.float64), plan.horizon, ARRAY)
        tx, ty, _, _, _, miss, ju, jv, _, _ = self.world.step_inputs(keys, plan, np.zeros(len(keys), dtype=np.int64))
        params = self.world.params_of(plan, keys)
        sense(s, tx, ty, miss, ju, jv, params, ARRAY)
        return s, observe(s, params)

    def step(self, actions):
        s = self._state
        actions = np.asarray(actions, dtype=np.float64)
        inputs = self.world.step_inputs(self._keys, self._plan, s.t + 1)
        reward, terminated, truncated = advance(s, actions[:, 0], actions[:, 1], inputs, self.params, ARRAY)
        obs = observe(s, self.params)
        info = self._info()
        done = terminated | truncated
        info["_final_obs"] = done
        if done.any():
            info["final_obs"] = obs.copy()
            rows = np.flatnonzero(done)
            self._keys[rows] = noise.next_key(self._keys[rows])
            plan = self.world.plan(self._keys[rows])
            for field, new in zip(self._plan, plan, strict=True):
                field[rows] = new
            if self.world.per_episode_params:
                self.params = self.world.params_of(self._plan, self._keys)
            fresh, obs[rows] = self._start(self._keys[rows], plan)
            s.copy_rows_from(fresh, rows)
        else:
            info["final_obs"] = obs
        return obs, reward.astype(np.float64), terminated, truncated, info

    # -- rendering -------------------------------------------------------------------------------------

    def render_state(self, i: int):
        """Env ``i``'s camera pose and target for ``flightrl.env.render``, as ``GimbalTrackEnv.render_state``."""
        from flightrl.env.render import RenderState

        return RenderState.of_sim(self._state, float(np.broadcast_to(self.params.altitude, self.num_envs)[i]), self.config.pad_size_m, row=i)

    def render_episode(self, i: int) -> int:
        """The dataset episode whose frames draw env ``i``'s view (``gimbal_env.render_episode``)."""
        return render_episode(self.world, 0 if self._plan is None else self._plan.episode[i])

    def flight_of(self, i: int) -> int:
        """The flight env ``i``'s episode flies (index into ``flight.metadata.records()``)."""
        return int(self._plan.flight[i])

    def recorded_episode(self, i: int) -> int | None:
        """The dataset episode env ``i``'s episode replays (path ``recorded``), else None."""
        return recorded_episode(self.world, None if self._plan is None else self._plan.episode[i])

    def privileged(self) -> Privileged:
        """The envs' true state, parameters, world and episode keys and plans (live, not copies)."""
        if self._state is None:
            from flightrl.errors import ConfigError

            raise ConfigError("the vector env has not been reset", where="privileged", fix="call reset() first")
        return Privileged(self._state, self.params, self.world, self._keys, self._plan)

    # -- exact resume ------------------------------------------------------------------------------------

    def state_dict(self) -> dict:
        """Everything that decides the envs' future given the actions (copies): episode keys, per-episode
        plans and the sim state, as numpy arrays keyed by name. ``load_state_dict`` restores it exactly."""
        if self._state is None:
            from flightrl.errors import ConfigError

            raise ConfigError("the vector env has not been reset", where="state_dict", fix="call reset() first")
        return {"keys": self._keys.copy(),
                "plan": {name: np.array(f) for name, f in zip(Plan._fields, self._plan, strict=True)},
                "state": {name: np.array(getattr(self._state, name)) for name in SimState.__slots__},
                "np_random": self.np_random.bit_generator.state}

    def load_state_dict(self, snapshot: dict) -> None:
        """Restore a ``state_dict`` snapshot (of an env with the same config and number of envs)."""
        keys = np.asarray(snapshot["keys"], dtype=np.uint64)
        if keys.shape != (self.num_envs,):
            from flightrl.errors import ConfigError

            raise ConfigError(f"a snapshot of {keys.shape[0]} envs for {self.num_envs}", where="load_state_dict",
                              fix="restore into a vector env made with the same num_envs and config")
        self._keys = keys.copy()
        plan = dict(snapshot["plan"])
        plan.setdefault("flight", np.zeros(self.num_envs, dtype=np.int64))  # a snapshot from before flights
        plan.setdefault("path", np.zeros(self.num_envs, dtype=np.int64))  # a snapshot from before path mixes
        self._plan = Plan(*(np.array(plan[name]) for name in Plan._fields))
        self.params = self.world.params_of(self._plan, self._keys)
        state = SimState()
        for name in SimState.__slots__:
            setattr(state, name, np.array(snapshot["state"][name]))
        self._state = state
        self.np_random.bit_generator.state = snapshot["np_random"]

    def _info(self) -> dict:
        s, p = self._state, self.params
        # The vector-valued entries share one (14, N) buffer, each a transposed (N, k) view of it:
        # one allocation and 14 contiguous row writes instead of five stacks.
        rows = (s.aim_x - s.target_x, s.aim_y - s.target_y, s.target_x, s.target_y, s.aim_x, s.aim_y, s.fx, s.fy,
                s.fz, s.cmd_yaw_dps, s.cmd_pitch_dps, s.dx, s.dy, p.altitude + s.dz)
        v = np.empty((len(rows), self.num_envs))
        for i, row in enumerate(rows):
            v[i] = row
        return {
            "aim_error_m": v[0:2].T,
            "dist_m": s.dist,
            "pixel_error": pixel_error(s.u, s.v, s.front, p.width, p.height, ARRAY),
            "engaged": s.engaged,
            "out_of_frame": s.left_frame,
            "in_frame": s.in_frame,
            "visible": s.visible,
            "target_xy": v[2:4].T,
            "aim_xy": v[4:6].T,
            "wind_force": v[6:9].T,
            "command_dps": v[9:11].T,
            "yaw_deg": s.yaw,
            "pitch_deg": s.pitch,
            "drone_pos": v[11:14].T,
            "hold_count": s.hold_count,
            "step": s.t,
        }
