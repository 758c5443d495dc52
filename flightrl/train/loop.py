"""What the training loop needs beside the algorithm: its set-up, bookkeeping and saved state.

`flightrl.train.train._train_ddpg` reads as the algorithm (act, step, store, update), and
``_train_offline`` (update on recorded batches) likewise; everything else lives here, in small
objects that each save and restore their own state, so a resumed run continues bit for bit:

- `TrainingRun`: the agent, envs, buffers and sampler of a run, built fresh or from the latest
  checkpoint; ``after_step`` does the bookkeeping of one vector step (episode statistics, then
  ``tick``: validation and ``best/``, metric rows, checkpoints). An offline-only run has no training
  envs (validation makes its own) and calls ``tick`` after every update;
- `EpisodeStats`: returns and lengths of finished episodes (the last 20 shown);
- `Window`: throughput and tracking error since the last metrics row;
- `MetricsLog`: ``RUN_DIR/metrics.csv`` (and TensorBoard when installed).
"""

from __future__ import annotations

import csv
import math
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from flightrl import fileio
from flightrl.errors import CheckpointError, DatasetError
from flightrl.train import run_dir as names
from flightrl.train.config import TrainConfig

RECENT = 20
"""finished episodes the logged return and length average over"""


class MetricsLog:
    """RUN_DIR/metrics.csv (one row per log point), and TensorBoard when it is installed.

    A resumed run drops the rows logged after its checkpoint: those whose ``step_column`` (env steps;
    ``updates`` in an offline-only run) is past ``resume_step``.
    """

    COLUMNS = ("env_step", "updates", "episodes", "return_mean", "episode_length", "tracking_error_m",
               "critic_loss", "actor_loss", "q_mean", "bc_loss", "bc_accepted", "value_loss", "cql_gap", "updates_per_s",
               "env_steps_per_s",
               "eval_total_error_m", "eval_mean_pixel_error", "eval_engaged_fraction", "best_total_error_m", "wall_s",
               "cpu_s")

    def __init__(self, run_dir: Path, resume_step: int | None, step_column: str = "env_step"):
        self.path = names.metrics_path(run_dir)
        rows = []
        if resume_step is not None and self.path.is_file():  # drop rows logged after the checkpoint
            with open(self.path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r[step_column]) <= resume_step]
        # Atomic: a kill during the rewrite must not leave a resumed run's history cut short.
        with fileio.atomic_open(self.path, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.COLUMNS)
            writer.writeheader()
            writer.writerows(rows)
        self.tensorboard = None
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.tensorboard = SummaryWriter(str(Path(run_dir) / names.TENSORBOARD_DIR))
        except (ImportError, ModuleNotFoundError):
            pass

    def write(self, row: dict[str, Any]) -> None:
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.COLUMNS).writerow({k: row.get(k, "") for k in self.COLUMNS})
        if self.tensorboard is not None:
            for k, v in row.items():
                if k != "env_step" and isinstance(v, int | float) and math.isfinite(v):
                    self.tensorboard.add_scalar(k, v, row["env_step"])

    def close(self) -> None:
        if self.tensorboard is not None:
            self.tensorboard.close()


class EpisodeStats:
    """Return and length of each env's running episode, and of the last `RECENT` finished ones."""

    def __init__(self, num_envs: int):
        self.ep_return, self.ep_length = np.zeros(num_envs), np.zeros(num_envs, dtype=np.int64)
        self.recent_returns: deque[float] = deque(maxlen=RECENT)
        self.recent_lengths: deque[int] = deque(maxlen=RECENT)
        self.episodes = 0

    def record(self, reward: np.ndarray, done: np.ndarray) -> None:
        self.ep_return += reward
        self.ep_length += 1
        for i in np.flatnonzero(done):
            self.recent_returns.append(float(self.ep_return[i]))
            self.recent_lengths.append(int(self.ep_length[i]))
            self.episodes += 1
        self.ep_return[done], self.ep_length[done] = 0.0, 0

    def row(self) -> dict[str, Any]:
        return {"episodes": self.episodes,
                "return_mean": float(np.mean(self.recent_returns)) if self.recent_returns else float("nan"),
                "episode_length": float(np.mean(self.recent_lengths)) if self.recent_lengths else float("nan")}

    def state_dict(self) -> dict[str, Any]:
        return {"ep_return": self.ep_return.tolist(), "ep_length": self.ep_length.tolist(),
                "recent_returns": list(self.recent_returns), "recent_lengths": list(self.recent_lengths),
                "episodes": self.episodes}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.ep_return, self.ep_length = np.array(state["ep_return"]), np.array(state["ep_length"], dtype=np.int64)
        self.recent_returns = deque(state["recent_returns"], RECENT)
        self.recent_lengths = deque(state["recent_lengths"], RECENT)
        self.episodes = int(state["episodes"])


