"""The checks behind ``flightrl validate``: is a dataset folder a sound flightrl dataset?

``validate_dataset(root)`` reads the folder the way a user of it would (lerobot's
``LeRobotDataset``) and, independently, reads the raw files (``meta/info.json``, the parquet
files, the videos, ``meta/stats.json``, ``meta/flightrl.json``) to check that they agree with
each other and with the flightrl schema. Every finding is a ``Problem(check, where, message)``;
nothing is raised for a broken dataset, only for a folder that is not a dataset at all.

The numeric checks run on whole columns with numpy; only the videos are walked frame by frame
(PyAV decoding with threads, or packet counting with ``decode_video=False``). A check that
needs something an earlier check found missing is skipped: its cause is already reported.
"""

from __future__ import annotations

import contextlib
import json
import logging
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightrl.dataset import schema
from flightrl.errors import DatasetError, FlightrlError

TIMESTAMP_TOLERANCE_S = 1e-4
"""lerobot's default ``tolerance_s``: how far a frame's time may be from frame_index / fps."""
BOX_TOLERANCE = 0.01
"""How far (normalised units) a visible box may reach past the image edge: rounding, not error."""
PITCH_TOLERANCE_DEG = 0.5
"""Slack on the gimbal's pitch limits: encoders and filters overshoot a little at the stops."""
STATS_RTOL, STATS_ATOL = 1e-3, 1e-4
"""stats.json against recomputed values: lerobot aggregates per-episode stats, so not bit-exact."""
RATE_SLACK = 2.0
"""How far past the gimbal's maximum rate (``gimbal.max_rate_dps``) the angles may move between two
frames, and an action may command: encoders jitter and finite differences of noisy angles overshoot,
but a yaw jump of hundreds of degrees in one frame, or 60,000 °/s, is no gimbal."""
YAW_LIMIT_DEG = 36_000.0
"""|yaw| beyond 100 turns: not a gimbal's unwrapped yaw (and float32 holds it to only ~0.004°)."""

# Columns lerobot adds to every dataset, besides the features a dataset declares.
LEROBOT_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
INFO_FILE = "meta/info.json"
STATS_FILE = "meta/stats.json"
TASKS_FILE = "meta/tasks.parquet"


@dataclass
class Problem:
    check: str
    """Short id of the check that failed: nan, box_range, video_short, timestamps, totals..."""
    where: str
    """The file (relative to the dataset) and, where it applies, the episode and frame."""
    message: str
    """What is wrong, in words."""


@dataclass
class ValidationReport:
    root: Path
    problems: list[Problem] = field(default_factory=list)
    frames: int = 0
    """Data rows read from the parquet files."""
    episodes: int = 0
    """Episodes listed in meta/episodes."""
    videos: int = 0
    """Video files opened."""

    @property
    def ok(self) -> bool:
        return not self.problems

    def add(self, check: str, where: str, message: str) -> None:
        self.problems.append(Problem(check, where, message))

    def checks_failed(self) -> set[str]:
        return {p.check for p in self.problems}

    def to_dict(self) -> dict[str, Any]:
        """The ``validate --json`` object (SPEC §9)."""
        return {"ok": self.ok, "problems": [{"check": p.check, "where": p.where, "message": p.message}
                                            for p in self.problems]}

    def summary(self) -> str:
        verdict = "sound" if self.ok else f"{len(self.problems)} problem{'s' * (len(self.problems) != 1)}"
        return (f"{self.root}: {verdict} ({self.frames} frames, {self.episodes} episodes, "
                f"{self.videos} video file{'s' * (self.videos != 1)} checked)")

    def to_text(self) -> str:
        lines = [f"{p.check:<14} {p.where}: {p.message}" for p in self.problems]
        return "\n".join([*lines, self.summary()])


@dataclass
class _Dataset:
    """What the checks share: the raw files, read once."""

    root: Path
    info: dict[str, Any]
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    """Data columns by name; fixed-size lists as (N, k) arrays."""
    row_file: list[str] = field(default_factory=list)
    """Per data file, its path relative to root; ``row_file_id`` indexes it."""
    row_file_id: np.ndarray | None = None
    episodes: dict[str, np.ndarray] | None = None
    """meta/episodes columns (without the per-episode stats)."""
    bounds: list[tuple[int, int]] = field(default_factory=list)
    """Per episode, (first row, one past last row) into the data columns."""
    metadata: Any = None
    """FlightMetadata, when meta/flightrl.json loads."""

    @property
    def fps(self) -> float:
        fps = self.info.get("fps")
        return float(fps) if isinstance(fps, int | float) else 0.0

    @property
    def features(self) -> dict[str, dict]:
        """info.json's features, keeping only well-formed entries (check_features reports the rest)."""
        features = self.info.get("features")
        if not isinstance(features, dict):
            return {}
        return {k: f for k, f in features.items() if isinstance(f, dict)}

    def image_shape(self) -> tuple[int, int] | None:
        shape = self.features.get(schema.IMAGE, {}).get("shape")
        return (int(shape[0]), int(shape[1])) if shape and len(shape) == 3 else None

    def where(self, row: int) -> str:
        """A data row in words: its file, episode and frame."""
        file = self.row_file[self.row_file_id[row]] if self.row_file_id is not None else "data"
        ep = self.columns.get("episode_index")
        frame = self.columns.get("frame_index")
        if ep is None or frame is None:
            return f"{file}, row {row}"
        return f"{file}, episode {int(ep[row])}, frame {int(frame[row])}"


