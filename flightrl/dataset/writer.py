"""The one way flightrl writes a dataset: lerobot's writer API, made atomic.

``DatasetWriter`` wraps ``LeRobotDataset.create / add_frame / save_episode / finalize``. It
writes into a hidden folder beside ``out`` and moves it into place only when ``commit`` has
written the flight metadata, so a failure (an exception, Ctrl-C) never leaves a dataset at
``out`` that looks valid; an existing dataset is replaced only with ``overwrite=True``.
One writer at a time: the writer holds ``out``'s `OutLock` from ``__enter__`` to ``__exit__``
(or uses the caller's), so of two ingests to one ``--out`` exactly one writes and the other
fails at once; hidden folders that killed writers left beside ``out`` are removed (and said).
What it takes from lerobot's internals to write fast lives in ``lerobot_compat``, with a check
and a fallback to lerobot's public path.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np

from flightrl.dataset import lerobot_compat, schema
from flightrl.dataset.metadata import FlightMetadata
from flightrl.errors import DatasetError
from flightrl.fileio import OutLock, check_out_path, move_folder_into_place, partial_path, remove_stale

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
    # PyAV's exceptions carry libav's last error ("last error log: ..."), which flightrl's one-line error
    # shows; its ERROR records would print the same words again, on a line of their own.
    logging.getLogger("libav").setLevel(logging.CRITICAL)
    # lerobot logs through the root logger in places; leave WARNING and above visible.
    logging.getLogger().setLevel(logging.WARNING)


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
                 streaming: bool = True, encoder_threads: int | None = None, lock: OutLock | None = None,
                 aircraft: bool = False, flight_id: int | None = None, frames_handed_over: bool = False):
        self.out = Path(out).resolve()
        self.aircraft = aircraft
        """Write the optional ``observation.aircraft`` feature (every frame then passes one)."""
        self.flight_id = flight_id
        """Every frame's ``flight_id`` feature (None: a dataset without one, as written before issue 15)."""
        self.fps = fps
        self.height, self.width = int(height), int(width)
        self.repo_id = repo_id or f"local/{self.out.name}"
        self.task = task
        self.overwrite = overwrite
        self.encoder = encoder
        self.streaming = streaming
        self.encoder_threads = encoder_threads
        self.frames_handed_over = frames_handed_over
        """The caller never writes to an image after ``add_frame`` (each is a fresh decode), so the video
        encoder queues it without copying it (a 960×480 frame is 1.4 MB)."""
        self.tmp = partial_path(self.out)
        self.lock = lock
        """the caller's claim on ``out`` (`flightrl.ingest.pipeline.ingest` holds it from its first check)"""
        self._own_lock: OutLock | None = None
        self.dataset = None
        self.frames_in_episode = 0
        self.episodes: list[int] = []

    def __enter__(self) -> DatasetWriter:
        fps = int(round(self.fps))
        if abs(fps - self.fps) > 1e-6:
            raise DatasetError(f"LeRobot datasets need an integer fps, got {self.fps}", where=self.out,
                               fix="pass --fps with an integer rate")
        check_out_path(self.out)
        if self.lock is None:
            self._own_lock = OutLock(self.out).acquire()
        try:
            self._check_out()
            remove_stale(self.out)  # what killed ingests left beside it, said on stderr
            quiet_lerobot()
            self.dataset = lerobot_compat.create_dataset(
                repo_id=self.repo_id, fps=fps, root=self.tmp,
                features=schema.features(self.height, self.width, aircraft=self.aircraft,
                                         flight_id=self.flight_id is not None),
                robot_type="gimbal_camera", use_videos=True, video_backend=VIDEO_BACKEND,
                rgb_encoder=self.encoder if self.encoder is not None else encoder_config(),
                streaming=self.streaming, encoder_threads=self.encoder_threads,
                handed_over=self.frames_handed_over,
            )
        except BaseException as err:
            self.__exit__(type(err), err, None)
            if isinstance(err, OSError):
                raise DatasetError(f"cannot create the dataset beside it ({err.strerror or err})", where=self.out,
                                   fix="choose an --out in a folder you can write to, with space free") from err
            raise
        return self

    def _check_out(self) -> None:
        """``out`` may be written (checked holding the lock, so no other writer can change the answer)."""
        if self.out.exists() and not self.overwrite:
            raise DatasetError("already exists", where=self.out,
                               fix="choose another --out or pass --overwrite to replace it")

    def add_frame(self, image: np.ndarray, state, target, action, aircraft=None) -> None:
        """One dataset frame: an H×W×3 uint8 RGB image and the numeric features (``aircraft``: roll,
        pitch, yaw when the writer was made with ``aircraft=True``)."""
        frame = {
            schema.IMAGE: image,
            schema.STATE: np.asarray(state, dtype=np.float32),
            schema.TARGET: np.asarray(target, dtype=np.float32),
            schema.ACTION: np.asarray(action, dtype=np.float32),
            "task": self.task,
        }
        if self.aircraft:
            frame[schema.AIRCRAFT] = np.asarray(aircraft, dtype=np.float32)
        if self.flight_id is not None:
            frame[schema.FLIGHT_ID] = np.array([self.flight_id], dtype=np.int64)
        self.dataset.add_frame(frame)
        self.frames_in_episode += 1

    def end_episode(self) -> None:
        if self.frames_in_episode == 0:
            return
        with lerobot_compat.skipping_empty_image_embedding():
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
        self._check_out()
        try:
            move_folder_into_place(self.tmp, self.out, replace=self.overwrite)
        except OSError as err:
            raise DatasetError(f"cannot move the finished dataset into place ({err.strerror or err})",
                               where=self.out, fix="check the folder and the free space, then ingest again") from err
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
        if self._own_lock is not None:
            self._own_lock.release()
            self._own_lock = None

