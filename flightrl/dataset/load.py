"""A flightrl dataset as numpy arrays, for the replay environment, training and the viewer.

``load_flight(root)`` reads the LeRobot v3.0 files directly: ``meta/info.json``, the data and
episode parquet files with pyarrow, and the flight metadata, in about 0.3 s of imports (opening
it through ``LeRobotDataset`` imports lerobot, torch and datasets first: 4-7 s on 2 cores, for
the same arrays). ``load_flight(root, via="lerobot")`` reads the same arrays through
``LeRobotDataset``; ``tests/test_load.py`` checks the two agree. Both refuse the same folders,
with a DatasetError: no info.json, a codebase version other than v3.x, features other than the
flightrl schema's (``schema.features``), missing data, episode or video files, or data rows
missing for an episode. The optional ``observation.aircraft`` (``schema.OPTIONAL_FEATURES``) is
read where the dataset has it (``FlightData.aircraft``) and may be absent, as may the per-frame
``flight_id`` (``FlightData.flight_id``; a dataset written before it holds one flight). ``FlightData.frames`` decodes an episode's camera frames with PyAV on
demand, so opening a dataset costs no video decoding.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flightrl.dataset import schema
from flightrl.dataset.metadata import FlightMetadata
from flightrl.errors import DatasetError, choice_error

INFO_FILE = Path("meta") / "info.json"
EPISODES_DIR = Path("meta") / "episodes"
TASKS_FILE = Path("meta") / "tasks.parquet"
DATA_DIR = Path("data")
DEFAULT_VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"  # lerobot's default
INDEX_COLUMNS = ("episode_index", "frame_index", "timestamp")
VIA = ("files", "lerobot")
_VIDEO = f"videos/{schema.IMAGE}"

DECODE_THREADING = "SLICE"
"""PyAV thread type for reading dataset videos. Not AUTO (frame threads): when a frame thread logs (a damaged
packet) while the stream is closed, its log callback waits for the GIL that ``avcodec_free_context`` holds
while it waits for that thread, a deadlock (seen under gdb in the long fuzz tier, validate of a damaged MP4)."""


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
    videos: list[tuple[Path, float]]
    """Per episode, the video file holding its frames and the episode's first timestamp in it."""
    aircraft: np.ndarray | None = None
    """(N, 3) float32 aircraft roll, pitch, yaw in degrees; None for a dataset without them."""
    flight_id: np.ndarray | None = None
    """(N,) int64: each frame's flight (``metadata.flights``); None for a dataset written before flight ids
    (one flight)."""

    @property
    def num_frames(self) -> int:
        return len(self.state)

    @property
    def num_episodes(self) -> int:
        return len(self.episode_bounds)

    def episode(self, ep: int) -> slice:
        start, stop = self.episode_bounds[ep]
        return slice(start, stop)

    def episode_flights(self) -> np.ndarray:
        """(episodes,) int: each episode's flight, as an index into ``metadata.records()`` (from its frames'
        ``flight_id``; all 0 for a dataset of one flight or one written before flight ids)."""
        records = self.metadata.records()
        if self.flight_id is None or len(records) == 1:
            return np.zeros(self.num_episodes, dtype=np.int64)
        index = {r.flight_id: k for k, r in enumerate(records)}
        try:
            return np.array([index[int(self.flight_id[start])] for start, _ in self.episode_bounds], dtype=np.int64)
        except KeyError as err:
            raise DatasetError(f"frames of flight {err.args[0]} have no flight record", where=self.root,
                               fix="run `flightrl validate` on it, then `flightrl metadata rebuild`") from None

    def episode_record(self, ep: int):
        """Episode ``ep``'s flight record (``FlightRecord``: its camera, altitude, gimbal, detector)."""
        return self.metadata.records()[int(self.episode_flights()[ep])]

    def video_path(self, ep: int) -> tuple[Path, float]:
        """The video file holding episode ``ep`` and the episode's first timestamp in it."""
        return self.videos[ep]

    def frames(self, ep: int, indices: list[int] | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """Decode episode ``ep``'s frames as (frame_index, H×W×3 uint8 RGB), all or only ``indices``."""
        import av

        path, t0 = self.video_path(ep)
        n = self.episode_bounds[ep][1] - self.episode_bounds[ep][0]
        wanted = None if indices is None else set(int(i) for i in indices)
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            stream.thread_type = DECODE_THREADING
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


def open_flight(dataset) -> FlightData:
    """A FlightData from a dataset folder, or a FlightData passed through (what every env, loop and tool takes)."""
    if isinstance(dataset, str | Path):
        return load_flight(dataset)
    return dataset


def load_flight(root: str | Path, repo_id: str | None = None, *, via: str = "files") -> FlightData:
    """Open a flightrl dataset folder; raises DatasetError naming what is missing or different.

    ``via="files"`` (the default) reads the files with pyarrow; ``via="lerobot"`` opens the
    folder with ``LeRobotDataset`` (slow to import; the same arrays).
    """
    if via not in VIA:
        raise choice_error("dataset reader", via, VIA)
    root = Path(root)
    info = read_info(root)
    check_info(info, root)
    metadata = FlightMetadata.load(root)
    repo_id = repo_id or f"local/{root.name}"
    optional = [k for k in (*schema.OPTIONAL_FEATURES, schema.FLIGHT_ID) if k in info["features"]]
    columns, episodes = _read_with_lerobot(root, repo_id, optional) if via == "lerobot" else \
        _read_files(root, info, optional)
    h, w, _ = info["features"][schema.IMAGE]["shape"]
    video_path = info.get("video_path") or DEFAULT_VIDEO_PATH
    videos = [(root / video_path.format(video_key=schema.IMAGE, chunk_index=int(e[f"{_VIDEO}/chunk_index"]),
                                        file_index=int(e[f"{_VIDEO}/file_index"])),
               float(e[f"{_VIDEO}/from_timestamp"])) for e in episodes]
    missing = [str(p.relative_to(root)) for p, _ in videos if not p.is_file()]
    if missing:
        raise DatasetError(f"video files missing: {sorted(set(missing))}", where=root,
                           fix="re-ingest the recording with `flightrl ingest`")
    return FlightData(
        root=root, repo_id=repo_id, fps=float(info["fps"]), width=int(w), height=int(h), metadata=metadata,
        state=columns[schema.STATE].astype(np.float32), target=columns[schema.TARGET].astype(np.float32),
        action=columns[schema.ACTION].astype(np.float32), episode_index=columns["episode_index"].astype(np.int64),
        frame_index=columns["frame_index"].astype(np.int64), timestamp=columns["timestamp"].astype(np.float64),
        episode_bounds=[(int(e["dataset_from_index"]), int(e["dataset_to_index"])) for e in episodes],
        videos=videos,
        aircraft=columns[schema.AIRCRAFT].astype(np.float32) if schema.AIRCRAFT in columns else None,
        flight_id=columns[schema.FLIGHT_ID].reshape(-1).astype(np.int64) if schema.FLIGHT_ID in columns else None,
    )


def read_info(root: Path) -> dict:
    """``meta/info.json`` as a dict; DatasetError when the folder is not a LeRobot dataset."""
    path = root / INFO_FILE
    if not path.is_file():
        raise DatasetError("not a LeRobot dataset (no meta/info.json)", where=root,
                           fix="create one with `flightrl ingest SOURCE --out DIR`")
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise DatasetError(f"meta/info.json cannot be read: {err}", where=root,
                           fix="run `flightrl validate` on it, or re-ingest the recording") from err
    if not isinstance(info, dict):
        raise DatasetError("meta/info.json is not a JSON object", where=root, fix="re-ingest the recording")
    return info


def check_info(info: dict, root: Path) -> None:
    """The LeRobot version and the flightrl feature schema, as both readers require them."""
    version = str(info.get("codebase_version"))
    if version.split(".")[0] != schema.CODEBASE_VERSION.split(".")[0]:
        raise DatasetError(f"codebase_version {version}: flightrl reads LeRobot {schema.CODEBASE_VERSION} "
                           "datasets", where=root / INFO_FILE,
                           fix="convert it with lerobot's converter, or re-ingest the recording with `flightrl ingest`")
    fps = info.get("fps")
    if not isinstance(fps, int | float) or isinstance(fps, bool) or fps <= 0:
        raise DatasetError(f"fps {fps!r} is not a positive number", where=root / INFO_FILE,
                           fix="re-ingest the recording with `flightrl ingest`")
    features = info.get("features")
    features = features if isinstance(features, dict) else {}
    missing = [k for k in (schema.IMAGE, *schema.NUMERIC_FEATURES) if not isinstance(features.get(k), dict)]
    if missing:
        raise DatasetError(f"missing features {missing}: a dataset of another schema", where=root,
                           fix="re-ingest the recording with `flightrl ingest`")
    image = features[schema.IMAGE]
    shape = image.get("shape")
    if image.get("dtype") != "video" or not isinstance(shape, list | tuple) or len(shape) != 3 or shape[2] != 3:
        raise DatasetError(f"feature {schema.IMAGE} is {image.get('dtype')!r} of shape {shape!r}, the flightrl "
                           "schema a video of (height, width, 3)", where=root / INFO_FILE,
                           fix="re-ingest the recording with `flightrl ingest`")
    optional = [k for k in (*schema.OPTIONAL_FEATURES, schema.FLIGHT_ID) if k in features]
    want = schema.features(int(shape[0]), int(shape[1]), aircraft=schema.AIRCRAFT in optional,
                           flight_id=schema.FLIGHT_ID in optional)
    for key in (*schema.NUMERIC_FEATURES, *optional):
        if not isinstance(features[key], dict):
            raise DatasetError(f"feature {key} is not a feature description", where=root / INFO_FILE,
                               fix="re-ingest the recording with `flightrl ingest`")
        for attr in ("dtype", "shape", "names"):
            got = features[key].get(attr)
            if list(np.atleast_1d(got if got is not None else [])) != list(np.atleast_1d(want[key][attr])):
                raise DatasetError(f"feature {key}: {attr} is {got!r}, the flightrl schema says {want[key][attr]!r}",
                                   where=root / INFO_FILE, fix="re-ingest the recording with `flightrl ingest`")


def _read_files(root: Path, info: dict,
                optional: Sequence[str] = ()) -> tuple[dict[str, np.ndarray], list[dict]]:
    """The data columns and the episode rows, read with pyarrow as lerobot reads them (files in sorted order)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    def read(folder: Path, columns: list[str] | None, what: str):
        paths = sorted((root / folder).glob("*/*.parquet"))
        if not paths:
            raise DatasetError(f"no {what} parquet files under {folder}/", where=root,
                               fix="run `flightrl validate` on it, or re-ingest the recording")
        tables = []
        try:
            for path in paths:
                with pq.ParquetFile(path) as file:  # not pq.read_table: its dataset layer imports pandas
                    tables.append(file.read(columns=columns))
                lacking = [c for c in columns or () if c not in tables[-1].schema.names]
                if lacking:
                    raise DatasetError(f"{what} file lacks columns {lacking}", where=path,
                                       fix="re-ingest the recording with `flightrl ingest`")
            return pa.concat_tables(tables)
        except (OSError, pa.ArrowException) as err:
            raise DatasetError(f"{what} parquet files cannot be read: {err}", where=root / folder,
                               fix="run `flightrl validate` on it, or re-ingest the recording") from err

    if int(info.get("total_tasks") or 0) > 0 and not (root / TASKS_FILE).is_file():
        raise DatasetError(f"{TASKS_FILE} is missing", where=root, fix="re-ingest the recording")
    data = read(DATA_DIR, [*schema.NUMERIC_FEATURES, *optional, *INDEX_COLUMNS], "data")
    table = read(EPISODES_DIR, None, "episode")
    episodes = table.select([n for n in table.schema.names if not n.startswith("stats/")]).to_pylist()
    columns = {name: _to_numpy(data.column(name), root / DATA_DIR, name) for name in data.schema.names}
    _check_rows(root, info, columns, episodes)
    return columns, episodes


_NUMPY_TYPES = {"float": np.float32, "double": np.float64, "int32": np.int32, "int64": np.int64}


def _to_numpy(column, where: Path, name: str) -> np.ndarray:
    """A numeric pyarrow column as numpy; a fixed-size list column becomes an (N, k) array, and so does a
    list column whose rows all hold k values (lerobot's merge of split datasets writes those).

    Read from the buffer: pyarrow's own ``to_numpy`` imports pandas (0.4-0.8 s) to do the same.
    """
    import pyarrow as pa

    array = column.combine_chunks()
    width = array.type.list_size if pa.types.is_fixed_size_list(array.type) else None
    nulls = array.null_count
    if width is not None:  # the list's values (not .flatten(): it imports pyarrow.compute, 0.2 s)
        array = array.values.slice(array.offset * width, len(array) * width)
        nulls += array.null_count
    elif pa.types.is_list(array.type) and len(array):
        offsets = np.frombuffer(array.buffers()[1], np.int32, len(array) + 1, array.offset * 4)
        widths = np.diff(offsets)
        if widths.min() != widths.max():
            raise DatasetError(f"column {name} holds lists of {widths.min()} to {widths.max()} values, the "
                               "flightrl schema one size", where=where, fix="re-ingest the recording")
        width = int(widths[0])
        array = array.values.slice(int(offsets[0]), int(offsets[-1] - offsets[0]))
        nulls += array.null_count
    dtype = _NUMPY_TYPES.get(str(array.type))
    if dtype is None or nulls:
        raise DatasetError(f"column {name} holds {'null values' if nulls else array.type}, not numbers",
                           where=where, fix="run `flightrl validate` on it, or re-ingest the recording")
    values = (np.empty(0, dtype) if len(array) == 0 else
              np.frombuffer(array.buffers()[1], dtype, len(array), array.offset * np.dtype(dtype).itemsize).copy())
    return values if width is None else values.reshape(-1, width)


def _check_rows(root: Path, info: dict, columns: dict[str, np.ndarray], episodes: list[dict]) -> None:
    """What ``LeRobotDataset`` needs of the rows: some data, every episode's rows, the episodes' video columns."""
    n = len(columns["episode_index"])
    if n == 0:
        raise DatasetError("the data files hold no frames", where=root / DATA_DIR, fix="re-ingest the recording")
    for key in (*schema.NUMERIC_FEATURES, *(k for k in schema.OPTIONAL_FEATURES if k in columns)):
        if columns[key].ndim != 2:
            raise DatasetError(f"column {key} is not a fixed-size list of float32", where=root / DATA_DIR,
                               fix="re-ingest the recording with `flightrl ingest`")
    total = int(info.get("total_episodes") or 0)
    absent = sorted(set(range(total)) - set(np.unique(columns["episode_index"]).tolist()))
    if absent or len(episodes) < total:
        raise DatasetError(f"episodes {absent or list(range(len(episodes), total))} of {total} have no data rows "
                           "or no meta/episodes row", where=root, fix="re-ingest the recording")
    needed = ("dataset_from_index", "dataset_to_index", f"{_VIDEO}/chunk_index", f"{_VIDEO}/file_index",
              f"{_VIDEO}/from_timestamp")
    lacking = [k for k in needed if episodes and k not in episodes[0]]
    if lacking:
        raise DatasetError(f"meta/episodes lacks columns {lacking}", where=root / EPISODES_DIR,
                           fix="re-ingest the recording with `flightrl ingest`")
    for e in episodes:
        if not 0 <= int(e["dataset_from_index"]) <= int(e["dataset_to_index"]) <= n:
            raise DatasetError(f"episode {e.get('episode_index')} spans rows {e['dataset_from_index']}…"
                               f"{e['dataset_to_index']}, the data holds {n}", where=root / EPISODES_DIR,
                               fix="run `flightrl validate` on it, or re-ingest the recording")


def _read_with_lerobot(root: Path, repo_id: str,
                       optional: Sequence[str] = ()) -> tuple[dict[str, np.ndarray], list[dict]]:
    """The data columns and episode rows through ``LeRobotDataset`` (lerobot's own reading of the folder)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from flightrl.dataset.writer import VIDEO_BACKEND, quiet_lerobot

    quiet_lerobot()
    try:
        ds = LeRobotDataset(repo_id, root=root, video_backend=VIDEO_BACKEND)
    except Exception as err:  # lerobot raises many types for a broken folder
        raise DatasetError(f"LeRobotDataset cannot open it: {err}", where=root,
                           fix="run `flightrl validate` on it, or re-ingest the recording") from err
    table = ds.hf_dataset.with_format("numpy")
    columns = {k: np.asarray(table[k]) for k in (*schema.NUMERIC_FEATURES, *optional, *INDEX_COLUMNS)}
    return columns, [dict(e) for e in ds.meta.episodes]