def validate_dataset(root: str | Path, *, decode_video: bool = True, load_with_lerobot: bool = True,
                     repo_id: str | None = None) -> ValidationReport:
    """Check a flightrl dataset folder; raises DatasetError only if it is not a dataset at all.

    ``decode_video=False`` counts video packets instead of decoding frames (faster, but does not
    prove that the frames decode). ``load_with_lerobot=False`` skips opening it with lerobot.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError("no such dataset folder", where=root, fix="pass the --out folder of `flightrl ingest`")
    if not (root / INFO_FILE).is_file():
        raise DatasetError(f"not a LeRobot dataset (no {INFO_FILE})", where=root,
                           fix="pass the --out folder of `flightrl ingest`")
    report = ValidationReport(root=root)
    try:
        info = json.loads((root / INFO_FILE).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        report.add("info", INFO_FILE, f"not valid JSON ({err})")
        return report
    if not isinstance(info, dict):
        report.add("info", INFO_FILE, "holds no JSON object")
        return report
    ds = _Dataset(root=root, info=info)

    steps = [check_features, read_data, read_episodes, check_totals, check_episode_bounds, check_indices,
             check_timestamps, check_finite, check_boxes, check_metadata, check_pitch, check_motion, check_stats,
             lambda ds, report: check_videos(ds, report, decode=decode_video)]
    if load_with_lerobot:
        steps.append(lambda ds, report: check_lerobot_load(ds, report, repo_id or f"local/{root.name}"))
    for step in steps:
        try:
            step(ds, report)
        except Exception as err:  # noqa: BLE001 - a file malformed in a way no check foresaw
            # Report it rather than crash: the user still gets every other finding.
            report.add("unreadable", str(root), f"a check stopped on something malformed: "
                                                f"{type(err).__name__}: {err}")
    return report


# --- reading the raw files -------------------------------------------------------------------

def _column_to_numpy(column) -> np.ndarray:
    """A pyarrow column as numpy; a fixed-size list column becomes an (N, k) array."""
    import pyarrow as pa

    column = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    if pa.types.is_fixed_size_list(column.type):
        width = column.type.list_size
        return column.flatten().to_numpy(zero_copy_only=False).reshape(-1, width)
    if pa.types.is_list(column.type) or pa.types.is_large_list(column.type):
        return np.array(column.to_pylist(), dtype=object)
    return column.to_numpy(zero_copy_only=False)


def read_data(ds: _Dataset, report: ValidationReport) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((ds.root / "data").glob("*/*.parquet"))
    if not files:
        report.add("data_missing", "data", "no parquet files under data/")
        return
    tables, file_ids = [], []
    for path in files:
        rel = str(path.relative_to(ds.root))
        try:
            table = pq.read_table(path)
        except (OSError, pa.ArrowException) as err:
            report.add("parquet", rel, f"cannot be read: {err}")
            continue
        file_ids.append(np.full(table.num_rows, len(ds.row_file), dtype=np.int32))
        ds.row_file.append(rel)
        tables.append(table)
    if not tables:
        return
    names = tables[0].schema.names
    for table, rel in zip(tables[1:], ds.row_file[1:], strict=True):
        if table.schema.names != names:
            report.add("parquet", rel, f"columns {table.schema.names} differ from {ds.row_file[0]}'s {names}")
            return
    table = pa.concat_tables(tables)
    for name in names:
        nulls = table.column(name).null_count
        if nulls:
            report.add("nan", ds.row_file[0], f"column {name} holds {nulls} null values")
            table = table.drop_columns([name])  # the checks that need it are skipped, its absence reported
    names = table.schema.names
    ds.row_file_id = np.concatenate(file_ids)
    ds.columns = {name: _column_to_numpy(table.column(name)) for name in names}
    report.frames = table.num_rows
    expected = [k for k, f in ds.features.items() if f.get("dtype") not in ("video", "image")]
    missing = [k for k in expected if k not in ds.columns]
    if missing:
        report.add("features", ds.row_file[0], f"columns {missing} declared in {INFO_FILE} are not in the data")
    for key, labels in _NUMERIC_NAMES.items():
        values = ds.columns.get(key)
        if values is not None and (values.ndim != 2 or values.shape[1] != len(labels)):
            width = values.shape[1] if values.ndim == 2 else 1
            report.add("features", ds.row_file[0], f"column {key} holds {width} values per frame, "
                                                   f"the flightrl schema {len(labels)}")


def read_episodes(ds: _Dataset, report: ValidationReport) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((ds.root / "meta" / "episodes").glob("*/*.parquet"))
    if not files:
        report.add("episodes", "meta/episodes", "no episode parquet files")
        return
    try:
        tables = [pq.read_table(p) for p in files]
        table = pa.concat_tables(tables)
    except (OSError, pa.ArrowException) as err:
        report.add("episodes", "meta/episodes", f"cannot be read: {err}")
        return
    ds.episodes = {name: _column_to_numpy(table.column(name)) for name in table.schema.names
                   if not name.startswith("stats/")}
    report.episodes = table.num_rows


# --- info.json against the schema and the files ----------------------------------------------

def check_features(ds: _Dataset, report: ValidationReport) -> None:
    """info.json's features are the flightrl schema (plus lerobot's own columns), nothing else."""
    if not isinstance(ds.info.get("features"), dict):
        report.add("features", INFO_FILE, "no features dict")
        return
    features = ds.features
    shape = ds.image_shape()
    height, width = shape if shape else (0, 0)
    expected = schema.features(height, width, aircraft=schema.AIRCRAFT in features,  # optional: either way
                               flight_id=schema.FLIGHT_ID in features)
    for key, want in expected.items():
        got = features.get(key)
        if got is None:
            report.add("features", f"{INFO_FILE}: {key}", "missing: a dataset of another schema (not flightrl's)")
            continue
        for attr in ("dtype", "shape", "names"):
            if key == schema.IMAGE and attr == "shape":
                continue  # the frame size is the dataset's own; checked against the videos
            if list(np.atleast_1d(got.get(attr) or [])) != list(np.atleast_1d(want[attr])):
                report.add("features", f"{INFO_FILE}: {key}", f"{attr} is {got.get(attr)!r}, "
                                                               f"the flightrl schema says {want[attr]!r}")
    unexpected = sorted(set(features) - set(expected) - set(LEROBOT_COLUMNS))
    if unexpected:
        report.add("features", INFO_FILE, f"features {unexpected} are not in the flightrl schema")
    missing = [k for k in LEROBOT_COLUMNS if k not in features]
    if missing:
        report.add("features", INFO_FILE, f"lerobot's own columns {missing} are missing")
    if shape is None and schema.IMAGE in features:
        report.add("features", f"{INFO_FILE}: {schema.IMAGE}", f"shape {features[schema.IMAGE].get('shape')!r} "
                                                                 "is not (height, width, 3)")


def check_totals(ds: _Dataset, report: ValidationReport) -> None:
    info = ds.info
    if ds.columns:
        n = len(next(iter(ds.columns.values())))
        if info.get("total_frames") != n:
            report.add("totals", f"{INFO_FILE}: total_frames",
                       f"says {info.get('total_frames')} but the data files hold {n} frames")
    if ds.episodes is not None:
        n_ep = len(ds.episodes.get("episode_index", []))
        if info.get("total_episodes") != n_ep:
            report.add("totals", f"{INFO_FILE}: total_episodes",
                       f"says {info.get('total_episodes')} but meta/episodes lists {n_ep}")
    if "episode_index" in ds.columns and info.get("total_episodes") is not None:
        in_data = len(np.unique(ds.columns["episode_index"]))
        if in_data != info["total_episodes"]:
            report.add("totals", f"{INFO_FILE}: total_episodes",
                       f"says {info['total_episodes']} but the data holds {in_data} distinct episode_index values")
    tasks = _count_tasks(ds, report)
    if tasks is not None:
        if info.get("total_tasks") != tasks:
            report.add("totals", f"{INFO_FILE}: total_tasks", f"says {info.get('total_tasks')} but {TASKS_FILE} "
                                                               f"lists {tasks}")
        task_index = ds.columns.get("task_index")
        if task_index is not None and len(task_index) and (task_index.min() < 0 or task_index.max() >= tasks):
            bad = int(np.flatnonzero((task_index < 0) | (task_index >= tasks))[0])
            report.add("totals", ds.where(bad), f"task_index {int(task_index[bad])} is not one of the {tasks} tasks")
    fps = info.get("fps")
    if not isinstance(fps, int | float) or fps <= 0:
        report.add("totals", f"{INFO_FILE}: fps", f"fps {fps!r} is not a positive number")
    video_fps = (ds.features.get(schema.IMAGE, {}).get("info") or {}).get("video.fps")
    if video_fps is not None and fps and abs(float(video_fps) - float(fps)) > 1e-6:
        report.add("totals", f"{INFO_FILE}: {schema.IMAGE}", f"video.fps {video_fps} differs from fps {fps}")


def _count_tasks(ds: _Dataset, report: ValidationReport) -> int | None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = ds.root / TASKS_FILE
    if not path.is_file():
        report.add("totals", TASKS_FILE, "missing")
        return None
    try:
        return pq.read_metadata(path).num_rows
    except (OSError, pa.ArrowException) as err:
        report.add("totals", TASKS_FILE, f"cannot be read: {err}")
        return None


# --- rows, episodes, timestamps ---------------------------------------------------------------

def check_episode_bounds(ds: _Dataset, report: ValidationReport) -> None:
    """meta/episodes' from/to/length tile the data rows exactly, in episode order."""
    eps = ds.episodes
    if "episode_index" not in ds.columns:
        return
    if eps is None:  # reported by read_episodes; group the rows by the data's own episode_index
        ds.bounds = _bounds_from_data(ds)
        return
    needed = ("episode_index", "length", "dataset_from_index", "dataset_to_index")
    missing = [k for k in needed if k not in eps]
    if missing:
        report.add("episodes", "meta/episodes", f"columns {missing} are missing")
        ds.bounds = _bounds_from_data(ds)
        return
    index, length = eps["episode_index"].astype(np.int64), eps["length"].astype(np.int64)
    start, stop = eps["dataset_from_index"].astype(np.int64), eps["dataset_to_index"].astype(np.int64)
    n = len(ds.columns["episode_index"])
    sound = True
    if not np.array_equal(index, np.arange(len(index))):
        report.add("episodes", "meta/episodes", f"episode_index is {index.tolist()}, not 0..{len(index) - 1}")
        sound = False
    for ep in np.flatnonzero(stop - start != length):
        report.add("episodes", f"meta/episodes, episode {index[ep]}",
                   f"length {length[ep]} but dataset_from_index..to_index spans {stop[ep] - start[ep]} rows")
        sound = False
    expected_start = np.concatenate([[0], stop[:-1]])
    for ep in np.flatnonzero(start != expected_start):
        report.add("episodes", f"meta/episodes, episode {index[ep]}",
                   f"dataset_from_index {start[ep]} does not follow the previous episode (expected {expected_start[ep]})")
        sound = False
    if len(stop) and stop[-1] != n:
        report.add("episodes", "meta/episodes", f"episodes end at row {stop[-1]} but the data holds {n} rows")
        sound = False
    if sound:
        ds.bounds = list(zip(start.tolist(), stop.tolist(), strict=True))
        data_ep = ds.columns["episode_index"].astype(np.int64)
        expected = np.repeat(index, length)
        for row in _first_per_episode(np.flatnonzero(data_ep != expected), expected):
            report.add("episode_index", ds.where(row), f"row {row} has episode_index {data_ep[row]}, "
                                                       f"meta/episodes puts it in episode {expected[row]}")
    else:  # fall back on the data's own grouping so the per-episode checks still run
        ds.bounds = _bounds_from_data(ds)


