"""flightrl train: run folder contents, best/ (the lowest validation error), exact resume of a killed run,
--init, PID runs and bad input."""

from __future__ import annotations

import copy
import csv
import dataclasses
import json
import math

import pytest
import torch

from flightrl.agents.config import AgentConfig
from flightrl.cli import main
from flightrl.env.config import EnvConfig
from flightrl.errors import CheckpointError, DatasetError
from flightrl.train.config import TrainConfig
from flightrl.train.train import train
from tests.factory import make_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("train") / "ds")


def small_config(dataset, out, **changes) -> TrainConfig:
    """A run of a few hundred env steps with tiny networks: seconds, but every part of the loop runs."""
    env = EnvConfig(reward_mode="4", wind="continuous", path="random", episode_steps=40)
    base = TrainConfig(dataset=str(dataset), out=str(out), steps=240, num_envs=2, eval_every=40, eval_episodes=2,
                       checkpoint_every=80, batch_size=32, learning_starts=60, env=env, agent=AgentConfig(hidden=(16, 16)))
    return dataclasses.replace(base, **changes)


def killed_then_resumed(cfg: TrainConfig, counter: str, at: int) -> None:
    """Train ``cfg``, kill it once the callback's ``counter`` ("env_step", or "step": updates offline) reaches
    ``at``, then resume it to the end: what an uninterrupted run of ``cfg`` must equal."""

    class Killed(Exception):
        pass

    def kill(state):
        if state[counter] >= at:
            raise Killed

    with pytest.raises(Killed):
        train(cfg, progress=False, callback=kill)
    train(cfg, resume=True, progress=False)


