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


def result(controller, values, path="square", flights=None):
    row = {"controller": controller, "wind": "continuous", "path": path, "seed": 0,
           "per_episode": {"total_error_m": list(values)}}
    return row if flights is None else {**row, "flights": flights}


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
    assert "| continuous | square |  | eval | res | 8.0 | 11.0 | 0.727 | -3.0 ± 0.0 |" in out
    assert paired.main([str(path), "--baseline", "lqr"]) == 1


def test_per_flight_results_are_paired_within_their_own_flights():
    """`flightrl eval --per-flight`: the same wind, path and seeds once over all flights and once per flight;
    each is compared with the baseline on the same flights, never with another flight's."""
    results = [result("pid-ff", [100.0, 110.0], flights="2 held-out flights"), result("ddpg:a", [90.0, 99.0],
                                                                                       flights="2 held-out flights"),
               result("pid-ff", [50.0, 60.0], flights="a.bag"), result("ddpg:a", [45.0, 54.0], flights="a.bag")]
    rows = {r["flights"]: r for r in paired.paired_rows(results, "pid-ff", "total_error_m")}
    assert set(rows) == {"2 held-out flights", "a.bag"}
    assert rows["a.bag"]["diff"] == pytest.approx(-5.5) and rows["a.bag"]["baseline"] == pytest.approx(55.0)
    assert rows["2 held-out flights"]["diff"] == pytest.approx(-10.5)


def test_pooling_pairs_each_episode_on_its_own_flight():
    def one(controller, values, flight):
        return {**result(controller, values, flights=flight), "one_flight": True}

    results = [result("pid-ff", [100.0, 0.0], flights="2 flights"), result("ddpg:a", [0.0, 100.0], flights="2 flights"),
               one("pid-ff", [50.0, 60.0], "a.bag"), one("ddpg:a", [45.0, 54.0], "a.bag"),
               one("pid-ff", [150.0, 160.0], "b.mcap"), one("ddpg:a", [148.0, 157.0], "b.mcap")]
    [row] = paired.pooled_rows(results, "pid-ff", "total_error_m")
    assert row["episodes"] == 4 and row["flights"] == "2 flights pooled"  # the mixed rows are left out
    assert row["diff"] == pytest.approx((-5 - 6 - 2 - 3) / 4) and row["baseline"] == pytest.approx(105.0)
    assert row["diff_ci95"] < 3  # the flights' spread (50 vs 150 m) cancels in the pairs
    assert paired.pooled_rows(results[:2], "pid-ff", "total_error_m") == []