def _bounds_from_data(ds: _Dataset) -> list[tuple[int, int]]:
    """Episodes as the runs of equal episode_index in the data, when meta/episodes cannot say."""
    data_ep = ds.columns["episode_index"]
    cuts = np.flatnonzero(np.diff(data_ep)) + 1
    edges = [0, *cuts.tolist(), len(data_ep)]
    return list(zip(edges[:-1], edges[1:], strict=True))


def _frames(count: int) -> str:
    return f"{count} frame{'s' * (count != 1)}"


def _first_per_episode(rows: np.ndarray, episode_of_row: np.ndarray) -> list[int]:
    """The first of ``rows`` in each episode: one problem per episode, not one per frame."""
    if len(rows) == 0:
        return []
    _, first = np.unique(episode_of_row[rows], return_index=True)
    return rows[np.sort(first)].tolist()


def _episode_of_rows(ds: _Dataset) -> np.ndarray:
    lengths = [stop - start for start, stop in ds.bounds]
    return np.repeat(np.arange(len(ds.bounds)), lengths)


def check_indices(ds: _Dataset, report: ValidationReport) -> None:
    """``index`` runs 0..N-1 over the dataset, ``frame_index`` 0..len-1 within each episode."""
    if "index" in ds.columns:
        index = ds.columns["index"].astype(np.int64)
        bad = np.flatnonzero(index != np.arange(len(index)))
        if len(bad):
            report.add("index", ds.where(int(bad[0])), f"{len(bad)} rows have index out of order "
                                                       f"(row {bad[0]} has index {index[bad[0]]})")
    if "frame_index" in ds.columns and ds.bounds:
        frame = ds.columns["frame_index"].astype(np.int64)
        starts = np.array([s for s, _ in ds.bounds])
        episode = _episode_of_rows(ds)
        expected = np.arange(len(frame)) - starts[episode]
        bad = np.flatnonzero(frame != expected)
        for row in _first_per_episode(bad, episode):
            count = int(np.sum(episode[bad] == episode[row]))
            report.add("frame_index", ds.where(row), f"{_frames(count)} of episode {episode[row]} out of order "
                                                     f"(frame_index {frame[row]} where {expected[row]} belongs)")


