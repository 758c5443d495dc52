"""Whole recordings: a dataset episode, or evaluation episodes of several controllers side by side.

What other parts call:

- ``log_episode(rec, prefix, frames, infos, config=env.unwrapped.config, rewards=...)``: one
  episode into an open recording stream (``new_recording``), under ``prefix``.
- ``record_eval_episodes(path_rrd, {"pid": episode, "ddpg": episode})``: a ``.rrd`` file comparing
  controllers (entities ``eval/pid/...``, ``eval/ddpg/...``) with the default layout. An
  episode is an ``EvalEpisode`` (``rollout`` makes one from an env and a policy) or a trace.
- ``save_eval_episodes(run_dir, episodes, dataset=...)``: keep a run's evaluation episodes
  (``RUN_DIR/eval/episodes/``) so ``flightrl view RUN_DIR`` shows them later (``record_run``).
- ``record_dataset_episode(dataset_dir, path_rrd, episode)``: what ``flightrl view DATASET_DIR`` writes.
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr

from flightrl.errors import CheckpointError, DatasetError
from flightrl.viz import log
from flightrl.viz.blueprint import episode_blueprint
from flightrl.viz.trace import EpisodeTrace, trace_from_flight, trace_from_infos

APPLICATION_ID = "flightrl"
EVAL_PREFIX = "eval"
EPISODES_DIR = Path("eval") / "episodes"
EPISODES_INDEX = "index.json"
CONTROLLER_COLORS = [(255, 140, 0), (30, 160, 255), (80, 200, 80), (220, 60, 200), (200, 200, 60)]


@dataclass
class EvalEpisode:
    """One evaluation episode: its trace and, when rendered, its camera frames (H×W×3 uint8 RGB per step)."""

    trace: EpisodeTrace
    frames: list[np.ndarray] | None = None


def new_recording(name: str) -> rr.RecordingStream:
    """A fresh recording stream (its own id, so several per process never merge)."""
    return rr.RecordingStream(f"{APPLICATION_ID}/{name}", recording_id=uuid.uuid4())


def log_trace(rec: rr.RecordingStream, prefix: str, trace: EpisodeTrace, frames: Iterable | None = None, *,
              name: str = "", color: tuple[int, int, int] | None = None, jpeg_quality: int = 75,
              image_stride: int = 1) -> None:
    """Everything the viewer shows for one episode, under ``prefix``."""
    log.log_image_frame(rec, prefix, trace)
    if frames is not None:
        log.log_camera_images(rec, prefix, trace, frames, jpeg_quality=jpeg_quality, stride=image_stride)
    log.log_target_boxes(rec, prefix, trace)
    log.log_gimbal(rec, prefix, trace, name, color)
    log.log_errors(rec, prefix, trace, name, color)
    log.log_events(rec, prefix, trace)
    log.log_ground(rec, prefix, trace)


def log_episode(rec: rr.RecordingStream, prefix: str, frames: Iterable | None, infos, *, config=None,
                rewards=None, name: str = "", jpeg_quality: int = 75, image_stride: int = 1) -> EpisodeTrace:
    """Log one replay-environment episode under ``prefix`` (e.g. ``"eval/ddpg"``) and return its trace.

    ``frames``: ``env.render()`` images per step (or None). ``infos``: the info dicts of
    ``reset`` and every ``step`` (list of dicts, dict of arrays) or an ``EpisodeTrace``.
    ``config``: the env's resolved ``EnvConfig`` (``env.unwrapped.config``) for image size, fps,
    field of view and target size. ``rewards``: per step (len(infos) − 1) or per info.
    """
    if isinstance(infos, EpisodeTrace):
        trace = infos
    else:
        if config is None:
            raise ValueError("log_episode needs config=env.unwrapped.config to place the target in the image")
        trace = trace_from_infos(infos, width=config.width, height=config.height, fps=config.fps,
                                 hfov_deg=config.hfov_deg, rewards=rewards, target_size_m=config.pad_size_m)
    log_trace(rec, prefix, trace, frames, name=name, jpeg_quality=jpeg_quality, image_stride=image_stride)
    return trace


def rollout(env, policy: Callable[[np.ndarray], np.ndarray], *, seed: int, render: bool = False,
            max_steps: int | None = None) -> EvalEpisode:
    """Run one episode of a GimbalTrackEnv with ``policy(obs) -> action`` (one observation, one action).

    A batched controller such as ``PIDController`` fits as ``lambda obs: pid.act(obs[None])[0]``.
    With ``render`` the env must have ``render_mode="rgb_array"``; frames are kept per step.
    """
    obs, info = env.reset(seed=seed)
    infos, rewards = [info], []
    frames = [env.render()] if render else None
    done = False
    while not done and (max_steps is None or len(rewards) < max_steps):
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        infos.append(info)
        rewards.append(reward)
        if render:
            frames.append(env.render())
        done = terminated or truncated
    c = env.unwrapped.config
    trace = trace_from_infos(infos, width=c.width, height=c.height, fps=c.fps, hfov_deg=c.hfov_deg,
                             rewards=rewards, target_size_m=c.pad_size_m)
    return EvalEpisode(trace, frames)


def _as_episode(value) -> EvalEpisode:
    if isinstance(value, EvalEpisode):
        return value
    if isinstance(value, EpisodeTrace):
        return EvalEpisode(value)
    frames, trace = value  # (frames, trace) pair
    return EvalEpisode(trace, frames)


def record_eval_episodes(path_rrd: str | Path, episodes_by_controller: dict, *, jpeg_quality: int = 75,
                         image_stride: int = 1, name: str = "eval") -> Path:
    """Write a ``.rrd`` comparing controllers: one episode each, under ``eval/<controller>/...``.

    ``episodes_by_controller``: controller name → ``EvalEpisode``, ``EpisodeTrace`` or a
    ``(frames, trace)`` pair. Give every controller the same seed, path and wind (SPEC §10).
    """
    episodes = {key: _as_episode(value) for key, value in episodes_by_controller.items()}
    prefixes = [f"{EVAL_PREFIX}/{key}" for key in episodes]
    rec = new_recording(name)
    rec.save(path_rrd, default_blueprint=episode_blueprint(prefixes, [e.trace for e in episodes.values()]))
    for i, (prefix, (key, episode)) in enumerate(zip(prefixes, episodes.items(), strict=True)):
        log_trace(rec, prefix, episode.trace, episode.frames, name=key,
                  color=CONTROLLER_COLORS[i % len(CONTROLLER_COLORS)], jpeg_quality=jpeg_quality,
                  image_stride=image_stride)
    rec.flush()
    rec.disconnect()
    return Path(path_rrd)


IMAGE_MODES = ("jpeg", "video")


def record_dataset_episode(dataset, path_rrd: str | Path, episode: int = 0, *, jpeg_quality: int = 75,
                           image_stride: int = 1, images: str = "jpeg") -> Path:
    """Write a ``.rrd`` of one dataset episode: its real frames, boxes, gimbal, commands and derived ground paths.

    ``images``: ``jpeg`` (decoded and re-encoded frame by frame: every viewer shows them) or
    ``video`` (the dataset's MP4 referenced as is: smallest, needs an H.264 decoder in the viewer).
    """
    from flightrl.dataset.load import load_flight
    from flightrl.errors import choice_error

    if images not in IMAGE_MODES:
        raise choice_error("image mode", images, IMAGE_MODES)
    flight = load_flight(dataset) if isinstance(dataset, (str, Path)) else dataset
    trace = trace_from_flight(flight, episode)
    rec = new_recording(f"{flight.root.name}/episode_{episode}")
    rec.save(path_rrd, default_blueprint=episode_blueprint([""], [trace]))
    frames = flight.frames(episode) if images == "jpeg" else None
    log_trace(rec, "", trace, frames, jpeg_quality=jpeg_quality, image_stride=image_stride)
    if images == "video":
        video, start_s = flight.video_path(episode)
        log.log_camera_video(rec, "", trace, video, start_s)
    rec.flush()
    rec.disconnect()
    return Path(path_rrd)


# -- a run folder's evaluation episodes ----------------------------------------------------------------


def save_eval_episodes(run_dir: str | Path, episodes_by_controller: dict, *, dataset: str | Path | None = None,
                       env_config=None) -> Path:
    """Keep evaluation episodes in ``RUN_DIR/eval/episodes/`` (one ``<controller>.npz`` trace each).

    ``dataset`` and ``env_config`` (the env's resolved EnvConfig) let ``flightrl view RUN_DIR``
    re-render the camera view from the dataset's frames; frames themselves are not stored.
    """
    folder = Path(run_dir) / EPISODES_DIR
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for key, value in episodes_by_controller.items():
        _as_episode(value).trace.save(folder / f"{key}.npz")
        names.append(key)
    index = {"controllers": names, "dataset": None if dataset is None else str(Path(dataset).resolve()),
             "env_config": None if env_config is None else env_config.to_dict()}
    (folder / EPISODES_INDEX).write_text(json.dumps(index, indent=1))
    return folder


def render_trace(trace: EpisodeTrace, dataset, env_config) -> list[np.ndarray]:
    """The camera view of a saved env episode, re-synthesised from the dataset as the env renders it."""
    from flightrl.dataset.load import load_flight
    from flightrl.env.render import RenderState, SceneRenderer

    flight = load_flight(dataset) if isinstance(dataset, (str, Path)) else dataset
    c = env_config
    renderer = SceneRenderer(flight, trace.width, trace.height, c["hfov_deg"], altitude_m=c["altitude_m"],
                             episode=c.get("recorded_episode") or 0)
    return [renderer.render(RenderState(cam_pos=trace.drone_pos[i], yaw_deg=float(trace.yaw_deg[i]),
                                        pitch_deg=float(trace.pitch_deg[i]), target_xy=trace.target_xy[i],
                                        target_size_m=c["pad_size_m"]))
            for i in range(trace.num_steps)]


def load_eval_episodes(run_dir: str | Path, *, render: bool = True, dataset: str | Path | None = None) -> dict:
    """A run folder's saved evaluation episodes (controller → EvalEpisode), frames re-rendered when possible."""
    folder = Path(run_dir) / EPISODES_DIR
    index_path = folder / EPISODES_INDEX
    if not index_path.is_file():
        raise CheckpointError("no saved evaluation episodes", where=folder,
                              fix="evaluate the run first (`flightrl eval --policy RUN_DIR ...` or "
                                  "`flightrl train --rerun FILE.rrd`), or view a dataset folder")
    index = json.loads(index_path.read_text())
    dataset = dataset or index.get("dataset")
    config = index.get("env_config")
    can_render = render and dataset is not None and config is not None and Path(dataset).is_dir()
    episodes = {}
    for key in index["controllers"]:
        trace = EpisodeTrace.load(folder / f"{key}.npz")
        frames = render_trace(trace, dataset, config) if can_render and trace.drone_pos is not None else None
        episodes[key] = EvalEpisode(trace, frames)
    return episodes


def record_run(run_dir: str | Path, path_rrd: str | Path, *, dataset: str | Path | None = None,
               jpeg_quality: int = 75, image_stride: int = 1) -> Path:
    """What ``flightrl view RUN_DIR`` writes: the run's evaluation episodes, controllers side by side.

    Episodes saved in ``RUN_DIR/eval/episodes/`` are shown as saved; a trained run without them
    flies one now (``log_policy_episode``) on ``dataset`` or the dataset its config names.
    """
    run_dir = Path(run_dir)
    if not (run_dir / EPISODES_DIR / EPISODES_INDEX).is_file() and (run_dir / "config.json").is_file():
        dataset = dataset or json.loads((run_dir / "config.json").read_text()).get("dataset")
        if dataset is None or not Path(dataset).is_dir():
            raise DatasetError("the run's dataset is not there to fly an evaluation episode on", where=dataset,
                               fix="pass --dataset DATASET_DIR")
        return log_policy_episode(run_dir, dataset, path_rrd)
    episodes = load_eval_episodes(run_dir, dataset=dataset)
    return record_eval_episodes(path_rrd, episodes, jpeg_quality=jpeg_quality, image_stride=image_stride,
                                name=run_dir.name)


def is_dataset(path: str | Path) -> bool:
    return (Path(path) / "meta" / "info.json").is_file()


def check_viewable(path: str | Path) -> str:
    """``"dataset"`` or ``"run"``, or a DatasetError saying what the folder lacks."""
    path = Path(path)
    if is_dataset(path):
        return "dataset"
    if (path / EPISODES_DIR).is_dir() or (path / "checkpoints").is_dir():
        return "run"
    raise DatasetError("neither a dataset (meta/info.json) nor a run folder (checkpoints/, eval/episodes/)",
                       where=path, fix="pass a folder written by `flightrl ingest` or `flightrl train`")


# -- what `flightrl train --rerun FILE.rrd` calls ------------------------------------------------------


def log_policy_episode(run_dir: str | Path, dataset: str | Path, path_rrd: str | Path, *, seed: int = 0,
                       path: str = "square", wind: str | None = None, baselines: tuple[str, ...] = ("ibvs",),
                       max_steps: int | None = None) -> Path:
    """One evaluation episode of a trained run beside baseline controllers, as a ``.rrd``, and kept in the run.

    The run's controller (``RUN_DIR/config.json``: the DDPG actor of ``best/``, else of the latest
    checkpoint, or the tuned PID) and each baseline
    (``flightrl.train.evaluate.make_controller`` names; ``ibvs`` needs no tuning) fly the same
    seed, path and wind with the camera rendered. The episodes go to ``path_rrd`` and to
    ``RUN_DIR/eval/episodes/`` (so ``flightrl view RUN_DIR`` shows them again).
    """
    import gymnasium

    from flightrl import ENV_ID
    from flightrl.dataset.load import load_flight
    from flightrl.train import evaluate

    flight = load_flight(dataset)
    run_config = evaluate.read_run_config(run_dir)
    overrides = {"path": path} if wind is None else {"path": path, "wind": wind}
    env_config = evaluate.eval_env_config(flight, evaluate.run_env_config(run_config), **overrides)
    controllers = {run_config.get("controller", "policy"): evaluate.load_run_controller(run_dir, 1, env_config)}
    for name in baselines:
        if name not in controllers:
            controllers[name] = evaluate.make_controller(name, env_config, 1)
    env = gymnasium.make(ENV_ID, dataset=flight, config=env_config, render_mode="rgb_array")
    episodes = {}
    for name, controller in controllers.items():
        controller.reset()
        episodes[name] = rollout(env, lambda obs, c=controller: c.act(obs[None])[0], seed=seed, render=True,
                                 max_steps=max_steps)
    env.close()
    save_eval_episodes(run_dir, episodes, dataset=dataset, env_config=env.unwrapped.config)
    return record_eval_episodes(path_rrd, episodes, name=Path(run_dir).name)