def read_metrics(run_dir) -> list[dict]:
    with open(run_dir / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def actor_weights(run_dir):
    from flightrl.train.checkpoint import load_checkpoint

    return load_checkpoint(run_dir, restore_torch_rng=False).agent.actor.state_dict()


def best_policy(run_dir):
    from flightrl.train.checkpoint import load_policy

    policy = load_policy(run_dir, "best")
    assert policy.which == "best"
    return policy


def same_weights(a, b) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


class ValidationLog:
    """A train() callback keeping every validation's score and the actor weights it was measured on."""

    def __init__(self):
        self.steps, self.scores, self.actors = [], [], []

    def __call__(self, state):
        if state["evaluated"]:
            self.steps.append(state["env_step"])
            self.scores.append(state["last_eval"]["total_error_m"])
            self.actors.append(copy.deepcopy(state["agent"].actor.state_dict()))


@pytest.fixture(scope="module")
def finished_run(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "full"
    validations = ValidationLog()
    result = train(small_config(dataset, out), progress=False, callback=validations)
    return out, result, validations


@pytest.mark.slow
def test_a_short_run_writes_config_metrics_and_a_checkpoint(finished_run):
    out, result, _ = finished_run
    config = json.loads((out / "config.json").read_text())
    assert config["controller"] == "ddpg" and config["env"]["wind"] == "continuous"
    assert config["env"]["fps"] == 10.0  # resolved against the dataset
    assert TrainConfig.from_dict(config).agent.hidden == (16, 16)
    rows = read_metrics(out)
    assert [int(r["env_step"]) for r in rows] == sorted(int(r["env_step"]) for r in rows)
    assert int(rows[-1]["env_step"]) == 240 and int(rows[-1]["updates"]) == result.updates > 0
    assert rows[-1]["eval_total_error_m"] != ""
    assert (out / "checkpoints" / "latest").read_text().strip() == "step-240"


def test_best_holds_the_policy_of_the_lowest_validation_error(finished_run):
    out, result, validations = finished_run
    assert validations.steps == [40, 80, 120, 160, 200, 240]
    assert len(set(validations.scores)) > 1  # the policy changed between validations
    i = min(range(len(validations.scores)), key=validations.scores.__getitem__)  # the first of equal lows
    best = best_policy(out)
    assert same_weights(best.agent.actor.state_dict(), validations.actors[i])
    assert best.step == best.meta["env_step"] == validations.steps[i]
    assert best.meta["total_error_m"] == validations.scores[i]
    assert best.meta["validation"]["seeds"] == [1_000_000, 1_000_001]  # cfg.eval_seed, eval_episodes = 2
    assert {"mean_pixel_error", "engaged_fraction"} <= set(best.meta)
    assert result.best_eval["env_step"] == validations.steps[i] and result.best_eval["folder"] == str(out / "best")
    # metrics.csv: best_total_error_m is the running minimum of the validations.
    logged = {int(r["env_step"]): r for r in read_metrics(out)}
    for k, step in enumerate(validations.steps):
        assert float(logged[step]["eval_total_error_m"]) == validations.scores[k]
        assert float(logged[step]["best_total_error_m"]) == min(validations.scores[:k + 1])
    assert not any(p.name.endswith((".tmp", ".old")) for p in out.iterdir())  # no leftovers of the swaps


@pytest.mark.slow
def test_every_validation_is_logged_even_between_log_rows(dataset, tmp_path):
    # Rows fall every checkpoint_every (20) env steps here; validations every 24, off that grid.
    validations = ValidationLog()
    out = tmp_path / "offgrid"
    train(small_config(dataset, out, steps=120, eval_every=24, checkpoint_every=20), progress=False,
          callback=validations)
    logged = {int(r["env_step"]): r["eval_total_error_m"] for r in read_metrics(out)}
    assert validations.steps == [24, 48, 72, 96, 120]
    assert [float(logged[step]) for step in validations.steps] == validations.scores
    assert logged[20] == "" and logged[40] == ""  # rows without a validation leave it empty


@pytest.mark.slow
def test_resume_of_a_killed_run_ends_with_the_same_weights(dataset, finished_run, tmp_path):
    full_dir, _, validations = finished_run
    out = tmp_path / "killed"

    class Killed(Exception):
        pass

    def kill_after_200(state):  # between the checkpoints at 160 and 240 env steps
        if state["env_step"] >= 200:
            raise Killed

    with pytest.raises(Killed):
        train(small_config(dataset, out), progress=False, callback=kill_after_200)
    assert (out / "checkpoints" / "latest").read_text().strip() == "step-160"
    assert not same_weights(actor_weights(out), actor_weights(full_dir))
    # The checkpoint remembers the best score so far, so the resumed run compares against it.
    from flightrl.train.checkpoint import load_checkpoint

    counters = load_checkpoint(out, restore_torch_rng=False).counters
    assert counters["best_total_error_m"] == min(validations.scores[:4])  # validations at 40 … 160
    result = train(small_config(dataset, out), resume=True, progress=False)
    assert same_weights(actor_weights(out), actor_weights(full_dir))
    resumed, uninterrupted = best_policy(out), best_policy(full_dir)
    assert same_weights(resumed.agent.actor.state_dict(), uninterrupted.agent.actor.state_dict())
    assert resumed.meta == uninterrupted.meta and result.best_eval["env_step"] == uninterrupted.step
    # The metrics of the steps run twice appear once.
    steps = [int(r["env_step"]) for r in read_metrics(out)]
    assert len(steps) == len(set(steps))


def test_resume_with_another_config_says_what_differs(dataset, finished_run):
    out, _, _ = finished_run
    other = small_config(dataset, out, num_envs=3)
    with pytest.raises(CheckpointError, match="num_envs"):
        train(other, resume=True, progress=False)


@pytest.mark.slow
def test_init_starts_from_another_runs_weights(dataset, finished_run, tmp_path):
    source, _, _ = finished_run
    no_learning = {"agent": AgentConfig(hidden=(16, 16)), "batch_size": 32, "learning_starts": 10_000}
    transferred = tmp_path / "init"
    train(small_config(dataset, transferred, steps=20, **no_learning, init=str(source)), progress=False)
    # The source's best/ policy is what transfers (the paper transfers its best models), not its last step.
    assert same_weights(actor_weights(transferred), best_policy(source).agent.actor.state_dict())
    fresh = tmp_path / "fresh"
    train(small_config(dataset, fresh, steps=20, **no_learning), progress=False)
    assert not same_weights(actor_weights(fresh), actor_weights(source))


def test_init_from_a_run_with_other_network_sizes_is_refused(dataset, finished_run, tmp_path):
    source, _, _ = finished_run
    bigger = {"agent": AgentConfig(hidden=(24, 24)), "learning_starts": 10_000}
    with pytest.raises(CheckpointError, match="hidden"):
        train(small_config(dataset, tmp_path / "x", steps=20, **bigger, init=str(source)), progress=False)


def test_cli_refuses_an_existing_run_folder_without_resume(dataset, finished_run, capsys):
    out, _, _ = finished_run
    code = main(["train", "--dataset", str(dataset), "--out", str(out), "--steps", "10", "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert "exists already" in err and "--resume" in err


def test_cli_resume_of_a_missing_run_folder_is_exit_2(dataset, tmp_path, capsys):
    code = main(["train", "--dataset", str(dataset), "--out", str(tmp_path / "nope"), "--resume", "--no-progress"])
    assert code == 2
    assert "nothing to resume" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_train_says_where_the_best_policy_is(dataset, tmp_path, capsys):
    out = tmp_path / "cli"
    code = main(["train", "--dataset", str(dataset), "--out", str(out), "--steps", "8", "--num-envs", "2",
                 "--eval-episodes", "1", "--no-progress"])
    assert code == 0
    best = best_policy(out)
    printed = capsys.readouterr().out
    assert f"best policy: {out / 'best'} (env step {best.step}, validation total error" in printed
    assert math.isfinite(best.meta["total_error_m"])


@pytest.mark.slow
def test_cli_flags_reach_the_saved_config(dataset, tmp_path):
    out = tmp_path / "flags"
    code = main(["train", "--dataset", str(dataset), "--out", str(out), "--steps", "8", "--num-envs", "2",
                 "--eval-episodes", "1", "--gamma", "0.9", "--utd-ratio", "3", "--offline-ratio", "0.25",
                 "--learning-starts", "500", "--no-progress"])
    assert code == 0
    saved = json.loads((out / "config.json").read_text())
    assert saved["gamma"] == 0.9 and TrainConfig().gamma != 0.9
    assert saved["utd_ratio"] == 3 and saved["offline_ratio"] == 0.25
    assert saved["learning_starts"] == 500 != TrainConfig().learning_starts


def test_a_folder_that_is_not_a_dataset_is_refused(tmp_path):
    (tmp_path / "not_a_dataset").mkdir()
    with pytest.raises(DatasetError, match="not a LeRobot dataset"):
        train(TrainConfig(dataset=str(tmp_path / "not_a_dataset"), out=str(tmp_path / "run")), progress=False)


@pytest.mark.slow
def test_cli_pid_run_writes_gains_that_eval_accepts(dataset, tmp_path, capsys, monkeypatch):
    from flightrl.train.tuning import TuningConfig

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # train shares eval's tuning cache: this test's own
    out = tmp_path / "pid"
    cfg = small_config(dataset, out, controller="pid",
                       tuning=TuningConfig(episodes=2, episode_steps=30, random_samples=3, refine_rounds=1))
    train(cfg, progress=False)
    saved = json.loads((out / "pid.json").read_text())
    assert set(saved["gains"]) >= {"kp", "ki", "kd"} and saved["total_error_m"] <= saved["untuned_error_m"]
    assert json.loads((out / "config.json").read_text())["controller"] == "pid"
    code = main(["eval", "--policy", str(out), "--dataset", str(dataset), "--episodes", "2", "--episode-steps", "20"])
    assert code == 0
    assert "pid:pid" in capsys.readouterr().out


@pytest.mark.slow
def test_recorded_transitions_count_towards_learning_starts(dataset, tmp_path):
    from flightrl.env.transitions import transitions_from_dataset
    from flightrl.train.train import learning_start

    recorded = len(transitions_from_dataset(dataset)["reward"])
    assert recorded > 10  # the 40-frame dataset: the shift below is visible
    assert learning_start(100, recorded) == 100 - recorded
    assert learning_start(10, recorded) == 0  # more recorded data than the warm-up asks for: learn at once

    def first_update_step(offline_ratio: float) -> int:
        steps = []

        def watch(state):
            if state["agent"].counters.updates > 0 and not steps:
                steps.append(state["env_step"])

        train(small_config(dataset, tmp_path / f"r{offline_ratio}", steps=160, learning_starts=100,
                           offline_ratio=offline_ratio), progress=False, callback=watch)
        return steps[0]

    online_only, seeded = first_update_step(0.0), first_update_step(0.5)
    assert online_only >= 100
    assert abs((online_only - seeded) - recorded) <= 2  # 2 envs: a vector step is 2 env steps


def test_env_seed_offset_moves_the_training_episodes_off_the_test_seeds(dataset, tmp_path):
    from flightrl.dataset.load import open_flight
    from flightrl.env.vector_env import GimbalTrackVectorEnv
    from flightrl.train.config import resolve
    from flightrl.train.loop import TrainingRun
    from flightrl.train.train import prepare_run_dir

    flight = open_flight(str(dataset))
    keys = {}
    for offset in (0, 10_000):
        cfg = resolve(small_config(dataset, tmp_path / f"o{offset}", env_seed_offset=offset), flight)
        prepare_run_dir(cfg, resume=False)
        run = TrainingRun(cfg, flight, resume=False, progress=False)
        keys[offset] = run.envs.state_dict()["keys"]
        run.close()
        test_envs = GimbalTrackVectorEnv(cfg.num_envs, flight, config=cfg.env)
        test_envs.reset(seed=offset)  # eval's test seeds 0, 1, ... (and 10000, ... for the offset run)
        assert (test_envs.state_dict()["keys"] == keys[offset]).all()
    assert not (keys[0] == keys[10_000]).any()