class Window:
    """Updates, env steps and tracking error since the last metrics row (not saved: a resumed run starts one)."""

    def __init__(self, updates: int):
        self.start, self.updates, self.steps, self.error_sum, self.error_count = time.perf_counter(), updates, 0, 0.0, 0

    def record(self, aim_error_m: np.ndarray) -> None:
        self.steps += len(aim_error_m)
        self.error_sum += float(np.abs(aim_error_m).sum())
        self.error_count += len(aim_error_m)

    def row(self, updates: int) -> dict[str, Any]:
        """The window's figures; the next window starts now."""
        now = time.perf_counter()
        elapsed = max(now - self.start, 1e-9)
        row = {"tracking_error_m": self.error_sum / self.error_count if self.error_count else float("nan"),
               "updates_per_s": (updates - self.updates) / elapsed, "env_steps_per_s": self.steps / elapsed}
        self.__init__(updates)
        return row


# ---- the recorded flight as transitions, and when learning starts -------------------------------------


def offline_buffer(flight, cfg: TrainConfig, obs_dim: int, base=None):
    """The recorded flight as one replay stream (with the observation change when ``obs_delta``); with a
    residual ``base`` (a `flightrl.train.residual.Baseline`), its actions are the residuals on top of that base
    (`residual_actions`)."""
    from flightrl.agents.buffers import ReplayBuffer
    from flightrl.env.policy_input import recorded_inputs
    from flightrl.env.transitions import transitions_from_dataset

    try:
        tr = transitions_from_dataset(flight, config=cfg.env)
    except DatasetError as err:
        raise DatasetError(err.message, where=err.where,
                           fix=f"{err.fix}; or train without recorded data: --offline-ratio 0") from err
    obs, next_obs, action = tr["obs"], tr["next_obs"], tr["action"]
    if base is not None:
        from flightrl.train.residual import residual_actions

        action = residual_actions(obs, action, tr["episode"], base.controller(cfg.env, 1), cfg.residual_scale)
    episode_end = np.r_[tr["episode"][1:] != tr["episode"][:-1], True]
    # Transitions of an episode are consecutive: the observation before obs[i] is obs[i − 1].
    obs, next_obs = recorded_inputs(obs, next_obs, np.r_[True, episode_end[:-1]], cfg.obs_delta, cfg.input_memory(),
                                    cfg.input_drift(), cfg.policy_history)
    buffer = ReplayBuffer(max(len(obs), 1), obs_dim, 2, n_step=cfg.n_step, gamma=cfg.gamma, seed=cfg.seed + 1)
    buffer.extend(obs, action, tr["reward"], next_obs, tr["terminated"], tr["truncated"] | episode_end)
    return buffer


def learning_start(learning_starts: int, recorded: int) -> int:
    """The env step from which the loop acts with the actor and learns: once the buffers hold
    ``learning_starts`` transitions, the ``recorded`` (offline) ones included.

    The random warm-up exists to give the first updates enough varied data; recorded transitions
    do that too. On the sample flight (899 recorded) learning then starts at 1,101 env steps
    instead of 2,000. Its effect on the sample-efficiency bench is within that bench's noise
    (README); it is kept because it costs nothing and follows from why the warm-up exists.
    """
    return max(0, learning_starts - recorded)


def best_meta(result: dict[str, Any], env_step: int, updates: int, cfg: TrainConfig, val_config) -> dict[str, Any]:
    """What RUN_DIR/best/ says about its policy: when it was saved and the validation that chose it."""
    summary = {k: result[k] for k in ("total_error_m", "total_error_m_ci95", "x_total_error_m", "y_total_error_m",
                                      "mean_pixel_error", "engaged_fraction", "out_of_frame_events")}
    return {"env_step": env_step, "updates": updates, **summary,
            "validation": {"seeds": list(range(cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes)),
                           "episodes": cfg.eval_episodes, "steps": result["steps"], "wind": val_config.wind,
                           "path": val_config.path}}


# ---- numpy state in JSON (a checkpoint's loop state) ---------------------------------------------------


