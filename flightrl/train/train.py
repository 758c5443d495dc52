"""``flightrl train``: DDPG in the replay environment, seeded with the recorded flight (or a PID gain search,
or offline RL from the recording alone).

Reading order: `flightrl.train.config.TrainConfig` (every setting of a run, one line each; saved
as ``RUN_DIR/config.json``), then `train` and `_train_ddpg`, the loop, top to bottom:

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

``--algo td3bc|iql|calql`` swaps the agent (`flightrl.agents.td3bc`, `flightrl.agents.iql`, `flightrl.agents.calql`; the same
loop).
``--offline-only`` runs `_train_offline` instead: updates on recorded batches alone, no env step (the
replay env only validates, on the same seeds, into the same ``best/``). ``--finetune --init RUN`` then
continues that run online in `_train_ddpg`, its warm-up acting with the offline policy (WSRL).

Set-up and bookkeeping (buffers, resume, validation, metric rows, checkpoints) are
`flightrl.train.loop.TrainingRun`'s, so that the loop below reads as the algorithm.

The policy sees the observation plus the image error magnified and its change since the last step
(``obs_delta``; 15 inputs, `flightrl.env.policy_input.with_delta`), so it can sense the target's image
velocity as a PID's derivative does.

``--controller pid`` runs the gain search of ``flightrl.train.tuning`` on the same training
conditions instead and writes ``RUN_DIR/pid.json``; ``flightrl eval --policy RUN_DIR`` takes both.
"""

from __future__ import annotations

import os
import re
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flightrl.errors import CheckpointError
from flightrl.fileio import (
    holding_out_lock,
    move_folder_into_place,
    partial_path,
    remove_stale,
    write_json_atomic,
)
from flightrl.train import run_dir as names
from flightrl.train.config import TrainConfig, resolve
from flightrl.train.loop import learning_start, progress_bar

__all__ = ["TrainConfig", "TrainResult", "config_differences", "learning_start", "prepare_run_dir", "remove_run",
           "train"]


@dataclass
class TrainResult:
    run_dir: Path
    env_steps: int
    updates: int
    wall_s: float
    last_eval: dict[str, Any] | None
    best_eval: dict[str, Any] | None = None
    """the meta of RUN_DIR/best/ (env step, validation summary and seeds) plus its "folder"; None for PID runs"""


@holding_out_lock  # one process per run folder, from its first check to its last file
def train(cfg: TrainConfig, *, resume: bool = False, progress: bool = True, callback=None) -> TrainResult:
    """Run ``cfg`` (``flightrl train``); ``callback(locals-like dict)`` is called after every vector step
    (tests stop a run with it)."""
    from flightrl.dataset.load import open_flight

    cfg.check()
    if resume and not Path(cfg.out).is_dir():
        raise CheckpointError("run folder not found, so there is nothing to resume", where=cfg.out,
                              fix="drop --resume to start a new run there")
    flight = open_flight(cfg.dataset)
    cfg = resolve(cfg, flight, resume=resume)
    resume = prepare_run_dir(cfg, resume)  # False for a run killed before its first checkpoint: it starts afresh
    if cfg.controller != "ddpg":  # a classical controller: its search, no training
        return _tune(cfg, flight, progress)
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.torch_threads)
    try:
        loop = _train_offline if cfg.offline_only else _train_ddpg
        return loop(cfg, flight, resume, progress, callback)
    finally:
        torch.set_num_threads(threads)  # the caller's setting (tests, notebooks) comes back


