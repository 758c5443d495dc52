"""flightrl reproduce: the smoke matrix on Ray end to end, a killed worker's trial retried, tables that
come from the runs, reruns that skip finished trials, and the paper's transfer-base rule."""

from __future__ import annotations

import csv
import json
import os
import shutil
from pathlib import Path

import pytest

from flightrl.cli import main
from flightrl.train import paper
from flightrl.train import reproduce as rp
from tests.factory import make_dataset

CRASHED_TRIAL = "rlc03"
CRASH_MARKER = "crashed_once.txt"


def crash_once(spec, out, dataset, budget_name):
    """`run_trial`, except that the first attempt of CRASHED_TRIAL kills its Ray worker mid-training.

    The marker file records the dead worker's pid; the retry (a new worker) finds it and runs the
    trial for real, over the half-written run folder the dead attempt left.
    """
    from flightrl.train.train import train

    marker = Path(out) / CRASH_MARKER
    if spec["name"] == CRASHED_TRIAL and not marker.exists():
        marker.write_text(str(os.getpid()))
        trial_dir = Path(out) / rp.TRIALS_DIR / spec["name"]
        rp.count_attempt(trial_dir)
        cfg = rp.train_config(rp.TrialSpec(**spec), rp.BUDGETS[budget_name], dataset, trial_dir / rp.RUN_DIR, None)

        def die(state):
            if state["vstep"] >= 20:
                os._exit(1)  # the worker process dies: no exception, no clean-up

        train(cfg, progress=False, callback=die)
    return rp.run_trial(spec, out, dataset, budget_name)


def smoke_output(tmp_path_factory) -> Path:
    """The smoke reproduction of this test session (run once, shared with test_notebook.py)."""
    base = tmp_path_factory.getbasetemp()
    out = base / "reproduce_smoke"
    if not (out / "report.md").is_file():
        dataset = make_dataset(base / "reproduce_dataset")
        rp.reproduce(rp.ReproduceConfig(dataset=str(dataset), out=str(out), budget="smoke", num_cpus=2),
                     trial_fn=crash_once, log=lambda line: None)
    return out


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray for this module's reproductions: `reproduce` joins a running Ray and leaves it up."""
    import ray

    rp.start_ray(None, 2)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def smoke(tmp_path_factory, local_ray):
    return smoke_output(tmp_path_factory)


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_every_table_and_plot_is_written(smoke):
    for stem, _, _, numbers in rp.table_specs():
        rows = read_csv(smoke / "tables" / f"{stem}.csv")
        assert [r["controller"] for r in rows] == ["PID", "PID+FF", "Kalman tracker"] + [f"RLc {n}" for n in numbers]
        assert all(float(r["total_error_m"]) > 0 for r in rows)
        for r in rows:  # the table's total is its X plus its Y, as in the paper
            assert float(r["total_error_m"]) == pytest.approx(float(r["x_total_error_m"]) + float(r["y_total_error_m"]))
        md = (smoke / "tables" / f"{stem}.md").read_text()
        assert md.count("\n| PID ") == 1 and md.count("\n| PID+FF ") == 1 and md.count("\n| RLc ") == len(numbers)
        assert md.count("\n| Kalman tracker ") == 1
        png = smoke / "plots" / f"{stem}_response.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for wind in rp.INTERFERENCES:
        assert (smoke / "plots" / f"pid_vs_best_rl_{wind}_response.png").read_bytes()[:4] == b"\x89PNG"
    for wind, path in rp.GENERALISATION:
        rows = read_csv(smoke / "tables" / f"generalisation_{wind}_{path}.csv")
        assert len(rows) == 15 and all(r["paper_total_error"] == "" for r in rows)  # no paper numbers there
    summary = json.loads((smoke / "summary.json").read_text())
    assert summary["failed"] == {} and len(summary["finished"]) == 15
    assert set(summary["outcome"]) == set(rp.INTERFERENCES)
    for o in summary["outcome"].values():  # every RL model is also measured against the strongest classical one
        assert o["best_rl_over_pid_ff"] == pytest.approx(o["best_rl_total_error_m"] / o["pid_ff_total_error_m"])
        assert o["best_rl_over_kalman"] == pytest.approx(o["best_rl_total_error_m"] / o["kalman_total_error_m"])
    assert "PID+FF total (m)" in (smoke / "report.md").read_text()
    assert "Kalman tracker total (m)" in (smoke / "report.md").read_text()
    assert (smoke / rp.TRIALS_DIR / "pid-ff" / rp.RUN_DIR / "pid.json").is_file()


@pytest.mark.slow
def test_paper_numbers_sit_beside_ours_unchanged(smoke):
    rows = {r["controller"]: r for r in read_csv(smoke / "tables" / "table7_base_continuous.csv")}
    assert float(rows["PID"]["paper_total_error"]) == paper.TOTAL_ERROR["continuous"]["pid"][2]
    assert rows["PID+FF"]["paper_total_error"] == ""  # the paper had no feed-forward PID
    assert float(rows["RLc 7"]["paper_x_total_error"]) == paper.TOTAL_ERROR["continuous"]["7"][0]
    mixed = {r["controller"]: r for r in read_csv(smoke / "tables" / "table8_base_mixed.csv")}
    assert mixed["RLc 8"]["paper_total_error"] == ""  # the paper printed no row for it
    assert "their units" in (smoke / "tables" / "tables.md").read_text()


