"""flightrl.dataset.load: the pyarrow reader gives exactly the arrays LeRobotDataset gives, and refuses the same folders.

Two real datasets: the embedded sample flight (a short one) ingested as a user would, and a
two-episode dataset from tests.factory (episode bounds, a second episode's video offset).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flightrl.dataset import schema
from flightrl.dataset.load import load_flight
from flightrl.errors import ConfigError, DatasetError
from tests.factory import make_dataset


@pytest.fixture(scope="module")
def sample_dataset(tmp_path_factory) -> Path:
    from flightrl.ingest.pipeline import ingest
    from flightrl.sample_flight import sample_flight_path

    tmp = tmp_path_factory.mktemp("load_sample")
    bag = sample_flight_path(tmp / "cache", seconds=4, fps=10, width=320, height=160)
    ingest(bag, tmp / "dataset", progress=False)
    return tmp / "dataset"


@pytest.fixture(scope="module")
def two_episodes(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("load_two") / "ds", episodes=(30, 24), width=96, height=64, fps=10)


def assert_same_flight(a, b) -> None:
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, f.name
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        else:
            assert x == y, f.name


@pytest.mark.parametrize("name", ["sample_dataset", "two_episodes"])
@pytest.mark.slow
def test_files_and_lerobot_give_identical_arrays(request, name):
    root = request.getfixturevalue(name)
    files, lerobot = load_flight(root), load_flight(root, via="lerobot")
    assert_same_flight(files, lerobot)
    assert files.state.dtype == np.float32 and files.timestamp.dtype == np.float64
    assert files.episode_index.dtype == files.frame_index.dtype == np.int64
    assert files.num_frames == sum(stop - start for start, stop in files.episode_bounds)
    for ep in range(files.num_episodes):
        rows = files.episode(ep)
        assert (files.episode_index[rows] == ep).all()
        np.testing.assert_array_equal(files.frame_index[rows], np.arange(rows.stop - rows.start))


def test_second_episode_frames_decode_from_its_offset(two_episodes):
    flight = load_flight(two_episodes)
    assert flight.num_episodes == 2 and flight.episode_bounds == [(0, 30), (30, 54)]
    path, start_s = flight.video_path(1)
    assert path.is_file() and start_s == pytest.approx(3.0)
    frames = dict(flight.frames(1, indices=[0, 23]))
    assert set(frames) == {0, 23} and frames[0].shape == (64, 96, 3)


def test_unknown_reader_is_a_config_error(two_episodes):
    with pytest.raises(ConfigError, match="dataset reader"):
        load_flight(two_episodes, via="pandas")


# -- refusing what lerobot refuses ---------------------------------------------------------------------


def edit_info(root: Path, change) -> None:
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    change(info)
    path.write_text(json.dumps(info))


INFO_BREAKS = {
    "codebase_version": (lambda info: info.update(codebase_version="v2.1"), "codebase_version v2.1"),
    "missing_feature": (lambda info: info["features"].pop(schema.TARGET), "missing features"),
    "state_shape": (lambda info: info["features"][schema.STATE].update(shape=[3]), "shape"),
    "action_dtype": (lambda info: info["features"][schema.ACTION].update(dtype="float64"), "dtype"),
    "image_not_video": (lambda info: info["features"][schema.IMAGE].update(dtype="image"), "video"),
}


@pytest.mark.parametrize("via", ["files", "lerobot"])
@pytest.mark.parametrize("kind", list(INFO_BREAKS))
def test_both_readers_refuse_other_versions_and_schemas(tmp_path, two_episodes, kind, via):
    root = shutil.copytree(two_episodes, tmp_path / "ds")
    change, words = INFO_BREAKS[kind]
    edit_info(root, change)
    with pytest.raises(DatasetError, match=words):
        load_flight(root, via=via)


def _drop(root: Path, relative: str) -> None:
    target = root / relative
    shutil.rmtree(target) if target.is_dir() else target.unlink()


@pytest.mark.parametrize("relative, words", [
    ("data", "no data parquet files"),
    ("meta/episodes", "no episode parquet files"),
    ("meta/tasks.parquet", "tasks.parquet is missing"),
    (f"videos/{schema.IMAGE}", "video files missing"),
    ("meta/info.json", "no meta/info.json"),
])
def test_files_reader_refuses_missing_files(tmp_path, two_episodes, relative, words):
    """LeRobotDataset would go to the Hub for these (and fail offline); the file reader says what is missing."""
    root = shutil.copytree(two_episodes, tmp_path / "ds")
    _drop(root, relative)
    with pytest.raises(DatasetError, match=words):
        load_flight(root)


def test_files_reader_refuses_data_short_of_an_episode(tmp_path, two_episodes):
    import pyarrow.parquet as pq

    root = shutil.copytree(two_episodes, tmp_path / "ds")
    path = next((root / "data").glob("*/*.parquet"))
    table = pq.read_table(path)
    pq.write_table(table.slice(0, 30), path)  # episode 1's rows gone, meta/episodes still lists it
    with pytest.raises(DatasetError, match="no data rows"):
        load_flight(root)


def test_files_reader_refuses_a_missing_column(tmp_path, two_episodes):
    import pyarrow.parquet as pq

    root = shutil.copytree(two_episodes, tmp_path / "ds")
    path = next((root / "data").glob("*/*.parquet"))
    pq.write_table(pq.read_table(path).drop_columns([schema.ACTION]), path)
    with pytest.raises(DatasetError, match="lacks columns"):
        load_flight(root)


# -- what opening a dataset costs ----------------------------------------------------------------------


def run_python(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


@pytest.mark.slow
def test_files_reader_imports_neither_lerobot_torch_nor_pandas(two_episodes):
    out = run_python(f"""
import sys
from flightrl.dataset.load import load_flight
flight = load_flight({str(two_episodes)!r})
next(flight.frames(0))
print(flight.num_frames, sorted(m for m in ("lerobot", "torch", "pandas", "datasets") if m in sys.modules))
""")
    assert out.split() == ["54", "[]"]


@pytest.mark.slow
def test_import_flightrl_registers_the_env_without_importing_gymnasium(two_episodes):
    out = run_python(f"""
import sys
import flightrl
print("gymnasium" in sys.modules, "numpy" in sys.modules)
import gymnasium
env = gymnasium.make(flightrl.ENV_ID, dataset={str(two_episodes)!r})
print(type(env.unwrapped).__name__, env.observation_space.shape)
""")
    assert out.split("\n")[:2] == ["False False", "GimbalTrackEnv (11,)"]
    assert run_python("import gymnasium, flightrl; print(flightrl.ENV_ID in gymnasium.registry)").strip() == "True"