def encode(value: Any) -> Any:
    """Arrays and numpy scalars (nested in dicts) as exact JSON: float64 and uint64 survive the round trip."""
    if isinstance(value, dict):
        return {k: encode(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return {"__array__": value.dtype.str, "shape": list(value.shape), "data": value.reshape(-1).tolist()}
    if isinstance(value, np.generic):
        return {"__array__": value.dtype.str, "shape": None, "data": value.item()}
    return value


def decode(value: Any) -> Any:
    """The inverse of `encode`."""
    if isinstance(value, dict) and "__array__" in value:
        dtype = np.dtype(value["__array__"])
        if value["shape"] is None:
            return dtype.type(value["data"])
        return np.array(value["data"], dtype=dtype).reshape(value["shape"])
    if isinstance(value, dict):
        return {k: decode(v) for k, v in value.items()}
    return value


# ---- one run's set-up and bookkeeping ---------------------------------------------------------------


def progress_bar(enabled: bool, total: int, desc: str, initial: int = 0):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="step", disable=not enabled, dynamic_ncols=True,
                mininterval=1.0)


class TrainingRun:
    """The agent, envs, buffers and sampler of one run, and its bookkeeping between vector steps.

    Built fresh (envs reset with the run's seed, an optional ``init`` policy and behaviour-cloning warm
    start) or, with ``resume``, restored from the run's latest checkpoint. ``x`` is the policy input of
    the envs' current observations (`flightrl.env.policy_input`).

    Offline only (``cfg.offline_only``) there are no training envs (``envs`` is None and ``x`` too) and no
    online transitions (``online`` is an empty stand-in); the sampler draws every row from the recording,
    and a step of the run (``vstep``, ``step``, the checkpoint names) is one update: ``--steps``,
    ``--eval-every`` and ``--checkpoint-every`` count updates. Validation, ``best/``, metrics and resume
    work as online.
    """

    def __init__(self, cfg: TrainConfig, flight, *, resume: bool, progress: bool, callback=None):
        from flightrl.agents.buffers import MixedSampler
        from flightrl.agents.registry import make_agent
        from flightrl.env.observation import OBS_NAMES
        from flightrl.env.policy_input import PolicyInput, policy_input_dim
        from flightrl.env.vector_env import GimbalTrackVectorEnv
        from flightrl.train import residual
        from flightrl.train.evaluate import eval_env_config

        self.cfg, self.flight, self.callback = cfg, flight, callback
        self.offline_only = cfg.offline_only
        # An online run steps num_envs envs per vector step; an offline-only run makes one update per step.
        self.run_dir, self.n = Path(cfg.out), 1 if self.offline_only else cfg.num_envs
        self.obs_dim = policy_input_dim(len(OBS_NAMES), cfg.obs_delta, cfg.policy_memory, cfg.policy_drift,
                                        cfg.policy_history)
        self.agent = make_agent(cfg.algo, self.obs_dim, 2, cfg.agent)
        # --residual: the envs take the actor's correction on top of the tuned baseline (`flightrl.train.residual`)
        self.base = None if cfg.residual == "none" else residual.base_of(cfg, flight, self.run_dir, resume)
        self.envs = None if self.offline_only else GimbalTrackVectorEnv(self.n, flight, config=cfg.env)
        if self.base is not None:
            self.envs = residual.ResidualVectorEnv(self.envs, self.base.controller(cfg.env, self.n), cfg.residual_scale)
        self.history = PolicyInput(cfg.obs_delta, cfg.input_memory(), cfg.input_drift(), cfg.policy_history)
        self.val_config = eval_env_config(flight, cfg.env)
        self.total_vsteps = math.ceil(cfg.steps / self.n)
        self.ckpt_vsteps = max(1, cfg.checkpoint_every // self.n)
        self.eval_vsteps = max(1, cfg.eval_every // self.n) if cfg.eval_every > 0 else self.total_vsteps
        # A row every ~1,000 env steps, and one at every validation (its figures go nowhere else).
        self.log_vsteps = max(1, min(self.eval_vsteps, self.ckpt_vsteps, 1000 // self.n or 1))
        # DAgger learns from its teacher's labels alone: the recording's actions are another pilot's
        recorded = (cfg.offline_ratio > 0 and cfg.algo != "dagger") or self.offline_only
        self.offline = offline_buffer(flight, cfg, self.obs_dim, self.base) if recorded else None
        self.learn_from = learning_start(cfg.learning_starts, len(self.offline) if self.offline is not None else 0)
        self.stats = EpisodeStats(self.n)
        self.vstep, self.last_eval = 0, None
        # The lowest validation error so far and the meta of the policy in best/: saved in the checkpoint so
        # that a resumed run compares against the same score as an uninterrupted one.
        self.best_score: float | None = None
        self.best_eval: dict[str, Any] | None = None
        if resume:
            self._restore()
        else:
            self._start()
        ratio, decay = (1.0, 0) if self.offline_only else (cfg.offline_ratio, cfg.offline_ratio_decay_steps)
        self.sampler = MixedSampler(self.offline, self.online, ratio, decay, returns=self.agent.WANTS_RETURNS)
        if self.offline_only:  # its rows' env_step is 0: a resume keeps the rows up to the checkpoint's update
            self.log = MetricsLog(self.run_dir, self.agent.counters.updates if resume else None, "updates")
        else:
            self.log = MetricsLog(self.run_dir, self.vstep * self.n if resume else None)
        self.window = Window(self.agent.counters.updates)
        desc = f"train {cfg.algo.upper()}" + (" offline" if self.offline_only else "")
        self.bar = progress_bar(progress, self.total_vsteps * self.n, desc, initial=self.vstep * self.n)
        self.t0, self.cpu0 = time.perf_counter(), time.process_time()
        if self.base is not None and not resume:  # the untrained residual flies the baseline: best/ starts there
            self.last_eval = self.validate()
            self.keep_if_best(self.last_eval)
            self.write_row({}, evaluated=True)

    def _start(self) -> None:
        from flightrl.agents.buffers import ReplayBuffer
        from flightrl.train.checkpoint import load_policy

        cfg = self.cfg
        if self.offline_only:  # nothing is ever stored online: an empty stand-in for the sampler and checkpoints
            self.online = ReplayBuffer(1, self.obs_dim, 2, seed=cfg.seed)
        else:
            self.online = ReplayBuffer(cfg.buffer_size, self.obs_dim, 2, num_envs=self.n, n_step=cfg.n_step,
                                       gamma=cfg.gamma, seed=cfg.seed)
        if cfg.init:  # the paper transfers its best models (§4.6): the initial run's best/, else its latest
            self.agent.init_from(load_policy(cfg.init, obs_dim=self.obs_dim).agent)
        elif self.base is not None:
            from flightrl.train.residual import start_at_the_base

            start_at_the_base(self.agent)
        self.x = None
        if self.envs is not None:
            obs, _ = self.envs.reset(seed=cfg.seed + cfg.env_seed_offset)
            self.x = self.history.start(obs)
        if self.offline is not None:  # behaviour cloning warm start on the recorded flight (0 updates by default)
            while self.agent.in_warmstart:
                self.agent.update(self.offline.sample(cfg.batch_size))

    def _restore(self) -> None:
        from flightrl.train.checkpoint import load_checkpoint

        ckpt = load_checkpoint(self.run_dir, self.agent, obs_dim=self.obs_dim)
        loop = ckpt.rngs.get("loop", {})
        if "episodes" not in loop:
            raise CheckpointError("this checkpoint was written by a flightrl from before the loop saved its own "
                                  "state (checkpoint format 1), so it cannot be resumed exactly", where=ckpt.path,
                                  fix="evaluate or export the run as it is (its policy still loads), or train anew")
        self.online = ckpt.buffers["online"]
        self.offline = ckpt.buffers.get("offline", self.offline)
        self.vstep = int(ckpt.counters["vstep"])
        self.best_score, self.best_eval = ckpt.counters["best_total_error_m"], ckpt.counters["best_eval"]
        self.x = None
        if self.envs is not None:
            self.envs.load_state_dict(decode(loop["env"]))
            self.history.load_state_dict(loop.get("input", {"prev_obs": loop.get("prev_obs")}))
            self.x = np.array(loop["x"], dtype=np.float32)
        self.stats.load_state_dict(loop["episodes"])

    # ---- after every vector step ----

    @property
    def env_step(self) -> int:
        """Env steps taken for training so far (0 in an offline-only run)."""
        return 0 if self.offline_only else self.vstep * self.n

    @property
    def step(self) -> int:
        """The run's progress: env steps, or updates in an offline-only run (checkpoint names, --steps)."""
        return self.vstep * self.n

    def after_step(self, reward: np.ndarray, done: np.ndarray, info: dict[str, Any], loss: dict[str, Any]) -> None:
        """Episode statistics, then `tick`."""
        self.stats.record(reward, done)
        self.window.record(info["aim_error_m"])
        self.tick(loss)

    def tick(self, loss: dict[str, Any]) -> None:
        """A step of the run done (a vector step; an update offline): when due, validation and best/, a metrics
        row, a checkpoint; then the callback."""
        self.vstep += 1
        self.bar.update(self.n)
        finished = self.vstep == self.total_vsteps
        evaluated = self.vstep % self.eval_vsteps == 0 or finished
        if evaluated:
            self.last_eval = self.validate()
            self.keep_if_best(self.last_eval)
        if self.vstep % self.log_vsteps == 0 or evaluated:
            self.write_row(loss, evaluated)
        if self.vstep % self.ckpt_vsteps == 0 or finished:
            self.save()
        if self.callback is not None:
            self.callback({"vstep": self.vstep, "env_step": self.env_step, "step": self.step, "agent": self.agent,
                           "last_eval": self.last_eval, "evaluated": evaluated, "best_eval": self.best_eval})

    def validate(self) -> dict[str, Any]:
        """The deterministic policy on the validation seeds of the training conditions."""
        from flightrl.train.controllers import PolicyController
        from flightrl.train.evaluate import evaluate

        controller = PolicyController(self.agent, self.cfg.obs_delta, memory=self.cfg.input_memory(),
                                      drift=self.cfg.input_drift(), history=self.cfg.policy_history)
        if self.base is not None:
            from flightrl.train.residual import ResidualController

            controller = ResidualController(controller, self.base, self.val_config, self.cfg.residual_scale)
        results, _ = evaluate(self.flight, self.val_config, {"ddpg": controller}, episodes=self.cfg.eval_episodes,
                              seed=self.cfg.eval_seed)
        return results[0]

    def keep_if_best(self, result: dict[str, Any]) -> None:
        """Write best/ when this validation beats every earlier one (a NaN score never counts)."""
        from flightrl.train.checkpoint import save_policy

        score = result["total_error_m"]
        if not math.isfinite(score) or (self.best_score is not None and score >= self.best_score):
            return
        meta = best_meta(result, self.env_step, self.agent.counters.updates, self.cfg, self.val_config)
        save_policy(self.run_dir, self.agent, meta)
        self.best_score, self.best_eval = score, meta

    def write_row(self, loss: dict[str, Any], evaluated: bool) -> None:
        row = {"env_step": self.env_step, "updates": self.agent.counters.updates, **self.stats.row(),
               **self.window.row(self.agent.counters.updates),
               **{k: float(v) for k, v in loss.items() if k in MetricsLog.COLUMNS},
               "wall_s": time.perf_counter() - self.t0, "cpu_s": time.process_time() - self.cpu0}
        if evaluated:
            row |= {"eval_total_error_m": self.last_eval["total_error_m"],
                    "eval_mean_pixel_error": self.last_eval["mean_pixel_error"],
                    "eval_engaged_fraction": self.last_eval["engaged_fraction"]}
        if self.best_score is not None:
            row["best_total_error_m"] = self.best_score
        self.log.write(row)
        self.bar.set_postfix(ret=f"{row['return_mean']:.1f}", err_m=f"{row['tracking_error_m']:.3f}",
                             upd_s=f"{row['updates_per_s']:.0f}",
                             eval_err=f"{self.last_eval['total_error_m']:.1f}" if self.last_eval else "-",
                             best=f"{self.best_score:.1f}" if self.best_score is not None else "-")

    def save(self) -> None:
        """A checkpoint of everything above: `--resume` continues from it exactly."""
        from flightrl.train.checkpoint import save_checkpoint

        loop = {} if self.envs is None else {"env": encode(self.envs.state_dict()), "input": self.history.state_dict(),
                                             "x": self.x.tolist()}
        loop["episodes"] = self.stats.state_dict()
        buffers = {"online": self.online} | ({"offline": self.offline} if self.offline is not None else {})
        counters = {"vstep": self.vstep, "best_total_error_m": self.best_score, "best_eval": self.best_eval}
        save_checkpoint(self.run_dir, self.agent, buffers, rngs={"loop": loop}, counters=counters, config=self.cfg,
                        step=self.step)

    def close(self) -> None:
        self.bar.close()
        self.log.close()