@pytest.mark.parametrize("trial, table, wind", [("rlc02", "table7_base_continuous", "continuous"),
                                                ("rlc11", "table13_transfer_mixed", "mixed"),
                                                ("pid", "table6_base_single", "single"),
                                                ("pid-ff", "table8_base_mixed", "mixed"),
                                                ("kalman", "table7_base_continuous", "continuous")])
@pytest.mark.slow
def test_a_table_row_is_reproduced_by_evaluating_the_saved_controller(smoke, trial, table, wind):
    import torch

    from flightrl.dataset.load import open_flight
    from flightrl.train.controllers import load_run_controller
    from flightrl.train.evaluate import evaluate

    torch.set_num_threads(1)  # as in the trial
    spec = json.loads((smoke / rp.TRIALS_DIR / trial / rp.SPEC_FILE).read_text())
    budget = rp.BUDGETS[spec["budget"]]
    flight = open_flight(spec["dataset"])
    env_config = rp.test_env_config(flight, budget, wind, "square")
    controller = load_run_controller(smoke / rp.TRIALS_DIR / trial / rp.RUN_DIR, budget.test_episodes, env_config)
    (ours,), _ = evaluate(flight, env_config, {"again": controller}, episodes=budget.test_episodes, seed=rp.TEST_SEED)
    label = rp.CLASSICAL.get(trial) or f"RLc {int(trial[3:])}"
    row = next(r for r in read_csv(smoke / "tables" / f"{table}.csv") if r["controller"] == label)
    for key in ("x_total_error_m", "y_total_error_m", "total_error_m", "control_effort"):
        assert float(row[key]) == ours[key], key


@pytest.mark.slow
def test_a_killed_worker_is_retried_and_the_run_completes(smoke):
    dead_pid = int((smoke / CRASH_MARKER).read_text())
    done = json.loads((smoke / rp.TRIALS_DIR / CRASHED_TRIAL / rp.DONE_FILE).read_text())
    assert done["attempts"] == 2 and done["pid"] != dead_pid  # finished by a second worker
    assert done["env_steps"] == rp.BUDGETS["smoke"].train_steps
    others = [json.loads(p.read_text())["attempts"] for p in (smoke / rp.TRIALS_DIR).glob(f"*/{rp.DONE_FILE}")]
    assert sorted(others) == [1] * 14 + [2]
    rows = read_csv(smoke / "tables" / "table8_base_mixed.csv")
    assert "RLc 3" in [r["controller"] for r in rows]


@pytest.mark.slow
def test_transfer_models_start_from_the_bases_the_rule_chose(smoke):
    results = rp.read_results(smoke)
    bases = rp.choose_transfer_bases(rp.rlc_totals(results))
    summary = json.loads((smoke / "summary.json").read_text())
    assert {int(k): v for k, v in summary["bases"].items()} == bases
    for number, base in bases.items():
        config = json.loads((smoke / rp.TRIALS_DIR / rp.rlc_name(number) / rp.RUN_DIR / "config.json").read_text())
        assert Path(config["init"]) == (smoke / rp.TRIALS_DIR / rp.rlc_name(base) / rp.RUN_DIR).resolve()
        assert config["env"]["reward_mode"] == paper.MODELS[number][1]
        assert config["env"]["wind"] == paper.MODELS[number][0]


def test_the_base_rule_picks_the_papers_models_from_the_papers_numbers():
    assert rp.paper_bases() == paper.TRANSFER_FROM


def test_choose_transfer_bases_ranks_by_the_sum_over_interferences():
    totals = {n: {"single": 10.0 * n, "continuous": 5.0, "mixed": 5.0} for n in range(1, 9)}
    totals[3]["mixed"] = -100.0  # best no-wind by its sum, though worse than RLc 1 and 2 under single
    del totals[5]  # a failed model is never chosen
    assert rp.choose_transfer_bases(totals) == {9: 3, 10: 1, 11: 6, 12: 7}