def check_timestamps(ds: _Dataset, report: ValidationReport) -> None:
    """timestamp = frame_index / fps (within lerobot's tolerance), increasing within an episode."""
    if "timestamp" not in ds.columns or not ds.bounds or ds.fps <= 0:
        return
    ts = ds.columns["timestamp"].astype(np.float64)
    episode = _episode_of_rows(ds)
    starts = np.array([s for s, _ in ds.bounds])
    expected = (np.arange(len(ts)) - starts[episode]) / ds.fps
    off = np.flatnonzero(~(np.abs(ts - expected) <= TIMESTAMP_TOLERANCE_S))
    for row in _first_per_episode(off, episode):
        count = int(np.sum(episode[off] == episode[row]))
        report.add("timestamps", ds.where(row),
                   f"{count} timestamps of episode {episode[row]} differ from frame/fps by more than "
                   f"{TIMESTAMP_TOLERANCE_S} s (here {ts[row]:.6f} s, expected {expected[row]:.6f} s)")
    same_episode = episode[1:] == episode[:-1]
    back = np.flatnonzero(same_episode & ~(np.diff(ts) > 0)) + 1
    for row in _first_per_episode(back, episode):
        report.add("timestamps", ds.where(row), f"timestamps of episode {episode[row]} do not increase "
                                                f"({ts[row - 1]:.6f} s, then {ts[row]:.6f} s)")


# --- values --------------------------------------------------------------------------------

def _numeric(ds: _Dataset, key: str, width: int) -> np.ndarray | None:
    values = ds.columns.get(key)
    if values is None or values.ndim != 2 or values.shape[1] != width:
        return None
    return values.astype(np.float64)


_NUMERIC_NAMES = {schema.STATE: schema.STATE_NAMES, schema.TARGET: schema.TARGET_NAMES,
                  schema.ACTION: schema.ACTION_NAMES, schema.AIRCRAFT: schema.AIRCRAFT_NAMES}
