"""flightrl's learners beside two outside libraries, on the same data, env and budget (issue 16 item 4).

Offline (no env step while learning): flightrl's TD3+BC, IQL and behaviour cloning (`flightrl train --algo
... --offline-only`; Cal-QL with ``--learners ... calql``) and d3rlpy's TD3+BC, IQL and BC (and CalQL), all on the
same transitions (flightrl's offline buffer:
`transitions_from_dataset` with the policy input of `flightrl.env.policy_input`, handed to d3rlpy as an
MDPDataset), the same number of gradient updates, batch size, discount and hidden layers. Online: flightrl's
DDPG (`flightrl train`'s defaults) and Stable-Baselines3's TD3 on the same replay env (the same policy input
through a wrapper), the same env steps, discount and hidden layers. Every policy is the last one trained (no
env-based selection), tested on the same seeds, paths and wind as `flightrl eval` (total error per episode,
metres, mean ± 95% CI), with its wall time and updates per second, in one run on one machine:

    pip install stable-baselines3
    pip install d3rlpy==2.8.1 --no-deps && pip install dataclasses-json structlog colorama h5py gym==0.26.2 scikit-learn
    python tools/bench_peers.py --dataset DS --updates 20000 --seeds 0 1 2           # offline
    python tools/bench_peers.py --dataset DS --online-steps 120000 --seeds 0 --skip-offline   # online
    python tools/bench_peers.py --dataset DS --updates 10000 --learners td3bc --flightrl default critic_layernorm=false

(``--flightrl`` names flightrl's rows: its defaults, and variants of them, each a row of its own.)

(d3rlpy 2.8.1 pins gymnasium 1.0.0; its offline algorithms run with the gymnasium flightrl installs, hence
--no-deps.) What each library keeps its own, and so differs: flightrl's critics have LayerNorm and take
3-step returns (`--n-step`); d3rlpy's and SB3's take 1-step returns; SB3 steps one env with one update per
step where flightrl steps 4 with 2 updates per vector step (the same env steps, half the updates). Every learner
runs on one torch thread, flightrl's default.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flightrl.dataset.load import open_flight  # noqa: E402
from flightrl.env.flights import parse_flight_weights  # noqa: E402
from flightrl.env.observation import OBS_NAMES  # noqa: E402
from flightrl.env.policy_input import policy_input_dim  # noqa: E402
from flightrl.train import evaluate as ev  # noqa: E402
from flightrl.train.config import TrainConfig  # noqa: E402
from flightrl.train.controllers import PolicyController, load_run_controller  # noqa: E402
from tools.bench_sample_efficiency import field_changes  # noqa: E402

OFFLINE = {"bc": ("td3bc", {"td3bc_alpha": 0.0}), "td3bc": ("td3bc", {}), "iql": ("iql", {}), "calql": ("calql", {})}
"""Offline learner → (flightrl --algo, AgentConfig changes)."""


class Predictor:
    """An outside library's deterministic policy as the ``act`` a `PolicyController` calls."""

    def __init__(self, predict):
        self.predict = predict

    def act(self, x: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(self.predict(np.asarray(x, np.float32)), np.float64), -1.0, 1.0)


def test_scores(flight, env_config, controllers: dict, args) -> dict[str, dict[str, str]]:
    """name → path → "mean ± ci" on the test seeds (``flightrl eval``'s: from 0)."""
    scores: dict[str, dict[str, str]] = {name: {} for name in controllers}
    for path in args.paths:
        config = ev.eval_env_config(flight, env_config, path=path, wind=args.wind)
        rows, _ = ev.evaluate(flight, config, controllers, episodes=args.episodes, seed=0)
        for row in rows:
            scores[row["controller"]][path] = f"{row['total_error_m']:.1f} ± {row['total_error_m_ci95']:.1f}"
    return scores


