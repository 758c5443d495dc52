"""A flightrl dataset as numpy arrays, for the replay environment, training and the viewer.

``load_flight`` reads the numeric features through ``LeRobotDataset`` (never by hand) and the
flight metadata; ``FlightData.frames`` decodes an episode's camera frames with PyAV on demand,
so opening a dataset costs no video decoding.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flightrl.dataset import schema
from flightrl.dataset.metadata import FlightMetadata
from flightrl.dataset.writer import VIDEO_BACKEND, quiet_lerobot
from flightrl.errors import DatasetError


@dataclass
class FlightData:
    root: Path
    repo_id: str
    fps: float
    width: int
    height: int
    metadata: FlightMetadata
    state: np.ndarray
    """(N, 2) float32: gimbal yaw, pitch in degrees."""
    target: np.ndarray
    """(N, 6) float32: cx, cy, w, h (normalised), confidence, visible."""
    action: np.ndarray
    """(N, 2) float32: yaw rate, pitch rate in deg/s."""
    episode_index: np.ndarray
    frame_index: np.ndarray
    timestamp: np.ndarray
    episode_bounds: list[tuple[int, int]]
    """Per episode, (first row, one past last row) into the arrays above."""
    _dataset: object = None

    @property
    def num_frames(self) -> int:
        return len(self.state)

    @property
    def num_episodes(self) -> int:
        return len(self.episode_bounds)

    def episode(self, ep: int) -> slice:
        start, stop = self.episode_bounds[ep]
        return slice(start, stop)

    def video_path(self, ep: int) -> tuple[Path, float]:
        """The video file holding episode ``ep`` and the episode's first timestamp in it."""
        meta = self._dataset.meta
        row = meta.episodes[ep]
        return self.root / meta.get_video_file_path(ep, schema.IMAGE), float(
            row[f"videos/{schema.IMAGE}/from_timestamp"])

    def frames(self, ep: int, indices: list[int] | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """Decode episode ``ep``'s frames as (frame_index, H×W×3 uint8 RGB), all or only ``indices``."""
        import av

        path, t0 = self.video_path(ep)
        n = self.episode_bounds[ep][1] - self.episode_bounds[ep][0]
        wanted = None if indices is None else set(int(i) for i in indices)
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            # SLICE, not AUTO: frame threading deadlocks on close when we stop decoding early (PyAV).
            stream.thread_type = "SLICE"
            container.seek(int(t0 / stream.time_base), stream=stream, backward=True, any_frame=False)
            for frame in container.decode(stream):
                idx = int(round((float(frame.pts * stream.time_base) - t0) * self.fps))
                if idx < 0:
                    continue
                if idx >= n:
                    break
                if wanted is None or idx in wanted:
                    yield idx, frame.to_ndarray(format="rgb24")
                    if wanted is not None:
                        wanted.discard(idx)
                        if not wanted:
                            break


def load_flight(root: str | Path, repo_id: str | None = None) -> FlightData:
    """Open a flightrl dataset folder; raises DatasetError naming what is missing or different."""
    root = Path(root)
    if not (root / "meta" / "info.json").is_file():
        raise DatasetError("not a LeRobot dataset (no meta/info.json)", where=root,
                           fix="create one with `flightrl ingest SOURCE --out DIR`")
    metadata = FlightMetadata.load(root)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    quiet_lerobot()
    repo_id = repo_id or f"local/{root.name}"
    try:
        ds = LeRobotDataset(repo_id, root=root, video_backend=VIDEO_BACKEND)
    except Exception as err:  # lerobot raises many types for a broken folder
        raise DatasetError(f"LeRobotDataset cannot open it: {err}", where=root,
                           fix="run `flightrl validate` on it, or re-ingest the recording") from err
    missing = [k for k in (schema.IMAGE, *schema.NUMERIC_FEATURES) if k not in ds.meta.features]
    if missing:
        raise DatasetError(f"missing features {missing}: a dataset of another schema", where=root,
                           fix="re-ingest the recording with `flightrl ingest`")
    table = ds.hf_dataset.with_format("numpy")
    columns = {k: np.asarray(table[k]) for k in (*schema.NUMERIC_FEATURES, "episode_index", "frame_index",
                                                   "timestamp")}
    bounds = [(int(e["dataset_from_index"]), int(e["dataset_to_index"])) for e in ds.meta.episodes]
    h, w, _ = ds.meta.features[schema.IMAGE]["shape"]
    return FlightData(
        root=root, repo_id=repo_id, fps=float(ds.meta.fps), width=int(w), height=int(h), metadata=metadata,
        state=columns[schema.STATE].astype(np.float32), target=columns[schema.TARGET].astype(np.float32),
        action=columns[schema.ACTION].astype(np.float32), episode_index=columns["episode_index"].astype(np.int64),
        frame_index=columns["frame_index"].astype(np.int64), timestamp=columns["timestamp"].astype(np.float64),
        episode_bounds=bounds, _dataset=ds,
    )
