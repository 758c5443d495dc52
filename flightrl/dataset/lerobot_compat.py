"""Every use flightrl makes of lerobot's (and datasets') internals, each behind a check and a fallback.

Writing a dataset fast takes two things lerobot does not promise to keep:

- the **recording encoder**: subclasses of ``video_utils._CameraEncoderThread`` and
  ``StreamingVideoEncoder`` put into the dataset writer's ``_streaming_encoder`` (see
  ``recording_encoder`` for what they change);
- **skipping empty image embedding**: lerobot's per-episode ``dataset_writer.embed_images``
  replaced, only while flightrl saves an episode, by one that returns at once when datasets'
  ``require_storage_embed`` says the table holds no images.

Each is used only where the installed lerobot is a release line it was tested on
(``FAST_PATH_SERIES``) and the names exist with the signatures it was written against. Anywhere
else flightrl takes lerobot's public path, the one ``LeRobotDataset.create`` takes by itself:
frames written as PNG images and encoded at ``save_episode``, tables embedded as lerobot does
it. It logs one warning line saying why, once per process, and the dataset holds the same
frames and values (``tests/test_lerobot_compat.py`` checks the two agree). Setting
``FLIGHTRL_LEROBOT_FAST_PATH=0`` takes the public path on purpose.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.metadata
import inspect
import logging
import os
import queue as queue_module
import shutil
import tempfile
import threading
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

FAST_PATH_SERIES = ("0.6", "0.7")
"""lerobot release lines (major.minor) the fast path is tested on: 0.6.1 (the venv) and 0.7.1
(tests/test_lerobot_compat.py, test_validate.py, test_ingest.py and the other lerobot-touching tests)."""

SWITCH = "FLIGHTRL_LEROBOT_FAST_PATH"
"""Environment variable: ``0`` always takes lerobot's public path."""

STATS_EVERY = 5
"""The video's pixel statistics use every 5th frame (lerobot's own non-streaming path samples too)."""

THREAD_INIT = ("self", "video_path", "fps", "video_encoder", "frame_queue", "result_queue", "stop_event",
               "encoder_threads")
ENCODER_INIT = ("fps", "rgb_encoder", "queue_maxsize", "encoder_threads")
ENCODER_METHODS = {"start_episode": ("self", "video_keys", "temp_dir", "depth_video_keys"),
                   "feed_frame": ("self", "video_key", "image"), "finish_episode": ("self",),
                   "cancel_episode": ("self",)}
ENCODER_STATE = ("fps", "queue_maxsize", "_rgb_encoder", "_encoder_threads", "_frame_queues", "_result_queues",
                 "_threads", "_stop_events", "_video_paths", "_dropped_frames", "_episode_active")
"""What the recording encoder reads and writes on lerobot's ``StreamingVideoEncoder``."""


# --- the checks --------------------------------------------------------------------------------


def lerobot_version() -> str:
    try:
        return importlib.metadata.version("lerobot")
    except importlib.metadata.PackageNotFoundError:  # imported from a source tree, say
        import lerobot

        return str(getattr(lerobot, "__version__", "unknown"))


def _version_problem() -> str | None:
    if os.environ.get(SWITCH, "1").strip().lower() in ("0", "false", "no", "off"):
        return f"{SWITCH}={os.environ[SWITCH]}"
    version = lerobot_version()
    if ".".join(version.split(".")[:2]) not in FAST_PATH_SERIES:
        return f"its fast path is tested on lerobot {'.x, '.join(FAST_PATH_SERIES)}.x, not on {version}"
    return None


def _params(func) -> tuple[str, ...]:
    return tuple(inspect.signature(func).parameters)


def _signature_problem(owner, label: str, name: str, expected: tuple[str, ...], *,
                       prefix: bool = False) -> str | None:
    """Why ``owner.name`` is not a callable taking ``expected`` (or starting with it), or None."""
    func = getattr(owner, name, None)
    label = f"{label}.{name}"
    if not callable(func):
        return f"lerobot has no {label}"
    try:
        found = _params(func)
    except (TypeError, ValueError):
        return f"the signature of {label} cannot be read"
    if (found[:len(expected)] if prefix else found) != expected:
        return f"{label} takes ({', '.join(found)}), not ({', '.join(expected)})"
    return None