def _train_ddpg(cfg: TrainConfig, flight, resume: bool, progress: bool, callback) -> TrainResult:
    from flightrl.train.dagger import OracleTeacher
    from flightrl.train.loop import TrainingRun

    run = TrainingRun(cfg, flight, resume=resume, progress=progress, callback=callback)
    agent, envs, online, history, n = run.agent, run.envs, run.online, run.history, cfg.num_envs
    teacher = OracleTeacher(envs) if cfg.algo == "dagger" else None  # DAgger: `flightrl.train.dagger`
    loss: dict[str, Any] = {}
    for vstep in range(run.vstep, run.total_vsteps):
        env_step = vstep * n
        # act: uniform random during the warm-up (a finetuned policy collects its own: WSRL), then the actor plus
        # exploration noise; DAgger: the teacher during the warm-up, then the student as it is
        warming = env_step < run.learn_from
        if teacher is not None:
            label = teacher.labels()
            action = label if warming else agent.act(run.x)
        else:
            action = agent.random_action(n) if warming and not cfg.finetune else agent.act(run.x, explore=True)
        obs, reward, terminated, truncated, info = envs.step(action)
        done = terminated | truncated
        # store: the env autoresets in the same step, so an ended episode's last observation is in final_obs;
        # DAgger stores the teacher's label as the row's action
        online.add_batch(run.x, action if teacher is None else label, reward, history.peek(info["final_obs"]),
                         terminated, truncated)
        agent.reset_noise(done)
        run.x = history.advance(obs, done)
        # learn: utd_ratio updates on batches mixing recorded and online transitions
        if env_step >= run.learn_from:
            for _ in range(cfg.utd_ratio):
                loss = agent.update(run.sampler.sample(cfg.batch_size, env_step))
        run.after_step(reward, done, info, loss)  # statistics, validation and best/, metrics, checkpoints
    return _finish(run, env_steps=run.total_vsteps * n)


def _train_offline(cfg: TrainConfig, flight, resume: bool, progress: bool, callback) -> TrainResult:
    """``--offline-only``: ``cfg.steps`` updates on batches of the recorded flight alone. No env is stepped
    for training; `TrainingRun.tick` validates (its own envs), keeps best/, logs and checkpoints as online."""
    from flightrl.train.loop import TrainingRun

    run = TrainingRun(cfg, flight, resume=resume, progress=progress, callback=callback)
    loss: dict[str, Any] = {}
    for _ in range(run.vstep, run.total_vsteps):
        loss = run.agent.update(run.sampler.sample(cfg.batch_size))  # every row recorded (n_offline = batch)
        run.tick(loss)  # validation and best/, metrics, checkpoints
    return _finish(run, env_steps=0)


def _finish(run, env_steps: int) -> TrainResult:
    run.close()
    best_eval = run.best_eval and {**run.best_eval, "folder": str(names.best_dir(run.run_dir))}
    return TrainResult(run.run_dir, env_steps, run.agent.counters.updates, time.perf_counter() - run.t0,
                       run.last_eval, best_eval)


def _tune(cfg: TrainConfig, flight, progress: bool) -> TrainResult:
    """``--controller pid|pid-ff|kalman``: the search of `flightrl.train.tuning` (the tracker's:
    `flightrl.train.tracker_tuning`) on the training conditions, its result and budget in ``RUN_DIR/pid.json``."""
    from flightrl.train import tracker_tuning
    from flightrl.train.tuning import save_tuning, tuned_gains

    feedforward, kalman = cfg.controller == "pid-ff", cfg.controller == "kalman"
    tuning = tracker_tuning.tracker_search(cfg.tuning) if kalman else cfg.tuning
    start = time.perf_counter()
    bar = progress_bar(progress, tuning.planned_evaluations(feedforward), f"tune {cfg.controller.upper()}")

    def report(done, total, best):
        bar.update(done - bar.n)
        bar.set_postfix(best_total_error_m=f"{best:.1f}")

    # the cache `flightrl eval --controller` shares: a search already run (PID+FF's PID stage too) is not run again
    if kalman:
        result, cache, cached = tracker_tuning.tuned_tracker(flight, cfg.env, tuning, progress=report)
    else:
        result, cache, cached = tuned_gains(flight, cfg.env, cfg.tuning, feedforward=feedforward, progress=report)
    bar.close()
    if cached:
        print(f"{cfg.controller}: the search of these conditions was done before; its result is taken from {cache}")
    save = tracker_tuning.save_tracker if kalman else save_tuning
    save(names.pid_path(cfg.out), result, cfg.env, tuning)
    return TrainResult(Path(cfg.out), 0, result.evaluations, time.perf_counter() - start,
                       {"total_error_m": result.total_error_m, "untuned_error_m": result.untuned_error_m,
                        "gains": result.gains.to_dict(), "summary": result.summary()})