def flightrl_run(args, work: Path, seed: int, algo: str, agent_changes: dict, **loop) -> tuple[Path, float]:
    """One `flightrl train` run in-process; (run folder, wall seconds)."""
    from flightrl.train.train import train

    tag = "-".join(map(str, [*agent_changes.values(), *loop.values()]))
    cfg = TrainConfig(dataset=str(args.dataset), out=str(work / f"{algo}-{tag}-s{seed}"), seed=seed, algo=algo,
                      env_seed_offset=100_000, policy_memory=args.policy_memory, **loop)
    cfg = dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, **agent_changes),
                              env=dataclasses.replace(cfg.env, **args.env_set))
    start = time.perf_counter()
    train(cfg, progress=False)
    return Path(cfg.out), time.perf_counter() - start


def offline_dataset(flight, cfg: TrainConfig):
    """flightrl's offline buffer (policy inputs, 1-step) as a d3rlpy MDPDataset with the same transitions."""
    from flightrl.train.loop import offline_buffer

    return mdp_dataset(offline_buffer(flight, dataclasses.replace(cfg, n_step=1),
                                      policy_input_dim(len(OBS_NAMES), True, cfg.policy_memory)))


def mdp_dataset(buffer):
    """A one-stream flightrl ReplayBuffer as a d3rlpy MDPDataset with the same transitions.

    d3rlpy takes a transition's next observation from the following row: an episode cut short (a timeout)
    gets its last next-observation as a closing row marked ``timeouts`` (no transition starts there); an
    episode that ended (``terminated``) has its last row marked ``terminals`` (no next observation needed)."""
    from d3rlpy.dataset import MDPDataset

    n = len(buffer)  # one stream: rows × 1
    obs, act, rew, nxt, terminated = (a[:n, 0] for a in (buffer.obs, buffer.action, buffer.reward, buffer.next_obs,
                                                         buffer.terminated))
    done = terminated | buffer.truncated[:n, 0]
    rows = {"observations": [], "actions": [], "rewards": [], "terminals": [], "timeouts": []}
    start = 0
    for end in np.flatnonzero(done):
        k, ended = end + 1 - start, bool(terminated[end])
        closing = 0 if ended else 1
        rows["observations"] += [obs[start:end + 1], nxt[end:end + closing]]
        rows["actions"] += [act[start:end + 1], np.zeros((closing, act.shape[1]), act.dtype)]
        rows["rewards"] += [rew[start:end + 1], np.zeros(closing, rew.dtype)]
        rows["terminals"] += [np.arange(k) == k - 1 if ended else np.zeros(k + 1, bool)]
        rows["timeouts"] += [np.zeros(k, bool) if ended else np.arange(k + 1) == k]
        start = end + 1
    cat = {key: np.concatenate(parts) for key, parts in rows.items()}
    return MDPDataset(cat["observations"].astype(np.float32), cat["actions"].astype(np.float32),
                      cat["rewards"].astype(np.float32), cat["terminals"], timeouts=cat["timeouts"])


def d3rlpy_algo(name: str, cfg: TrainConfig, seed: int):
    """d3rlpy's counterpart of flightrl's ``name``, with flightrl's batch, discount, hidden layers and rates."""
    import d3rlpy
    from d3rlpy.algos import BCConfig, CalQLConfig, IQLConfig, TD3PlusBCConfig
    from d3rlpy.models.encoders import VectorEncoderFactory

    d3rlpy.seed(seed)
    enc = VectorEncoderFactory(hidden_units=list(cfg.agent.hidden))
    a = cfg.agent
    if name == "bc":
        return BCConfig(batch_size=cfg.batch_size, learning_rate=a.actor_lr, encoder_factory=enc).create(device="cpu:0")
    common = dict(batch_size=cfg.batch_size, gamma=cfg.gamma, actor_learning_rate=a.actor_lr,
                  critic_learning_rate=a.critic_lr, actor_encoder_factory=enc, critic_encoder_factory=enc, tau=a.tau)
    if name == "calql":  # d3rlpy's actor is SAC's (a tanh-Gaussian), flightrl's deterministic (flightrl.agents.calql)
        return CalQLConfig(**common, conservative_weight=a.cql_alpha, n_action_samples=a.cql_samples
                           ).create(device="cpu:0")
    if name == "td3bc":
        return TD3PlusBCConfig(**common, alpha=a.td3bc_alpha, target_smoothing_sigma=a.policy_noise,
                               target_smoothing_clip=a.noise_clip, update_actor_interval=a.policy_delay
                               ).create(device="cpu:0")
    return IQLConfig(**common, expectile=a.iql_expectile, weight_temp=a.iql_beta, max_weight=a.iql_max_weight,
                     value_encoder_factory=enc).create(device="cpu:0")


