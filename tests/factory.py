"""Small, real flightrl datasets for tests, written through the project's own DatasetWriter.

``make_dataset`` renders a moving bright square on a textured background, with boxes, gimbal
angles and commands that agree with it, so a test knows every value the dataset must hold.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flightrl.dataset import schema
from flightrl.dataset.metadata import (
    CameraInfo,
    DetectionStats,
    DetectorInfo,
    EpisodeInfo,
    FlightMetadata,
    GimbalInfo,
    SourceInfo,
    StreamSync,
    SyncInfo,
)
from flightrl.dataset.writer import DatasetWriter


def synthetic_arrays(n: int, *, seed: int = 0, miss_every: int = 7):
    """(state, target, action) arrays of n frames: a target drifting in a circle, some misses."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    cx = 0.5 + 0.2 * np.cos(t / 15.0)
    cy = 0.5 + 0.15 * np.sin(t / 15.0)
    w = np.full(n, 0.12) + rng.normal(0, 0.002, n)
    h = np.full(n, 0.18) + rng.normal(0, 0.002, n)
    visible = (t % miss_every != miss_every - 1).astype(np.float32)
    conf = np.where(visible > 0, 0.8 + 0.1 * rng.random(n), 0.0)
    box = np.stack([cx, cy, w, h], 1) * visible[:, None]
    target = np.concatenate([box, conf[:, None], visible[:, None]], 1).astype(np.float32)
    yaw = 10.0 * np.sin(t / 20.0)
    pitch = -60.0 + 5.0 * np.cos(t / 25.0)
    state = np.stack([yaw, pitch], 1).astype(np.float32)
    action = np.gradient(state, axis=0).astype(np.float32)  # per-frame; scaled by fps by the caller
    return state, target, action


def render_frame(width: int, height: int, target_row: np.ndarray, i: int) -> np.ndarray:
    yy, xx = np.mgrid[0:height, 0:width]
    img = np.empty((height, width, 3), np.uint8)
    img[..., 0] = (60 + 40 * np.sin((xx + i) / 9.0)).astype(np.uint8)
    img[..., 1] = (90 + 30 * np.cos(yy / 7.0)).astype(np.uint8)
    img[..., 2] = 70
    if target_row[schema.TVIS] > 0:
        cx, cy, w, h = target_row[:4] * [width, height, width, height]
        x0, x1 = int(cx - w / 2), int(cx + w / 2)
        y0, y1 = int(cy - h / 2), int(cy + h / 2)
        img[max(y0, 0):y1, max(x0, 0):x1] = 250
    return img


def make_metadata(width: int, height: int, fps: float, episodes: list[int], target: np.ndarray) -> FlightMetadata:
    visible = target[:, schema.TVIS] > 0
    stats = DetectionStats(
        frames=len(target), visible_frames=int(visible.sum()), miss_rate=float(1 - visible.mean()),
        center_jitter=0.003, box_width_mean=float(target[visible, schema.TW].mean()),
        box_width_std=float(target[visible, schema.TW].std()),
        box_height_mean=float(target[visible, schema.TH].mean()),
        box_height_std=float(target[visible, schema.TH].std()),
        confidence_mean=float(target[visible, schema.TCONF].mean()),
        confidence_std=float(target[visible, schema.TCONF].std()), mean_miss_run=1.0,
    )
    starts = np.cumsum([0] + episodes[:-1])
    return FlightMetadata(
        source=SourceInfo(path="synthetic", sha256="0" * 64, format="mcap"),
        topics={"image": "/camera/image", "gimbal": "/gimbal/angles", "detections": "/detections",
                "command": None},
        sync=SyncInfo(fps=fps, tolerance_s=0.5 / fps, gap_s=1.0,
                      streams={"image": StreamSync(messages=len(target), matched=len(target), match_rate=1.0)}),
        camera=CameraInfo(width=width, height=height),
        gimbal=GimbalInfo(angle_message="Vector3Stamped", angle_units="rad", action_source="derived"),
        detector=DetectorInfo(name="log", target_class="pad", stats=stats),
        episodes=[EpisodeInfo(index=i, frames=n, start_time_s=float(s) / fps) for i, (n, s) in
                  enumerate(zip(episodes, starts, strict=True))],
    )


def make_dataset(out: Path, *, episodes: tuple[int, ...] = (40,), width: int = 96, height: int = 64,
                 fps: int = 10, seed: int = 0) -> Path:
    """Write a real LeRobot dataset at ``out`` and return its path."""
    total = sum(episodes)
    state, target, action = synthetic_arrays(total, seed=seed)
    action = action * fps
    with DatasetWriter(out, fps=fps, height=height, width=width, task="track the pad") as writer:
        row = 0
        for n in episodes:
            for i in range(n):
                writer.add_frame(render_frame(width, height, target[row], i), state[row], target[row], action[row])
                row += 1
            writer.end_episode()
        writer.commit(make_metadata(width, height, fps, list(episodes), target))
    return out
