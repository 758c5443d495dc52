"""Issue 17: no crash, no silent loss, no litter, under hostile input and concurrent use.

One test (at least) per item of the issue, each failing before its fix: concurrent writers of one
``--out`` (exactly one wins, with real processes), stale hidden folders of killed ingests, one-line
errors for damaged checkpoints and impossible output paths, values a dataset cannot hold, one-line
library errors, telemetry that does not cover the video, the validator's physical checks, and an
``--out`` inside the recording. The fuzz suite is tests/test_fuzz.py (and tools/fuzz.py).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flightrl.cli import main
from flightrl.dataset.validate import validate_dataset
from flightrl.errors import CheckpointError, FlightrlError, reason
from flightrl.fileio import OutLock, hidden_prefix, partial_path
from tests import bagfactory
from tests.conftest import REPO

PYTHON = sys.executable


def ingest_cli(*args) -> int:
    return main(["ingest", *map(str, args), "--no-progress"])


def error_line(capsys_or_capfd) -> str:
    """The one line a failed command printed on stderr (asserting it is one line)."""
    lines = [line for line in capsys_or_capfd.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1, lines
    assert lines[0].startswith("error: ")
    return lines[0]


def beside(out: Path) -> list[str]:
    """What lies in ``out``'s folder besides ``out`` itself and the inputs a test put there."""
    return sorted(n for n in os.listdir(out.parent) if n.startswith("."))


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """Three different recordings of the same small flight (ROS1, plain MCAP, ROS2 sqlite3)."""
    root = tmp_path_factory.mktemp("bags")
    flight = bagfactory.make_flight(12)
    return {fmt: bagfactory.WRITERS[fmt](root / name, flight).path
            for fmt, name in (("ros1", "a.bag"), ("mcap", "b.mcap"), ("ros2_sqlite3", "c_bag"))}