def _encoder_api_problem() -> str | None:
    """The names the recording encoder uses, with the signatures it was written against."""
    from lerobot.configs import video as video_config
    from lerobot.datasets import compute_stats, dataset_writer, video_utils

    thread = getattr(video_utils, "_CameraEncoderThread", None)
    if not (isinstance(thread, type) and issubclass(thread, threading.Thread)):
        return "lerobot has no video_utils._CameraEncoderThread thread class"
    encoder = getattr(video_utils, "StreamingVideoEncoder", None)
    if not isinstance(encoder, type):
        return "lerobot has no video_utils.StreamingVideoEncoder"
    init = _params(encoder.__init__)
    if not set(ENCODER_INIT) <= set(init):
        return f"video_utils.StreamingVideoEncoder() takes ({', '.join(init[1:])}), not {', '.join(ENCODER_INIT)}"
    writer_init = _params(getattr(dataset_writer, "DatasetWriter", object).__init__)
    checks = [_signature_problem(thread, "video_utils._CameraEncoderThread", "__init__", THREAD_INIT)]
    checks += [_signature_problem(encoder, "video_utils.StreamingVideoEncoder", name, params)
               for name, params in ENCODER_METHODS.items()]
    checks += [None if "streaming_encoder" in writer_init else "lerobot's DatasetWriter takes no streaming_encoder",
               _signature_problem(video_config.VideoEncoderConfig, "configs.video.VideoEncoderConfig",
                                  "get_codec_options", ("self", "encoder_threads", "as_strings"), prefix=True)]
    checks += [None if hasattr(compute_stats, name) else f"lerobot has no compute_stats.{name}"
               for name in ("RunningQuantileStats", "auto_downsample_height_width")]
    return next((problem for problem in checks if problem), None)


def _embedding_api_problem() -> str | None:
    from lerobot.datasets import dataset_writer

    try:
        from datasets.features.features import require_storage_embed
    except ImportError:
        return "datasets has no features.features.require_storage_embed"
    if not callable(require_storage_embed):
        return "datasets' require_storage_embed is not callable"
    return _signature_problem(dataset_writer, "datasets.dataset_writer", "embed_images", ("dataset",))


ENCODER_FALLBACK = "writes PNG frames and encodes them at the end of each episode"
EMBEDDING_FALLBACK = "embeds every episode's table row by row"


@dataclass(frozen=True)
class FastPath:
    """Why each part of the fast path cannot be used with the installed lerobot; None where it can."""

    encoder_problem: str | None
    embedding_problem: str | None


@functools.cache
def fast_path() -> FastPath:
    """The checks, once per process; what is off is logged once, as one warning line."""
    version = _version_problem()
    checked = FastPath(version or _checked(_encoder_api_problem), version or _checked(_embedding_api_problem))
    encoder, embedding = checked.encoder_problem, checked.embedding_problem
    if encoder and encoder == embedding:
        _warn_slower(f"{encoder}, so lerobot {ENCODER_FALLBACK} and {EMBEDDING_FALLBACK}")
    elif encoder or embedding:
        _warn_slower("; ".join(f"{reason}, so lerobot {fallback}" for reason, fallback in
                               ((encoder, ENCODER_FALLBACK), (embedding, EMBEDDING_FALLBACK)) if reason))
    return checked


def _checked(check) -> str | None:
    try:
        return check()
    except (ImportError, AttributeError, TypeError, ValueError) as err:  # a lerobot this code never saw
        return f"checking lerobot's internals failed ({type(err).__name__}: {err})"


def _warn_slower(why: str) -> None:
    log.warning("flightrl: writing datasets the slower way (same dataset): %s", why)


def reset_checks() -> None:
    """Forget the cached checks (and so warn again): for tests that change what is installed."""
    fast_path.cache_clear()


# --- creating a dataset ------------------------------------------------------------------------


