"""The one way flightrl writes a dataset: lerobot's writer API, made atomic.

``DatasetWriter`` wraps ``LeRobotDataset.create / add_frame / save_episode / finalize``. It
writes into a hidden folder beside ``out`` and moves it into place only when ``commit`` has
written the flight metadata, so a failure (an exception, Ctrl-C) never leaves a dataset at
``out`` that looks valid; an existing dataset is replaced only with ``overwrite=True``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue as queue_module
import shutil
import tempfile
import threading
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


STATS_EVERY = 5
"""The video's pixel statistics use every 5th frame (lerobot's own non-streaming path samples too)."""


def recording_encoder(fps: int, rgb_encoder, encoder_threads: int | None, queue_maxsize: int = 30):
    """A lerobot ``StreamingVideoEncoder`` for recordings rather than live cameras.

    Same files, same per-episode statistics format, three differences that matter at ingest:

    - ``feed_frame`` *waits* for room in the queue; lerobot's drops the frame when the encoder
      falls behind (right for a live robot, wrong for a recording: the video would come out
      shorter than the table);
    - frames go to PyAV already in YUV 4:2:0, converted by OpenCV (lerobot goes through a PIL
      image and swscale);
    - pixel statistics are updated on every ``STATS_EVERY``-th frame, not every frame.

    Together they roughly halve the encoder thread's time per frame.
    """
    import av
    from lerobot.datasets import video_utils
    from lerobot.datasets.compute_stats import RunningQuantileStats, auto_downsample_height_width

    def to_video_frame(rgb: np.ndarray, pix_fmt: str):
        """OpenCV's RGB→I420 is BT.601 limited range like swscale's default, at about half the cost."""
        if pix_fmt == "yuv420p" and rgb.shape[0] % 2 == 0 and rgb.shape[1] % 2 == 0:
            import cv2

            return av.VideoFrame.from_ndarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420), format="yuv420p")
        return av.VideoFrame.from_ndarray(rgb, format="rgb24")

    class RecordingEncoderThread(video_utils._CameraEncoderThread):
        def run(self) -> None:
            from fractions import Fraction

            container = stream = None
            stats = RunningQuantileStats()
            count = 0
            try:
                while True:
                    try:
                        frame = self.frame_queue.get(timeout=1)
                    except queue_module.Empty:
                        if self.stop_event.is_set():
                            break
                        continue
                    if frame is None:  # sentinel: the episode is complete
                        break
                    if container is None:
                        height, width = frame.shape[:2]
                        Path(self.video_path).parent.mkdir(parents=True, exist_ok=True)
                        container = av.open(str(self.video_path), "w")
                        options = self.video_encoder.get_codec_options(self.encoder_threads, as_strings=True)
                        stream = container.add_stream(self.video_encoder.vcodec, self.fps, options=options)
                        stream.pix_fmt, stream.width, stream.height = self.video_encoder.pix_fmt, width, height
                        stream.time_base = Fraction(1, self.fps)
                    video_frame = to_video_frame(frame, stream.pix_fmt)
                    video_frame.pts, video_frame.time_base = count, Fraction(1, self.fps)
                    container.mux(stream.encode(video_frame))
                    if count % STATS_EVERY == 0:
                        small = auto_downsample_height_width(frame.transpose(2, 0, 1))
                        stats.update(small.transpose(1, 2, 0).reshape(-1, small.shape[0]))
                    count += 1
                if stream is not None:
                    container.mux(stream.encode())
                if container is not None:
                    container.close()
                # Stats even for a one-frame episode (its pixels are many samples): lerobot's
                # encoder gives none there, and then cannot write the episodes table, whose
                # stats columns must be filled for every episode.
                self.result_queue.put(("ok", stats.get_statistics() if count >= 1 else None))
            except Exception as err:  # noqa: BLE001 - reported through the result queue, as lerobot does
                if container is not None:
                    with contextlib.suppress(Exception):
                        container.close()
                self.result_queue.put(("error", str(err)))

    class RecordingEncoder(video_utils.StreamingVideoEncoder):
        def start_episode(self, video_keys, temp_dir, depth_video_keys=None) -> None:
            if depth_video_keys:
                raise ValueError("flightrl datasets have no depth cameras")
            if self._episode_active:
                self.cancel_episode()
            self._dropped_frames.clear()
            for key in video_keys:
                path = Path(tempfile.mkdtemp(dir=temp_dir)) / f"{key.replace('/', '_')}_streaming.mp4"
                frames, result, stop = queue_module.Queue(maxsize=self.queue_maxsize), queue_module.Queue(1), \
                    threading.Event()
                thread = RecordingEncoderThread(video_path=path, fps=self.fps, video_encoder=self._rgb_encoder,
                                                frame_queue=frames, result_queue=result, stop_event=stop,
                                                encoder_threads=self._encoder_threads)
                thread.start()
                self._frame_queues[key], self._result_queues[key] = frames, result
                self._threads[key], self._stop_events[key], self._video_paths[key] = thread, stop, path
            self._episode_active = True

        def feed_frame(self, video_key: str, image: np.ndarray) -> None:
            thread = self._threads[video_key]
            frame = np.ascontiguousarray(image, dtype=np.uint8).copy()  # the caller may reuse its buffer
            while True:
                if not thread.is_alive():
                    try:
                        _, message = self._result_queues[video_key].get_nowait()
                    except queue_module.Empty:
                        message = "no reason given"
                    raise RuntimeError(f"video encoder for {video_key} stopped: {message}")
                try:
                    self._frame_queues[video_key].put(frame, timeout=0.5)
                    return
                except queue_module.Full:
                    continue  # a recording waits for the encoder instead of dropping the frame

    return RecordingEncoder(fps=fps, rgb_encoder=rgb_encoder, queue_maxsize=queue_maxsize,
                            encoder_threads=encoder_threads)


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
        if self.streaming:  # lerobot 0.6.1 keeps its streaming encoder on the writer
            writer = self.dataset.writer
            writer._streaming_encoder = recording_encoder(fps, writer._rgb_encoder, self.encoder_threads)
        return self

    def add_frame(self, image: np.ndarray, state, target, action) -> None:
        """One dataset frame: an H×W×3 uint8 RGB image and the three numeric features."""
        self.dataset.add_frame({
            schema.IMAGE: image,
            schema.STATE: np.asarray(state, dtype=np.float32),
            schema.TARGET: np.asarray(target, dtype=np.float32),
            schema.ACTION: np.asarray(action, dtype=np.float32),
            "task": self.task,
        })
        self.frames_in_episode += 1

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