# ---- the run folder ----------------------------------------------------------------------------------


def prepare_run_dir(cfg: TrainConfig, resume: bool) -> bool:
    """Create the run folder, or check that a resumed one was made with the same config; call it
    holding the folder's `OutLock`. Returns whether there is a checkpoint to resume from.

    A new run folder appears with its config.json in it (built beside it, moved in), so a run killed
    at any point can be resumed; what killed writers left beside it and inside it is cleared.
    """
    out = Path(cfg.out)
    remove_stale(out)
    if not resume:
        if out.exists() and any(out.iterdir()):
            raise CheckpointError("the run folder exists already", where=out,
                                  fix="pass --resume to continue it, or choose another --out")
        tmp = partial_path(out)
        tmp.mkdir(parents=True)
        try:
            write_json_atomic(names.config_path(tmp), cfg.to_dict())
            move_folder_into_place(tmp, out, replace=out.is_dir())  # an empty folder is taken over
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return False
    saved = names.read_config(out)
    # A setting added since the run was made (--algo...) takes its default, which trains as the run did.
    problems = config_differences(TrainConfig.from_dict(saved).to_dict(), cfg.to_dict())
    if problems:
        raise CheckpointError(f"--resume with another config: {'; '.join(problems[:6])}", where=names.config_path(out),
                              fix="resume with the same flags as the run (only --steps may change), or train a new run")
    if saved.get("steps") != cfg.steps or saved.get("config_version") != cfg.to_dict()["config_version"]:
        write_json_atomic(names.config_path(out), cfg.to_dict())
    clear_run_litter(out)
    return (names.checkpoints_dir(out) / names.LATEST_FILE).is_file()


_ATOMIC_TMP = re.compile(r"\..+\.[0-9a-f]{12}\.tmp")  # `flightrl.fileio.atomic_path`'s temporary files


def clear_run_litter(run_dir: Path) -> list[str]:
    """What a killed run left inside its folder, cleared before it resumes (and said on stderr).

    Half-written checkpoint folders (``checkpoints/ckpt-<n>.tmp``) and ``best.tmp/``, temporary files of
    atomic writes, and ``best.old/``: removed when ``best/`` is there, moved back to ``best/`` when a crash
    came between `save_policy`'s two renames. Complete checkpoints are left alone.
    """
    done = []
    ckpts = names.checkpoints_dir(run_dir)
    best, best_old = names.best_dir(run_dir), run_dir / f"{names.BEST_DIR}.old"
    if best_old.is_dir() and not best.exists():
        os.rename(best_old, best)
        done.append(f"restored {best.name}/ from {best_old.name}/")
    litter = [run_dir / f"{names.BEST_DIR}.tmp", best_old, *ckpts.glob("ckpt-*.tmp")]
    for folder in (run_dir, ckpts):
        litter += [p for p in folder.glob(".*.tmp") if _ATOMIC_TMP.fullmatch(p.name)] if folder.is_dir() else []
    for path in litter:
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        elif path.exists():
            path.unlink(missing_ok=True)
        else:
            continue
        done.append(f"removed {path.relative_to(run_dir)}")
    if done:
        print(f"note: {run_dir}: {'; '.join(done)} (left by a run that was killed)", file=sys.stderr)
    return done


def config_differences(saved: dict[str, Any], now: dict[str, Any], prefix: str = "") -> list[str]:
    """What differs between two config dicts, as 'key: saved → now' (resumable settings ignored)."""
    problems = []
    for key in sorted(set(saved) | set(now)):
        if not prefix and key in (*TrainConfig.RESUMABLE_CHANGES, "config_version"):
            continue
        a, b = saved.get(key), now.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            problems += config_differences(a, b, f"{prefix}{key}.")
        elif a != b:
            problems.append(f"{prefix}{key}: {a!r} saved, {b!r} now")
    return problems


def remove_run(run_dir: str | Path) -> None:
    """Delete a run folder (tests, and `flightrl reproduce` re-runs)."""
    shutil.rmtree(run_dir, ignore_errors=True)
