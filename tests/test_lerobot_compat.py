"""flightrl's fast path through lerobot's internals, its checks, and lerobot's public path it falls back to.

The fast path (the recording encoder and skipping empty image embedding, flightrl.dataset.lerobot_compat)
and lerobot's own path must write the same dataset: the same files, the same table, the same
numeric statistics and, frame for frame, nearly the same pixels (the two convert RGB to YUV
differently, so not the same bytes).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import av
import numpy as np
import pyarrow.parquet as pq
import pytest

from flightrl.dataset import lerobot_compat, schema
from flightrl.dataset.validate import validate_dataset
from flightrl.dataset.writer import DatasetWriter
from tests.factory import make_metadata, render_frame, synthetic_arrays

EPISODES = (30, 1, 9)  # a one-frame episode too: lerobot's own streaming encoder gives no stats there
WIDTH, HEIGHT, FPS = 96, 64, 10
MEAN_PIXEL_DIFF = 4.0
"""Bound on the mean absolute difference (0-255) between the two paths' decoded frames: measured
1.35 overall on the factory's frames (2.1 and 1.9 from the source frames), h264 crf 23 both ways."""
FRAME_PIXEL_DIFF = 8.0
"""The same bound for any single frame."""


@pytest.fixture(autouse=True)
def fresh_checks():
    lerobot_compat.reset_checks()
    yield
    lerobot_compat.reset_checks()


def force_unknown_lerobot(monkeypatch, version: str = "0.99.0") -> None:
    monkeypatch.setattr(lerobot_compat, "lerobot_version", lambda: version)
    lerobot_compat.reset_checks()


def source_frames() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(images, state, target, action) of the test flight, episode after episode."""
    total = sum(EPISODES)
    state, target, action = synthetic_arrays(total)
    frame_in_episode = np.concatenate([np.arange(n) for n in EPISODES])
    images = np.stack([render_frame(WIDTH, HEIGHT, target[row], i) for row, i in enumerate(frame_in_episode)])
    return images, state, target, action * FPS


def write(out: Path, *, reused_buffer: bool = False, handed_over: bool = False) -> bool:
    """Write the test flight through DatasetWriter; whether it used the recording encoder.

    ``reused_buffer``: every image goes through one array the caller overwrites (a camera driver's
    buffer); else each is an array of its own. ``handed_over``: the writer's ``frames_handed_over``."""
    images, state, target, action = source_frames()
    buffer = np.empty_like(images[0])
    with DatasetWriter(out, fps=FPS, height=HEIGHT, width=WIDTH, task="track the pad",
                       frames_handed_over=handed_over) as writer:
        fast = lerobot_compat.uses_recording_encoder(writer.dataset)
        row = 0
        for n in EPISODES:
            for _ in range(n):
                if reused_buffer:
                    buffer[...] = images[row]
                image = buffer if reused_buffer else images[row].copy()
                writer.add_frame(image, state[row], target[row], action[row])
                row += 1
            writer.end_episode()
        writer.commit(make_metadata(WIDTH, HEIGHT, FPS, list(EPISODES), target))
    return fast


def decoded(root: Path) -> np.ndarray:
    frames = []
    for path in sorted(root.glob("videos/**/*.mp4")):
        with av.open(str(path)) as container:
            frames += [frame.to_ndarray(format="rgb24") for frame in container.decode(video=0)]
    return np.stack(frames)


def table(root: Path, pattern: str):
    import pyarrow as pa

    return pa.concat_tables([pq.read_table(p) for p in sorted(root.glob(pattern))])


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    """(fast dataset, public-path dataset, which encoders they used, embed_images before and after)."""
    from lerobot.datasets import dataset_writer

    root = tmp_path_factory.mktemp("compat")
    before = dataset_writer.embed_images
    lerobot_compat.reset_checks()
    used_fast = write(root / "fast")
    with pytest.MonkeyPatch.context() as monkeypatch:
        force_unknown_lerobot(monkeypatch)
        used_fast_in_fallback = write(root / "public")
    lerobot_compat.reset_checks()
    return root / "fast", root / "public", (used_fast, used_fast_in_fallback), (before, dataset_writer.embed_images)


