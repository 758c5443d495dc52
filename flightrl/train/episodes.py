"""Flying a run's controller for the viewer: what ``flightrl train --rerun FILE.rrd`` and ``flightrl view RUN_DIR``
(of a run without saved episodes) call.

``fly_episodes`` loads the run's controller (``RUN_DIR/config.json``: the DDPG actor of ``best/``,
else of the latest checkpoint, or the tuned PID) and baselines, and flies each once on the same
seed, path and wind with the camera rendered; ``log_policy_episode`` does that, keeps the
episodes in ``RUN_DIR/eval/episodes/`` and writes them as a ``.rrd`` (``flightrl.viz`` draws,
it never flies).
"""

from __future__ import annotations

from pathlib import Path

from flightrl.errors import DatasetError
from flightrl.train.controllers import load_run_controller, make_controller, run_env_config
from flightrl.train.evaluate import eval_env_config
from flightrl.train.run_dir import read_config


def run_dataset(run_dir: str | Path, dataset: str | Path | None = None) -> Path:
    """The dataset to fly a run on: ``dataset``, else the one its config.json names; DatasetError when absent."""
    dataset = dataset or read_config(run_dir).get("dataset")
    if dataset is None or not Path(dataset).is_dir():
        raise DatasetError("the run's dataset is not there to fly an evaluation episode on", where=dataset,
                           fix="pass --dataset DATASET_DIR")
    return Path(dataset)


def fly_episodes(run_dir: str | Path, flight, *, seed: int = 0, path: str = "square", wind: str | None = None,
                 baselines: tuple[str, ...] = ("ibvs",), max_steps: int | None = None):
    """One rendered evaluation episode of the run's controller and of each baseline on ``flight``.

    Returns (controller name → ``flightrl.viz.EvalEpisode``, the env's resolved EnvConfig). The
    baselines are ``flightrl.train.controllers.make_controller`` names (``ibvs`` needs no tuning).
    """
    import gymnasium

    from flightrl import ENV_ID
    from flightrl.viz.record import rollout

    run_config = read_config(run_dir)
    overrides = {"path": path} if wind is None else {"path": path, "wind": wind}
    env_config = eval_env_config(flight, run_env_config(run_config), **overrides)
    controllers = {run_config.get("controller", "policy"): load_run_controller(run_dir, 1, env_config)}
    for name in baselines:
        if name not in controllers:
            controllers[name] = make_controller(name, env_config, 1)
    env = gymnasium.make(ENV_ID, dataset=flight, config=env_config, render_mode="rgb_array")
    episodes = {}
    for name, controller in controllers.items():
        controller.reset()
        episodes[name] = rollout(env, lambda obs, c=controller: c.act(obs[None])[0], seed=seed, render=True,
                                 max_steps=max_steps)
    env.close()
    return episodes, env.unwrapped.config


def log_policy_episode(run_dir: str | Path, dataset, path_rrd: str | Path, *, seed: int = 0, path: str = "square",
                       wind: str | None = None, baselines: tuple[str, ...] = ("ibvs",),
                       max_steps: int | None = None) -> Path:
    """One evaluation episode of a trained run beside baseline controllers, as a ``.rrd``, and kept in the run.

    ``dataset``: a dataset folder or a loaded FlightData. The episodes (``fly_episodes``) go to
    ``path_rrd`` and to ``RUN_DIR/eval/episodes/`` (so ``flightrl view RUN_DIR`` shows them again).
    """
    from flightrl.dataset.load import open_flight
    from flightrl.viz.record import record_eval_episodes, save_eval_episodes

    flight = open_flight(dataset)
    episodes, env_config = fly_episodes(run_dir, flight, seed=seed, path=path, wind=wind, baselines=baselines,
                                        max_steps=max_steps)
    save_eval_episodes(run_dir, episodes, dataset=flight.root, env_config=env_config)
    return record_eval_episodes(path_rrd, episodes, name=Path(run_dir).name)