"""The optional ``observation.aircraft`` is checked where the dataset declares it (``_declared``)."""


def _declared(ds: _Dataset, key: str) -> bool:
    return key not in schema.OPTIONAL_FEATURES or key in ds.features


def check_finite(ds: _Dataset, report: ValidationReport) -> None:
    """No NaN or Inf in state, target or action."""
    for key, names in _NUMERIC_NAMES.items():
        values = _numeric(ds, key, len(names))
        if values is None:
            continue
        bad_rows, bad_cols = np.nonzero(~np.isfinite(values))
        if len(bad_rows) == 0:
            continue
        row, col = int(bad_rows[0]), int(bad_cols[0])
        columns = sorted({names[c] for c in bad_cols})
        report.add("nan", ds.where(row), f"{key} holds {len(bad_rows)} NaN/Inf values in {columns} "
                                         f"(first: {names[col]} = {values[row, col]})")


def check_boxes(ds: _Dataset, report: ValidationReport) -> None:
    """Boxes: visible ∈ {0, 1}; a visible box lies inside the image; a hidden one is all zeros."""
    target = _numeric(ds, schema.TARGET, len(schema.TARGET_NAMES))
    if target is None:
        return
    vis, conf = target[:, schema.TVIS], target[:, schema.TCONF]
    cx, cy, w, h = (target[:, i] for i in (schema.TX, schema.TY, schema.TW, schema.TH))
    tol = BOX_TOLERANCE

    def report_rows(check: str, bad: np.ndarray, what: str) -> None:
        rows = np.flatnonzero(bad)
        if len(rows):
            row = int(rows[0])
            box = ", ".join(f"{n}={target[row, i]:.4g}" for i, n in enumerate(schema.TARGET_NAMES))
            report.add(check, ds.where(row), f"{_frames(len(rows))} {what} (here {box})")

    report_rows("visible", (vis != 0) & (vis != 1) & np.isfinite(vis), "with visible not 0 or 1")
    report_rows("confidence", (conf < 0) | (conf > 1), "with confidence outside [0, 1]")
    shown = vis == 1
    outside = ((cx < 0) | (cx > 1) | (cy < 0) | (cy > 1) | (w <= 0) | (w > 1) | (h <= 0) | (h > 1)
               | (cx - w / 2 < -tol) | (cx + w / 2 > 1 + tol) | (cy - h / 2 < -tol) | (cy + h / 2 > 1 + tol))
    report_rows("box_range", shown & outside, "with a visible box not inside the image")
    hidden = vis == 0
    report_rows("box_hidden", hidden & np.any(target[:, :schema.TVIS] != 0, axis=1),
                "with visible = 0 but a non-zero box or confidence")


def check_pitch(ds: _Dataset, report: ValidationReport) -> None:
    """Gimbal pitch within the limits the flight metadata states (SPEC §1 defaults without it)."""
    state = _numeric(ds, schema.STATE, len(schema.STATE_NAMES))
    if state is None:
        return
    lo, hi = schema.PITCH_LIMITS_DEG
    if ds.metadata is not None:
        lo, hi = ds.metadata.gimbal.pitch_min_deg, ds.metadata.gimbal.pitch_max_deg
    pitch = state[:, 1]
    rows = np.flatnonzero((pitch < lo - PITCH_TOLERANCE_DEG) | (pitch > hi + PITCH_TOLERANCE_DEG))
    if len(rows):
        row = int(rows[0])
        report.add("pitch_range", ds.where(row), f"{_frames(len(rows))} with gimbal pitch outside the limits "
                                                 f"{lo}..{hi}° (here {pitch[row]:.2f}°)")


def motion_problems(state: np.ndarray, action: np.ndarray, bounds: list[tuple[int, int]], fps: float,
                    max_rate_dps: float) -> list[tuple[str, int, str]]:
    """What no gimbal does, as (check, row, message): yaw beyond ``YAW_LIMIT_DEG``, angles that move
    between two frames of an episode faster than ``RATE_SLACK`` × the maximum rate, actions beyond it.

    Shared by `check_motion` and ``flightrl ingest`` (which refuses such values before writing), so
    that ingest never writes what the validator rejects. Arrays (N, 2) in degrees and deg/s.
    """
    found: list[tuple[str, int, str]] = []
    limit = RATE_SLACK * max_rate_dps
    with np.errstate(invalid="ignore", over="ignore"):
        yaw = state[:, 0]
        rows = np.flatnonzero(np.abs(yaw) > YAW_LIMIT_DEG)
        if len(rows):
            found.append(("yaw_range", int(rows[0]), f"{_frames(len(rows))} with |yaw| above {YAW_LIMIT_DEG:g}° "
                                                     f"(here {yaw[rows[0]]:.6g}°)"))
        if fps > 0:
            step = np.zeros(len(state), bool)
            rate = np.zeros(state.shape)
            rate[1:] = np.abs(np.diff(state, axis=0)) * fps
            for start, stop in bounds:
                step[start + 1:stop] = True  # rows whose previous row is in the same episode
            rows = np.flatnonzero(step & np.any(rate > limit, axis=1))
            if len(rows):
                row = int(rows[0])
                axis = 0 if rate[row, 0] > limit else 1
                found.append(("angle_rate", row, f"{_frames(len(rows))} where the gimbal {schema.STATE_NAMES[axis]} "
                                                 f"moves faster than {limit:g}°/s ({RATE_SLACK:g} × its maximum rate "
                                                 f"{max_rate_dps:g}°/s): here {state[row - 1, axis]:.6g}° → "
                                                 f"{state[row, axis]:.6g}° in one frame ({rate[row, axis]:.6g}°/s)"))
        rows, cols = np.nonzero(np.abs(action) > limit)
        if len(rows):
            row, col = int(rows[0]), int(cols[0])
            found.append(("action_range", row, f"{_frames(len(np.unique(rows)))} with an action beyond {limit:g}°/s "
                                               f"({RATE_SLACK:g} × the maximum rate {max_rate_dps:g}°/s; here "
                                               f"{schema.ACTION_NAMES[col]} = {action[row, col]:.6g}°/s)"))
    return found


