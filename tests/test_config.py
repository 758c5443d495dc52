"""Settings live once: the dataclass defaults are what `flightrl train` runs, its flags come from the fields."""

from __future__ import annotations

import dataclasses
import json

import pytest

from flightrl import configs
from flightrl.agents.config import AgentConfig, cleanrl_ddpg
from flightrl.cli import build_parser
from flightrl.cli.options import config_from_args, parse_value
from flightrl.env.config import EnvConfig
from flightrl.errors import ConfigError
from flightrl.train import reproduce as rp
from flightrl.train.config import CONFIG_VERSION, TrainConfig, training_env
from flightrl.train.tuning import TuningConfig


def parsed(*flags: str) -> TrainConfig:
    args = build_parser().parse_args(["train", "--dataset", "DS", "--out", "RUN", *flags])
    return config_from_args(args, TrainConfig())


def test_the_defaults_are_what_flightrl_train_runs_with_no_flags():
    cfg = parsed()
    assert cfg == TrainConfig(dataset="DS", out="RUN")
    assert cfg.agent == AgentConfig()  # the agent's own defaults are the training defaults
    assert cfg.env == training_env() and cfg.tuning == TuningConfig()
    # ... and they are this task's settings (README), not CleanRL's
    assert (cfg.gamma, cfg.n_step, cfg.utd_ratio, cfg.learning_starts) == (0.95, 3, 2, 2_000)
    assert AgentConfig().hidden == (128, 128) and AgentConfig().twin_critics and AgentConfig().bc_weight == 1.0
    assert cleanrl_ddpg() != AgentConfig() and cleanrl_ddpg().hidden == (256, 256)


