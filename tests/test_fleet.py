"""Many flights in one dataset (issue 15): `flightrl ingest SRC [SRC ...] | DIR`, --append, and lerobot's
own dataset tools (merge, split, delete_episodes) followed by `flightrl metadata rebuild`.

Every recording is a real bag written by tests/bagfactory.py; every dataset is read back with lerobot's
LeRobotDataset (through `flightrl validate`) and flightrl's own reader.
"""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flightrl.cli import main
from flightrl.dataset.load import load_flight
from flightrl.dataset.metadata import FlightMetadata, flight_id_of
from flightrl.dataset.validate import validate_dataset
from flightrl.ingest.fleet import find_recordings
from flightrl.ingest.pipeline import sha256_of
from tests import bagfactory
from tests.test_ingest import expected_angles
from tests.test_reliability import beside, flightrl_process

N = 8  # frames a flight (10 fps)
FORMATS = (("ros1", "a.bag"), ("ros2_sqlite3", "b"), ("mcap", "c.mcap"), ("ros2_mcap", "d"))


def cli(*args) -> tuple[int, str, str]:
    """`flightrl ARGS` in this process: (exit status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([*map(str, args)])
    return rc, out.getvalue(), err.getvalue()


def ingest(*args) -> tuple[int, str, str]:
    return cli("ingest", *args, "--no-progress")


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """Four flights of mixed formats in one folder (each its own content, so its own sha256), plus a
    file that is no recording; and the flights, for the expected values."""
    root = tmp_path_factory.mktemp("fleet") / "flights"
    root.mkdir()
    flights = {}
    for seed, (fmt, name) in enumerate(FORMATS, start=1):
        flights[name] = bagfactory.make_flight(N, seed=seed)
        bagfactory.WRITERS[fmt](root / name, flights[name])
    (root / "notes.txt").write_text("not a recording")
    return root, flights


@pytest.fixture(scope="module")
def fleet(recordings):
    """The folder ingested in one command: (dataset, exit status, stderr)."""
    root, _ = recordings
    out = root.parent / "ds"
    rc, _, err = ingest(root, "--out", out)
    return out, rc, err


@pytest.mark.slow
def test_a_folder_of_mixed_formats_lands_as_one_dataset(recordings, fleet):
    root, flights = recordings
    out, rc, err = fleet
    assert rc == 0, err
    assert "4 recording(s)" in err and "notes.txt" in err and err.count("frames, 1 episode(s)") == 4
    report = validate_dataset(out)
    assert report.ok, report.to_text()
    meta = FlightMetadata.load(out)
    data = load_flight(out)
    assert [r.source.path for r in meta.flights] == [str(root / name) for _, name in FORMATS]
    for ep, ((_, name), record) in enumerate(zip(FORMATS, meta.flights, strict=True)):
        sha = sha256_of(root / name)
        assert record.source.sha256 == sha and record.flight_id == flight_id_of(sha)
        rows = data.episode(ep)
        assert set(data.flight_id[rows].tolist()) == {record.flight_id} == {meta.episodes[ep].flight_id}
        assert meta.episodes[ep].frames == N == record.detector.stats.frames
        np.testing.assert_allclose(data.state[rows], expected_angles(flights[name]), atol=1e-3)
    assert meta.camera.width == 32 and meta.sync.fps == 10
    assert meta.detector.stats.frames == 4 * N  # pooled over the flights: what the env reads


@pytest.mark.slow
def test_one_corrupt_flight_fails_alone_and_is_named(recordings, tmp_path):
    root, _ = recordings
    data = (root / "a.bag").read_bytes()
    bad = tmp_path / "bad.bag"
    bad.write_bytes(data[: len(data) // 3])
    out = tmp_path / "ds"
    rc, stdout, err = ingest(root / "a.bag", bad, root / "c.mcap", "--out", out)
    assert rc == 1
    summary = err[err.index("failed: 1 of 3 flight(s)"):]
    assert str(bad) in summary and "a.bag" not in summary
    assert "2 flight(s)" in stdout
    assert validate_dataset(out, load_with_lerobot=False).ok
    assert [r.source.path for r in FlightMetadata.load(out).flights] == [str(root / "a.bag"), str(root / "c.mcap")]
    assert beside(out) == []


@pytest.mark.slow
def test_append_adds_new_flights_and_skips_those_already_in(recordings, tmp_path):
    root, _ = recordings
    out = tmp_path / "ds"
    assert ingest(root / "a.bag", "--out", out)[0] == 0  # a one-flight dataset, the one-flight path
    rc, _, err = ingest(root / "a.bag", root / "c.mcap", "--out", out, "--append")
    assert rc == 0, err
    assert "skipped, already in ds" in err
    assert [r.source.path for r in FlightMetadata.load(out).flights] == [str(root / "a.bag"), str(root / "c.mcap")]
    assert validate_dataset(out, load_with_lerobot=False).ok
    before = {str(p): p.stat().st_mtime_ns for p in out.rglob("*")}
    rc, stdout, _ = ingest(root / "c.mcap", "--out", out, "--append")
    assert rc == 0 and "unchanged" in stdout
    assert {str(p): p.stat().st_mtime_ns for p in out.rglob("*")} == before
    assert beside(out) == []


@pytest.mark.slow
def test_a_flight_at_another_rate_fails_naming_fps(recordings, tmp_path):
    root, _ = recordings
    slow = bagfactory.write_ros1_bag(tmp_path / "slow.bag", bagfactory.make_flight(N, fps=5.0, seed=9)).path
    rc, _, err = ingest(root / "a.bag", slow, "--out", tmp_path / "ds")
    assert rc == 1
    assert "slow.bag: 5 fps" in err and "--fps 10" in err


def test_bad_usage_is_exit_2(tmp_path):
    (tmp_path / "empty").mkdir()
    rc, _, err = ingest(tmp_path / "empty", "--out", tmp_path / "ds")
    assert rc == 2 and "no recordings found" in err
    rc, _, err = ingest(tmp_path / "empty", "--out", tmp_path / "ds", "--append", "--overwrite")
    assert rc == 2 and "--append" in err
    assert not (tmp_path / "ds").exists()


def test_recordings_are_found_by_type(tmp_path):
    (tmp_path / "day1").mkdir()
    for name in ("day1/x.bag", "day1/y.mcap", "day1/log.ulg", "day1/log.mp4", "day1/lone.tlog", "day1/clip.mp4",
                 "day1/clip.csv", "readme.md"):
        (tmp_path / name).write_bytes(b"")
    (tmp_path / "day1/bag2").mkdir()
    (tmp_path / "day1/bag2/metadata.yaml").write_text("")
    (tmp_path / "day1/bag2/bag2_0.mcap").write_bytes(b"")  # the bag's own storage, not a recording of its own
    (tmp_path / "ds/meta").mkdir(parents=True)  # a dataset: its videos are not recordings
    (tmp_path / "ds/meta/info.json").write_text("{}")
    (tmp_path / "ds/v.mp4").write_bytes(b"")
    (tmp_path / ".hidden").mkdir()
    (tmp_path / ".hidden/z.bag").write_bytes(b"")
    found, notes = find_recordings([tmp_path])
    assert [(r.path.relative_to(tmp_path).as_posix(), r.kind, r.video and r.video.name) for r in found] == [
        ("day1/bag2", "ROS2 bag", None), ("day1/clip.mp4", "video", None), ("day1/log.ulg", "flight log", "log.mp4"),
        ("day1/x.bag", "ROS1 bag", None), ("day1/y.mcap", "MCAP file", None)]
    assert any("lone.tlog" in n and "--video" in n for n in notes) and any("readme.md" in n for n in notes)


@pytest.mark.slow
def test_kill_9_during_an_append_keeps_the_previous_dataset(recordings, tmp_path):
    root, _ = recordings
    out = tmp_path / "ds"
    assert ingest(root / "a.bag", root / "c.mcap", "--out", out)[0] == 0
    before = {str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    # Long enough that the append outlasts the poll: the kill lands while the flight is being written.
    big = bagfactory.WRITERS["ros1"](tmp_path / "big.bag", bagfactory.make_flight(2000, commands=False)).path
    proc = flightrl_process("ingest", str(big), "--out", str(out), "--append", "--no-progress")
    deadline = time.monotonic() + 300
    while not any((tmp_path / n).is_dir() and any((tmp_path / n).iterdir())
                  for n in os.listdir(tmp_path) if n.startswith(".ds.partial-")) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.01)
    assert proc.poll() is None, "the append finished before it could be killed: make the flight bigger"
    proc.kill()
    proc.wait()
    assert {str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert validate_dataset(out, load_with_lerobot=False).ok
    rc, _, err = ingest(big, "--out", out, "--append")  # a rerun completes, clearing what the kill left
    assert rc == 0 and "removed .ds.partial-" in err
    assert len(FlightMetadata.load(out).flights) == 3 and validate_dataset(out, load_with_lerobot=False).ok
    assert beside(out) == []


@pytest.mark.slow
def test_lerobot_merge_split_and_delete_then_rebuild_validate_and_train(fleet, tmp_path):
    from lerobot.datasets.dataset_tools import delete_episodes, split_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = fleet[0]
    source = LeRobotDataset("local/ds", root=out, video_backend="pyav")
    split_dataset(source, {"train": [0, 2, 3], "val": [1]}, output_dir=tmp_path / "split")
    cut = delete_episodes(source, [0, 3], output_dir=tmp_path / "cut", repo_id="local/cut")
    # merge through lerobot's own command, as a user runs it
    roots = [str(tmp_path / "split/val"), str(tmp_path / "split/train")]
    subprocess.run([str(Path(sys.executable).with_name("lerobot-edit-dataset")), "--new_repo_id", "local/merged",
                    "--new_root", str(tmp_path / "merged"), "--operation.type", "merge",
                    "--operation.repo_ids", "['local/val', 'local/train']", "--operation.roots", str(roots)],
                   check=True, capture_output=True, env={**os.environ, "HF_HUB_OFFLINE": "1"}, timeout=300)
    meta = FlightMetadata.load(out)
    for root, flights in ((tmp_path / "split/train", [0, 2, 3]), (cut.root, [1, 2]), (tmp_path / "merged", [1, 0, 2, 3])):
        report = validate_dataset(root, load_with_lerobot=False)
        assert not report.ok and f"flightrl metadata rebuild {root} --from" in report.to_text()
        rc, stdout, err = cli("metadata", "rebuild", root, "--from", out)
        assert rc == 0, err
        report = validate_dataset(root)
        assert report.ok, report.to_text()
        rebuilt = FlightMetadata.load(root)
        assert [e.flight_id for e in rebuilt.episodes] == [meta.flights[i].flight_id for i in flights]
        assert [r.source.sha256 for r in rebuilt.flights] == [meta.flights[i].source.sha256 for i in flights]
        rc, _, err = cli("train", "--dataset", root, "--out", tmp_path / f"run-{root.name}", "--steps", 200)
        assert rc == 0, err


@pytest.mark.slow
def test_append_to_a_dataset_written_before_flight_ids_is_refused(recordings, tmp_path):
    from tests.factory import make_dataset

    out = make_dataset(tmp_path / "ds", episodes=(10,), width=32, height=24)  # no flight_id feature
    rc, _, err = ingest(recordings[0] / "a.bag", "--out", out, "--append")
    assert rc == 2 and "before flights had ids" in err and validate_dataset(out, load_with_lerobot=False).ok


def test_a_sha256_is_computed_again_when_the_file_changes(tmp_path):
    """The fleet asks for a flight's sha256 twice (to skip it, then for its metadata), so the process keeps
    it; a file rewritten in place (same size, new content) must not keep its old one, nor a folder whose file
    changed."""
    import hashlib
    import os

    bag = tmp_path / "a.bag"
    bag.write_bytes(b"first flight")
    first = sha256_of(bag)
    assert first == hashlib.sha256(b"first flight").hexdigest() == sha256_of(bag)
    bag.write_bytes(b"other flight")  # the same size
    os.utime(bag, ns=(bag.stat().st_atime_ns, bag.stat().st_mtime_ns + 1_000_000))  # a later write, however fast
    assert sha256_of(bag) == hashlib.sha256(b"other flight").hexdigest()
    folder = tmp_path / "ros2"
    folder.mkdir()
    (folder / "metadata.yaml").write_text("a")
    before = sha256_of(folder)
    (folder / "data.mcap").write_bytes(b"x")
    assert sha256_of(folder) != before
