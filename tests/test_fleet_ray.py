"""Many flights as Ray tasks (issue 15): `flightrl ingest SRC ... --jobs N [--address RAY]`.

The flights are real bags written by tests/bagfactory.py (as in tests/test_fleet.py). Ray takes seconds to
start on a small machine, so this module starts one local Ray (``ray_up``) that every in-process ingest
joins and leaves up; one test runs `flightrl` as a fresh process, which starts and stops its own.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

from flightrl.dataset.load import load_flight
from flightrl.dataset.metadata import FlightMetadata
from flightrl.dataset.validate import validate_dataset
from flightrl.raytasks import start_ray, task_failure
from tests import bagfactory
from tests.test_fleet import FORMATS, N, cli, ingest
from tests.test_reliability import beside, flightrl_process


@pytest.fixture(scope="module")
def ray_up():
    """One local Ray of 2 CPUs for the module: the ingests join it (and leave it up) instead of starting their own."""
    import ray

    start_ray(None, 2)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """Four flights of mixed formats in one folder, each its own content (its own sha256)."""
    root = tmp_path_factory.mktemp("fleet_ray") / "flights"
    root.mkdir()
    for seed, (fmt, name) in enumerate(FORMATS, start=1):
        bagfactory.WRITERS[fmt](root / name, bagfactory.make_flight(N, seed=seed))
    return root


def dataset_content(out: Path) -> dict:
    """What two ingests of the same flights must agree on: every frame's numbers and flight id, the video
    files' pixels (their bytes), the flights' metadata records and episodes, in order (times left out)."""
    data, meta = load_flight(out), json.loads((out / "meta" / "flightrl.json").read_text())
    for record in meta["flights"]:
        record.get("sync", {}).pop("wall_s", None)
    videos = {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(out.rglob("*.mp4"))}
    return {"state": data.state.tolist(), "target": data.target.tolist(), "action": data.action.tolist(),
            "flight_id": data.flight_id.tolist(), "videos": videos, "flights": meta["flights"],
            "episodes": meta["episodes"]}


@pytest.mark.slow
def test_jobs_2_gives_the_dataset_of_jobs_1(ray_up, recordings, tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    rc, _, err_one = ingest(recordings, "--out", one, "--jobs", "1")
    assert rc == 0, err_one
    rc, _, err_two = ingest(recordings, "--out", two, "--jobs", "2")
    assert rc == 0, err_two
    assert validate_dataset(two).ok
    assert dataset_content(two) == dataset_content(one)
    assert [r.source.path for r in FlightMetadata.load(two).flights] == [str(recordings / n) for _, n in FORMATS]
    lines = [line.split(":")[0] for line in err_two.splitlines() if line.startswith("[")]
    assert lines == [f"[{k}/4] {recordings / n}" for k, (_, n) in enumerate(FORMATS, start=1)]  # in order
    assert beside(two) == []


@pytest.mark.slow
def test_a_corrupt_flight_under_ray_fails_alone_and_is_named(ray_up, recordings, tmp_path):
    data = (recordings / "a.bag").read_bytes()
    bad = tmp_path / "bad.bag"
    bad.write_bytes(data[: len(data) // 3])
    out = tmp_path / "ds"
    rc, stdout, err = cli("ingest", recordings / "a.bag", bad, recordings / "c.mcap", "--out", out, "--jobs", "2")
    assert rc == 1
    summary = err[err.index("failed: 1 of 3 flight(s)"):]
    assert str(bad) in summary and "a.bag" not in summary
    assert "2 flight(s)" in stdout
    assert "ingest:" in err and "flight" in err  # the one bar (progress was not turned off)
    paths = [r.source.path for r in FlightMetadata.load(out).flights]
    assert paths == [str(recordings / "a.bag"), str(recordings / "c.mcap")]
    assert validate_dataset(out, load_with_lerobot=False).ok
    assert beside(out) == []


@pytest.mark.slow
def test_append_under_ray_skips_flights_by_sha256(ray_up, recordings, tmp_path):
    out, a, b, c, d = tmp_path / "ds", *(recordings / n for _, n in FORMATS)
    assert ingest(a, c, "--out", out, "--jobs", "2")[0] == 0
    rc, _, err = ingest(a, b, c, d, "--out", out, "--append", "--jobs", "2")
    assert rc == 0, err
    assert err.count("skipped, already in ds") == 2
    assert [r.source.path for r in FlightMetadata.load(out).flights] == list(map(str, (a, c, b, d)))
    assert validate_dataset(out, load_with_lerobot=False).ok
    before = {str(p): p.stat().st_mtime_ns for p in out.rglob("*")}
    rc, stdout, err = ingest(recordings, "--out", out, "--append", "--jobs", "2")
    assert rc == 0 and "unchanged" in stdout and err.count("skipped, already in ds") == 4
    assert {str(p): p.stat().st_mtime_ns for p in out.rglob("*")} == before
    assert beside(out) == []


@pytest.mark.slow
def test_a_flight_named_twice_lands_once_under_ray(ray_up, recordings, tmp_path):
    twin = tmp_path / "twin.bag"
    twin.write_bytes((recordings / "a.bag").read_bytes())
    out = tmp_path / "ds"
    rc, _, err = ingest(recordings / "a.bag", twin, recordings / "c.mcap", "--out", out, "--jobs", "2")
    assert rc == 0, err
    assert f"{twin}: skipped, already in ds" in err and f"from {recordings / 'a.bag'}" in err
    assert len(FlightMetadata.load(out).flights) == 2
    assert beside(out) == []


@pytest.mark.slow
def test_a_dead_worker_is_one_line_naming_it(ray_up):
    import ray

    @ray.remote(max_retries=0)
    def die():
        os._exit(1)  # the worker process goes, as a segfault or the OOM killer would take it

    with pytest.raises(Exception) as err:
        ray.get(die.remote())
    assert task_failure(err.value) == "its Ray worker died (a crash in native code, or killed from outside)"


def test_a_ray_that_cannot_start_names_jobs_1(recordings, tmp_path, monkeypatch):
    import ray

    def timed_out(**_):
        raise Exception("The current node timed out during startup.\nmore text")  # noqa: TRY002 - as Ray does

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", timed_out)
    rc, _, err = ingest(recordings / "a.bag", recordings / "c.mcap", "--out", tmp_path / "ds", "--jobs", "2")
    assert rc == 2
    line = [x for x in err.splitlines() if "Ray did not start" in x]
    assert len(line) == 1 and "timed out during startup" in line[0] and "--jobs 1" in line[0], err
    assert not (tmp_path / "ds").exists() and beside(tmp_path / "ds") == []


def test_jobs_below_1_is_bad_usage(recordings, tmp_path):
    rc, _, err = ingest(recordings / "a.bag", recordings / "c.mcap", "--out", tmp_path / "ds", "--jobs", "0")
    assert rc == 2 and "--jobs" in err


@pytest.mark.slow
def test_the_whole_process_starts_its_own_quiet_ray(recordings, tmp_path):
    """As a user runs it: a fresh process starts local Ray, says nothing of it, and stops it."""
    out = tmp_path / "ds"
    started = time.monotonic()
    proc = flightrl_process("ingest", str(recordings / "a.bag"), str(recordings / "b"), "--out", str(out),
                            "--jobs", "2", "--no-progress")
    stdout, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 0, stderr
    flightrl_lines = [line for line in stderr.splitlines() if line.startswith(("[", "2 recording(s)"))]
    assert flightrl_lines == stderr.strip().splitlines(), stderr  # nothing from Ray
    assert "2 flight(s)" in stdout and time.monotonic() - started < 240
    assert np.unique(load_flight(out).flight_id).size == 2
