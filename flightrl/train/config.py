"""`TrainConfig`: one training run, every setting once, saved as ``RUN_DIR/config.json``.

The dataclass defaults are what ``flightrl train`` runs with no flags, and its command line is
derived from these fields and their docstrings (`flightrl.cli.options`): a new setting is one
field here (or in `AgentConfig`, `EnvConfig`, `TuningConfig`) and nothing else. ``flightrl
reproduce`` budgets are dotted overrides of it (`flightrl.configs.with_overrides`).

What reads what: the agent reads ``agent`` (`flightrl.agents.config.AgentConfig`); the loop
(`flightrl.train.train`) reads the rest: the replay buffers (discount, n-step returns), the
mixing of recorded and online transitions, the warm-up, the update-to-data ratio, validation
and checkpoints; the env reads ``env``; the PID gain search reads ``tuning``.

Torch-free: ``flightrl train --help`` imports it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from flightrl import configs
from flightrl.agents.config import ALGOS, LOOP_KEYS_OF_V1, AgentConfig, default_critic_layernorm
from flightrl.env.config import EnvConfig
from flightrl.errors import ConfigError
from flightrl.train.run_dir import CONFIG_FILE, config_path, read_config
from flightrl.train.tuning import TuningConfig

CONTROLLERS = ("ddpg", "pid", "pid-ff", "kalman")
RESIDUAL_BASES = ("none", "pid", "pid-ff", "kalman")
CONFIG_VERSION = 2
"""1: the DDPG config held the loop's settings too (``"ddpg"``); 2: ``"agent"`` plus the loop's at the top."""


def training_env() -> EnvConfig:
    """The training conditions: `EnvConfig`'s defaults (square path, continuous wind, reward mode 4) with two
    changes for learning.

    Episodes end when the target leaves the frame or at the time limit, not at the first engage
    (the paper's rule for modes 1-4, ``--paper-episodes``): the test is holding a moving target
    for a whole path, and an episode that stops at the first engage never practises that. On the
    sample flight the paper's rule left the training error per step 3× higher at 15k env steps.
    The random path (``--path random``, the paper's §4.5.1 start) drifts at up to 0.6 m/s, not 0.3.

    Why square and not the random start: trained on the random drift the actor did not beat the
    tuned PID on the square (sample flight v1, 90k steps, γ 0.99: 104.6 m vs 103.0; a drifting
    target never turns); trained on the square, seeds 0-2 beat it on the square and on the circle
    they never saw (README).
    """
    return EnvConfig(terminate_on_engage=False, random_speed_max_mps=0.6)


@dataclass
class TrainConfig:
    """One training run: what ``flightrl train`` flags set."""

    dataset: str = field(default="", metadata={"required": True, "metavar": "DATASET_DIR"})
    """the flightrl dataset (`flightrl ingest`) the replay env and the recorded transitions come from"""
    out: str = field(default="", metadata={"required": True, "metavar": "RUN_DIR"})
    """the run folder (must not exist unless --resume)"""
    controller: str = field(default="ddpg", metadata={"choices": CONTROLLERS})
    """ddpg: train a policy; pid: search PID gains on the same conditions (CMA-ES, --tuning-*); pid-ff: the same
    PID plus feed-forward of the measured gimbal rate and the commanded rate (disturbance rejection); kalman: the
    model-based tracker's 3 numbers (drift observer, Kalman filter on the target, one-step aim; 640 candidates)"""
    algo: str = field(default="ddpg", metadata={"choices": ALGOS})
    """how the policy learns: ddpg (DDPG with the TD3 options, the README's results), td3bc (TD3+BC), iql
    (Implicit Q-Learning) or calql (Cal-QL, calibrated conservative Q-learning): offline RL algorithms, for
    --offline-only and --finetune; dagger: online imitation of the full-state oracle (a teacher that reads the
    replay world's true state) in the states the student visits; the student needs nothing privileged to fly"""
    offline_only: bool = False
    """learn from the dataset's recorded transitions alone: no env step is taken (the replay env only validates),
    and --steps, --eval-every and --checkpoint-every count gradient updates"""
    finetune: bool = False
    """continue online from the run named by --init (an --offline-only run): its networks, IQL's value network
    too, start this run's --algo agent, and the warm-up (--learning-starts) acts with that policy instead of at
    random (WSRL). The recording stays in the mix at --offline-ratio (0: drop it, as WSRL does)"""
    steps: int = field(default=120_000, metadata={"range": "[1, inf)"})
    """env steps in all (all envs together); ~5 minutes of one core on the sample flight (281-340 s CPU measured).
    With --offline-only: gradient updates"""
    seed: int = field(default=0, metadata={"range": "[0, inf)"})
    """seeds the envs, the networks, exploration and the replay sampling"""
    env_seed_offset: int = field(default=0, metadata={"range": "[0, inf)"})
    """the training envs are reset with seed + this (env i: seed + this + i). flightrl eval's test seeds start at
    0, so an offset of 10000 or more keeps training episodes off them (0: as the README's results were trained)"""
    num_envs: int = field(default=4, metadata={"range": "[1, inf)"})
    """envs stepped together; each vector step makes utd_ratio updates"""
    residual: str = field(default="none", metadata={"choices": RESIDUAL_BASES})
    """learn a correction on top of a tuned baseline (residual RL, `flightrl.train.residual`): the gimbal gets the
    baseline's command plus --residual-scale × the actor's. pid / pid-ff / kalman: the baseline flightrl eval
    --controller compares against (tuned once on the training conditions, cached, saved as RUN_DIR/pid.json)"""
    residual_scale: float = field(default=0.3, metadata={"range": "(0, 2]"})
    """with --residual: how far the actor may move the baseline's command (a share of the gimbal's maximum rate)"""
    obs_delta: bool = True
    """give the policy the magnified image error and its change per step too (15 inputs instead of 11)"""
    policy_memory: bool = False
    """give the policy 4 more inputs: a leaky integral of the image error and the commanded rate through the
    gimbal's lag (`flightrl.env.policy_input.MemorySpec`), the state a PID+FF keeps: what cloning a PID+FF's
    recordings needs (README, offline RL)"""
    policy_drift: bool = False
    """4 more inputs: the airframe's drift in the wind and its rate, estimated from the
    gimbal's jitter through the position hold's model (`flightrl.env.policy_input.DriftSpec`): what separates
    PID+FF from the full-state oracle (README, "How low can the error go")"""
    policy_history: int = field(default=0, metadata={"range": "[0, inf)"})
    """3 x K more inputs: the last K detections (image error, visible; `flightrl.env.policy_input.history_update`),
    so the policy can filter the detector's jitter and see the target's image motion; 0: none"""

    # --- replay and the learning schedule (the loop) ---
    gamma: float = field(default=0.95, metadata={"range": "(0, 1]"})
    """discount factor: tracking pays for the next second, not the next minute (~20 steps at 30 fps). With
    CleanRL's 0.99 the result hung on the seed; with 0.95 seeds 0-2 all learned steadily (README)"""
    n_step: int = field(default=3, metadata={"range": "[1, inf)"})
    """n-step returns in the replay buffers (they stop at episode ends)"""
    batch_size: int = field(default=256, metadata={"range": "[1, inf)"})
    """transitions per gradient step"""
    buffer_size: int = field(default=1_000_000, metadata={"range": "[1, inf)"})
    """capacity of the online replay buffer (transitions)"""
    learning_starts: int = field(default=2_000, metadata={"range": "[0, inf)"})
    """random actions and no updates until the buffers hold this many transitions, the recorded flight's
    included (so seeded runs start sooner: `flightrl.train.train.learning_start`)"""
    utd_ratio: int = field(default=2, metadata={"range": "[1, inf)"})
    """gradient updates per vector step (update-to-data ratio)"""
    offline_ratio: float = field(default=0.5, metadata={"range": "[0, 1]"})
    """share of each batch drawn from the recorded flight (RLPD's symmetric sampling; 0 = online only)"""
    offline_ratio_decay_steps: int = field(default=5_000, metadata={"range": "[0, inf)"})
    """env steps over which offline_ratio decays linearly to 0 (0 = never). The recording helps while the online
    buffer is small and holds learning back once the agent tracks better than the recorded tracker did"""

    # --- validation and checkpoints ---
    eval_every: int = field(default=10_000, metadata={"range": "[0, inf)"})
    """env steps between validations of the deterministic policy (0 = at the end only; updates with --offline-only);
    each new lowest error rewrites RUN_DIR/best/ (one validation takes ~0.1 s)"""
    eval_episodes: int = field(default=8, metadata={"range": "[1, inf)"})
    """episodes per validation (validation seeds, the training conditions)"""
    eval_seed: int = field(default=1_000_000, metadata={"range": "[0, inf)"})
    """first validation seed (never a training or test seed)"""
    checkpoint_every: int = field(default=20_000, metadata={"range": "[1, inf)"})
    """env steps between checkpoints (updates with --offline-only; the end of the run always writes one)"""
    init: str | None = field(default=None, metadata={"metavar": "RUN_DIR"})
    """start from this run's actor and critic: its best/ policy, else its latest checkpoint (transfer
    learning, paper §4.6)"""
    torch_threads: int = field(default=1, metadata={"range": "[1, inf)"})
    """torch intra-op threads: small networks are fastest on one thread, and cores are shared"""

    env: EnvConfig = field(default_factory=training_env)
    """the replay env (wind, reward mode, path...), resolved against the dataset"""
    agent: AgentConfig = field(default_factory=AgentConfig)
    """the DDPG agent (networks, optimisers, exploration, TD3 options, imitation)"""
    tuning: TuningConfig = field(default_factory=TuningConfig, metadata={"flag_prefix": "tuning-"})
    """the PID gain search (controller pid)"""

    # Settings that may differ between a run and its --resume (where the output goes, how long it runs).
    RESUMABLE_CHANGES = ("out", "steps", "dataset")

    def to_dict(self) -> dict[str, Any]:
        return {"config_version": CONFIG_VERSION, **configs.to_dict(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """A saved config of this version or of version 1 (upgraded); a newer one is a ConfigError."""
        return configs.from_dict(cls, upgrade(data), where=CONFIG_FILE, ignore=("config_version",))

    def input_memory(self):
        """The policy input's memory filters (`flightrl.env.policy_input.MemorySpec` on the resolved env's time step
        and gimbal lag), or None without ``policy_memory``."""
        from flightrl.env.policy_input import MemorySpec

        return MemorySpec.for_env(self.env) if self.policy_memory else None

    def input_drift(self):
        """The policy input's drift observer (`flightrl.env.policy_input.DriftSpec` of the resolved env), or None
        without ``policy_drift``."""
        from flightrl.env.policy_input import DriftSpec

        return DriftSpec.for_env(self.env) if self.policy_drift else None

    def check(self) -> None:
        """Refuse settings the loop cannot run, naming the flag."""
        if self.controller not in CONTROLLERS:
            raise ConfigError(f"unknown controller {self.controller!r}", where="--controller",
                              fix=f"choose one of: {', '.join(CONTROLLERS)}")
        if self.algo not in ALGOS:
            raise ConfigError(f"unknown algorithm {self.algo!r}", where="--algo", fix=f"choose one of: {', '.join(ALGOS)}")
        if self.offline_only and self.finetune:
            raise ConfigError("--offline-only and --finetune exclude each other", where="--finetune",
                              fix="train offline first (--offline-only), then finetune that run: --finetune --init RUN")
        if self.finetune and not self.init:
            raise ConfigError("--finetune continues an offline run, but none was named", where="--finetune",
                              fix="pass --init OFFLINE_RUN (a run trained with --offline-only)")
        if self.residual not in RESIDUAL_BASES:
            raise ConfigError(f"unknown residual base {self.residual!r}", where="--residual",
                              fix=f"choose one of: {', '.join(RESIDUAL_BASES)}")
        if self.algo == "dagger" and (self.offline_only or self.finetune):
            raise ConfigError("--algo dagger learns online, from a teacher that reads the replay env's true state",
                              where="--algo dagger", fix="drop --offline-only/--finetune (--init may start the student)")
        if self.residual != "none" and (self.offline_only or self.finetune or self.algo not in ("ddpg", "dagger")):
            raise ConfigError("--residual learns online with --algo ddpg or dagger", where="--residual",
                              fix="drop --offline-only/--finetune/--algo, or train without --residual")
        configs.check_ranges(self)


def upgrade(data: dict[str, Any]) -> dict[str, Any]:
    """A saved config dict in this version's layout: version 1's ``"ddpg"`` is split into ``"agent"`` and the
    loop's top-level settings."""
    version = data.get("config_version", 1)
    if version > CONFIG_VERSION:
        raise ConfigError(f"config version {version} is newer than this flightrl reads ({CONFIG_VERSION})",
                          where=CONFIG_FILE, fix="upgrade flightrl, or train the run again with this one")
    if version == CONFIG_VERSION or "ddpg" not in data:
        return data
    data = dict(data)
    ddpg = dict(data.pop("ddpg"))
    for key in LOOP_KEYS_OF_V1:
        if key in ddpg:
            data[key] = ddpg.pop(key)
    data["agent"] = ddpg
    return data


def resolve(cfg: TrainConfig, flight, *, resume: bool = False) -> TrainConfig:
    """``cfg`` with its env config resolved against the dataset (fps, camera, limits...) and the agent seeded, its
    auto settings answered (`critic_layernorm`)."""
    from flightrl.env.config import make_config

    agent = dataclasses.replace(cfg.agent, seed=cfg.seed, critic_layernorm=critic_layernorm(cfg, resume=resume))
    return dataclasses.replace(cfg, env=make_config(flight, cfg.env), agent=agent)


def critic_layernorm(cfg: TrainConfig, *, resume: bool = False) -> bool:
    """`AgentConfig.critic_layernorm` for this run: as given; else (auto) the run's own on ``resume`` and the
    started run's with ``--init`` (its networks are loaded, and must have the same layers), else ``--algo``'s
    (`flightrl.agents.config.default_critic_layernorm`)."""
    if cfg.agent.critic_layernorm is not None:
        return cfg.agent.critic_layernorm
    for run in ([cfg.out] if resume else []) + ([cfg.init] if cfg.init else []):
        saved = read_config(run) if config_path(run).is_file() else {}
        if saved.get("controller", "ddpg") == "ddpg" and "agent" in saved:
            agent = AgentConfig.from_dict(saved["agent"])
            if agent.critic_layernorm is not None:  # None only in a config written unresolved
                return agent.critic_layernorm
            return default_critic_layernorm(saved.get("algo", "ddpg"), agent.td3bc_alpha)
    return default_critic_layernorm(cfg.algo, cfg.agent.td3bc_alpha)