def offline_learners(args) -> dict[str, tuple[str, dict]]:
    """`OFFLINE`, only ``--learners``, with TD3+BC's α from ``--td3bc-alpha``."""
    alpha = {"td3bc": {"td3bc_alpha": args.td3bc_alpha}}
    return {name: (algo, changes | alpha.get(name, {})) for name, (algo, changes) in OFFLINE.items()
            if name in args.learners}


def offline_rows(args, flight, work: Path, seed: int) -> list[dict]:
    rows, controllers, learners = [], {}, offline_learners(args)
    env_config = resolved_env(args, flight)
    for name, (algo, changes) in learners.items():
        for suffix, (loop, agent) in args.flightrl.items():
            row = f"flightrl {name}{suffix}"
            run, wall = flightrl_run(args, work, seed, algo, changes | agent, offline_only=True, steps=args.updates,
                                     eval_every=args.updates, checkpoint_every=args.updates, **loop)
            controllers[row] = load_run_controller(run, args.episodes, env_config, checkpoint="latest")
            rows.append({"learner": row, "wall_s": wall, "updates_s": args.updates / wall})
    if not args.skip_d3rlpy:
        cfg = TrainConfig(dataset=str(args.dataset), out="unused", policy_memory=args.policy_memory, env=env_config)
        data = offline_dataset(flight, cfg)
        for name, (_, changes) in learners.items():
            algo = d3rlpy_algo(name, dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, **changes)), seed)
            start = time.perf_counter()
            algo.fit(data, n_steps=args.updates, n_steps_per_epoch=args.updates, show_progress=False,
                     save_interval=args.updates + 1, experiment_name=f"peers_{name}_{seed}", with_timestamp=False,
                     logger_adapter=_quiet_logger())
            wall = time.perf_counter() - start
            controllers[f"d3rlpy {name}"] = PolicyController(Predictor(algo.predict), True, memory=cfg.input_memory())
            rows.append({"learner": f"d3rlpy {name}", "wall_s": wall, "updates_s": args.updates / wall})
    if args.reference:  # the recording's own pilot, say, on the same test seeds
        controllers[f"reference {args.reference.name}"] = load_run_controller(args.reference, args.episodes, env_config)
        rows.append({"learner": f"reference {args.reference.name}"})
    scores = test_scores(flight, env_config, controllers, args)
    return [{**r, "seed": seed, **scores[r["learner"]]} for r in rows]


def _quiet_logger():
    from d3rlpy.logging import NoopAdapterFactory

    return NoopAdapterFactory()


