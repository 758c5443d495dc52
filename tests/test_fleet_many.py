"""A fleet of 20 rendered flights (flightrl.fleet_flights) in every format, ingested in one command.

The flights are the sample flight's renderer with its variations (altitude, pad size, ground, tracker,
wind), written as ROS1 bags, ROS2 MCAP bags, plain MCAP files and videos with telemetry CSVs; each
flight's ``NAME.flight.json`` says what it should become in the dataset.
"""

from __future__ import annotations

import dataclasses
import hashlib
import shutil
from pathlib import Path

import pytest

from flightrl.dataset.load import load_flight
from flightrl.dataset.metadata import FlightMetadata, flight_id_of
from flightrl.dataset.validate import validate_dataset
from flightrl.fleet_flights import FORMATS, RANGES, draw_variations, load_variations, render_fleet
from flightrl.ingest.pipeline import sha256_of
from tests.test_fleet import ingest
from tests.test_reliability import beside

N, SEED = 20, 7
SHAPE = dict(seconds=2.5, width=160, height=80, fps=10)
FRAMES = round(SHAPE["seconds"] * SHAPE["fps"])
SOURCE_FORMATS = {"ros1": "rosbag1", "ros2_mcap": "rosbag2", "mcap": "mcap", "video_csv": "video"}
"""The format each writer's recording is ingested as (``meta/flightrl.json`` source.format)."""


def digests(folder: Path) -> dict[str, str]:
    """sha256 of every file under ``folder``, by path relative to it."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """The 20 rendered flights, and the dataset one `flightrl ingest DIR` made of them (exit status, stderr)."""
    root = tmp_path_factory.mktemp("many")
    variations = render_fleet(N, root / "flights", SEED, **SHAPE)
    rc, _, err = ingest(root / "flights", "--out", root / "ds")
    return root / "flights", variations, root / "ds", rc, err


@pytest.mark.slow
def test_twenty_flights_of_four_formats_land_as_one_valid_dataset(fleet):
    flights, variations, out, rc, err = fleet
    assert rc == 0, err
    assert {v.format for v in variations} == set(FORMATS)
    assert f"{N} recording(s)" in err and err.count(f"{FRAMES} frames, 1 episode(s)") == N
    report = validate_dataset(out)
    assert report.ok, report.to_text()
    meta, data = FlightMetadata.load(out), load_flight(out)
    expected = load_variations(flights)
    assert [r.source.path for r in meta.flights] == sorted(expected)  # found in name order, all of them
    assert meta.camera.width == SHAPE["width"] and meta.camera.height == SHAPE["height"]
    assert meta.sync.fps == SHAPE["fps"] and len(meta.episodes) == N
    for ep, record in enumerate(meta.flights):
        variation = expected[record.source.path]
        sha = sha256_of(record.source.path)
        assert record.source.sha256 == sha and record.flight_id == flight_id_of(sha)
        assert record.source.format == SOURCE_FORMATS[variation.format]
        assert record.detector.name == ("none" if variation.format == "video_csv" else "log")
        rows = data.episode(ep)
        assert set(data.flight_id[rows].tolist()) == {record.flight_id} == {meta.episodes[ep].flight_id}
        assert meta.episodes[ep].frames == FRAMES == record.detector.stats.frames
    assert data.episode_flights().tolist() == list(range(N))


@pytest.mark.slow
def test_each_flight_keeps_its_own_altitude(fleet):
    flights, _, out, rc, err = fleet
    assert rc == 0, err
    expected = load_variations(flights)
    meta = FlightMetadata.load(out)
    assert [r.altitude_m for r in meta.flights] == pytest.approx(
        [expected[r.source.path].altitude_m for r in meta.flights], abs=1.0)  # the height drifts with the wind (std 0.15 m × wind ≤ 2)


@pytest.mark.slow
def test_one_truncated_bag_among_twenty_fails_alone_and_is_named(fleet, tmp_path):
    flights, variations, _, _, _ = fleet
    copy = tmp_path / "flights"
    shutil.copytree(flights, copy)
    bad = copy / next(v.file_name for v in variations if v.format == "ros1")
    bad.write_bytes(bad.read_bytes()[: bad.stat().st_size // 2])
    out = tmp_path / "ds"
    rc, stdout, err = ingest(copy, "--out", out)
    assert rc == 1
    summary = err[err.index(f"failed: 1 of {N} flight(s)"):]
    assert str(bad) in summary and summary.count(str(copy)) == 1
    assert f"{N - 1} flight(s)" in stdout
    assert validate_dataset(out, load_with_lerobot=False).ok
    landed = [r.source.path for r in FlightMetadata.load(out).flights]
    assert landed == sorted(p for p in load_variations(copy) if p != str(bad))
    assert beside(out) == []


@pytest.mark.slow
def test_the_same_seed_renders_the_same_bytes(fleet, tmp_path):
    flights, variations, _, _, _ = fleet
    first = variations[: len(FORMATS)]  # the first flights of a fleet do not depend on how many follow
    assert render_fleet(len(first), tmp_path / "flights", SEED, **SHAPE) == first
    again = digests(tmp_path / "flights")
    assert again == {name: sha for name, sha in digests(flights).items() if name.startswith(tuple(v.name for v in first))}
    assert len(again) == 10  # .bag, metadata.yaml + .mcap, .mcap, .mp4 + .csv, and four .flight.json
    render_fleet(1, tmp_path / "other", SEED + 1, **SHAPE)
    assert digests(tmp_path / "other")["flight000.bag"] != again["flight000.bag"]


def test_flights_of_one_fleet_share_a_camera_and_vary_the_rest():
    variations = draw_variations(N, SEED, **SHAPE)
    assert draw_variations(N, SEED, **SHAPE) == variations
    shared = {(v.seconds, v.fps, v.width, v.height) for v in variations}
    assert shared == {(SHAPE["seconds"], SHAPE["fps"], SHAPE["width"], SHAPE["height"])}
    for key, (lo, hi) in RANGES.items():
        values = [getattr(v, key) for v in variations]
        assert lo <= min(values) and max(values) <= hi and max(values) - min(values) > (hi - lo) / 2, key
    assert len({v.ground for v in variations}) > 1 and len({v.seed for v in variations}) == N
    others = draw_variations(N, SEED + 1, **SHAPE)
    varied = [f.name for f in dataclasses.fields(variations[0]) if f.name not in ("name", "format", "ground", *SHAPE)]
    assert all(getattr(a, k) != getattr(b, k) for a, b in zip(variations, others, strict=True) for k in varied)
