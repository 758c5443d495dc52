"""``flightrl train``: DDPG in the replay environment, seeded with the recorded flight (or a PID gain search).

Reading order: `TrainConfig` (every knob of a run, one line each; saved as ``RUN_DIR/config.json``),
then `train`, the loop, top to bottom:

1. **offline buffer**: the recorded flight as transitions (`transitions_from_dataset`, under the
   run's reward mode), what the pilot or onboard tracker did;
2. **online buffer**: N envs of `GimbalTrackVectorEnv`, one row per vector step;
3. every vector step: act (random until learning starts, then the actor plus exploration noise),
   step the envs, store the transition, and make ``utd_ratio`` updates on minibatches mixed
   offline/online at ``offline_ratio`` (RLPD). Learning starts once the buffers hold
   ``learning_starts`` transitions, the recorded ones included (`learning_start`): a recorded
   flight stands in for part of the random warm-up;
4. every ``eval_every`` env steps: the deterministic policy on fixed validation seeds of the
   training conditions; a new lowest total error rewrites ``RUN_DIR/best/`` (the policy ``flightrl
   eval`` and ``export`` take by default: DDPG's learning curve is not monotone); every
   ``checkpoint_every``: a checkpoint `--resume` continues exactly from.

The policy sees the observation plus the image error magnified and its change since the last step
(``obs_delta``; 15 inputs, `flightrl.train.evaluate.with_delta`), so it can sense the target's image
velocity as a PID's derivative does.

``--controller pid`` runs the gain search of ``flightrl.train.tuning`` on the same training
conditions instead and writes ``RUN_DIR/pid.json``; ``flightrl eval --policy RUN_DIR`` takes both.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import shutil
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightrl.agents.ddpg import DDPGConfig
from flightrl.env.config import EnvConfig
from flightrl.errors import CheckpointError, ConfigError, DatasetError
from flightrl.train.evaluate import CONFIG_FILE, PID_FILE
from flightrl.train.tuning import TuningConfig

METRICS_FILE = "metrics.csv"
CONTROLLERS = ("ddpg", "pid")


def default_ddpg() -> DDPGConfig:
    """DDPG settings for this task on a laptop CPU (the 15-minute budget of the README's core result).

    ``gamma`` 0.95, not CleanRL's 0.99: tracking pays for the next second, not the next minute (a
    horizon of ~20 steps at 30 fps). With 0.99 the result hung on the seed (sample flight, square,
    120k steps: seed 0 beat the tuned PID, seed 1 lost by 13%, its validation error rising from 60k
    steps on); with 0.95 seeds 0, 1 and 2 all learned steadily and beat it by ~20% (README; v1).

    ``offline_ratio_decay_steps`` 5k: the recorded flight helps while the online buffer is small
    and holds learning back once the agent tracks better than the pilot did. Env steps until the
    validation error fell below 110 m (sample flight v2, seeds 0–4, medians): decay over 30k 25,000,
    10k 17,500, 5k 12,500 (before `learning_start`); online only 22,500 (README, sample efficiency).

    ``bc_weight`` 1: while batches hold recorded rows, the actor also imitates the recorded actions the
    critic prefers to its own (Q-filtered behaviour cloning). Seeded medians to 110 m: 15,000 → 7,500
    on seeds 0–4 (weights 0.4 / 1 / 3: 10,000 / 7,500 / 12,500) and 12,500 → 10,000 on seeds 5–9.
    """
    return DDPGConfig(hidden=(128, 128), learning_starts=2_000, batch_size=256, n_step=3, utd_ratio=2, gamma=0.95,
                      offline_ratio=0.5, offline_ratio_decay_steps=5_000, bc_weight=1.0,
                      noise="gaussian", noise_sigma=0.05, twin_critics=True, policy_noise=0.1,
                      critic_layernorm=True, actor_lr=3e-4, critic_lr=3e-4, policy_delay=2)


def default_env() -> EnvConfig:
    """The training conditions: the square path (the paper's test path) under continuous wind.

    Why square and not the paper's §4.5.1 random start (``--path random``): trained on the random
    drift the actor did not beat the tuned PID on the square (sample flight v1, 90k steps, γ 0.99:
    104.6 m vs 103.0; a drifting target never turns, which may be why). Trained on the square
    (sample flight v2, 120k steps) seeds 0, 1 and 2 each beat the PID tuned on the same conditions
    on the square (83.6, 80.0, 80.1 vs 97.7 m, 10 test episodes) and on the circle they never saw
    (76.2, 75.9, 81.4 vs 94.1 m); all three lost on the figure-eight (98.2, 103.0, 96.3 vs 87.9 m).
    ``flightrl eval`` tunes the PID on the run's own conditions, so both controllers see the same
    training path.

    Episodes end when the target leaves the frame or at the time limit, not at the first engage
    (the paper's rule for modes 1-4, ``--paper-episodes``): the test is holding a moving target
    for a whole path, and an episode that stops at the first engage never practises that. On the
    sample flight the paper's rule left the training error per step 3× higher at 15k env steps.
    """
    return EnvConfig(reward_mode="4", wind="continuous", path="square", random_speed_max_mps=0.6,
                     terminate_on_engage=False)


@dataclass
class TrainConfig:
    """One training run: what ``flightrl train`` flags set, saved as RUN_DIR/config.json."""

    dataset: str = ""
    """the flightrl dataset (LeRobot v3.0 folder) the replay env and the offline buffer come from"""
    out: str = ""
    """the run folder"""
    controller: str = "ddpg"
    """ddpg (train a policy) or pid (search PID gains on the same conditions)"""
    steps: int = 120_000
    """env steps in all (all envs together); ~5 minutes of one core on the sample flight (281–340 s CPU measured)"""
    seed: int = 0
    """seeds the envs, the networks, exploration and the replay sampling"""
    num_envs: int = 4
    """envs stepped together; each vector step makes ``ddpg.utd_ratio`` updates"""
    obs_delta: bool = True
    """give the policy the magnified image error and its change per step too (15 inputs instead of 11)"""
    eval_every: int = 10_000
    """env steps between evaluations of the deterministic policy (0 = only at the end); each may rewrite
    RUN_DIR/best/, so more points choose the best policy finer (one evaluation takes ~0.1 s)"""
    eval_episodes: int = 8
    """episodes per evaluation (validation seeds, the training conditions)"""
    eval_seed: int = 1_000_000
    """first validation seed (never a training or test seed)"""
    checkpoint_every: int = 20_000
    """env steps between checkpoints (the end of the run always writes one)"""
    init: str | None = None
    """a run folder whose actor and critic start this run (transfer learning, paper §4.6)"""
    torch_threads: int = 1
    """torch intra-op threads: small networks are fastest on one thread, and cores are shared"""
    env: EnvConfig = field(default_factory=default_env)
    """the replay env (wind, reward mode, path...), resolved against the dataset"""
    ddpg: DDPGConfig = field(default_factory=default_ddpg)
    tuning: TuningConfig = field(default_factory=TuningConfig)
    """the PID gain search (``controller = pid``)"""

    # Settings that may differ between a run and its --resume (where the output goes, how long it runs).
    RESUMABLE_CHANGES = ("out", "steps", "dataset")

    def to_dict(self) -> dict[str, Any]:
        data = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        data["env"], data["ddpg"], data["tuning"] = self.env.to_dict(), self.ddpg.to_dict(), self.tuning.to_dict()
        data["env"]["pitch_limits_deg"] = list(self.env.pitch_limits_deg) if self.env.pitch_limits_deg else None
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown train config keys {unknown}", where=CONFIG_FILE,
                              fix=f"use only: {', '.join(sorted(known))}")
        data = dict(data)
        data["env"] = EnvConfig.from_dict(data.get("env", {}))
        data["ddpg"] = DDPGConfig.from_dict(data.get("ddpg", {}))
        data["tuning"] = TuningConfig(**data.get("tuning", {}))
        return cls(**data)

    def check(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ConfigError(f"unknown controller {self.controller!r}", where="--controller",
                              fix=f"choose one of: {', '.join(CONTROLLERS)}")
        for name in ("steps", "num_envs", "eval_episodes"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, got {getattr(self, name)}",
                                  where=f"--{name.replace('_', '-')}", fix="give a positive integer")
        if self.checkpoint_every < 1:
            raise ConfigError("checkpoint_every must be at least 1", where="--checkpoint-every", fix="give env steps > 0")
        if not 0.0 <= self.ddpg.offline_ratio <= 1.0:
            raise ConfigError(f"offline ratio {self.ddpg.offline_ratio} is outside [0, 1]", where="--offline-ratio",
                              fix="use 0 (online only) … 1 (offline only)")


# ---- the run folder ----------------------------------------------------------------------------------


def prepare_run_dir(cfg: TrainConfig, resume: bool) -> None:
    """Create the run folder, or check that a resumed one was made with the same config."""
    out = Path(cfg.out)
    if not resume:
        if out.exists() and any(out.iterdir()):
            raise CheckpointError("the run folder exists already", where=out,
                                  fix="pass --resume to continue it, or choose another --out")
        out.mkdir(parents=True, exist_ok=True)
        _write_json(out / CONFIG_FILE, cfg.to_dict())
        return
    from flightrl.train.evaluate import read_run_config

    saved = read_run_config(out)
    problems = config_differences(saved, cfg.to_dict())
    if problems:
        raise CheckpointError(f"--resume with another config: {'; '.join(problems[:6])}", where=out / CONFIG_FILE,
                              fix="resume with the same flags as the run (only --steps may change), or train a new run")
    if saved.get("steps") != cfg.steps:
        _write_json(out / CONFIG_FILE, cfg.to_dict())


def config_differences(saved: dict[str, Any], now: dict[str, Any], prefix: str = "") -> list[str]:
    """What differs between two config dicts, as 'key: saved → now' (resumable settings ignored)."""
    problems = []
    for key in sorted(set(saved) | set(now)):
        if not prefix and key in TrainConfig.RESUMABLE_CHANGES:
            continue
        a, b = saved.get(key), now.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            problems += config_differences(a, b, f"{prefix}{key}.")
        elif a != b:
            problems.append(f"{prefix}{key}: {a!r} saved, {b!r} now")
    return problems


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


class MetricsLog:
    """RUN_DIR/metrics.csv (one row per log point), and TensorBoard when it is installed."""

    COLUMNS = ("env_step", "updates", "episodes", "return_mean", "episode_length", "tracking_error_m",
               "critic_loss", "actor_loss", "q_mean", "bc_loss", "bc_accepted", "updates_per_s", "env_steps_per_s",
               "eval_total_error_m", "eval_mean_pixel_error", "eval_engaged_fraction", "best_total_error_m", "wall_s",
               "cpu_s")

    def __init__(self, run_dir: Path, resume_step: int | None):
        self.path = run_dir / METRICS_FILE
        rows = []
        if resume_step is not None and self.path.is_file():  # drop rows logged after the checkpoint
            with open(self.path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["env_step"]) <= resume_step]
        with open(self.path, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.COLUMNS)
            writer.writeheader()
            writer.writerows(rows)
        self.tensorboard = None
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.tensorboard = SummaryWriter(str(run_dir / "tensorboard"))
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


# ---- the vector env's state, for exact resume ----------------------------------------------------------


def env_snapshot(envs) -> dict[str, Any]:
    """The vector env's whole state (episode keys, plans, sim state) as JSON-ready values.

    The env offers no state API yet, so this reads its ``_keys``/``_plan``/``_state``; JSON
    keeps float64 and uint64 values exact.
    """
    state = envs._state
    return {"keys": _encode(envs._keys), "plan": [_encode(f) for f in envs._plan],
            "state": {name: _encode(getattr(state, name)) for name in type(state).__slots__}}


def restore_env_snapshot(envs, snap: dict[str, Any]) -> None:
    from flightrl.env.sim import Plan, SimState

    envs._keys = _decode(snap["keys"])
    envs._plan = Plan(*(_decode(f) for f in snap["plan"]))
    state = SimState()
    for name, value in snap["state"].items():
        setattr(state, name, _decode(value))
    envs._state = state


def _encode(value) -> Any:
    if isinstance(value, np.ndarray):
        return {"dtype": value.dtype.str, "shape": list(value.shape), "data": value.reshape(-1).tolist()}
    if isinstance(value, np.generic):
        return {"dtype": value.dtype.str, "shape": None, "data": value.item()}
    return {"dtype": None, "data": value}


def _decode(entry: dict[str, Any]) -> Any:
    if entry["dtype"] is None:
        return entry["data"]
    if entry["shape"] is None:
        return np.dtype(entry["dtype"]).type(entry["data"])
    return np.array(entry["data"], dtype=np.dtype(entry["dtype"])).reshape(entry["shape"])


# ---- training -------------------------------------------------------------------------------------------


@dataclass
class TrainResult:
    run_dir: Path
    env_steps: int
    updates: int
    wall_s: float
    last_eval: dict[str, Any] | None
    best_eval: dict[str, Any] | None = None
    """the meta of RUN_DIR/best/ (env step, validation summary and seeds) plus its "folder"; None for PID runs"""


def resolve(cfg: TrainConfig, flight) -> TrainConfig:
    """``cfg`` with its env config resolved against the dataset (fps, camera, limits...)."""
    from flightrl.env.config import make_config

    return dataclasses.replace(cfg, env=make_config(flight, cfg.env), ddpg=dataclasses.replace(cfg.ddpg, seed=cfg.seed))


def train(cfg: TrainConfig, *, resume: bool = False, progress: bool = True, callback=None) -> TrainResult:
    """Run ``cfg`` (``flightrl train``); ``callback(locals-like dict)`` is called after every vector step
    (tests stop a run with it)."""
    from flightrl.env.gimbal_env import open_flight

    cfg.check()
    if resume and not Path(cfg.out).is_dir():
        raise CheckpointError("run folder not found, so there is nothing to resume", where=cfg.out,
                              fix="drop --resume to start a new run there")
    flight = open_flight(cfg.dataset)
    cfg = resolve(cfg, flight)
    prepare_run_dir(cfg, resume)
    if cfg.controller == "pid":
        return _tune(cfg, flight, progress)
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.torch_threads)
    try:
        return _train_ddpg(cfg, flight, resume, progress, callback)
    finally:
        torch.set_num_threads(threads)  # the caller's setting (tests, notebooks) comes back


def _tune(cfg: TrainConfig, flight, progress: bool) -> TrainResult:
    from flightrl.train.tuning import save_tuning, tune_pid

    start = time.perf_counter()
    bar = _progress_bar(progress, cfg.tuning.random_samples + 1 + cfg.tuning.refine_rounds * 12, "tune PID")

    def report(done, total, best):
        bar.update(done - bar.n)
        bar.set_postfix(best_total_error_m=f"{best:.1f}")

    result = tune_pid(flight, cfg.env, cfg.tuning, progress=report)
    bar.close()
    save_tuning(Path(cfg.out) / PID_FILE, result, cfg.env, cfg.tuning)
    return TrainResult(Path(cfg.out), 0, result.evaluations, time.perf_counter() - start,
                       {"total_error_m": result.total_error_m, "untuned_error_m": result.untuned_error_m,
                        "gains": result.gains.to_dict()})


def offline_buffer(flight, cfg: TrainConfig, obs_dim: int):
    """The recorded flight as one replay stream (with the observation change when ``obs_delta``)."""
    from flightrl.agents.buffers import ReplayBuffer
    from flightrl.env.transitions import transitions_from_dataset

    try:
        tr = transitions_from_dataset(flight, config=cfg.env)
    except DatasetError as err:
        raise DatasetError(err.message, where=err.where,
                           fix=f"{err.fix}; or train without recorded data: --offline-ratio 0") from err
    obs, next_obs = tr["obs"], tr["next_obs"]
    if cfg.obs_delta:
        from flightrl.train.evaluate import with_delta

        # Transitions of an episode are consecutive: the observation before obs[i] is obs[i − 1].
        first = np.r_[True, tr["episode"][1:] != tr["episode"][:-1]]
        prev = np.where(first[:, None], obs, np.roll(obs, 1, axis=0))
        obs, next_obs = with_delta(obs, prev), with_delta(next_obs, obs)
    d = cfg.ddpg
    buffer = ReplayBuffer(max(len(obs), 1), obs_dim, 2, n_step=d.n_step, gamma=d.gamma, seed=cfg.seed + 1)
    buffer.extend(obs, tr["action"], tr["reward"], next_obs, tr["terminated"], tr["truncated"] | _episode_ends(tr))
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


def _episode_ends(tr: dict[str, np.ndarray]) -> np.ndarray:
    return np.r_[tr["episode"][1:] != tr["episode"][:-1], True]


def _progress_bar(enabled: bool, total: int, desc: str, initial: int = 0):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="step", disable=not enabled, dynamic_ncols=True,
                mininterval=1.0)


def _train_ddpg(cfg: TrainConfig, flight, resume: bool, progress: bool, callback) -> TrainResult:

    from flightrl.agents.buffers import MixedSampler, ReplayBuffer
    from flightrl.agents.ddpg import DDPGAgent
    from flightrl.env.observation import OBS_NAMES
    from flightrl.env.vector_env import GimbalTrackVectorEnv
    from flightrl.train.checkpoint import best_dir, load_checkpoint, load_policy, save_checkpoint, save_policy
    from flightrl.train.evaluate import (
        ObservationHistory,
        PolicyController,
        eval_env_config,
        evaluate,
        policy_input_dim,
    )

    run_dir, d, n = Path(cfg.out), cfg.ddpg, cfg.num_envs
    obs_dim = policy_input_dim(len(OBS_NAMES), cfg.obs_delta)
    agent = DDPGAgent(obs_dim, 2, d)
    envs = GimbalTrackVectorEnv(n, flight, config=cfg.env)
    history = ObservationHistory(cfg.obs_delta)
    val_config = eval_env_config(flight, cfg.env)
    total_vsteps = math.ceil(cfg.steps / n)
    ckpt_vsteps = max(1, cfg.checkpoint_every // n)
    eval_vsteps = max(1, cfg.eval_every // n) if cfg.eval_every > 0 else total_vsteps

    # --- the buffers, a fresh start or the checkpoint's state ---
    offline = offline_buffer(flight, cfg, obs_dim) if d.offline_ratio > 0 else None
    learn_from = learning_start(d.learning_starts, len(offline) if offline is not None else 0)
    # best_*: the lowest validation error so far and the meta of the policy in best/; kept in the checkpoint's
    # counters so that a resumed run compares against the same score as an uninterrupted one.
    counters = {"vstep": 0, "episodes": 0, "best_total_error_m": None, "best_eval": None}
    ep_return, ep_length = np.zeros(n), np.zeros(n, dtype=np.int64)
    if resume:
        ckpt = load_checkpoint(run_dir, agent, obs_dim=obs_dim)
        online = ckpt.buffers["online"]
        offline = ckpt.buffers.get("offline", offline)
        counters |= ckpt.counters  # a checkpoint from before best/ existed has no best_* yet
        loop = ckpt.rngs["loop"]
        restore_env_snapshot(envs, loop["env"])
        history.prev = np.array(loop["prev_obs"], dtype=np.float32)
        x = np.array(loop["x"], dtype=np.float32)
        ep_return, ep_length = np.array(loop["ep_return"]), np.array(loop["ep_length"], dtype=np.int64)
        recent_returns, recent_lengths = deque(loop["recent_returns"], 20), deque(loop["recent_lengths"], 20)
    else:
        online = ReplayBuffer(d.buffer_size, obs_dim, 2, num_envs=n, n_step=d.n_step, gamma=d.gamma, seed=cfg.seed)
        if cfg.init:
            # The paper transfers its best models (§4.6): the initial run's best/ (else its latest checkpoint).
            agent.init_from(load_policy(cfg.init, obs_dim=obs_dim).agent)
        obs, _ = envs.reset(seed=cfg.seed)
        x = history.start(obs)
        recent_returns, recent_lengths = deque(maxlen=20), deque(maxlen=20)
        if offline is not None:  # behaviour cloning warm start on the recorded flight (0 steps by default)
            while agent.in_warmstart:
                agent.update(offline.sample(d.batch_size))
    sampler = MixedSampler(offline, online, d.offline_ratio, d.offline_ratio_decay_steps)
    log = MetricsLog(run_dir, counters["vstep"] * n if resume else None)
    start_vstep = counters["vstep"]

    def save(vstep: int) -> None:
        loop = {"env": env_snapshot(envs), "prev_obs": history.prev.tolist(), "x": x.tolist(),
                "ep_return": ep_return.tolist(), "ep_length": ep_length.tolist(),
                "recent_returns": list(recent_returns), "recent_lengths": list(recent_lengths)}
        buffers = {"online": online} | ({"offline": offline} if offline is not None else {})
        save_checkpoint(run_dir, agent, buffers, rngs={"loop": loop}, counters={**counters, "vstep": vstep},
                        config=cfg, step=vstep * n)

    def validate() -> dict[str, Any]:
        results, _ = evaluate(flight, val_config, {"ddpg": PolicyController(agent, cfg.obs_delta)},
                              episodes=cfg.eval_episodes, seed=cfg.eval_seed)
        return results[0]

    def keep_if_best(result: dict[str, Any], env_step: int) -> None:
        """Write best/ when this validation beats every earlier one (a NaN score never counts)."""
        score, best = result["total_error_m"], counters["best_total_error_m"]
        if not math.isfinite(score) or (best is not None and score >= best):
            return
        meta = best_meta(result, env_step, agent.counters.updates, cfg, val_config)
        save_policy(run_dir, agent, meta)
        counters["best_total_error_m"], counters["best_eval"] = score, meta

    bar = _progress_bar(progress, total_vsteps * n, "train DDPG", initial=start_vstep * n)
    t0, cpu0, last_eval, loss = time.perf_counter(), time.process_time(), None, {}
    window_t, window_updates, window_steps, error_sum, error_count = t0, 0, 0, 0.0, 0
    for vstep in range(start_vstep, total_vsteps):
        env_step = vstep * n
        # --- act and store (algorithm logic) ---
        action = agent.random_action(n) if env_step < learn_from else agent.act(x, explore=True)
        obs, reward, terminated, truncated, info = envs.step(action)
        done = terminated | truncated
        online.add_batch(x, action, reward, history.peek(info["final_obs"]), terminated, truncated)
        agent.reset_noise(done)
        x = history.advance(obs, done)

        # --- learn ---
        if env_step >= learn_from:
            for _ in range(d.utd_ratio):
                loss = agent.update(sampler.sample(d.batch_size, env_step))
            window_updates += d.utd_ratio

        # --- bookkeeping (plumbing) ---
        ep_return += reward
        ep_length += 1
        error_sum += float(np.abs(info["aim_error_m"]).sum())
        error_count += n
        for i in np.flatnonzero(done):
            recent_returns.append(float(ep_return[i]))
            recent_lengths.append(int(ep_length[i]))
            counters["episodes"] += 1
        ep_return[done], ep_length[done] = 0.0, 0
        window_steps += n
        bar.update(n)
        finished = vstep + 1 == total_vsteps
        evaluated = (vstep + 1) % eval_vsteps == 0 or finished
        if evaluated:
            last_eval = validate()
            keep_if_best(last_eval, (vstep + 1) * n)
        # A row every ~1,000 env steps, and one at every evaluation (its figures go nowhere else).
        if (vstep + 1) % max(1, min(eval_vsteps, ckpt_vsteps, 1000 // n or 1)) == 0 or evaluated:
            now = time.perf_counter()
            row = {"env_step": (vstep + 1) * n, "updates": agent.counters.updates, "episodes": counters["episodes"],
                   "return_mean": float(np.mean(recent_returns)) if recent_returns else float("nan"),
                   "episode_length": float(np.mean(recent_lengths)) if recent_lengths else float("nan"),
                   "tracking_error_m": error_sum / max(error_count, 1),
                   **{k: float(v) for k, v in loss.items() if k in MetricsLog.COLUMNS},
                   "updates_per_s": window_updates / max(now - window_t, 1e-9),
                   "env_steps_per_s": window_steps / max(now - window_t, 1e-9), "wall_s": now - t0,
                   "cpu_s": time.process_time() - cpu0}
            if evaluated:
                row |= {"eval_total_error_m": last_eval["total_error_m"],
                        "eval_mean_pixel_error": last_eval["mean_pixel_error"],
                        "eval_engaged_fraction": last_eval["engaged_fraction"]}
            best = counters["best_total_error_m"]
            if best is not None:
                row["best_total_error_m"] = best
            log.write(row)
            bar.set_postfix(ret=f"{row['return_mean']:.1f}", err_m=f"{row['tracking_error_m']:.3f}",
                            upd_s=f"{row['updates_per_s']:.0f}",
                            eval_err=f"{last_eval['total_error_m']:.1f}" if last_eval else "-",
                            best=f"{best:.1f}" if best is not None else "-")
            window_t, window_updates, window_steps, error_sum, error_count = now, 0, 0, 0.0, 0
        if (vstep + 1) % ckpt_vsteps == 0 or finished:
            save(vstep + 1)
        if callback is not None:
            callback({"vstep": vstep + 1, "env_step": (vstep + 1) * n, "agent": agent, "last_eval": last_eval,
                      "evaluated": evaluated,
                      "best_eval": counters["best_eval"]})
    bar.close()
    log.close()
    best_eval = counters["best_eval"]
    if best_eval is not None:
        best_eval = {**best_eval, "folder": str(best_dir(run_dir))}
    return TrainResult(run_dir, total_vsteps * n, agent.counters.updates, time.perf_counter() - t0, last_eval,
                       best_eval)


def best_meta(result: dict[str, Any], env_step: int, updates: int, cfg: TrainConfig, val_config: EnvConfig
              ) -> dict[str, Any]:
    """What RUN_DIR/best/ says about its policy: when it was saved and the validation that chose it."""
    summary = {k: result[k] for k in ("total_error_m", "total_error_m_ci95", "x_total_error_m", "y_total_error_m",
                                      "mean_pixel_error", "engaged_fraction", "out_of_frame_events")}
    return {"env_step": env_step, "updates": updates, **summary,
            "validation": {"seeds": list(range(cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes)),
                           "episodes": cfg.eval_episodes, "steps": result["steps"], "wind": val_config.wind,
                           "path": val_config.path}}


def remove_run(run_dir: str | Path) -> None:
    """Delete a run folder (tests, and `flightrl reproduce` re-runs)."""
    shutil.rmtree(run_dir, ignore_errors=True)
