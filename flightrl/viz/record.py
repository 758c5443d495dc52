"""Whole recordings: a dataset episode, or evaluation episodes of several controllers side by side.

Every function takes what it draws, already loaded (a ``FlightData``, traces, frames); none opens
a dataset or flies a controller (``flightrl.train.episodes`` does that, ``flightrl.cli.view``
loads the dataset). What other parts call:

- ``log_episode(rec, prefix, frames, infos, config=env.unwrapped.config, rewards=...)``: one
  episode into an open recording stream (``new_recording``), under ``prefix``.
- ``record_eval_episodes(path_rrd, {"pid": episode, "ddpg": episode})``: a ``.rrd`` file comparing
  controllers (entities ``eval/pid/...``, ``eval/ddpg/...``) with the default layout. An
  episode is an ``EvalEpisode`` (``rollout`` makes one from an env and a policy) or a trace.
- ``save_eval_episodes(run_dir, episodes, dataset=...)``: keep a run's evaluation episodes
  (``RUN_DIR/eval/episodes/``); ``load_eval_episodes(run_dir, flight=...)`` reads them back,
  the camera view re-rendered from the flight, for ``flightrl view RUN_DIR``.
- ``record_dataset_episode(flight, path_rrd, episode)``: what ``flightrl view DATASET_DIR`` writes.
"""

from __future__ import annotations

import dataclasses
import json
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr

from flightrl.errors import CheckpointError, DatasetError, choice_error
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
    log.log_aircraft(rec, prefix, trace, name, color)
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
    from flightrl.env.gimbal_env import episode_camera

    base = env.unwrapped
    c, episode = base.config, base.render_episode()
    hfov_deg, _ = episode_camera(base.flight, c, episode)  # a fleet's episode: its own flight's camera
    trace = trace_from_infos(infos, width=c.width, height=c.height, fps=c.fps, hfov_deg=hfov_deg,
                             rewards=rewards, target_size_m=c.pad_size_m, dataset_episode=episode)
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


def record_dataset_episode(flight, path_rrd: str | Path, episode: int = 0, *, jpeg_quality: int = 75,
                           image_stride: int = 1, images: str = "jpeg") -> Path:
    """Write a ``.rrd`` of one episode of ``flight`` (a loaded ``FlightData``): its real frames, boxes,
    gimbal, commands and derived ground paths.

    ``images``: ``jpeg`` (decoded and re-encoded frame by frame: every viewer shows them) or
    ``video`` (the dataset's MP4 referenced as is: smallest, needs an H.264 decoder in the viewer).
    """
    if images not in IMAGE_MODES:
        raise choice_error("image mode", images, IMAGE_MODES)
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


def read_episodes_index(run_dir: str | Path) -> dict:
    """``RUN_DIR/eval/episodes/index.json``: the controllers saved, the dataset and env config they flew in."""
    folder = Path(run_dir) / EPISODES_DIR
    index_path = folder / EPISODES_INDEX
    if not index_path.is_file():
        raise CheckpointError("no saved evaluation episodes", where=folder,
                              fix="evaluate the run first (`flightrl eval --policy RUN_DIR ...` or "
                                  "`flightrl train --rerun FILE.rrd`), or view a dataset folder")
    return json.loads(index_path.read_text())


def has_saved_episodes(run_dir: str | Path) -> bool:
    return (Path(run_dir) / EPISODES_DIR / EPISODES_INDEX).is_file()


def render_trace(trace: EpisodeTrace, flight, env_config: dict) -> list[np.ndarray]:
    """The camera view of a saved env episode, re-synthesised from ``flight`` (a FlightData) as the env
    renders it; ``env_config`` is the env's resolved config as a dict (``EnvConfig.to_dict``)."""
    from flightrl.env.config import EnvConfig
    from flightrl.env.gimbal_env import scene_renderer
    from flightrl.env.render import RenderState

    c = env_config
    # The episode's own dataset episode (its flight's ground and camera); a trace saved before it was kept
    # had one flight's, the recorded episode's or the first.
    episode = trace.dataset_episode if trace.dataset_episode is not None else c.get("recorded_episode") or 0
    known = {f.name for f in dataclasses.fields(EnvConfig)}  # a run saved by another version may hold others
    config = EnvConfig.from_dict({k: v for k, v in {**c, "width": trace.width, "height": trace.height}.items()
                                  if k in known})
    renderer = scene_renderer(flight, config, int(episode))
    return [renderer.render(RenderState(cam_pos=trace.drone_pos[i], yaw_deg=float(trace.yaw_deg[i]),
                                        pitch_deg=float(trace.pitch_deg[i]), target_xy=trace.target_xy[i],
                                        target_size_m=c["pad_size_m"]))
            for i in range(trace.num_steps)]


def load_eval_episodes(run_dir: str | Path, *, flight=None) -> dict:
    """A run folder's saved evaluation episodes (controller → EvalEpisode).

    With ``flight`` (a FlightData: the dataset of ``read_episodes_index(run_dir)["dataset"]``, or
    another) the camera frames are re-rendered from it; without, the episodes have no frames.
    """
    folder = Path(run_dir) / EPISODES_DIR
    index = read_episodes_index(run_dir)
    config = index.get("env_config")
    episodes = {}
    for key in index["controllers"]:
        trace = EpisodeTrace.load(folder / f"{key}.npz")
        can_render = flight is not None and config is not None and trace.drone_pos is not None
        episodes[key] = EvalEpisode(trace, render_trace(trace, flight, config) if can_render else None)
    return episodes


def is_dataset(path: str | Path) -> bool:
    return (Path(path) / "meta" / "info.json").is_file()


def check_viewable(path: str | Path) -> str:
    """``"dataset"`` or ``"run"``, or a DatasetError saying what the folder lacks."""
    path = Path(path)
    if is_dataset(path):
        return "dataset"
    if (path / EPISODES_DIR).is_dir() or (path / "checkpoints").is_dir():
        return "run"
    config = path / "config.json"
    if config.is_file() and (path / "pid.json").is_file():  # a tuned classical controller, no episode saved yet
        kind = json.loads(config.read_text()).get("controller", "pid")
        raise DatasetError(f"a tuned {kind} run with no evaluation episode saved", where=path,
                           fix=f"tune it again with `flightrl train --controller {kind} ... --rerun FILE.rrd` (the "
                               "episode is kept in the run), or fly it with `flightrl eval --policy RUN_DIR --plots DIR`")
    raise DatasetError("neither a dataset (meta/info.json) nor a run folder (checkpoints/, eval/episodes/)",
                       where=path, fix="pass a folder written by `flightrl ingest` or `flightrl train`")