def online_rows(args, flight, work: Path, seed: int) -> list[dict]:
    """flightrl DDPG (each of ``--flightrl``'s variants) and SB3 TD3, ``--online-steps`` env steps each."""
    controllers, rows, env_config = {}, [], resolved_env(args, flight)
    for suffix, (loop, agent) in args.flightrl.items():
        name = f"flightrl ddpg{suffix}"
        run, wall = flightrl_run(args, work, seed, "ddpg", agent, steps=args.online_steps, **loop)
        controllers[name] = load_run_controller(run, args.episodes, env_config, checkpoint="latest")
        rows.append({"learner": name, "wall_s": wall, "updates_s": _updates(run) / wall})
    if not args.skip_sb3:
        model, wall = sb3_td3(flight, env_config, args.online_steps, seed)
        controllers["sb3 td3"] = PolicyController(Predictor(lambda x: model.predict(x, deterministic=True)[0]), True)
        rows.append({"learner": "sb3 td3", "wall_s": wall, "updates_s": model.num_timesteps / wall})
    scores = test_scores(flight, env_config, controllers, args)
    return [{**r, "seed": seed, **scores[r["learner"]]} for r in rows]


def flightrl_variants(items: list[str], parser) -> dict[str, tuple[dict, dict]]:
    """``--flightrl``'s variants: row suffix → (TrainConfig changes, AgentConfig changes). ``default`` is `flightrl
    train`'s defaults (no suffix); ``FIELD=VALUE,FIELD=VALUE`` changes fields of either config (``utd_ratio=4``).
    A field of neither is ``parser``'s error."""
    from flightrl.agents.config import AgentConfig

    loop_defaults, agent_defaults = TrainConfig(dataset="", out=""), AgentConfig()
    variants = {}
    for item in items:
        loop, agent = {}, {}
        for change in [] if item == "default" else item.split(","):
            into, defaults = (agent, agent_defaults) if hasattr(agent_defaults, change.partition("=")[0]) else \
                (loop, loop_defaults)
            into |= field_changes([change], parser, defaults, "--flightrl")
        variants["" if item == "default" else f" {item}"] = (loop, agent)
    return variants


def resolved_env(args, flight):
    """The resolved env every learner trains in (a `flightrl train` run of these arguments saves the same)."""
    from flightrl.train.config import resolve

    cfg = TrainConfig(dataset=str(args.dataset), out="unused", seed=0, policy_memory=args.policy_memory)
    return resolve(dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, **args.env_set)), flight).env


def _updates(run: Path) -> int:
    import csv

    with open(run / "metrics.csv") as f:
        last = list(csv.DictReader(f))[-1]
    return int(float(last.get("updates", 0) or 0))


