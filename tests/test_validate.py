"""`flightrl validate`: a fresh dataset is sound; each corruption on disk is named by its check.

One real dataset (2 episodes × 20 frames, 96×64) is written once per module; every test corrupts
its own copy with the real libraries (pyarrow for parquet, PyAV for the video, plain JSON).
"""

from __future__ import annotations

import json
import shutil
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from flightrl.cli import main
from flightrl.dataset import schema
from flightrl.dataset.validate import validate_dataset
from flightrl.errors import DatasetError
from tests.factory import make_dataset

EPISODES = (20, 20)
FPS = 10
DATA = "data/chunk-000/file-000.parquet"
VIDEO = f"videos/{schema.IMAGE}/chunk-000/file-000.mp4"


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("validate") / "flight", episodes=EPISODES, fps=FPS)


@pytest.fixture
def dataset(pristine, tmp_path) -> Path:
    """A fresh copy of the module's dataset, free to corrupt."""
    return Path(shutil.copytree(pristine, tmp_path / "flight"))


# --- corrupting a dataset on disk -----------------------------------------------------------

def set_value(root: Path, column: str, row: int, value: float, position: int | None = None) -> None:
    """Overwrite one value of a data column (one element of it for a fixed-size list column)."""
    path = root / DATA
    table = pq.read_table(path)
    field = table.schema.field(column)
    if pa.types.is_fixed_size_list(field.type):
        width = field.type.list_size
        values = table.column(column).combine_chunks().flatten().to_numpy().reshape(-1, width).copy()
        values[row, position] = value
        array = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1), field.type.value_type), width)
    else:
        values = table.column(column).to_numpy().copy()
        values[row] = value
        array = pa.array(values, field.type)
    pq.write_table(table.set_column(table.schema.get_field_index(column), field, array), path)


def edit_json(path: Path, edit) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def reencode_video(path: Path, *, keep: int | None = None, size: tuple[int, int] | None = None) -> None:
    """Rewrite an mp4 with only its first ``keep`` frames and/or frames resized to ``size`` (w, h)."""
    with av.open(str(path)) as src:
        frames = [f.to_ndarray(format="rgb24") for f in src.decode(video=0)]
    frames = frames[:keep] if keep is not None else frames
    width, height = size or (frames[0].shape[1], frames[0].shape[0])
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=FPS)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        for i, rgb in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(rgb, format="rgb24").reformat(width=width, height=height)
            frame.pts, frame.time_base = i, Fraction(1, FPS)
            out.mux(stream.encode(frame))
        out.mux(stream.encode())


def problems(root: Path, **kwargs) -> list[dict]:
    return validate_dataset(root, **kwargs).to_dict()["problems"]