def check_motion(ds: _Dataset, report: ValidationReport) -> None:
    """Angles and actions a gimbal can reach: yaw range, angle continuity and action magnitude
    against ``gimbal.max_rate_dps`` (`motion_problems`); stats.json rewritten to match hides none."""
    state = _numeric(ds, schema.STATE, len(schema.STATE_NAMES))
    action = _numeric(ds, schema.ACTION, len(schema.ACTION_NAMES))
    if state is None or action is None or not ds.bounds:
        return
    from flightrl.dataset.metadata import GimbalInfo

    max_rate = (ds.metadata.gimbal if ds.metadata is not None else GimbalInfo()).max_rate_dps
    for check, row, message in motion_problems(state, action, ds.bounds, ds.fps, max_rate):
        report.add(check, ds.where(row), message)


def check_stats(ds: _Dataset, report: ValidationReport) -> None:
    """meta/stats.json has each numeric feature, and its min/max/mean/std match the data."""
    path = ds.root / STATS_FILE
    if not path.is_file():
        report.add("stats", STATS_FILE, "missing (lerobot's finalize writes it)")
        return
    try:
        stats = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        report.add("stats", STATS_FILE, f"not valid JSON ({err})")
        return
    for key, names in _NUMERIC_NAMES.items():
        if not _declared(ds, key):
            continue
        if key not in stats:
            report.add("stats", STATS_FILE, f"no stats for {key}")
            continue
        values = _numeric(ds, key, len(names))
        if values is None:
            continue
        finite = np.where(np.isfinite(values), values, np.nan)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN column: check_finite reports it
            recomputed = {"min": np.nanmin(finite, 0), "max": np.nanmax(finite, 0),
                          "mean": np.nanmean(finite, 0), "std": np.nanstd(finite, 0)}
            # lerobot's running stats take std as sqrt(E[x²] − E[x]²) in float32: for a nearly constant
            # column far from 0 that difference cancels down to float32's rounding of E[x²] (a yaw
            # held near 105° with a true std of 0.003° comes out as 0.031°). Allow that floor, no more.
            std_floor = np.sqrt(4 * np.finfo(np.float32).eps * np.nanmean(finite**2, 0))
        scale = np.maximum(1.0, np.nanmax(np.abs(finite), 0))
        for stat, want in recomputed.items():
            got = stats[key].get(stat)
            if got is None:
                report.add("stats", f"{STATS_FILE}: {key}", f"no {stat}")
                continue
            got = np.asarray(got, dtype=np.float64).reshape(-1)
            if got.shape != want.shape:
                report.add("stats", f"{STATS_FILE}: {key}", f"{stat} has {got.size} values, the feature {want.size}")
                continue
            tolerance = STATS_ATOL * scale + STATS_RTOL * np.abs(want) + (std_floor if stat == "std" else 0.0)
            off = ~(np.abs(got - want) <= tolerance)
            off &= np.isfinite(want)
            for i in np.flatnonzero(off):
                report.add("stats", f"{STATS_FILE}: {key}.{stat}",
                           f"{names[i]} is {got[i]:.6g}, the data gives {want[i]:.6g}")
        count = stats[key].get("count")
        if count is not None and int(np.asarray(count).reshape(-1)[0]) != len(values):
            report.add("stats", f"{STATS_FILE}: {key}.count", f"says {int(np.asarray(count).reshape(-1)[0])} "
                                                               f"frames, the data holds {len(values)}")


# --- flight metadata ------------------------------------------------------------------------

def rebuild_hint(root: Path) -> str:
    """The one flightrl command that writes meta/flightrl.json again, for a dataset lerobot's tools made."""
    return (f"rebuild it with `flightrl metadata rebuild {root} --from SOURCE_DATASET [SOURCE_DATASET ...]` "
            "(the flightrl datasets it was merged, split or cut from)")