def test_every_field_is_a_documented_flag(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    sections = ((TrainConfig, ""), (AgentConfig, ""), (EnvConfig, ""), (TuningConfig, "tuning-"))
    for cls, prefix in sections:
        docs = configs.field_docs(cls)
        for f in dataclasses.fields(cls):
            if f.name in ("env", "agent", "tuning", "extra") or (cls is AgentConfig and f.name == "seed"):
                continue
            assert docs.get(f.name), f"{cls.__name__}.{f.name} has no docstring"
            assert f"--{prefix}{f.name.replace('_', '-')}" in help_text, f"no flag for {cls.__name__}.{f.name}"
            assert docs[f.name][:30] in help_text  # the docstring is the flag's help


def test_flags_of_every_kind_reach_the_config():
    cfg = parsed("--steps", "500", "--gamma", "0.9", "--no-obs-delta", "--hidden", "32", "16", "--no-twin-critics",
                 "--wind", "mixed", "--terminate-on-engage", "auto", "--episode-steps", "none",
                 "--pitch-limits-deg", "-100", "30", "--tuning-episodes", "3", "--bc-weight", "0",
                 "--init", "OTHER")
    assert (cfg.steps, cfg.gamma, cfg.obs_delta, cfg.init) == (500, 0.9, False, "OTHER")
    assert cfg.agent.hidden == (32, 16) and not cfg.agent.twin_critics and cfg.agent.bc_weight == 0.0
    assert cfg.env.wind == "mixed" and cfg.env.terminate_on_engage is None and cfg.env.episode_steps is None
    assert cfg.env.pitch_limits_deg == (-100.0, 30.0) and cfg.tuning.episodes == 3
    assert cfg.env.random_speed_max_mps == training_env().random_speed_max_mps  # untouched fields keep defaults
    # the paper's episode rule by its old name, and older spellings by argparse's prefix matching
    assert parsed("--paper-episodes").env.terminate_on_engage is None
    assert parsed("--no-critic-layernorm").agent.critic_layernorm is False
    assert parsed("--critic-layernorm", "true").agent.critic_layernorm is True
    assert parsed().agent.critic_layernorm is None  # auto: the algorithm's (`resolve`)
    old = parsed("--offline-ratio-decay", "100", "--bc-warmstart", "7")
    assert old.offline_ratio_decay_steps == 100 and old.agent.bc_warmstart_steps == 7


def test_a_field_value_in_text_is_read_as_its_flag_reads_it():
    """The bench tools' ``FIELD=VALUE`` (`parse_value`): by the field's type, not its default's (a ``bool | None``
    defaulting to None is still a bool)."""
    agent, env = AgentConfig(), EnvConfig()
    assert parse_value(agent, "critic_layernorm", "false") is False and parse_value(agent, "critic_layernorm",
                                                                                    "auto") is None
    assert parse_value(env, "terminate_on_engage", "true") is True and parse_value(agent, "twin_critics", "False") is False
    assert parse_value(agent, "hidden", "64 32") == (64, 32) and parse_value(env, "episode_steps", "none") is None
    assert parse_value(agent, "td3bc_alpha", "0.05") == 0.05 and parse_value(agent, "noise", "ou") == "ou"
    for name, text in (("twin_critics", "auto"), ("critic_layernorm", "maybe"), ("policy_delay", "2.5")):
        with pytest.raises(ValueError):
            parse_value(agent, name, text)


def test_a_config_round_trips_through_json():
    cfg = parsed("--hidden", "8", "8", "--pitch-limits-deg", "-90", "10")
    data = json.loads(json.dumps(cfg.to_dict()))
    assert data["config_version"] == CONFIG_VERSION
    assert TrainConfig.from_dict(data) == cfg


def test_a_version_1_config_still_loads():
    """Before the split, every DDPG and loop setting sat under "ddpg" (flightrl up to this change)."""
    v1 = TrainConfig().to_dict()
    del v1["config_version"]
    agent = v1.pop("agent")
    v1["ddpg"] = {**agent, "gamma": 0.9, "batch_size": 64, "buffer_size": 1000, "learning_starts": 10, "n_step": 2,
                  "utd_ratio": 3, "offline_ratio": 0.25, "offline_ratio_decay_steps": 7}
    for key in ("gamma", "batch_size", "buffer_size", "learning_starts", "n_step", "utd_ratio", "offline_ratio",
                "offline_ratio_decay_steps"):
        del v1[key]
    cfg = TrainConfig.from_dict(v1)
    assert (cfg.gamma, cfg.batch_size, cfg.n_step, cfg.utd_ratio, cfg.offline_ratio) == (0.9, 64, 2, 3, 0.25)
    assert cfg.agent == AgentConfig()


def test_unknown_and_newer_configs_are_refused_by_name():
    with pytest.raises(ConfigError, match="lerning_rate"):
        TrainConfig.from_dict({"lerning_rate": 1})
    with pytest.raises(ConfigError, match="config version 99 is newer"):
        TrainConfig.from_dict({"config_version": 99})
    with pytest.raises(ConfigError, match="no setting 'agnet'"):
        configs.with_overrides(TrainConfig(), {"agnet.hidden": (1,)})


def test_reproduce_budgets_are_small_overrides_of_the_train_defaults(tmp_path):
    spec = rp.TrialSpec(name="rlc03", controller="ddpg", wind="single", reward_mode="3", rlc=3, steps=120, seed=2)
    cfg = rp.train_config(spec, rp.BUDGETS["smoke"], "DS", tmp_path / "run", None)
    assert (cfg.num_envs, cfg.batch_size, cfg.learning_starts, cfg.eval_episodes) == (2, 32, 40, 1)
    assert cfg.agent.hidden == (16, 16) and cfg.env.episode_steps == 40 and cfg.tuning.random_samples == 3
    assert (cfg.env.wind, cfg.env.reward_mode, cfg.env.path, cfg.seed, cfg.steps) == ("single", "3", "random", 2, 120)
    # everything the budget and the paper's training do not name is flightrl train's default
    untouched = dataclasses.replace(cfg, dataset="", out="", steps=TrainConfig().steps, seed=0, num_envs=4,
                                    batch_size=256, learning_starts=2_000, eval_episodes=8, eval_every=10_000,
                                    checkpoint_every=20_000, torch_threads=1,
                                    agent=dataclasses.replace(cfg.agent, hidden=(128, 128), bc_weight=1.0),
                                    env=training_env(), tuning=TuningConfig())
    assert untouched == TrainConfig()


@pytest.mark.parametrize("flags, named", [(("--gamma", "5"), "--gamma"), (("--offline-ratio", "1.5"), "--offline-ratio"),
                                          (("--num-envs", "0"), "--num-envs"), (("--tau", "0"), "--tau"),
                                          (("--hidden", "64", "0"), "--hidden"), (("--utd-ratio", "-1"), "--utd-ratio"),
                                          (("--actor-lr", "nan"), "--actor-lr")])
def test_nonsense_settings_are_refused_in_one_line_naming_the_flag(flags, named, tmp_path, capsys):
    from flightrl.cli import main

    code = main(["train", "--dataset", str(tmp_path / "ds"), "--out", str(tmp_path / "run"), *flags])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and named in err and "range" not in err.split(named)[0]
    assert not (tmp_path / "run").exists()  # refused before anything is written