def find(found: list[dict], check: str) -> list[dict]:
    hits = [p for p in found if p["check"] == check]
    assert hits, f"no {check!r} problem among {found}"
    return hits


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(["validate", *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


# --- a sound dataset --------------------------------------------------------------------------

@pytest.mark.slow
def test_fresh_dataset_is_sound(dataset, capsys):
    report = validate_dataset(dataset)
    assert report.ok, report.to_text()
    assert (report.frames, report.episodes, report.videos) == (sum(EPISODES), len(EPISODES), 1)

    code, out, _ = run_cli(capsys, str(dataset), "--json")
    assert code == 0
    assert json.loads(out) == {"ok": True, "problems": []}

    code, out, _ = run_cli(capsys, str(dataset))
    assert code == 0
    assert f"{sum(EPISODES)} frames, {len(EPISODES)} episodes" in out.strip().splitlines()[-1]


# --- corrupted values -------------------------------------------------------------------------

# (column, row, position, value, check): row 25 is episode 1, frame 5; row 3 is episode 0, frame 3
# (visible in the factory's data); row 6 is a frame the factory marks as a miss.
VALUE_CORRUPTIONS = [
    (schema.STATE, 25, 0, np.nan, "nan"),
    (schema.ACTION, 25, 1, np.inf, "nan"),
    (schema.TARGET, 3, schema.TX, 0.97, "box_range"),  # a 0.12-wide box centred at 0.97 pokes out
    (schema.TARGET, 3, schema.TH, 0.0, "box_range"),
    (schema.TARGET, 6, schema.TX, 0.5, "box_hidden"),  # a miss must carry an all-zero box
    (schema.TARGET, 3, schema.TVIS, 0.5, "visible"),
    (schema.TARGET, 3, schema.TCONF, 1.5, "confidence"),
    (schema.STATE, 3, 1, -150.0, "pitch_range"),  # below the -110° stop
]


@pytest.mark.parametrize(("column", "row", "position", "value", "check"), VALUE_CORRUPTIONS,
                         ids=[f"{c[4]}-{c[0]}" for c in VALUE_CORRUPTIONS])
@pytest.mark.slow
def test_corrupted_value_is_named(dataset, capsys, column, row, position, value, check):
    set_value(dataset, column, row, value, position)
    episode, frame = divmod(row, EPISODES[0])
    hit = find(problems(dataset, load_with_lerobot=False), check)[0]
    assert DATA in hit["where"] and f"episode {episode}, frame {frame}" in hit["where"]

    code, out, _ = run_cli(capsys, str(dataset), "--json")
    assert code == 1
    assert check in {p["check"] for p in json.loads(out)["problems"]}


def test_stats_that_disagree_with_the_data(dataset):
    edit_json(dataset / "meta/stats.json", lambda s: s[schema.STATE]["mean"].__setitem__(1, 12.0))
    hit = find(problems(dataset, load_with_lerobot=False), "stats")
    assert any(schema.STATE in p["where"] and "gimbal_pitch_deg" in p["message"] for p in hit)


def test_lerobots_float32_std_of_a_nearly_constant_angle_is_sound_and_a_wrong_one_is_not(tmp_path):
    """lerobot's running stats take std as sqrt(E[x²] − E[x]²) in float32: a yaw held near 105° with a true
    std of 0.003° comes out of it as ~0.03° (found by the long fuzz tier, csv #295)."""
    from flightrl.dataset.writer import DatasetWriter
    from tests.factory import make_metadata, render_frame, synthetic_arrays

    state, target, action = synthetic_arrays(20, seed=0)
    state[:, 0] = 105.0 + np.arange(20) * 0.0005  # creeping by 0.005°/s at 10 fps
    state[:, 1] = -30.0
    action[:] = 0.0
    action[:, 0] = 0.005
    out = tmp_path / "ds"
    with DatasetWriter(out, fps=10, height=64, width=96, task="track the pad") as writer:
        for i in range(20):
            writer.add_frame(render_frame(96, 64, target[i], i), state[i], target[i], action[i])
        writer.end_episode()
        writer.commit(make_metadata(96, 64, 10, [20], target))
    written = json.loads((out / "meta/stats.json").read_text())[schema.STATE]["std"][0]
    assert written > 5 * np.std(state[:, 0])  # lerobot's figure is float32's rounding, not the data's spread
    assert validate_dataset(out, load_with_lerobot=False).ok
    edit_json(out / "meta/stats.json", lambda s: s[schema.STATE]["std"].__setitem__(0, 0.5))
    hit = find(problems(out, load_with_lerobot=False), "stats")
    assert any("gimbal_yaw_deg" in p["message"] for p in hit)


def test_missing_stats(dataset):
    (dataset / "meta/stats.json").unlink()
    assert find(problems(dataset, load_with_lerobot=False), "stats")[0]["where"] == "meta/stats.json"


# --- rows, episodes, timestamps ---------------------------------------------------------------

def test_shuffled_timestamps(dataset):
    table = pq.read_table(dataset / DATA)
    ts = table.column("timestamp").to_numpy().copy()
    ts[:EPISODES[0]] = np.random.default_rng(0).permutation(ts[:EPISODES[0]])
    column = table.schema.get_field_index("timestamp")
    pq.write_table(table.set_column(column, "timestamp", pa.array(ts, pa.float32())), dataset / DATA)
    hits = find(problems(dataset, load_with_lerobot=False), "timestamps")
    assert all("episode 0," in p["where"] and DATA in p["where"] for p in hits)
    assert any("do not increase" in p["message"] for p in hits)


def test_frame_index_gap(dataset):
    set_value(dataset, "frame_index", 30, 99)
    hit = find(problems(dataset, load_with_lerobot=False), "frame_index")[0]
    assert "episode 1, frame 99" in hit["where"]


@pytest.mark.slow
@pytest.mark.parametrize("key", ["total_frames", "total_episodes", "total_tasks"])
def test_info_total_that_disagrees(dataset, capsys, key):
    edit_json(dataset / "meta/info.json", lambda info: info.__setitem__(key, info[key] + 1))
    hit = find(problems(dataset, load_with_lerobot=False), "totals")[0]
    assert hit["where"] == f"meta/info.json: {key}"
    assert run_cli(capsys, str(dataset))[0] == 1


# --- videos -----------------------------------------------------------------------------------

@pytest.mark.slow
def test_missing_video(dataset, capsys):
    (dataset / VIDEO).unlink()
    found = problems(dataset)
    hit = find(found, "video_missing")[0]
    assert hit["where"] == VIDEO and "[0, 1]" in hit["message"]
    find(found, "load")  # lerobot cannot open it either, and says so without reaching the Hub
    assert run_cli(capsys, str(dataset))[0] == 1


@pytest.mark.parametrize("decode", [True, False], ids=["decode", "packets"])
def test_video_shorter_than_its_episode(dataset, decode):
    reencode_video(dataset / VIDEO, keep=sum(EPISODES) - 8)
    hits = find(problems(dataset, decode_video=decode, load_with_lerobot=False), "video_short")
    assert [p["where"] for p in hits] == [f"{VIDEO}, episode 1"]
    assert f"first missing: frame {EPISODES[1] - 8}" in hits[0]["message"]


def test_truncated_video(dataset):
    video = dataset / VIDEO
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 2])
    hits = [p for p in problems(dataset, load_with_lerobot=False) if p["check"] in ("video_decode", "video_short")]
    assert hits and all(p["where"].startswith(VIDEO) for p in hits)