def check_metadata(ds: _Dataset, report: ValidationReport) -> None:
    """meta/flightrl.json loads, and its camera, fps and episodes agree with lerobot's files."""
    from flightrl.dataset.metadata import FlightMetadata

    if not (ds.root / schema.METADATA_FILE).is_file():
        report.add("metadata", schema.METADATA_FILE, "missing: lerobot's dataset tools (merge, split, "
                                                     f"delete_episodes) do not copy it; {rebuild_hint(ds.root)}")
        return
    try:
        meta = FlightMetadata.load(ds.root)
    except FlightrlError as err:
        report.add("metadata", schema.METADATA_FILE, err.message)
        return
    ds.metadata = meta
    where = schema.METADATA_FILE
    shape = ds.image_shape()
    records = meta.records()
    for record in records:
        camera, at = record.camera, f"{where}:" + (f" flight {record.flight_id}" if len(records) > 1 else "")
        if shape is not None and (camera.height, camera.width) != shape:
            report.add("metadata", f"{at} camera", f"{camera.width}×{camera.height} but the video "
                                                   f"feature is {shape[1]}×{shape[0]}")
        if ds.fps and abs(record.sync.fps - ds.fps) > 1e-6:
            report.add("metadata", f"{at} sync.fps", f"{record.sync.fps} but {INFO_FILE} says {ds.fps}")
    if ds.episodes is not None and "length" in ds.episodes:
        lengths = ds.episodes["length"].astype(np.int64).tolist()
        ours = [e.frames for e in meta.episodes]
        if len(ours) != len(lengths):
            report.add("metadata", f"{where}: episodes", f"lists {len(ours)} episodes, meta/episodes {len(lengths)}; "
                                                         f"{rebuild_hint(ds.root)}")
        else:
            for i, (a, b) in enumerate(zip(ours, lengths, strict=True)):
                if a != b:
                    report.add("metadata", f"{where}: episodes[{i}]", f"{a} frames, meta/episodes says {b}")
        indices = [e.index for e in meta.episodes]
        if indices != list(range(len(indices))):
            report.add("metadata", f"{where}: episodes", f"episode indices {indices} are not 0..{len(indices) - 1}")
    check_flights(ds, report, meta)


def check_flights(ds: _Dataset, report: ValidationReport, meta) -> None:
    """Each episode's frames carry one flight id, the one meta/flightrl.json gives the episode; every id
    has a record and every record frames, as many as its detection statistics count. A dataset without
    the ``flight_id`` feature (written before it) must hold one flight."""
    where = schema.METADATA_FILE
    records = {r.flight_id: r for r in meta.records()}
    if len(records) != len(meta.records()):
        report.add("flights", where, "two flight records share one flight_id")
    ids = ds.columns.get(schema.FLIGHT_ID)
    if ids is None:
        if schema.FLIGHT_ID not in ds.features and len(records) > 1:
            report.add("flights", where, f"lists {len(records)} flights but the frames carry no {schema.FLIGHT_ID}")
        return
    ids = ids.reshape(-1).astype(np.int64)
    frames_of = dict(zip(*np.unique(ids, return_counts=True), strict=True))
    unknown = sorted(set(frames_of) - set(records))
    if unknown:
        report.add("flights", where, f"frames of flight ids {unknown} have no flight record; {rebuild_hint(ds.root)}")
    for fid, record in records.items():
        count = int(frames_of.get(fid, 0))
        if count == 0:
            report.add("flights", f"{where}: flight {fid}", f"{record.source.path} has no frames in the data; "
                                                            f"{rebuild_hint(ds.root)}")
        elif record.detector.stats.frames not in (0, count):
            report.add("flights", f"{where}: flight {fid}", f"detection statistics count {record.detector.stats.frames} "
                                                            f"frames, the data holds {count} of this flight; "
                                                            f"{rebuild_hint(ds.root)}")
    listed = [e.flight_id for e in meta.episodes]
    for ep, (start, stop) in enumerate(ds.bounds):
        inside = np.unique(ids[start:stop])
        if len(inside) != 1:
            report.add("flights", ds.where(start), f"episode {ep} holds frames of {len(inside)} flights "
                                                   f"({inside.tolist()[:4]}); an episode is one flight's")
        elif ep < len(listed) and listed[ep] is not None and int(inside[0]) != listed[ep]:
            report.add("flights", f"{where}: episodes[{ep}]", f"names flight {listed[ep]}, its frames carry "
                                                              f"{int(inside[0])}; {rebuild_hint(ds.root)}")


# --- videos ---------------------------------------------------------------------------------

def check_videos(ds: _Dataset, report: ValidationReport, *, decode: bool = True) -> None:
    """Every video file exists, decodes, has the feature's size and a frame for every row."""
    eps = ds.episodes
    key = schema.IMAGE
    cols = [f"videos/{key}/{c}" for c in ("chunk_index", "file_index", "from_timestamp", "to_timestamp")]
    if eps is None or ds.fps <= 0 or "video_path" not in ds.info:
        return
    if any(c not in eps for c in cols):
        report.add("episodes", "meta/episodes", f"no video columns for {key}")
        return
    chunk, file, t_from, t_to = (eps[c] for c in cols)
    lengths = eps["length"].astype(np.int64) if "length" in eps else None
    by_file: dict[str, list[int]] = {}
    try:
        for ep in range(len(chunk)):
            rel = ds.info["video_path"].format(video_key=key, chunk_index=int(chunk[ep]), file_index=int(file[ep]))
            by_file.setdefault(rel, []).append(ep)
    except (KeyError, IndexError, ValueError, AttributeError) as err:
        report.add("totals", f"{INFO_FILE}: video_path", f"{ds.info['video_path']!r} is not a lerobot path "
                                                         f"template ({err})")
        return
    shape = ds.image_shape()
    for rel, episodes in by_file.items():
        path = ds.root / rel
        if not path.is_file():
            report.add("video_missing", rel, f"missing: episodes {episodes} have no camera frames")
            continue
        times = _frame_times(path, rel, report, shape, decode=decode)
        report.videos += 1
        if times is None or lengths is None:
            continue
        for ep in episodes:
            n, t0, t1 = int(lengths[ep]), float(t_from[ep]), float(t_to[ep])
            span = f"{t0:.3f}–{t1:.3f} s"
            if abs((t1 - t0) - n / ds.fps) > TIMESTAMP_TOLERANCE_S * 10:
                report.add("video_window", f"{rel}, episode {ep}", f"window {span} does not span its {n} frames "
                                                                   f"at {ds.fps:g} fps")
            # A frame belongs to the episode's window if it falls in [t0, t0 + n/fps) give or take half
            # a period; lerobot then needs it within the tolerance of t0 + frame_index/fps.
            rel_t = times - t0
            idx = np.rint(rel_t * ds.fps).astype(np.int64)
            inside = (idx >= 0) & (idx < n)
            found = np.unique(idx[inside])
            if len(found) < n:
                first_missing = int(np.setdiff1d(np.arange(n), found)[0])
                report.add("video_short", f"{rel}, episode {ep}",
                           f"holds {len(found)} frames in {span}, the episode has {n} "
                           f"(first missing: frame {first_missing})")
                continue
            on_time = inside & (np.abs(rel_t - idx / ds.fps) <= TIMESTAMP_TOLERANCE_S)
            late = n - len(np.unique(idx[on_time]))
            if late:
                report.add("video_timing", f"{rel}, episode {ep}", f"{late} frames are more than "
                                                                   f"{TIMESTAMP_TOLERANCE_S} s off frame_index/fps")