def test_installed_lerobot_gets_the_fast_path():
    version = lerobot_compat.lerobot_version()
    if ".".join(version.split(".")[:2]) not in lerobot_compat.FAST_PATH_SERIES:
        pytest.skip(f"lerobot {version} is outside the fast path's tested lines {lerobot_compat.FAST_PATH_SERIES}")
    assert lerobot_compat.fast_path() == lerobot_compat.FastPath(None, None)


def test_each_path_is_the_one_selected(both):
    *_, (used_fast, used_fast_in_fallback), _ = both
    fast_expected = lerobot_compat.fast_path().encoder_problem is None
    assert (used_fast, used_fast_in_fallback) == (fast_expected, False)


@pytest.mark.slow
def test_both_paths_write_sound_datasets(both):
    for root in both[:2]:
        report = validate_dataset(root)
        assert report.ok, report.to_text()
        assert (report.frames, report.episodes) == (sum(EPISODES), len(EPISODES))


def test_both_paths_write_the_same_files_and_tables(both):
    fast, public = both[:2]
    files = [sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()) for root in (fast, public)]
    assert files[0] == files[1]
    data = [table(root, "data/**/*.parquet") for root in (fast, public)]
    assert data[0].column_names == data[1].column_names
    assert data[0].equals(data[1])
    _, state, target, action = source_frames()
    for key, expected in ((schema.STATE, state), (schema.TARGET, target), (schema.ACTION, action)):
        np.testing.assert_array_equal(np.stack(data[0].column(key).to_numpy(zero_copy_only=False)), expected)
    episodes = [table(root, "meta/episodes/**/*.parquet") for root in (fast, public)]
    assert episodes[0].column("length").to_pylist() == episodes[1].column("length").to_pylist() == list(EPISODES)
    stats = [json.loads((root / "meta/stats.json").read_text()) for root in (fast, public)]
    for key in schema.NUMERIC_FEATURES:
        assert stats[0][key].keys() == stats[1][key].keys()
        for stat, value in stats[0][key].items():
            np.testing.assert_allclose(value, stats[1][key][stat], err_msg=f"{key} {stat}")


def test_both_paths_write_nearly_the_same_frames(both):
    fast, public = (decoded(root).astype(np.int16) for root in both[:2])
    source = source_frames()[0].astype(np.int16)
    assert fast.shape == public.shape == source.shape
    per_frame = np.abs(fast - public).mean(axis=(1, 2, 3))
    assert per_frame.mean() < MEAN_PIXEL_DIFF and per_frame.max() < FRAME_PIXEL_DIFF, per_frame
    for frames in (fast, public):  # and each is the source, through a lossy codec
        assert np.abs(frames - source).mean() < MEAN_PIXEL_DIFF


def test_a_reused_buffer_is_copied_and_handed_over_frames_are_queued_as_they_are(tmp_path):
    """The recording encoder copies each image (the caller may overwrite it at once), unless the frames are
    handed over (ingest's fresh decodes), which must write the same video bytes without the copies."""
    videos = {}
    for case in ("own", "reused", "handed_over"):
        assert write(tmp_path / case, reused_buffer=case == "reused", handed_over=case == "handed_over")
        videos[case] = [p.read_bytes() for p in sorted((tmp_path / case).glob("videos/**/*.mp4"))]
    assert videos["reused"] == videos["own"] == videos["handed_over"]
    assert len(videos["own"]) == 1 and len(videos["own"][0]) > 1000


def test_writing_leaves_embed_images_as_it_was(both):
    before, after = both[3]
    assert after is before
    assert not getattr(after, "skips_empty", False)


# --- the checks ------------------------------------------------------------------------------------


def test_unknown_lerobot_version_selects_the_public_path_and_warns_once(monkeypatch, caplog, tmp_path):
    force_unknown_lerobot(monkeypatch, "1.99.0")
    with caplog.at_level(logging.WARNING, logger=lerobot_compat.__name__):
        checked = lerobot_compat.fast_path()
        lerobot_compat.fast_path()
        with DatasetWriter(tmp_path / "ds", fps=FPS, height=HEIGHT, width=WIDTH) as writer:
            assert not lerobot_compat.uses_recording_encoder(writer.dataset)
    assert checked.encoder_problem and "1.99.0" in checked.encoder_problem
    assert checked.embedding_problem == checked.encoder_problem
    lines = [r.getMessage() for r in caplog.records if r.name == lerobot_compat.__name__]
    assert len(lines) == 1 and "1.99.0" in lines[0] and "slower" in lines[0] and "\n" not in lines[0]