def sb3_td3(flight, env_config, steps: int, seed: int):
    """SB3's TD3 on one replay env (training seeds off the test seeds), flightrl's policy input, discount and
    hidden layers; (model, wall seconds)."""
    import gymnasium
    from stable_baselines3 import TD3
    from stable_baselines3.common.noise import NormalActionNoise

    from flightrl.env.gimbal_env import GimbalTrackEnv
    from flightrl.env.policy_input import PolicyInput

    class FlightrlInput(gymnasium.ObservationWrapper):
        def __init__(self, env):
            super().__init__(env)
            self.history = PolicyInput(True)
            dim = policy_input_dim(env.observation_space.shape[0], True)
            self.observation_space = gymnasium.spaces.Box(-1.0, 1.0, (dim,), np.float32)

        def reset(self, **kwargs):
            obs, info = self.env.reset(**kwargs)
            return self.history.start(obs[None])[0], info

        def observation(self, obs):
            return self.history.advance(obs[None], np.zeros(1, bool))[0]

    env = FlightrlInput(GimbalTrackEnv(flight, config=env_config))
    env.reset(seed=100_000 + seed)
    cfg = TrainConfig(dataset="", out="")
    model = TD3("MlpPolicy", env, gamma=cfg.gamma, batch_size=cfg.batch_size, learning_starts=cfg.learning_starts,
                action_noise=NormalActionNoise(np.zeros(2), np.full(2, cfg.agent.noise_sigma)),
                policy_kwargs={"net_arch": list(cfg.agent.hidden)}, seed=seed, device="cpu", verbose=0)
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    return model, time.perf_counter() - start


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", type=Path, required=True, help="a flightrl dataset (flightrl ingest)")
    p.add_argument("--updates", type=int, default=20_000, help="offline: gradient updates of every learner")
    p.add_argument("--online-steps", type=int, default=0, help="online: env steps of DDPG and SB3 TD3 (0: skip)")
    p.add_argument("--flightrl", nargs="*", default=["default"], metavar="VARIANT",
                   help="flightrl's rows of each learner: default (flightrl train's defaults) and/or FIELD=VALUE,... "
                        "changes of TrainConfig or AgentConfig fields, e.g. utd_ratio=4 (SB3's one update per env "
                        "step) or n_step=1,critic_layernorm=false (d3rlpy's critic); none given: the peers alone")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--paths", nargs="+", default=["square", "circle", "figure8"])
    p.add_argument("--wind", default="continuous")
    p.add_argument("--episodes", type=int, default=10, help="test episodes per path (seeds 0 …)")
    p.add_argument("--env-set", action="append", default=[], metavar="FIELD=VALUE",
                   help="an EnvConfig field for every learner's training and test env, e.g. response_tau_s=0.15 "
                        "(the sample-flight renderer's gimbal lag)")
    p.add_argument("--learners", nargs="+", default=["bc", "td3bc", "iql"], choices=list(OFFLINE),
                   help="the offline learners to run (each in flightrl and in d3rlpy)")
    p.add_argument("--td3bc-alpha", type=float, default=2.5,
                   help="TD3+BC's α in both libraries (2.5: the paper's; the recorded actions here use a small part of "
                        "the action range, where smaller values keep the cloning term in charge)")
    p.add_argument("--flights", default=None, metavar="A,B",
                   help="learn from and test on these flights of a many-flight dataset only (`flightrl train --flights`)")
    p.add_argument("--policy-memory", action="store_true",
                   help="every offline learner gets the memory inputs (`flightrl train --policy-memory`)")
    p.add_argument("--reference", type=Path, default=None, metavar="RUN",
                   help="also test this run (e.g. the PID+FF that flew the recording) on the same seeds, offline")
    p.add_argument("--skip-offline", action="store_true")
    p.add_argument("--skip-d3rlpy", action="store_true")
    p.add_argument("--skip-sb3", action="store_true")
    args = p.parse_args()
    args.env_set = field_changes(args.env_set, p)
    args.flightrl = flightrl_variants(args.flightrl, p)
    if args.flights:
        args.env_set["flight_weights"] = parse_flight_weights(args.flights, None, None)
    import torch

    torch.set_num_threads(TrainConfig(dataset="", out="").torch_threads)  # the peers on flightrl's one thread too
    flight = open_flight(args.dataset)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_peers_") as tmp:
        for seed in args.seeds:
            if not args.skip_offline:
                rows += offline_rows(args, flight, Path(tmp), seed)
            if args.online_steps:
                rows += online_rows(args, flight, Path(tmp), seed)
    changed = "".join(f", {k}={v}" for k, v in args.env_set.items() if k != "flight_weights")
    changed += f", flights {args.flights}" if args.flights else ""
    changed += ", memory inputs" if args.policy_memory else ""
    print(f"\n{args.dataset}{changed}: wind {args.wind}, {args.episodes} test episodes per path (seeds 0…), total error per "
          f"episode (m, mean ± 95% CI); offline {args.updates} updates (TD3+BC α {args.td3bc_alpha:g}), online "
          f"{args.online_steps} env steps")
    print(f"| learner | seed | {' | '.join(args.paths)} | wall (s) | updates/s |")
    print(f"|---|---|{'---|' * len(args.paths)}---|---|")
    for r in rows:
        speed = f"{r['wall_s']:.0f} | {r['updates_s']:.0f}" if "wall_s" in r else "- | -"
        print(f"| {r['learner']} | {r['seed']} | {' | '.join(r.get(path, '-') for path in args.paths)} | {speed} |")


if __name__ == "__main__":
    main()