def test_video_of_another_size(dataset):
    reencode_video(dataset / VIDEO, size=(64, 48))
    found = problems(dataset, load_with_lerobot=False)
    assert find(found, "video_size")[0]["where"] == VIDEO
    assert "video_short" not in {p["check"] for p in found}  # every frame is still there


# --- another schema, not a dataset ----------------------------------------------------------

@pytest.mark.slow
def test_renamed_feature_is_another_schema(dataset, capsys):
    def rename(info):
        info["features"]["observation.box"] = info["features"].pop(schema.TARGET)

    edit_json(dataset / "meta/info.json", rename)
    hits = find(problems(dataset), "features")
    assert any(schema.TARGET in p["where"] and "another schema" in p["message"] for p in hits)
    assert any("observation.box" in p["message"] for p in hits)
    assert run_cli(capsys, str(dataset))[0] == 1


def test_missing_flight_metadata(dataset):
    (dataset / schema.METADATA_FILE).unlink()
    assert find(problems(dataset, load_with_lerobot=False), "metadata")[0]["where"] == schema.METADATA_FILE


def test_flight_metadata_that_disagrees(dataset):
    def edit(meta):
        meta["flights"][0]["camera"]["width"] = 960
        meta["episodes"][1]["frames"] = 19

    edit_json(dataset / schema.METADATA_FILE, edit)
    wheres = {p["where"] for p in find(problems(dataset, load_with_lerobot=False), "metadata")}
    assert wheres == {f"{schema.METADATA_FILE}: camera", f"{schema.METADATA_FILE}: episodes[1]"}


def test_wrong_flight_schema_version(dataset):
    edit_json(dataset / schema.METADATA_FILE, lambda meta: meta.__setitem__("schema_version", "other/9"))
    hit = find(problems(dataset, load_with_lerobot=False), "metadata")[0]
    assert "other/9" in hit["message"]