def flightrl_process(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([PYTHON, "-m", "flightrl", *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


# ---- item 1: one writer per --out ---------------------------------------------------------------------


def test_a_second_lock_holder_is_refused_and_a_killed_holder_blocks_nothing(tmp_path):
    out = tmp_path / "ds"
    with OutLock(out):
        with pytest.raises(FlightrlError) as err:
            OutLock(out).acquire()
        assert f"pid {os.getpid()}" in err.value.message and "--out" in err.value.fix
    assert beside(out) == []  # released: the lock file goes with it
    holder = subprocess.Popen([PYTHON, "-c", "import sys, time; from flightrl.fileio import OutLock; "
                               f"OutLock({str(out)!r}).acquire(); print('held', flush=True); time.sleep(60)"],
                              cwd=REPO, stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    with pytest.raises(FlightrlError):
        OutLock(out).acquire()
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    assert beside(out) == [f"{hidden_prefix(out)}lock"]  # the file stays, the lock does not
    with OutLock(out):  # taken over at once
        pass
    assert beside(out) == []


@pytest.mark.slow
def test_racing_ingests_to_one_out_exactly_one_wins_and_nothing_is_lost(bags, tmp_path):
    for overwrite in ((), ("--overwrite",)):
        out = tmp_path / f"race{len(overwrite)}"
        procs = {fmt: flightrl_process("ingest", str(src), "--out", str(out), "--no-progress", *overwrite)
                 for fmt, src in bags.items()}
        results = {fmt: (p.wait(300), p.stderr.read()) for fmt, p in procs.items()}
        codes = sorted(rc for rc, _ in results.values())
        assert codes == [0, 2, 2], results
        for rc, err in results.values():
            if rc == 2:
                lines = [line for line in err.splitlines() if line.strip()]
                assert len(lines) == 1 and ("is writing it now" in lines[0] or "already exists" in lines[0]), err
        winner = next(fmt for fmt, (rc, _) in results.items() if rc == 0)
        assert validate_dataset(out).ok
        meta = json.loads((out / "meta" / "flightrl.json").read_text())
        assert meta["flights"][0]["source"]["path"] == str(bags[winner])  # the winner's dataset, whole
        assert beside(out) == []


@pytest.mark.slow
def test_racing_trains_to_one_run_folder_exactly_one_wins(tmp_path):
    from tests.factory import make_dataset

    dataset = make_dataset(tmp_path / "ds", episodes=(30,), width=48, height=32, fps=10)
    out = tmp_path / "run"
    flags = ["train", "--dataset", str(dataset), "--out", str(out), "--steps", "40", "--num-envs", "2",
             "--eval-every", "40", "--eval-episodes", "1", "--checkpoint-every", "40", "--batch-size", "8",
             "--learning-starts", "10", "--hidden", "8", "8", "--no-progress"]
    procs = [flightrl_process(*flags) for _ in range(3)]
    results = [(p.wait(600), p.stderr.read()) for p in procs]
    assert sorted(rc for rc, _ in results) == [0, 2, 2], results
    for rc, err in results:
        if rc == 2:
            assert "is writing it now" in err or "exists already" in err, err
    assert (out / "checkpoints" / "latest").is_file() and (out / "config.json").is_file()
    assert beside(out) == []


def test_a_second_train_or_reproduce_of_a_held_folder_fails_at_once(tmp_path):
    from flightrl.train.config import TrainConfig
    from flightrl.train.reproduce import ReproduceConfig, reproduce
    from flightrl.train.train import train

    out = tmp_path / "run"
    with OutLock(out):
        with pytest.raises(FlightrlError, match="is writing it now"):
            train(TrainConfig(dataset=str(tmp_path / "no-dataset"), out=str(out)))
        with pytest.raises(FlightrlError, match="is writing it now"):
            reproduce(ReproduceConfig(dataset=str(tmp_path / "no-dataset"), out=str(out)))
    assert not out.exists()


@pytest.mark.slow
def test_an_empty_folder_at_out_is_not_taken_over_by_a_second_commit(bags, tmp_path, monkeypatch):
    """The commit is a no-replace move: what appeared at --out meanwhile is never silently replaced."""
    from flightrl.dataset import writer as writer_module

    out = tmp_path / "ds"
    real = writer_module.DatasetWriter._check_out
    calls = []

    def appear_after_first_check(self):
        real(self)
        calls.append(1)
        if len(calls) == 2:  # between the commit's own check and its move
            out.mkdir()
            (out / "someone-elses.txt").write_text("keep me")

    monkeypatch.setattr(writer_module.DatasetWriter, "_check_out", appear_after_first_check)
    assert ingest_cli(bags["ros1"], "--out", out) == 2
    assert (out / "someone-elses.txt").read_text() == "keep me"
    assert beside(out) == []


# ---- item 2: what killed ingests left beside --out ------------------------------------------------------


@pytest.mark.slow
def test_stale_partial_folders_are_removed_and_said(bags, tmp_path, capfd):
    out = tmp_path / "ds"
    stale = [out.parent / f".ds.partial-{h}" for h in ("0123abcd", "deadbeef")]
    for folder in stale:
        (folder / "data").mkdir(parents=True)
        (folder / "data" / "x.parquet").write_bytes(b"half")
    other = out.parent / ".ds2.partial-0123abcd"  # another --out's: not ours to remove
    other.mkdir()
    assert ingest_cli(bags["ros1"], "--out", out) == 0
    err = capfd.readouterr().err
    assert "removed .ds.partial-0123abcd" in err and "removed .ds.partial-deadbeef" in err and "killed" in err
    assert beside(out) == [other.name]


@pytest.mark.slow
def test_kill_9_during_an_ingest_leaves_nothing_the_next_one_keeps(tmp_path, capfd):
    # Big enough that the write outlasts the poll on a fast machine: the kill must land while the
    # partial folder is being filled (a 100-frame flight finished within 0.5 s on CI).
    flight = bagfactory.make_flight(400, width=160, height=120, commands=False)
    big = bagfactory.WRITERS["ros1"](tmp_path / "big.bag", flight).path
    out = tmp_path / "ds"
    proc = flightrl_process("ingest", str(big), "--out", str(out), "--no-progress")
    deadline = time.monotonic() + 300
    while not any(n.startswith(".ds.partial-") for n in os.listdir(tmp_path)) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.01)
    assert proc.poll() is None, "the ingest finished before it could be killed: make the flight bigger"
    proc.kill()
    proc.wait()
    left = beside(out)
    assert not out.exists() and any(n.startswith(".ds.partial-") for n in left), left
    assert ingest_cli(big, "--out", out) == 0
    assert "removed .ds.partial-" in capfd.readouterr().err
    assert beside(out) == [] and validate_dataset(out).ok


def test_a_live_ingests_partial_folder_is_left_alone(bags, tmp_path, capfd):
    out = tmp_path / "ds"
    live = partial_path(out)
    with OutLock(out):  # another ingest, alive, writing into its partial folder
        live.mkdir()
        assert ingest_cli(bags["ros1"], "--out", out) == 2
        assert "is writing it now" in error_line(capfd)
        assert live.is_dir()


# ---- item 3: tracebacks that are one-line errors now --------------------------------------------------


def test_a_truncated_replay_buffer_is_a_checkpoint_error(tmp_path):
    from flightrl.agents.buffers import ReplayBuffer

    buf = ReplayBuffer(64, 3, 2, num_envs=2)
    buf.add_batch(np.ones((2, 3)), np.ones((2, 2)), np.ones(2), np.ones((2, 3)), np.zeros(2, bool), np.zeros(2, bool))
    path = buf.save(tmp_path / "buffer-online.npz")
    data = path.read_bytes()
    for damaged in (data[: len(data) // 2], data[:10], b"", data.replace(b"meta", b"mEta")):
        path.write_bytes(damaged)
        with pytest.raises(CheckpointError) as err:
            ReplayBuffer.load(path)
        assert "damaged" in err.value.message and "\n" not in err.value.one_line()


def test_out_under_a_regular_file_is_one_line(bags, tmp_path, capfd):
    afile = tmp_path / "afile"
    afile.write_text("x")
    for out in (afile / "ds", afile / "sub" / "ds"):
        assert ingest_cli(bags["ros1"], "--out", out) == 2
        assert "is a file, not a folder" in error_line(capfd)
    assert afile.read_text() == "x"


@pytest.mark.slow
def test_a_250_character_out_name_ingests_and_a_256_one_is_refused(bags, tmp_path, capfd):
    out = tmp_path / ("n" * 250)
    assert ingest_cli(bags["ros1"], "--out", out) == 0
    assert validate_dataset(out).ok and beside(out) == []
    assert len(hidden_prefix(out)) + len("partial-01234567") <= 255
    assert ingest_cli(bags["ros1"], "--out", tmp_path / ("n" * 256)) == 2
    assert "at most 255" in error_line(capfd)


AS_NOBODY = """
import os, sys
from flightrl.cli import build_parser, main
import flightrl.cli.ingest, flightrl.ingest.detect, flightrl.ingest.pipeline, flightrl.ingest.sources, flightrl.ingest.sync
build_parser()  # everything the command imports before it writes, imported while still root (the interpreter
os.setgid(65534)  # lives under /root, which nobody cannot read)
os.setuid(65534)
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_a_folder_that_cannot_be_written_is_one_line_as_a_non_root_user(bags, tmp_path):
    """Run as ``nobody`` (root bypasses permissions): a parent owned by root, mode 755."""
    if os.geteuid() != 0:
        pytest.skip("needs root, to become the user nobody in a subprocess")
    shared = Path("/tmp") / f"flightrl-perm-{os.getpid()}"  # pytest's own tmp folders are root's, mode 700
    shared.mkdir(mode=0o755, exist_ok=True)
    try:
        source = shared / "a.bag"
        source.write_bytes(bags["ros1"].read_bytes())
        source.chmod(0o644)
        locked = shared / "locked"
        locked.mkdir(mode=0o755)
        for out in (locked / "ds", locked / "new" / "ds"):
            run = subprocess.run([PYTHON, "-c", AS_NOBODY, "ingest", str(source), "--out", str(out), "--no-progress"],
                                 cwd=REPO, capture_output=True, text=True)
            lines = [line for line in run.stderr.splitlines() if line.strip()]
            assert run.returncode == 2 and len(lines) == 1, run.stderr
            assert "Permission denied" in lines[0] and "folder you can write to" in lines[0]
        assert os.listdir(locked) == []
    finally:
        shutil.rmtree(shared, ignore_errors=True)


# ---- item 4: values a dataset cannot hold -----------------------------------------------------------------


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """A 2-second, 10 fps video and the telemetry that covers it."""
    from tests.fuzzing import Bases

    return Bases(tmp_path_factory.mktemp("video")).video()


def test_a_telemetry_value_beyond_float32_is_refused(video, tmp_path, capfd):
    csv = tmp_path / "big.csv"
    csv.write_text("time_s,gimbal_yaw_deg,gimbal_pitch_deg\n0,1e308,-30\n1,1,-30\n2,1,-30\n")
    out = tmp_path / "ds"
    assert ingest_cli(video / "clip.mp4", "--telemetry", csv, "--out", out) == 2
    assert "line 2" in error_line(capfd) and not out.exists()


def test_angles_outside_the_gimbal_limits_are_refused(video, tmp_path, capfd):
    csv = tmp_path / "steep.csv"
    csv.write_text("time_s,gimbal_yaw_deg,gimbal_pitch_deg\n" + "".join(f"{t / 10},0,-170\n" for t in range(21)))
    assert ingest_cli(video / "clip.mp4", "--telemetry", csv, "--out", tmp_path / "ds") == 2
    assert "outside the gimbal's limits" in error_line(capfd)
    jump = tmp_path / "jump.csv"
    jump.write_text("time_s,gimbal_yaw_deg,gimbal_pitch_deg\n"
                    + "".join(f"{t / 10},{90 if t == 10 else 0},-30\n" for t in range(21)))
    assert ingest_cli(video / "clip.mp4", "--telemetry", jump, "--out", tmp_path / "ds") == 2
    assert "faster than" in error_line(capfd) and not (tmp_path / "ds").exists()


def test_an_srt_block_starting_before_the_video_is_refused(video, tmp_path, capfd):
    srt = tmp_path / "neg.srt"
    srt.write_text("1\n-00:00:01,000 --> 00:00:00,000\n[gb_yaw : 10.0 gb_pitch : -30.0]\n\n"
                   + (video / "clip.srt").read_text())
    assert ingest_cli(video / "clip.mp4", "--telemetry", srt, "--out", tmp_path / "ds") == 2
    assert "negative time" in error_line(capfd)


# ---- item 5: errors of one line, saying what was wrong -----------------------------------------------------


def test_a_damaged_message_definition_is_one_line_without_the_definition(tmp_path, capfd):
    path = bagfactory.write_mcap(tmp_path / "f.mcap", bagfactory.make_flight(4)).path
    data = path.read_bytes()
    assert b"float64 y\nfloat64 z" in data
    path.write_bytes(data.replace(b"float64 y\nfloat64 z", b"float64 y\x00float64 z"))
    assert ingest_cli(path, "--out", tmp_path / "ds") == 2
    line = error_line(capfd)
    assert "MSG:" not in line and "cannot be parsed" in line and len(line) < 400


@pytest.mark.slow
def test_libjpeg_complaints_are_not_printed_between_our_lines(tmp_path, capfd):
    path = bagfactory.write_ros1_bag(tmp_path / "f.bag", bagfactory.make_flight(6), image_encoding="jpeg").path
    data = bytearray(path.read_bytes())
    third = [i for i in range(len(data) - 1) if data[i:i + 2] == b"\xff\xd8"][2]
    middle = data.index(b"\xff\xda", third) + 40  # inside its entropy-coded data: an early end-of-image marker
    data[middle:middle + 2] = b"\xff\xd9"
    path.write_bytes(bytes(data))
    assert ingest_cli(path, "--out", tmp_path / "ds") == 0
    lines = [line for line in capfd.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("note: ") and "JPEG frame read(s) were damaged (libjpeg: Corrupt" \
        in lines[0], lines


def test_a_profile_with_a_python_tag_is_one_line(bags, tmp_path, capfd):
    profile = tmp_path / "p.yaml"
    profile.write_text("image: /camera/image_raw\nx: !!python/object/apply:os.system ['true']\n")
    assert ingest_cli(bags["ros1"], "--profile", profile, "--out", tmp_path / "ds") == 2
    line = error_line(capfd)
    assert "line 2" in line and "python/object" in line


def test_an_exception_without_words_says_what_it_was():
    assert reason(IndexError()) == "IndexError (no description)"
    assert reason(AssertionError()) == "a consistency check of the reader failed: AssertionError (no description)"
    assert reason(KeyError("header")) == "KeyError: 'header'"
    assert reason(ValueError("a\nb\nc")) == "ValueError: a"
    assert reason(OSError(2, "No such file or directory")) == "[Errno 2] No such file or directory"
    assert len(reason(ValueError("x" * 1000))) == 160
    assert "\n" not in FlightrlError("two\nlines", where="w", fix="f").one_line()


def test_an_error_without_words_from_rosbags_names_what_failed(bags, tmp_path, capfd, monkeypatch):
    """rosbags asserts on a damaged bag's structure (a byte mutation of a ROS1 bag gives ``AssertionError()``):
    the line said ``cannot read rosbag1 recording:  (...)``; now it says which check failed."""
    from rosbags.highlevel import AnyReader

    def damaged(self):
        raise AssertionError

    monkeypatch.setattr(AnyReader, "open", damaged)
    assert ingest_cli(bags["ros1"], "--out", tmp_path / "ds") == 2
    line = error_line(capfd)
    assert ":  (" not in line and "cannot read rosbag1 recording: a consistency check of the reader failed: " \
        "AssertionError (no description)" in line


# ---- item 6: telemetry that does not cover the video --------------------------------------------------------


def test_telemetry_off_the_video_is_refused_naming_both_time_ranges(video, tmp_path, capfd):
    srt = tmp_path / "late.srt"
    srt.write_text("".join(f"{i + 1}\n00:01:{i:02d},000 --> 00:01:{i + 1:02d},000\n[gb_yaw : 5.0 gb_pitch : -30.0]\n\n"
                           for i in range(5)))
    assert ingest_cli(video / "clip.mp4", "--telemetry", srt, "--out", tmp_path / "ds") == 2
    line = error_line(capfd)
    assert "cover 0% of the camera frames" in line and "60.000–64.000 s" in line and "0.000–1.900 s" in line


def test_a_csv_with_only_a_header_is_refused_not_fixed_angles(video, tmp_path, capfd):
    csv = tmp_path / "hdr.csv"
    csv.write_text("time_s,gimbal_yaw_deg,gimbal_pitch_deg\n")
    assert ingest_cli(video / "clip.mp4", "--telemetry", csv, "--out", tmp_path / "ds") == 2
    assert "no rows" in error_line(capfd) and not (tmp_path / "ds").exists()


# ---- item 7: the validator's physical checks ------------------------------------------------------------


@pytest.fixture(scope="module")
def sound_dataset(tmp_path_factory):
    from tests.factory import make_dataset

    return make_dataset(tmp_path_factory.mktemp("phys") / "ds", episodes=(20, 10), width=32, height=24, fps=10)


@pytest.mark.parametrize(("kind", "check"), [("yaw_jump", "angle_rate"), ("action", "action_range"),
                                              ("yaw_huge", "yaw_range")])
@pytest.mark.slow
def test_the_validator_rejects_impossible_values_with_stats_rewritten(sound_dataset, tmp_path, kind, check):
    import random

    from tests.fuzzing import _rewrite_data

    ds = tmp_path / "ds"
    shutil.copytree(sound_dataset, ds)
    assert validate_dataset(ds).ok
    _rewrite_data(ds, random.Random(0), kind)
    report = validate_dataset(ds)
    assert check in report.checks_failed() and "stats" not in report.checks_failed(), report.to_text()


def test_motion_checks_tolerate_a_gimbal_at_its_maximum_rate():
    from flightrl.dataset.validate import motion_problems

    t = np.arange(100) / 30.0
    state = np.stack([119.0 * t, -30 + 0 * t], 1)  # 119 °/s of a 120 °/s gimbal
    action = np.full((100, 2), 119.0)
    assert motion_problems(state, action, [(0, 50), (50, 100)], 30.0, 120.0) == []
    state[60, 0] += 720.0
    found = {check for check, _, _ in motion_problems(state, action, [(0, 50), (50, 100)], 30.0, 120.0)}
    assert found == {"angle_rate"}


# ---- item 9: --out inside the recording -------------------------------------------------------------------


def test_out_inside_the_ros2_bag_folder_is_refused(bags, capfd):
    bag = bags["ros2_sqlite3"]
    for source in (bag, bag / "metadata.yaml"):
        assert ingest_cli(source, "--out", bag / "ds") == 2
        assert "inside the recording's folder" in error_line(capfd)
    assert sorted(p.name for p in bag.iterdir()) == sorted(["metadata.yaml", *[p.name for p in bag.glob("*.db3")]])


def test_a_resume_killed_while_it_rewrites_metrics_csv_keeps_the_old_history(tmp_path, monkeypatch):
    import csv

    from flightrl.train.loop import MetricsLog

    log = MetricsLog(tmp_path, resume_step=None)
    for step in (1000, 2000, 3000):
        log.write({"env_step": step, "updates": step})
    log.close()
    before = (tmp_path / "metrics.csv").read_text()

    def killed(self, rows):  # the process dies half way through writing the kept rows
        raise KeyboardInterrupt

    monkeypatch.setattr(csv.DictWriter, "writerows", killed)
    with pytest.raises(KeyboardInterrupt):
        MetricsLog(tmp_path, resume_step=2000)
    assert (tmp_path / "metrics.csv").read_text() == before
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # no temporary left
    monkeypatch.undo()
    MetricsLog(tmp_path, resume_step=2000).close()
    rows = list(csv.DictReader((tmp_path / "metrics.csv").read_text().splitlines()))
    assert [int(r["env_step"]) for r in rows] == [1000, 2000]