def _frame_times(path: Path, rel: str, report: ValidationReport, shape: tuple[int, int] | None, *,
                 decode: bool) -> np.ndarray | None:
    """Presentation times (s) of the frames in a video: decoded (threads), or its packets if not ``decode``."""
    import av

    from flightrl.dataset.load import DECODE_THREADING

    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, OSError) as err:
        report.add("video_decode", rel, f"cannot be opened: {err}")
        return None
    with container:
        if not container.streams.video:
            report.add("video_decode", rel, "holds no video stream")
            return None
        stream = container.streams.video[0]
        if shape is not None and (stream.height, stream.width) != shape:
            report.add("video_size", rel, f"frames are {stream.width}×{stream.height}, "
                                          f"the feature says {shape[1]}×{shape[0]}")
        stream.thread_type = DECODE_THREADING  # frame threads can deadlock on a damaged file (load.py)
        pts: list[int] = []
        # Decoding proves the frames are readable; an empty packet only flushes the decoder.
        items = container.decode(stream) if decode else (p for p in container.demux(stream) if p.size)
        try:
            for item in items:
                if item.pts is not None:
                    pts.append(item.pts)
        except av.error.FFmpegError as err:
            at = f" after {len(pts)} frames" if pts else ""
            report.add("video_decode", rel, f"does not decode{at}: {err}")
            return None
    return np.asarray(pts, dtype=np.float64) * float(stream.time_base)


# --- lerobot's own reading ------------------------------------------------------------------

@contextlib.contextmanager
def _hub_offline():
    """lerobot fetches what it finds missing from the Hugging Face Hub; a validator must not."""
    import huggingface_hub.constants as hub

    before = hub.HF_HUB_OFFLINE
    hub.HF_HUB_OFFLINE = True
    try:
        yield
    finally:
        hub.HF_HUB_OFFLINE = before


def check_lerobot_load(ds: _Dataset, report: ValidationReport, repo_id: str) -> None:
    """The dataset opens with ``LeRobotDataset`` and yields its first and last frames."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from flightrl.dataset.writer import VIDEO_BACKEND, quiet_lerobot

    quiet_lerobot()
    datasets_log = logging.getLogger("datasets")
    level = datasets_log.level
    datasets_log.setLevel(logging.CRITICAL)  # it logs a failed parquet cast in full; the report says it once
    try:
        with _hub_offline():
            dataset = LeRobotDataset(repo_id, root=ds.root, video_backend=VIDEO_BACKEND)
    except Exception as err:  # noqa: BLE001 - lerobot raises many types; each is a finding
        if "offline" in str(err).lower():  # lerobot's way of saying "files missing": it asked the Hub
            message = "LeRobotDataset cannot open it: files it needs are missing (it tried the Hub for them)"
        else:
            message = f"LeRobotDataset cannot open it: {_describe(err)}"
        report.add("load", str(ds.root), message)
        return
    finally:
        datasets_log.setLevel(level)
    if not report.ok:
        return  # reading frames of a dataset already found broken adds noise, not news
    for i in sorted({0, len(dataset) - 1}):
        try:
            dataset[i]
        except Exception as err:  # noqa: BLE001
            report.add("load", f"{ds.root}, index {i}", f"LeRobotDataset cannot read it: {type(err).__name__}: {err}")
            return


def _describe(err: BaseException) -> str:
    """An exception and its root cause, first lines only: what went wrong, not the traceback."""
    text = f"{type(err).__name__}: {str(err).strip().splitlines()[0] if str(err).strip() else ''}"
    cause = err
    while cause.__cause__ is not None or (cause.__context__ is not None and not cause.__suppress_context__):
        cause = cause.__cause__ or cause.__context__
    if cause is not err:
        lines = str(cause).strip().splitlines()
        reason = f" {lines[-1]}" if lines and lines[-1].startswith("because") else ""
        text += f" (cause: {type(cause).__name__}: {lines[0] if lines else ''}{reason})"
    return text
