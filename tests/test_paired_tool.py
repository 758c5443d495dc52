"""tools/paired.py: paired differences per episode against a baseline of the same eval."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from tests.conftest import REPO

spec = importlib.util.spec_from_file_location("paired", REPO / "tools" / "paired.py")
paired = importlib.util.module_from_spec(spec)
spec.loader.exec_module(paired)


def result(controller, values, path="square"):
    return {"controller": controller, "wind": "continuous", "path": path, "seed": 0,
            "per_episode": {"total_error_m": list(values)}}


def test_the_difference_is_paired_per_episode_not_of_the_means():
    base = np.array([80.0, 90.0, 100.0, 110.0])
    ours = base - np.array([4.0, 5.0, 6.0, 5.0])  # spread by the seeds, but always 4-6 m better
    rows = paired.paired_rows([result("pid-ff", base), result("ddpg:a", ours), result("ddpg:a", ours, "circle")],
                              "pid-ff", "total_error_m")
    assert len(rows) == 1  # no baseline on the circle: nothing to compare there
    row = rows[0]
    assert row["diff"] == pytest.approx(-5.0) and row["ratio"] == pytest.approx(ours.mean() / base.mean())
    unpaired = 1.96 * np.hypot(base.std(ddof=1), ours.std(ddof=1)) / 2
    assert 0 < row["diff_ci95"] < unpaired / 5  # the seeds' spread cancels in the pairs


def test_the_cli_prints_a_row_per_comparison(tmp_path, capsys):
    path = tmp_path / "eval.json"
    path.write_text(json.dumps([result("pid-ff", [10.0, 12.0]), result("res", [7.0, 9.0])]))
    assert paired.main([str(path), "--baseline", "pid-ff", "--markdown"]) == 0
    out = capsys.readouterr().out
    assert "| continuous | square | eval | 8.0 | 11.0 | 0.727 | -3.0 ± 0.0 |" in out
    assert paired.main([str(path), "--baseline", "lqr"]) == 1
