"""`flightrl demo --quick`: the whole pipeline on a tiny sample flight, with whatever parts exist today."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flightrl.cli import main
from flightrl.cli.demo import MARKER, SUMMARY
from flightrl.dataset import schema
from flightrl.dataset.load import load_flight
from flightrl.dataset.validate import validate_dataset
from flightrl.sample_flight import SampleTruth


@pytest.mark.slow
def test_quick_demo_runs_end_to_end_and_reruns_in_place(tmp_path, capsys):
    out, cache = tmp_path / "demo", tmp_path / "cache"
    argv = ["demo", "--out", str(out), "--quick", "--seconds", "2", "--cache", str(cache), "--no-progress"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    steps = json.loads((out / SUMMARY).read_text())["steps"]
    by_name = {s["name"]: s for s in steps}
    for core in ("sample flight", "ingest", "validate"):
        assert by_name[core]["status"] == "done", by_name[core]
    assert all(s["status"] in ("done", "skipped") for s in steps), steps
    for s in steps:
        assert s["name"] in printed
        if s["status"] == "skipped":
            assert s["detail"], f"{s['name']} skipped without saying why"
        for path in s["outputs"]:
            assert path in printed  # the summary says where everything went

    dataset = out / "dataset"
    assert validate_dataset(dataset).ok
    truth = SampleTruth.load(by_name["sample flight"]["outputs"][0])
    flight = load_flight(dataset)
    assert len(flight.target) == len(truth.stamp_ns)
    # the bag's logged boxes and angles went through: visible exactly where the detector saw the pad
    np.testing.assert_array_equal(flight.target[:, schema.TVIS] > 0, truth.detected)
    np.testing.assert_allclose(flight.state[:, 0], truth.gimbal_yaw_deg, atol=1e-3)
    np.testing.assert_allclose(flight.state[:, 1], truth.gimbal_pitch_deg, atol=1e-3)
    assert flight.metadata.gimbal.action_source == "commanded"

    for s in steps:  # what a step says it wrote is there
        assert all(Path(path).exists() for path in s["outputs"]), s
    if by_name.get("eval", {}).get("status") == "done":  # both controllers on the same seeds, SPEC §9 keys
        rows = json.loads((out / "eval.json").read_text())
        assert len(rows) >= 2 and len({(r["wind"], r["path"], r["seed"], r["steps"]) for r in rows}) == 1
        assert all(r["total_error_m"] >= 0 for r in rows)
        assert any(r["controller"].startswith("ddpg") for r in rows) and any("pid" in r["controller"] for r in rows)
        assert any(r["controller"].startswith("pid-ff") for r in rows)  # the classical baselines beside them
        assert any(r["controller"] == "kalman" for r in rows)
        assert any("dagger" in r["controller"] for r in rows)  # the student taught by the oracle

    # A second run replaces its own results in the same folder; the bag comes from the cache.
    bag = Path(by_name["sample flight"]["outputs"][0])
    bag_mtime = (bag / "metadata.yaml").stat().st_mtime_ns
    assert main([*argv, "--data-only"]) == 0
    assert validate_dataset(dataset).ok
    assert (bag / "metadata.yaml").stat().st_mtime_ns == bag_mtime
    names = [s["name"] for s in json.loads((out / SUMMARY).read_text())["steps"]]
    assert names[:3] == ["sample flight", "ingest", "validate"] and "train DDPG" not in names
    assert not (out / "runs").exists() and not (out / "eval.json").exists()  # nothing stale from the first run


def test_demo_refuses_a_folder_it_did_not_write(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    assert main(["demo", "--out", str(out), "--quick", "--cache", str(tmp_path / "cache")]) == 2
    err = capsys.readouterr().err
    assert "did not write" in err and "--out" in err
    assert [p.name for p in out.iterdir()] == ["notes.txt"] and not (out / MARKER).exists()
    assert not (tmp_path / "cache").exists()  # refused before any work


def test_demo_rejects_a_nonsense_budget(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--seconds", "0"]) == 2
    assert "--seconds" in capsys.readouterr().err