def create_dataset(*, root: Path, fps: int, streaming: bool, encoder_threads: int | None, handed_over: bool = False,
                   **create_kwargs):
    """``LeRobotDataset.create`` writing into ``root``, with the recording encoder where it can be used.

    ``streaming=False``, or a lerobot the recording encoder does not fit, gives lerobot's own
    path: ``streaming_encoding=False``, video encoded at ``save_episode``. ``handed_over``: the caller
    never writes to an image after adding it, so the recording encoder queues it without a copy.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    def create(streaming_encoding: bool):
        return LeRobotDataset.create(fps=fps, root=root, streaming_encoding=streaming_encoding,
                                     encoder_threads=encoder_threads, **create_kwargs)

    if not streaming or fast_path().encoder_problem is not None:
        return create(False)
    dataset = create(True)
    problem = install_recording_encoder(dataset, fps, encoder_threads)
    if problem is None:
        dataset.writer._streaming_encoder.handed_over = handed_over
        return dataset
    _warn_slower(f"{problem}, so lerobot {ENCODER_FALLBACK}")
    dataset.finalize()  # nothing written yet: start again on lerobot's path
    shutil.rmtree(root, ignore_errors=True)
    return create(False)


def install_recording_encoder(dataset, fps: int, encoder_threads: int | None) -> str | None:
    """Put the recording encoder in place of lerobot's streaming encoder; why not, or None."""
    from lerobot.datasets import video_utils

    writer = getattr(dataset, "writer", None)
    if not isinstance(getattr(writer, "_streaming_encoder", None), video_utils.StreamingVideoEncoder):
        return "the dataset's writer keeps no StreamingVideoEncoder in _streaming_encoder"
    if not hasattr(writer, "_rgb_encoder"):
        return "the dataset's writer keeps no _rgb_encoder"
    encoder = recording_encoder(fps, writer._rgb_encoder, encoder_threads)
    missing = [name for name in ENCODER_STATE if not hasattr(encoder, name)]
    if missing:
        return f"StreamingVideoEncoder has no {', '.join(missing)}"
    writer._streaming_encoder = encoder
    return None


def uses_recording_encoder(dataset) -> bool:
    """Whether ``dataset`` (in write mode) encodes through flightrl's recording encoder."""
    encoder = getattr(getattr(dataset, "writer", None), "_streaming_encoder", None)
    return type(encoder).__module__ == __name__ and type(encoder).__name__ == "RecordingEncoder"


# --- the recording encoder ---------------------------------------------------------------------


def recording_encoder(fps: int, rgb_encoder, encoder_threads: int | None, queue_maxsize: int = 30):
    """A lerobot ``StreamingVideoEncoder`` for recordings rather than live cameras.

    Same files, same per-episode statistics format, three differences that matter at ingest:

    - ``feed_frame`` *waits* for room in the queue; lerobot's drops the frame when the encoder
      falls behind (right for a live robot, wrong for a recording: the video would come out
      shorter than the table);
    - frames go to PyAV already in YUV 4:2:0, converted by OpenCV (lerobot goes through a PIL
      image and swscale);
    - pixel statistics are updated on every ``STATS_EVERY``-th frame, not every frame.

    Together they roughly halve the encoder thread's time per frame. Use it only where
    ``fast_path().encoder_problem`` is None.
    """
    return _recording_encoder_class()(fps=fps, rgb_encoder=rgb_encoder, queue_maxsize=queue_maxsize,
                                      encoder_threads=encoder_threads)


@functools.cache
def _recording_encoder_class():
    from lerobot.datasets import video_utils

    class RecordingEncoderThread(video_utils._CameraEncoderThread):
        run = _run_encoder_thread

    class RecordingEncoder(video_utils.StreamingVideoEncoder):
        thread_class = RecordingEncoderThread
        handed_over = False
        """Queue the caller's images as they are (it never writes to one again) instead of copies."""
        start_episode = _start_episode
        feed_frame = _feed_frame
    return RecordingEncoder


def _to_video_frame(rgb: np.ndarray, pix_fmt: str):
    """OpenCV's RGB→I420 is BT.601 limited range like swscale's default, at about half the cost."""
    import av

    if pix_fmt == "yuv420p" and rgb.shape[0] % 2 == 0 and rgb.shape[1] % 2 == 0:
        import cv2

        return av.VideoFrame.from_ndarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420), format="yuv420p")
    return av.VideoFrame.from_ndarray(rgb, format="rgb24")


def _next_frame(thread) -> np.ndarray | None:
    """The thread's next frame; None once the episode is complete (the sentinel) or stopped."""
    while True:
        try:
            return thread.frame_queue.get(timeout=1)
        except queue_module.Empty:
            if thread.stop_event.is_set():
                return None


def _open_video(thread, height: int, width: int):
    import av

    Path(thread.video_path).parent.mkdir(parents=True, exist_ok=True)
    container = av.open(str(thread.video_path), "w")
    options = thread.video_encoder.get_codec_options(thread.encoder_threads, as_strings=True)
    stream = container.add_stream(thread.video_encoder.vcodec, thread.fps, options=options)
    stream.pix_fmt, stream.width, stream.height = thread.video_encoder.pix_fmt, width, height
    stream.time_base = Fraction(1, thread.fps)
    return container, stream


