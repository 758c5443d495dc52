"""The one way flightrl writes a dataset: lerobot's writer API, made atomic.

``DatasetWriter`` wraps ``LeRobotDataset.create / add_frame / save_episode / finalize``. It
writes into a hidden folder beside ``out`` and moves it into place only when ``commit`` has
written the flight metadata, so a failure (an exception, Ctrl-C) never leaves a dataset at
``out`` that looks valid; an existing dataset is replaced only with ``overwrite=True``.
"""

from __future__ import annotations

import logging
import os
import shutil
import time
import uuid
from pathlib import Path

import numpy as np

from flightrl.dataset import schema
from flightrl.dataset.metadata import FlightMetadata
from flightrl.errors import DatasetError

VIDEO_BACKEND = "pyav"  # torchcodec needs system FFmpeg libraries; PyAV ships its own


def quiet_lerobot() -> None:
    """Keep lerobot's and datasets' INFO logs and "Map" progress bars out of the user's terminal."""
    import av
    import datasets

    av.logging.set_level(av.logging.ERROR)  # libx264 prints its settings and stats at INFO
    # lerobot's streaming encoder calls av.logging.restore_default_callback() after each episode,
    # which hands logging back to FFmpeg's own printer: quieten that one too.
    av.logging.set_libav_level(av.logging.ERROR)
    datasets.disable_progress_bars()
    datasets.logging.set_verbosity_error()
    for name in ("lerobot", "datasets", "huggingface_hub", "libav", "PIL"):
        logging.getLogger(name).setLevel(logging.WARNING)
    # lerobot logs through the root logger in places; leave WARNING and above visible.
    logging.getLogger().setLevel(logging.WARNING)


def skip_empty_image_embedding() -> None:
    """Make lerobot's per-episode ``embed_images`` a no-op when the table has nothing to embed.

    lerobot 0.6.1 runs ``datasets.map(embed_table_storage)`` row by row on every saved episode,
    about 6 ms a frame whatever the frame holds: half of ingest's time budget. Our tables never
    hold image bytes (frames live in the MP4 files), so datasets' own ``require_storage_embed``
    check says there is nothing to do; tables that do hold images go through unchanged.
    """
    from datasets.features.features import require_storage_embed
    from lerobot.datasets import dataset_writer

    original = dataset_writer.embed_images
    if getattr(original, "skips_empty", False):
        return

    def embed_images(dataset):
        return original(dataset) if require_storage_embed(dataset.features) else dataset

    embed_images.skips_empty = True
    dataset_writer.embed_images = embed_images


def encoder_config(vcodec: str = "h264", preset: str | None = "ultrafast", crf: int = 23, gop: int = 10):
    """Video encoder settings; h264/ultrafast keeps ingest faster than real time on 2 cores."""
    from lerobot.configs.video import RGBEncoderConfig

    return RGBEncoderConfig(vcodec=vcodec, preset=preset, crf=crf, g=gop)


class DatasetWriter:
    """Write frames and episodes of one flight into ``out`` atomically.

    >>> with DatasetWriter(out, fps=30, height=480, width=960) as w:   # doctest: +SKIP
    ...     w.add_frame(image, state, target, action)
    ...     w.end_episode()
    ...     w.commit(metadata)
    """

    def __init__(self, out: str | Path, *, fps: float, height: int, width: int, repo_id: str | None = None,
                 task: str = "track the target", overwrite: bool = False, encoder=None,
                 streaming: bool = True, encoder_threads: int | None = None):
        self.out = Path(out).resolve()
        self.fps = fps
        self.height, self.width = int(height), int(width)
        self.repo_id = repo_id or f"local/{self.out.name}"
        self.task = task
        self.overwrite = overwrite
        self.encoder = encoder
        self.streaming = streaming
        self.encoder_threads = encoder_threads
        self.tmp = self.out.parent / f".{self.out.name}.partial-{uuid.uuid4().hex[:8]}"
        self.dataset = None
        self.frames_in_episode = 0
        self.episodes: list[int] = []

    def __enter__(self) -> DatasetWriter:
        if self.out.exists() and not self.overwrite:
            raise DatasetError("already exists", where=self.out,
                               fix="choose another --out or pass --overwrite to replace it")
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        quiet_lerobot()
        skip_empty_image_embedding()
        self.out.parent.mkdir(parents=True, exist_ok=True)
        fps = int(round(self.fps))
        if abs(fps - self.fps) > 1e-6:
            raise DatasetError(f"LeRobot datasets need an integer fps, got {self.fps}", where=self.out,
                               fix="pass --fps with an integer rate")
        self.dataset = LeRobotDataset.create(
            repo_id=self.repo_id, fps=fps, features=schema.features(self.height, self.width), root=self.tmp,
            robot_type="gimbal_camera", use_videos=True, video_backend=VIDEO_BACKEND,
            rgb_encoder=self.encoder if self.encoder is not None else encoder_config(),
            streaming_encoding=self.streaming, encoder_threads=self.encoder_threads,
        )
        return self

    def add_frame(self, image: np.ndarray, state, target, action) -> None:
        """One dataset frame: an H×W×3 uint8 RGB image and the three numeric features."""
        self._wait_for_encoder()
        self.dataset.add_frame({
            schema.IMAGE: image,
            schema.STATE: np.asarray(state, dtype=np.float32),
            schema.TARGET: np.asarray(target, dtype=np.float32),
            schema.ACTION: np.asarray(action, dtype=np.float32),
            "task": self.task,
        })
        self.frames_in_episode += 1

    def _wait_for_encoder(self) -> None:
        """Block while the streaming encoder's queue is full.

        lerobot's streaming encoder is made for live cameras: when its queue is full it *drops*
        the frame (with a warning) rather than slow the robot down. A recording can wait, and
        a dropped frame would leave the video shorter than the table, so wait for room instead.
        """
        encoder = getattr(self.dataset.writer, "_streaming_encoder", None)  # lerobot 0.6.1 internals
        queue = getattr(encoder, "_frame_queues", {}).get(schema.IMAGE) if encoder is not None else None
        thread = encoder._threads.get(schema.IMAGE) if queue is not None else None
        while queue is not None and queue.full() and thread.is_alive():
            time.sleep(0.0005)

    def end_episode(self) -> None:
        if self.frames_in_episode == 0:
            return
        self.dataset.save_episode()
        self.episodes.append(self.frames_in_episode)
        self.frames_in_episode = 0

    def commit(self, metadata: FlightMetadata) -> Path:
        """Finish the last episode, write the flight metadata and move the dataset into place."""
        self.end_episode()
        if not self.episodes:
            raise DatasetError("no frames to write", where=self.out, fix="check the recording's image topic")
        self.dataset.finalize()
        metadata.save(self.tmp)
        if self.out.exists():
            trash = self.out.parent / f".{self.out.name}.old-{uuid.uuid4().hex[:8]}"
            os.replace(self.out, trash)
            os.replace(self.tmp, self.out)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(self.tmp, self.out)
        self.dataset = None
        return self.out

    def __exit__(self, exc_type, exc, tb) -> None:
        if self.dataset is not None:  # not committed: drop everything written so far
            try:
                if self.dataset.has_pending_frames():
                    self.dataset.clear_episode_buffer()
                self.dataset.finalize()
            except Exception:  # noqa: BLE001 - cleanup must not mask the original error
                pass
            self.dataset = None
        shutil.rmtree(self.tmp, ignore_errors=True)