def test_broken_info_json_is_a_problem_not_a_crash(dataset, capsys):
    (dataset / "meta/info.json").write_text("{not json")
    assert find(problems(dataset), "info")[0]["where"] == "meta/info.json"
    assert run_cli(capsys, str(dataset))[0] == 1


def test_missing_episode_table(dataset):
    shutil.rmtree(dataset / "meta/episodes")
    found = problems(dataset)
    assert find(found, "episodes")[0]["where"] == "meta/episodes"
    assert "unreadable" not in {p["check"] for p in found}  # every check copes with its absence


@pytest.mark.parametrize("make", ["empty", "missing"])
def test_not_a_dataset(tmp_path, capsys, make):
    folder = tmp_path / "nothing"
    if make == "empty":
        folder.mkdir()
    with pytest.raises(DatasetError):
        validate_dataset(folder)
    code, out, err = run_cli(capsys, str(folder))
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and str(folder) in err
    assert folder.exists() == (make == "empty")  # validating never creates the folder


# --- real flight frames -----------------------------------------------------------------------

@pytest.mark.slow
def test_dataset_of_real_flight_frames_is_sound(tmp_path):
    """Real camera frames (GoPro Karma flight), not the factory's drawing, through the real writer."""
    from flightrl.dataset.writer import DatasetWriter
    from tests.conftest import shared_file
    from tests.factory import make_metadata, synthetic_arrays

    width, height, frames = 214, 120, 12
    with av.open(str(shared_file("real/gopro_karma/karma.mp4"))) as video:
        images = [f.to_ndarray(format="rgb24", width=width, height=height)
                  for _, f in zip(range(frames), video.decode(video=0), strict=False)]
    state, target, action = synthetic_arrays(frames)
    out = tmp_path / "karma"
    with DatasetWriter(out, fps=FPS, height=height, width=width, task="track the coast") as writer:
        for i, image in enumerate(images):
            writer.add_frame(image, state[i], target[i], action[i] * FPS)
        writer.commit(make_metadata(width, height, FPS, [frames], target))
    report = validate_dataset(out)
    assert report.ok, report.to_text()
    assert (report.frames, report.episodes) == (frames, 1)


def v1_metadata(root: Path) -> dict:
    """meta/flightrl.json as flightrl wrote it before issue 15 (``flightrl/1``: one flight, the file its record)."""
    from dataclasses import asdict

    from flightrl.dataset.metadata import FlightMetadata

    old = asdict(FlightMetadata.load(root))
    old.pop("flights")
    for episode in old["episodes"]:
        episode.pop("flight_id")
    return {**old, "schema_version": schema.SCHEMA_V1}


def test_a_dataset_written_before_flight_ids_validates_and_loads_as_one_flight(dataset):
    from flightrl.dataset.load import load_flight
    from flightrl.dataset.metadata import FlightMetadata, flight_id_of

    (dataset / schema.METADATA_FILE).write_text(json.dumps(v1_metadata(dataset)))
    assert schema.FLIGHT_ID not in json.loads((dataset / "meta/info.json").read_text())["features"]
    assert validate_dataset(dataset, load_with_lerobot=False).ok
    meta = FlightMetadata.load(dataset)
    assert len(meta.flights) == 1 and meta.flights[0].flight_id == flight_id_of(meta.source.sha256)
    assert {e.flight_id for e in meta.episodes} == {meta.flights[0].flight_id}
    flight = load_flight(dataset)
    assert flight.flight_id is None and flight.metadata.camera.width == 96
    assert FlightMetadata.from_dict(meta.to_dict()).to_dict() == meta.to_dict()  # written back as flightrl/2


def test_episode_flight_ids_are_checked_against_the_records(dataset):
    def edit(meta):
        meta["episodes"][1]["flight_id"] = 7
        meta["flights"].append({**meta["flights"][0], "flight_id": 7})

    edit_json(dataset / schema.METADATA_FILE, edit)
    hits = find(problems(dataset, load_with_lerobot=False), "flights")
    assert hits and "carry no flight_id" in hits[0]["message"]
