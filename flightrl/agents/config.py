"""`AgentConfig`: what the agent itself reads (networks, optimisers, exploration, TD3 options, imitation, and the
offline algorithms' own weights: TD3+BC's α, IQL's expectile and temperature).

Torch-free, so that ``flightrl train --help`` can list these settings without importing torch.
What the training loop reads (discount, replay, mixing, warm-up, n-step, UTD, evaluation) is
`flightrl.train.config.TrainConfig`. The defaults are what ``flightrl train`` runs with no flags;
why each differs from CleanRL's DDPG is said beside it and measured in the README.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from flightrl import configs
from flightrl.errors import ConfigError

NOISES = ("gaussian", "ou")
ALGOS = ("ddpg", "td3bc", "iql", "calql", "dagger")
"""the learning algorithms (``flightrl train --algo``): DDPG/TD3 (`flightrl.agents.ddpg`), TD3+BC
(`flightrl.agents.td3bc`), IQL (`flightrl.agents.iql`), Cal-QL (`flightrl.agents.calql`) and DAgger from the
full-state oracle (`flightrl.agents.dagger`)"""


def default_critic_layernorm(algo: str, td3bc_alpha: float) -> bool:
    """What `AgentConfig.critic_layernorm`'s auto means for ``algo`` (an ``ALGOS`` name, or an agent's ``KIND``): off
    only where an actor climbs the critic offline, TD3+BC with α > 0 (README, offline RL: from expert recordings its
    policy then matched d3rlpy's, with the LayerNorm it hung on the seed). Cloning (α 0) keeps it: its critic is
    there to be finetuned from, and DDPG finetuned from a cloned run without it reached PID+FF's error in 0 of 5
    seeds, against 4 of 5 with it."""
    return not (algo == "td3bc" and td3bc_alpha > 0)


# Keys a version-1 config (before the split) kept in the agent's config; the loop reads them now.
LOOP_KEYS_OF_V1 = ("gamma", "batch_size", "buffer_size", "learning_starts", "n_step", "utd_ratio", "offline_ratio",
                   "offline_ratio_decay_steps")


@dataclass
class AgentConfig:
    """DDPG with the TD3 refinements as switches (twin critics, target smoothing, delay) and RLPD's LayerNorm."""

    hidden: tuple[int, ...] = field(default=(128, 128), metadata={"range": "[1, inf)"})
    """hidden layer widths of both actor and critic (CleanRL: 256 256; 128 128 learns as well here, faster)"""
    actor_lr: float = field(default=3e-4, metadata={"range": "(0, inf)"})
    """Adam learning rate of the actor"""
    critic_lr: float = field(default=3e-4, metadata={"range": "(0, inf)"})
    """Adam learning rate of the critic"""
    tau: float = field(default=0.005, metadata={"range": "(0, 1]"})
    """target networks move this fraction towards the online ones per actor update"""
    noise: str = "gaussian"
    """exploration noise: gaussian (independent per step) or ou (Ornstein-Uhlenbeck, correlated)"""
    noise_sigma: float = field(default=0.05, metadata={"range": "[0, inf)"})
    """std of the exploration noise, in units of the action scale"""
    ou_theta: float = field(default=0.15, metadata={"range": "[0, 1]"})
    """OU mean reversion per step (only for noise ou)"""
    policy_noise: float = field(default=0.1, metadata={"range": "[0, inf)"})
    """TD3 target smoothing: std of the noise added to the target action (0 = plain DDPG)"""
    noise_clip: float = field(default=0.5, metadata={"range": "[0, inf)"})
    """TD3 target smoothing: the target noise is clipped to ±this"""
    policy_delay: int = field(default=2, metadata={"range": "[1, inf)"})
    """the actor and the targets update once every this many critic updates (CleanRL's policy_frequency)"""
    twin_critics: bool = True
    """TD3: two Q heads, the target takes their minimum (fights over-estimation)"""
    critic_layernorm: bool | None = None
    """LayerNorm in the critic's hidden layers (RLPD: stable with offline data and several updates per step). auto:
    on, but off for TD3+BC with α > 0 (from expert recordings its policy then matches d3rlpy's; with it the result
    hung on the seed; level on a mediocre recording: README, offline RL); a run started from another (--init,
    --finetune) and a --resume take that run's"""
    bc_warmstart_steps: int = field(default=0, metadata={"range": "[0, inf)"})
    """the first this many updates train the actor by plain behaviour cloning of the recorded actions"""
    critic_only_updates: int = field(default=0, metadata={"range": "[0, inf)"})
    """the first this many updates (after any warm start) train the critic alone, the actor and its target held: for
    --finetune, so that the critic learns the offline policy's value from its own flying before the actor climbs it"""
    bc_weight: float = field(default=1.0, metadata={"range": "[0, inf)"})
    """Q-filtered behaviour cloning (Nair et al. 2018): the actor also imitates each recorded row of its
    batch whose action the critic values above its own, weighted by this times the batch's mean |Q| (TD3+BC's
    scale: one weight fits every reward mode); 0 = off. Seeded medians to 110 m at weights 0 / 0.4 / 1 / 3:
    15,000 / 10,000 / 7,500 / 12,500 env steps (README, sample efficiency)"""
    td3bc_alpha: float = field(default=2.5, metadata={"range": "[0, inf)"})
    """TD3+BC (--algo td3bc): the actor minimises −α·Q/mean|Q| + mean (π(s) − a)² over the recorded rows
    (Fujimoto & Gu 2021: 2.5; 0 = plain behaviour cloning)"""
    iql_expectile: float = field(default=0.7, metadata={"range": "(0, 1)"})
    """IQL (--algo iql): the expectile τ V(s) regresses min Q(s, a) to (Kostrikov et al. 2021: 0.7; 0.5 = the mean)"""
    iql_beta: float = field(default=3.0, metadata={"range": "[0, inf)"})
    """IQL: inverse temperature of the advantage weights exp(β·(Q − V)) on the actor's imitation (0 = plain cloning)"""
    iql_max_weight: float = field(default=100.0, metadata={"range": "(0, inf)"})
    """IQL: the advantage weights are clipped at this"""
    cql_alpha: float = field(default=5.0, metadata={"range": "[0, inf)"})
    """Cal-QL (--algo calql): weight of the conservative term, logsumexp_a Q(s, a) − Q(s, a_recorded), in the
    critic's loss (Nakamoto et al. 2023: 5; 0 = TD3 with a deterministic actor)"""
    cql_samples: int = field(default=4, metadata={"range": "[1, inf)"})
    """Cal-QL: actions sampled per state for the logsumexp, from each of three proposals (uniform, around π(s),
    around π(s')); the authors' 10 makes an update about 2.5× as long on the CPU (the critic's batch grows with it)"""
    cql_sigma: float = field(default=0.2, metadata={"range": "(0, inf)"})
    """Cal-QL: the spread of the actions sampled around the deterministic actor's, in units of the action scale"""
    calql_bound: bool = True
    """Cal-QL: the sampled actions' Q values are raised to the recorded row's Monte Carlo return before the
    logsumexp, so the critic is pushed down only below the recorded behaviour's value (off: plain CQL)"""
    seed: int = field(default=0, metadata={"range": "[0, inf)"})
    """seeds network init, exploration noise and TD3 target noise (``flightrl train`` sets it from --seed)"""
    device: str = "cpu"
    """torch device"""

    def __post_init__(self):
        if self.noise not in NOISES:
            raise ConfigError(f"unknown exploration noise {self.noise!r}", where="noise",
                              fix=f"use one of: {', '.join(NOISES)}")
        configs.check_ranges(self)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (tuples become lists)."""
        return configs.to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AgentConfig:
        """The config `to_dict` wrote (or a version-1 DDPG config: its loop keys are dropped)."""
        return configs.from_dict(cls, data, where="agent config", ignore=LOOP_KEYS_OF_V1)


def cleanrl_ddpg(**changes: Any) -> AgentConfig:
    """CleanRL's ``ddpg_continuous_action.py`` as an `AgentConfig`: one critic, no target smoothing, no LayerNorm,
    no imitation, 256×256, exploration σ 0.1 (the benchmarks' reference; ``changes`` replace fields)."""
    base = {"hidden": (256, 256), "noise_sigma": 0.1, "policy_noise": 0.0, "twin_critics": False,
            "critic_layernorm": False, "bc_weight": 0.0}
    return AgentConfig(**{**base, **changes})
