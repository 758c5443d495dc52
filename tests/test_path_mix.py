"""A mix of paths (EnvConfig.path "square,circle,figure8"): each episode flies one of them, drawn uniformly from its
key on a counter of its own, and is then exactly the episode that path alone gives the same key (target, wind,
gusts, detector): training on a mix is training on those paths' episodes, interleaved. The wander path (smooth random
motion for training) moves at the target speed on average, differently in every episode."""

from __future__ import annotations

import numpy as np
import pytest

from flightrl.env.config import make_config
from flightrl.env.gimbal_env import GimbalTrackEnv
from flightrl.env.vector_env import GimbalTrackVectorEnv
from flightrl.errors import ConfigError

MIX = "square,circle,figure8"


def test_each_path_of_the_mix_is_drawn_about_equally_often(env_flight):
    envs = GimbalTrackVectorEnv(3000, env_flight, path=MIX, wind="continuous")
    envs.reset(seed=0)
    counts = np.bincount(envs.privileged().plan.path, minlength=3)
    assert counts.sum() == 3000 and np.all(np.abs(counts - 1000) < 100)


@pytest.mark.parametrize("mix,wind", [(MIX, "mixed"), ("random,circle", "single"), ("wander,square", "mixed")])
def test_a_mixed_episode_is_its_own_paths_episode_draw_for_draw(env_flight, mix, wind):
    """Gusts too: over 120 steps the circle's and figure-eight's four gust moments (15, 45, 75, 105), the square's
    one (a side's middle, 82; over one whole lap the two schedules coincide)."""
    n, steps = 12, 60
    same = dict(wind=wind, terminate_on_engage=False, terminate_on_out_of_frame=False, episode_steps=120)
    mixed = GimbalTrackVectorEnv(n, env_flight, path=mix, **same)
    alone = {name: GimbalTrackVectorEnv(n, env_flight, path=name, **same) for name in mix.split(",")}
    for env in (mixed, *alone.values()):
        env.reset(seed=5)
    which = np.array(mixed.world.paths)[mixed.privileged().plan.path]
    assert len(set(which)) == len(alone)  # every path of the mix is in the comparison
    rng = np.random.default_rng(0)
    for _ in range(steps):
        action = rng.uniform(-0.6, 0.6, (n, 2)).astype(np.float32)
        obs, _, _, _, info = mixed.step(action)
        for name, env in alone.items():
            rows = which == name
            obs_alone, _, _, _, info_alone = env.step(action)
            np.testing.assert_array_equal(obs[rows], obs_alone[rows])
            np.testing.assert_array_equal(info["target_xy"][rows], info_alone["target_xy"][rows])
            np.testing.assert_array_equal(info["wind_force"][rows], info_alone["wind_force"][rows])


def test_wander_moves_at_the_target_speed_around_the_centre_and_differs_by_episode(env_flight):
    from flightrl.env import noise, target

    cfg = make_config(env_flight, path="wander")
    wander = target.FittedPath.wander(cfg.square_side_m, cfg.target_speed_mps)
    t = np.arange(cfg.episode_steps + 1) * cfg.dt
    keys = noise.key_from_rng(np.random.default_rng(3), 200)
    xy = np.stack([np.stack(wander.xy(k, t, center=(1.0, 2.0)), -1) for k in keys])  # (episodes, steps, 2)
    speed = np.linalg.norm(np.diff(xy, axis=1), axis=-1) / cfg.dt
    assert np.sqrt(np.mean(speed ** 2)) == pytest.approx(cfg.target_speed_mps, rel=0.05)
    assert np.allclose(xy.mean((0, 1)), (1.0, 2.0), atol=0.2)
    assert np.abs(xy - (1.0, 2.0)).max() < cfg.square_side_m  # it wanders about the square's region
    assert np.std(xy[:, 100], axis=0).min() > 0.5  # every episode its own track


def test_the_single_env_flies_the_same_mix(env_flight):
    venv = GimbalTrackVectorEnv(6, env_flight, path=MIX, wind="mixed", episode_steps=30)
    singles = [GimbalTrackEnv(env_flight, path=MIX, wind="mixed", episode_steps=30) for _ in range(6)]
    vobs, _ = venv.reset(seed=9)
    sobs = np.stack([env.reset(seed=9 + i)[0] for i, env in enumerate(singles)])
    np.testing.assert_array_equal(vobs, sobs)
    drawn = set()
    for _ in range(100):  # past several episode ends: each new episode draws its path again
        drawn |= set(venv.privileged().plan.path.tolist())
        action = np.full((6, 2), 0.3, np.float32)
        vobs, _, _, _, vinfo = venv.step(action)
        for i, env in enumerate(singles):
            obs, _, term, trunc, info = env.step(action[i])
            np.testing.assert_array_equal(vinfo["target_xy"][i], info["target_xy"])
            if term or trunc:
                obs, _ = env.reset()
            np.testing.assert_array_equal(vobs[i], obs)
    assert drawn == {0, 1, 2}


def test_a_snapshot_restores_each_envs_path(env_flight):
    cfg = make_config(env_flight, path=MIX, wind="continuous", episode_steps=7)
    a, b = GimbalTrackVectorEnv(4, env_flight, config=cfg), GimbalTrackVectorEnv(4, env_flight, config=cfg)
    a.reset(seed=4)
    for _ in range(9):
        a.step(np.full((4, 2), 0.2, np.float32))
    b.load_state_dict(a.state_dict())
    np.testing.assert_array_equal(a.privileged().plan.path, b.privileged().plan.path)
    for _ in range(10):
        action = np.full((4, 2), -0.3, np.float32)
        np.testing.assert_array_equal(a.step(action)[4]["target_xy"], b.step(action)[4]["target_xy"])


def test_a_mix_is_normalised_and_bad_mixes_are_refused_with_the_choices(env_flight):
    assert make_config(env_flight, path=" square , circle").path == "square,circle"
    with pytest.raises(ConfigError, match="recorded brings its own tracks") as err:
        make_config(env_flight, path="square,recorded")
    assert "square, random, circle, figure8" in err.value.fix
    with pytest.raises(ConfigError, match="named twice"):
        make_config(env_flight, path="circle,circle")
    with pytest.raises(ConfigError, match="unknown path 'cirle'"):
        make_config(env_flight, path="square,cirle")


@pytest.mark.slow
def test_a_run_trains_on_the_mix_validates_on_it_and_evaluates_on_any_path(tmp_path, capsys):
    import json

    from flightrl.cli import main
    from tests.factory import make_dataset

    dataset, out = make_dataset(tmp_path / "ds"), tmp_path / "run"
    assert main(["train", "--dataset", str(dataset), "--out", str(out), "--algo", "dagger", "--path", "square, circle",
                 "--policy-history", "4", "--steps", "160", "--num-envs", "2", "--learning-starts", "40",
                 "--episode-steps", "30", "--eval-every", "80", "--eval-episodes", "2", "--hidden", "8", "8",
                 "--batch-size", "16", "--no-progress"]) == 0
    saved = json.loads((out / "config.json").read_text())
    assert saved["env"]["path"] == "square,circle" and saved["policy_history"] == 4
    assert json.loads((out / "best" / "state.json").read_text())["meta"]["validation"]["path"] == "square,circle"
    capsys.readouterr()
    assert main(["eval", "--policy", str(out), "--dataset", str(dataset), "--path", "figure8", "--episodes", "1",
                 "--episode-steps", "20", "--json", str(tmp_path / "eval.json")]) == 0
    rows = json.loads((tmp_path / "eval.json").read_text())
    assert {r["path"] for r in rows} == {"figure8"}
