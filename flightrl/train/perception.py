"""Perception in the loop: the controller sees what a detector finds in the rendered camera view.

Why: the replay env's observation comes from an emulated detector (the true projected box, with
the recording's miss rate and centre jitter drawn as noise, ``flightrl.env.detection``). That is
fast and seedable, but it is a model of detection. ``flightrl eval --perception pad|yolo`` flies
a controller on the real thing instead: each step, every env's camera view is rendered from the
dataset's own frames (``scene_renderer``, the renderer ``GimbalTrackEnv.render()`` uses), the
chosen detector (``flightrl.ingest.detect``) runs on the frames, and one ``TargetTracker`` per
env (one per episode, as at ingest) picks the target among its boxes.

What the controller gets: the observation's box features (err_x, err_y, box_w, box_h, visible)
replaced by the perceived ones, held at the last perceived values while the tracker has no box
(0 before the first), exactly the rule the env applies to its own (DESIGN.md); the rest of the
observation (gimbal angles, measured rates, previous command) is the env's. The metrics stay the
env's ground truth, so a perceived run and an emulated one on the same seeds fly the same world
and differ only in what the controller was told.

``Perception`` is a hook for ``flightrl.train.evaluate.rollout`` (``reset(mask)`` and
``observe(envs, obs) -> obs``), not a second loop. It is slow (a render and a detection per env
per step), so it counts its frames and seconds for the frames/s ``eval`` reports, and can drive
a progress bar.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from flightrl.env.config import EnvConfig
from flightrl.env.gimbal_env import scene_renderer
from flightrl.env.observation import OBS_HIGH, OBS_LOW, OBS_NAMES
from flightrl.ingest.detect import TargetTracker
from flightrl.ingest.records import Box

BOX_COLUMNS = [OBS_NAMES.index(name) for name in ("err_x", "err_y", "box_w", "box_h")]
VISIBLE_COLUMN = OBS_NAMES.index("visible")


def box_features(box: Box, width: int, height: int) -> tuple[float, float, float, float]:
    """(err_x, err_y, box_w, box_h) of a pixel box, as the env makes them from its projected one (``sim.sense``)."""
    return 2.0 * box.cx / width - 1.0, 2.0 * box.cy / height - 1.0, box.w / width, box.h / height


class Perception:
    """A detector and one tracker per env between the env and the controller (``rollout(..., perception=)``).

    ``detector``: a ``flightrl.ingest.detect.Detector`` (``make_detector("pad")``, ``"yolo"``).
    ``label`` names the detection in results (default ``"perception: <detector name>"``);
    ``progress``: anything with ``update(n)`` (a tqdm bar), advanced by the frames perceived.
    """

    def __init__(self, detector, flight, config: EnvConfig, *, label: str | None = None, progress=None):
        self.detector = detector
        self.flight = flight
        self.config = config
        self.label = label or f"perception: {detector.name}"
        self.progress = progress
        self._renderers: dict[int, Any] = {}  # by dataset episode (path recorded: each env's own ground)
        self._trackers: list[TargetTracker] = []
        self._held = np.zeros((0, len(BOX_COLUMNS)))
        self._visible = np.zeros(0, bool)
        self.frames = 0
        self.render_s = self.detect_s = 0.0

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the target of the envs in ``mask``: their episodes start anew (None: all envs, a new rollout,
        and the frame and time counts start again)."""
        if mask is None:
            self.frames, self.render_s, self.detect_s = 0, 0.0, 0.0
        rows = range(len(self._trackers)) if mask is None else np.flatnonzero(mask)
        if mask is not None and len(mask) != len(self._trackers):
            return  # nothing perceived yet: every tracker starts fresh at the first observe
        for i in rows:
            self._trackers[i].reset()
            self._held[i], self._visible[i] = 0.0, False

    def observe(self, envs, obs: np.ndarray) -> np.ndarray:
        """``obs`` (N, 11) of the vector env ``envs`` with the box features replaced by the perceived ones."""
        n = envs.num_envs
        if len(self._trackers) != n:
            self._trackers = [TargetTracker() for _ in range(n)]
            self._held, self._visible = np.zeros((n, len(BOX_COLUMNS))), np.zeros(n, bool)
        start = time.perf_counter()
        frames = [self.renderer(envs.render_episode(i)).render(envs.render_state(i)) for i in range(n)]
        rendered = time.perf_counter()
        detections = self.detector.detect(frames)
        self.render_s += rendered - start
        self.detect_s += time.perf_counter() - rendered
        width, height = self.config.width, self.config.height
        for i, boxes in enumerate(detections):
            box = self._trackers[i].update(boxes, (width, height))
            self._visible[i] = box is not None
            if box is not None:  # else held, as the env holds its own
                self._held[i] = box_features(box, width, height)
        out = np.array(obs, dtype=np.float32)
        out[:, BOX_COLUMNS] = self._held
        out[:, VISIBLE_COLUMN] = self._visible
        self.frames += n
        if self.progress is not None:
            self.progress.update(n)
        return np.minimum(np.maximum(out, OBS_LOW, out=out), OBS_HIGH, out=out)

    def renderer(self, episode: int):
        """The scene renderer whose ground and target come from dataset episode ``episode`` (built once)."""
        if episode not in self._renderers:
            self._renderers[episode] = scene_renderer(self.flight, self.config, episode)
        return self._renderers[episode]

    def timings(self) -> dict[str, float]:
        """Frames perceived in this rollout (since ``reset()``) and where their time went (seconds)."""
        return {"frames": self.frames, "render_s": self.render_s, "detect_s": self.detect_s}