def test_outcome_names_the_winner_per_interference():
    def rows(single, continuous, mixed):
        return [{"wind": w, "path": "square", "total_error_m": v}
                for w, v in zip(rp.INTERFERENCES, (single, continuous, mixed), strict=True)]

    results = {"pid": rows(1.0, 9.0, 9.0), "rlc01": rows(2.0, 3.0, 8.0), "rlc07": rows(5.0, 1.0, 10.0)}
    outcome = rp.compare_outcome(results)
    assert [outcome[w]["winner"] for w in rp.INTERFERENCES] == ["pid", "rl", "rl"]
    assert outcome["continuous"]["best_rl"] == 7 and outcome["mixed"]["best_rl"] == 1
    assert all(outcome[w]["agrees"] for w in rp.INTERFERENCES)
    assert "pid_ff_total_error_m" not in outcome["single"]  # a reproduction from before the PID+FF trial
    outcome = rp.compare_outcome(results | {"pid-ff": rows(0.5, 2.0, 4.0)})
    assert [outcome[w]["winner"] for w in rp.INTERFERENCES] == ["pid", "rl", "rl"]  # the paper's PID-vs-RL question
    assert [outcome[w]["best_rl_over_pid_ff"] for w in rp.INTERFERENCES] == [4.0, 0.5, 2.0]
    assert "kalman_total_error_m" not in outcome["single"]
    outcome = rp.compare_outcome(results | {"kalman": rows(1.0, 0.5, 2.0)})
    assert [outcome[w]["best_rl_over_kalman"] for w in rp.INTERFERENCES] == [2.0, 2.0, 4.0]


@pytest.mark.slow
def test_a_rerun_skips_finished_trials_and_redoes_an_unfinished_one(smoke, capsys):
    redo = smoke / rp.TRIALS_DIR / "rlc12"
    (redo / rp.DONE_FILE).unlink()  # as if its worker died after training, before done.json
    kept = {p: p.stat().st_mtime_ns for p in (smoke / rp.TRIALS_DIR).glob(f"*/{rp.DONE_FILE}")}
    spec = json.loads((redo / rp.SPEC_FILE).read_text())
    rc = main(["reproduce", "--dataset", spec["dataset"], "--out", str(smoke), "--budget", "smoke", "--num-cpus", "2"])
    assert rc == 0
    assert "14 trials already done" in capsys.readouterr().out
    assert all(p.stat().st_mtime_ns == t for p, t in kept.items())  # untouched
    assert json.loads((redo / rp.DONE_FILE).read_text())["attempts"] == 2


def always_fails_rlc05(spec, out, dataset, budget_name):
    if spec["name"] == "rlc05":
        rp.count_attempt(Path(out) / rp.TRIALS_DIR / "rlc05")
        raise RuntimeError("simulated bug in this trial")
    return rp.run_trial(spec, out, dataset, budget_name)


@pytest.mark.slow
def test_a_trial_that_keeps_failing_is_reported_not_dropped(smoke, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(smoke, out)
    for name in (rp.DONE_FILE, rp.ATTEMPTS_FILE):
        (out / rp.TRIALS_DIR / "rlc05" / name).unlink()
    dataset = json.loads((out / rp.TRIALS_DIR / "pid" / rp.SPEC_FILE).read_text())["dataset"]
    result = rp.reproduce(rp.ReproduceConfig(dataset=dataset, out=str(out), budget="smoke", max_retries=1),
                          trial_fn=always_fails_rlc05, log=lambda line: None)
    assert list(result.failed) == ["rlc05"] and "simulated bug in this trial" in result.failed["rlc05"]
    assert "`rlc05`: **FAILED**" in (out / "report.md").read_text()
    assert json.loads((out / "summary.json").read_text())["failed"] == result.failed
    assert int((out / rp.TRIALS_DIR / "rlc05" / rp.ATTEMPTS_FILE).read_text()) == 2  # tried, then retried once
    rows = read_csv(out / "tables" / "table7_base_continuous.csv")
    assert [r["controller"] for r in rows] == ["PID", "PID+FF", "Kalman tracker", "RLc 1", "RLc 2", "RLc 3", "RLc 4",
                                               "RLc 6", "RLc 7", "RLc 8"]


@pytest.mark.slow
def test_a_rerun_with_another_budget_is_refused(smoke, tmp_path, capsys):
    spec = json.loads((smoke / rp.TRIALS_DIR / "pid" / rp.SPEC_FILE).read_text())
    assert main(["reproduce", "--dataset", spec["dataset"], "--out", str(smoke), "--budget", "small"]) == 2
    assert "another reproduction" in capsys.readouterr().err
    (tmp_path / "notes.txt").write_text("someone's files")
    assert main(["reproduce", "--dataset", spec["dataset"], "--out", str(tmp_path)]) == 2
    assert "not a `flightrl reproduce` output" in capsys.readouterr().err


def test_bad_input_exits_2_before_ray_starts(tmp_path, capsys):
    assert main(["reproduce", "--dataset", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert "error:" in capsys.readouterr().err
    assert main(["reproduce", "--dataset", str(tmp_path), "--out", str(tmp_path / "o"), "--address", "auto",
                 "--num-cpus", "2"]) == 2
    assert "--num-cpus" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_trials_train_the_papers_ddpg_without_imitation(tmp_path):
    from flightrl.train.config import TrainConfig

    spec = rp.TrialSpec(name="rlc01", controller="ddpg", reward_mode="1", rlc=1, steps=100)
    cfg = rp.train_config(spec, rp.BUDGETS["small"], "ds", tmp_path / "run", None)
    assert TrainConfig().agent.bc_weight > 0 and cfg.agent.bc_weight == 0.0  # flightrl train imitates; the paper did not
    assert cfg.offline_ratio == TrainConfig().offline_ratio and cfg.env.path == "random"