def _run_encoder_thread(self) -> None:
    """``RecordingEncoderThread.run``: encode the queued frames into one MP4, then report its stats."""
    from lerobot.datasets.compute_stats import RunningQuantileStats, auto_downsample_height_width

    container = stream = None
    stats = RunningQuantileStats()
    count = 0
    try:
        while (frame := _next_frame(self)) is not None:
            if container is None:
                container, stream = _open_video(self, *frame.shape[:2])
            video_frame = _to_video_frame(frame, stream.pix_fmt)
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
        # Stats even for a one-frame episode (its pixels are many samples): lerobot's encoder
        # gives none there, and then cannot write the episodes table, whose stats columns must
        # be filled for every episode.
        self.result_queue.put(("ok", stats.get_statistics() if count >= 1 else None))
    except Exception as err:  # noqa: BLE001 - reported through the result queue, as lerobot does
        if container is not None:
            with contextlib.suppress(Exception):
                container.close()
        self.result_queue.put(("error", str(err)))


def _start_episode(self, video_keys, temp_dir, depth_video_keys=None) -> None:
    """``RecordingEncoder.start_episode``: one recording thread per camera."""
    if depth_video_keys:
        raise ValueError("flightrl datasets have no depth cameras")
    if self._episode_active:
        self.cancel_episode()
    self._dropped_frames.clear()
    for key in video_keys:
        path = Path(tempfile.mkdtemp(dir=temp_dir)) / f"{key.replace('/', '_')}_streaming.mp4"
        frames, result, stop = queue_module.Queue(maxsize=self.queue_maxsize), queue_module.Queue(1), \
            threading.Event()
        thread = self.thread_class(video_path=path, fps=self.fps, video_encoder=self._rgb_encoder,
                                   frame_queue=frames, result_queue=result, stop_event=stop,
                                   encoder_threads=self._encoder_threads)
        thread.start()
        self._frame_queues[key], self._result_queues[key] = frames, result
        self._threads[key], self._stop_events[key], self._video_paths[key] = thread, stop, path
    self._episode_active = True


def _feed_frame(self, video_key: str, image: np.ndarray) -> None:
    """``RecordingEncoder.feed_frame``: wait for room in the queue rather than drop the frame."""
    thread = self._threads[video_key]
    as_is = self.handed_over and isinstance(image, np.ndarray) and image.dtype == np.uint8 and image.flags.c_contiguous
    frame = image if as_is else np.ascontiguousarray(image, dtype=np.uint8).copy()  # else the caller may reuse it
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


# --- skipping empty image embedding ------------------------------------------------------------

_embedding_lock = threading.Lock()
_embedding_users = 0
_embedding_original = None


@contextlib.contextmanager
def skipping_empty_image_embedding():
    """While inside, lerobot's ``embed_images`` returns image-less tables untouched.

    lerobot 0.6 and 0.7 run ``datasets.map(embed_table_storage)`` row by row on every saved episode,
    about 6 ms a frame whatever the frame holds: half of ingest's time budget. flightrl's tables
    never hold image bytes (frames live in the MP4 files), so datasets' own
    ``require_storage_embed`` says there is nothing to do; tables that do hold images go
    through unchanged. The replacement is installed on entry and the original put back on exit
    (the last of several concurrent users puts it back); if something else replaced it in the
    meantime, that is left alone.
    """
    global _embedding_users, _embedding_original
    if fast_path().embedding_problem is not None:
        yield
        return
    from datasets.features.features import require_storage_embed
    from lerobot.datasets import dataset_writer

    with _embedding_lock:
        if _embedding_users == 0:
            original = _embedding_original = dataset_writer.embed_images

            def embed_images(dataset):
                return original(dataset) if require_storage_embed(dataset.features) else dataset

            embed_images.skips_empty = True
            dataset_writer.embed_images = embed_images
        _embedding_users += 1
    try:
        yield
    finally:
        with _embedding_lock:
            _embedding_users -= 1
            if _embedding_users == 0:
                if getattr(dataset_writer.embed_images, "skips_empty", False):
                    dataset_writer.embed_images = _embedding_original
                _embedding_original = None