def test_switch_selects_the_public_path(monkeypatch):
    monkeypatch.setenv(lerobot_compat.SWITCH, "0")
    checked = lerobot_compat.fast_path()
    assert lerobot_compat.SWITCH in checked.encoder_problem and lerobot_compat.SWITCH in checked.embedding_problem


def _thread_with_other_init():
    from lerobot.datasets import video_utils

    class Thread(video_utils._CameraEncoderThread):
        def __init__(self, video_path, fps, encoder, frame_queue, result_queue, stop_event):  # renamed, one fewer
            super().__init__(video_path, fps, encoder, frame_queue, result_queue, stop_event)

    return Thread


@pytest.mark.parametrize(("module", "name", "replacement", "part"), [
    ("video_utils", "_CameraEncoderThread", None, "encoder_problem"),
    ("video_utils", "_CameraEncoderThread", _thread_with_other_init, "encoder_problem"),
    ("video_utils", "StreamingVideoEncoder", None, "encoder_problem"),
    ("compute_stats", "RunningQuantileStats", None, "encoder_problem"),
    ("dataset_writer", "embed_images", None, "embedding_problem"),
    ("dataset_writer", "embed_images", lambda: lambda dataset, extra: dataset, "embedding_problem"),
])
def test_a_changed_private_name_turns_off_its_part_only(monkeypatch, module, name, replacement, part):
    import importlib

    monkeypatch.setattr(lerobot_compat, "lerobot_version", lambda: f"{lerobot_compat.FAST_PATH_SERIES[0]}.0")
    unchanged = lerobot_compat.fast_path()
    lerobot_compat.reset_checks()
    owner = importlib.import_module(f"lerobot.datasets.{module}")
    if replacement is None:
        monkeypatch.delattr(owner, name)
    else:
        monkeypatch.setattr(owner, name, replacement())
    checked = lerobot_compat.fast_path()
    other = "embedding_problem" if part == "encoder_problem" else "encoder_problem"
    assert name in getattr(checked, part)
    assert getattr(checked, other) == getattr(unchanged, other)


def test_a_failed_install_starts_again_on_the_public_path(monkeypatch, caplog, tmp_path):
    from tests.factory import make_dataset

    if lerobot_compat.fast_path().encoder_problem is not None:
        pytest.skip("the installed lerobot takes the public path already")
    monkeypatch.setattr(lerobot_compat, "install_recording_encoder", lambda *a: "the writer changed shape")
    with caplog.at_level(logging.WARNING, logger=lerobot_compat.__name__):
        out = make_dataset(tmp_path / "ds", episodes=(6,))
    assert any("the writer changed shape" in r.getMessage() for r in caplog.records)
    report = validate_dataset(out, load_with_lerobot=False)
    assert report.ok, report.to_text()


# --- skipping empty image embedding ----------------------------------------------------------------


def test_embedding_is_skipped_only_inside_and_only_without_images(monkeypatch):
    import datasets
    from lerobot.datasets import dataset_writer

    if lerobot_compat.fast_path().embedding_problem is not None:
        pytest.skip("the installed lerobot does not get the skip")
    calls = []

    def spy(dataset):
        calls.append(dataset)
        return dataset

    monkeypatch.setattr(dataset_writer, "embed_images", spy)
    numbers = datasets.Dataset.from_dict({"x": [1, 2]})
    pictures = datasets.Dataset.from_dict({"image": [np.zeros((2, 2, 3), np.uint8)]},
                                          features=datasets.Features({"image": datasets.Image()}))
    with lerobot_compat.skipping_empty_image_embedding():
        with lerobot_compat.skipping_empty_image_embedding():  # nested: the outer one restores
            assert dataset_writer.embed_images is not spy
        assert dataset_writer.embed_images is not spy
        assert dataset_writer.embed_images(numbers) is numbers and calls == []
        assert dataset_writer.embed_images(pictures) is pictures and calls == [pictures]
    assert dataset_writer.embed_images is spy


def test_a_replacement_made_meanwhile_is_left_alone(monkeypatch):
    from lerobot.datasets import dataset_writer

    def theirs(dataset):
        return dataset

    monkeypatch.setattr(dataset_writer, "embed_images", dataset_writer.embed_images)
    with lerobot_compat.skipping_empty_image_embedding():
        dataset_writer.embed_images = theirs
    assert dataset_writer.embed_images is theirs
