"""DDPG with the TD3 and RLPD refinements as switches, as a library (after CleanRL's
``ddpg_continuous_action.py``).

Reading order: `DDPGConfig` (every knob, one line each), the exploration noises, then
`DDPGAgent`: ``act`` (what the training loop calls every env step) and ``update`` (one gradient
step on one batch; the loop calls it ``utd_ratio`` times per env step).

How a training loop uses it (``flightrl/train/train.py``)::

    agent = DDPGAgent(obs_dim, act_dim, config)
    online = ReplayBuffer(config.buffer_size, obs_dim, act_dim, num_envs=N, n_step=config.n_step,
                          gamma=config.gamma, seed=config.seed)
    sampler = MixedSampler(offline, online, config.offline_ratio, config.offline_ratio_decay_steps)
    for _ in range(config.bc_warmstart_steps):                  # optional: learn the pilot first
        agent.update(offline.sample(config.batch_size))         # agent.in_warmstart is True here
    for step in range(total_steps):                             # vector steps: N env steps each
        action = agent.random_action(N) if step * N < config.learning_starts else agent.act(obs, explore=True)
        next_obs, reward, terminated, truncated, info = envs.step(action)
        # The buffer needs the real last observation of an ended episode, not the reset one:
        # GimbalTrackVectorEnv autoresets in the same step and gives it as info["final_obs"].
        # (An env in gymnasium's "next step" mode: pass valid=False for each env's reset step.)
        online.add_batch(obs, action, reward, info["final_obs"], terminated, truncated)
        agent.reset_noise(terminated | truncated)               # OU noise restarts with the episode
        obs = next_obs
        if step * N >= config.learning_starts:
            for _ in range(config.utd_ratio):
                metrics = agent.update(sampler.sample(config.batch_size, step * N))

``update`` returns its metrics as 0-d tensors so that nothing waits on a ``.item()`` per
update; call ``float()`` on them when you log.

`MultiSeedDDPG` trains several seeds at once (the same results as one `DDPGAgent` per seed, for
less time per seed): every array gains a leading seed axis, ``update`` takes one batch per seed.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from flightrl.agents.buffers import Batch
from flightrl.agents.networks import Actor, Critic, EnsembleActor
from flightrl.errors import CheckpointError, ConfigError, FlightrlError


@dataclass
class DDPGConfig:
    """Hyperparameters of DDPG (+ TD3, RLPD switches). Defaults: CleanRL's DDPG."""

    gamma: float = 0.99
    """discount factor of future rewards"""
    tau: float = 0.005
    """target networks move this fraction towards the online ones per actor update"""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor"""
    critic_lr: float = 3e-4
    """Adam learning rate of the critic"""
    batch_size: int = 256
    """transitions per gradient step"""
    hidden: tuple[int, ...] = (256, 256)
    """hidden layer widths of both actor and critic"""
    buffer_size: int = 1_000_000
    """capacity of the online replay buffer (transitions)"""
    learning_starts: int = 25_000
    """transitions in hand before learning starts, uniform random actions until then (``flightrl train``
    counts the recorded flight's transitions too: `flightrl.train.train.learning_start`)"""
    noise: str = "gaussian"
    """exploration noise: 'gaussian' (independent per step) or 'ou' (Ornstein-Uhlenbeck, correlated)"""
    noise_sigma: float = 0.1
    """std of the exploration noise, in units of the action scale"""
    ou_theta: float = 0.15
    """OU mean reversion per step (only for noise='ou')"""
    policy_noise: float = 0.0
    """TD3 target smoothing: std of the noise added to the target action (0 = DDPG)"""
    noise_clip: float = 0.5
    """TD3 target smoothing: the target noise is clipped to ±this"""
    policy_delay: int = 2
    """actor and targets update once every this many critic updates (CleanRL's policy_frequency)"""
    twin_critics: bool = False
    """TD3: two Q heads, the target takes their minimum (fights over-estimation)"""
    critic_layernorm: bool = False
    """LayerNorm in the critic's hidden layers (RLPD: stable with offline data and high UTD)"""
    n_step: int = 1
    """n-step returns in the replay buffer (stop at episode ends)"""
    utd_ratio: int = 1
    """gradient updates per env step (update-to-data ratio)"""
    offline_ratio: float = 0.5
    """share of each batch drawn from recorded flights (RLPD's symmetric sampling)"""
    offline_ratio_decay_steps: int = 0
    """env steps over which offline_ratio decays linearly to 0 (0 = never)"""
    bc_warmstart_steps: int = 0
    """first updates train the actor by behaviour cloning of the offline actions"""
    bc_weight: float = 0.0
    """Q-filtered behaviour cloning (Nair et al. 2018): the actor also imitates the recorded action of
    each offline row of its batch that the critic values above the actor's own action, weighted by
    this times the batch's mean |Q| (TD3+BC's scale: one weight fits every reward mode); 0 = off"""
    seed: int = 0
    """seeds network init, exploration noise and TD3 target noise"""
    device: str = "cpu"
    """torch device"""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (tuples become lists)."""
        data = asdict(self)
        data["hidden"] = list(self.hidden)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DDPGConfig:
        """The config `to_dict` wrote; unknown keys are an error that lists the known ones."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown DDPG config keys {unknown}", where="ddpg config",
                              fix=f"use only: {', '.join(sorted(known))}")
        data = dict(data)
        if "hidden" in data:
            data["hidden"] = tuple(int(h) for h in data["hidden"])
        return cls(**data)

    def __post_init__(self):
        if self.noise not in ("gaussian", "ou"):
            raise ConfigError(f"unknown exploration noise {self.noise!r}", where="noise", fix="use 'gaussian' or 'ou'")
        if self.policy_delay < 1 or self.utd_ratio < 1 or self.n_step < 1:
            raise ConfigError("policy_delay, utd_ratio and n_step must be at least 1", where="ddpg config",
                              fix="use 1 for the plain algorithm")


class NonFiniteBatchError(FlightrlError):
    """A batch with NaN or Inf values reached the update: usually a broken env or recording."""


# ---- exploration noise ---------------------------------------------------------------------


class GaussianNoise:
    """Independent N(0, σ²) per step and action component."""

    def __init__(self, sigma: float, act_dim: int):
        self.sigma, self.act_dim = sigma, act_dim

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.normal(0.0, self.sigma, size=(n, self.act_dim))

    def reset(self, done: np.ndarray | None = None) -> None:
        pass

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass


class OrnsteinUhlenbeckNoise:
    """x ← x − θ x + σ N(0, 1): temporally correlated noise (the original DDPG paper's choice),
    which moves a slow gimbal more usefully than white noise. One process per env."""

    def __init__(self, sigma: float, theta: float, act_dim: int):
        self.sigma, self.theta, self.act_dim = sigma, theta, act_dim
        self.x = np.zeros((0, act_dim))

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        if self.x.shape[0] != n:  # first call, or the number of envs changed
            self.x = np.zeros((n, self.act_dim))
        self.x = self.x - self.theta * self.x + self.sigma * rng.normal(size=self.x.shape)
        return self.x.copy()

    def reset(self, done: np.ndarray | None = None) -> None:
        """Restart the processes of the envs whose episode ended (all when ``done`` is None)."""
        if done is None:
            self.x[:] = 0.0
        elif self.x.shape[0] == np.size(done):
            self.x[np.asarray(done, bool).reshape(-1)] = 0.0

    def state_dict(self) -> dict[str, Any]:
        return {"x": self.x.tolist()}  # JSON floats round-trip float64 exactly

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.x = np.asarray(state["x"], dtype=np.float64).reshape(-1, self.act_dim)


# ---- the agent -----------------------------------------------------------------------------


def _adam(params, lr: float) -> torch.optim.Adam:
    """Adam with one fused kernel for all parameters where torch has it (CPU since 2.4)."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # older torch or a device without a fused kernel
        return torch.optim.Adam(params, lr=lr, foreach=True)


def zero_grad(optimizer: torch.optim.Optimizer) -> None:
    """``optimizer.zero_grad(set_to_none=True)`` without its wrappers (profiler, dynamo guards)."""
    for group in optimizer.param_groups:
        for p in group["params"]:
            p.grad = None


def adam_step(optimizer: torch.optim.Adam) -> None:
    """``optimizer.step()``, for the fused Adam of `_adam`, straight to its kernel.

    torch's step spends ~50-100 µs of Python per call on bookkeeping that a fixed training loop
    does not need (its profiler and hook wrapper, grouping tensors by device, lazy state checks):
    more than the kernel itself takes for these small networks, twice per update. Here a step
    makes exactly the two calls torch's fused path makes (step counts + 1, then
    ``torch._fused_adam_``), so the numbers are the same to the bit. Whatever it does not cover
    (the first step, which creates the state; a parameter without gradient; several groups;
    AMSGrad; a non-fused optimizer) goes through ``optimizer.step()``.
    """
    group = optimizer.param_groups[0]
    params = group["params"]
    grads = [p.grad for p in params]
    states = [optimizer.state.get(p) for p in params]
    plain = (len(optimizer.param_groups) == 1 and group["fused"] and not group["amsgrad"]
             and not group.get("decoupled_weight_decay", False))
    if not (plain and all(states) and all(g is not None for g in grads)):
        optimizer.step()
        return
    steps = [state["step"] for state in states]
    torch._foreach_add_(steps, 1)
    beta1, beta2 = group["betas"]
    torch._fused_adam_(params, grads, [state["exp_avg"] for state in states],
                       [state["exp_avg_sq"] for state in states], [], steps, amsgrad=False, lr=group["lr"],
                       beta1=beta1, beta2=beta2, weight_decay=group["weight_decay"], eps=group["eps"],
                       maximize=group["maximize"], grad_scale=None, found_inf=None)


def _add_targets_and_optimizers(agent, config: DDPGConfig) -> None:
    """Target networks, Adam optimizers and the flat parameter lists of ``agent.actor``/``agent.critic``."""
    agent.actor_target = copy.deepcopy(agent.actor).requires_grad_(False)
    agent.critic_target = copy.deepcopy(agent.critic).requires_grad_(False)
    agent.actor_optimizer = _adam(agent.actor.parameters(), config.actor_lr)
    agent.critic_optimizer = _adam(agent.critic.parameters(), config.critic_lr)
    # Flat lists for the one-call soft update (parameters only: the actor's action-scale
    # buffers never change, and deepcopy gave the targets the same ones).
    agent._online_params = [*agent.actor.parameters(), *agent.critic.parameters()]
    agent._target_params = [*agent.actor_target.parameters(), *agent.critic_target.parameters()]
    agent._actor_params = list(agent.actor.parameters())


@dataclass
class _Counters:
    updates: int = 0  # critic updates done (behaviour-cloning warm start included)
    actor_updates: int = 0  # actor (and target) updates done


class DDPGAgent:
    """Actor, critic, their targets and optimizers, exploration noise and counters.

    Actions live in [action_low, action_high] (the env's Box; flightrl's is [−1, 1]²).
    """

    def __init__(self, obs_dim: int, act_dim: int, config: DDPGConfig | None = None, *,
                 action_low: float = -1.0, action_high: float = 1.0):
        self.config = config = config or DDPGConfig()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.action_low, self.action_high = float(action_low), float(action_high)
        self.device = torch.device(config.device)
        # Network init draws from a forked global RNG: seeded here, the caller's RNG untouched.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            self.actor = Actor(obs_dim, act_dim, config.hidden, action_low, action_high).to(self.device)
            self.critic = Critic(obs_dim, act_dim, config.hidden, num_q=2 if config.twin_critics else 1,
                                 layernorm=config.critic_layernorm).to(self.device)
        _add_targets_and_optimizers(self, config)
        # Randomness the agent owns, saved in its state: exploration (numpy) and TD3 target noise (torch).
        self.rng = np.random.default_rng(config.seed)
        self.torch_rng = torch.Generator(device=self.device).manual_seed(config.seed)
        self.noise = (OrnsteinUhlenbeckNoise(config.noise_sigma, config.ou_theta, act_dim) if config.noise == "ou"
                      else GaussianNoise(config.noise_sigma, act_dim))
        self.counters = _Counters()

    # ---- acting ----------------------------------------------------------------------------

    @property
    def action_scale(self) -> float:
        return (self.action_high - self.action_low) / 2

    def random_action(self, n: int) -> np.ndarray:
        """Uniform random actions for the first ``learning_starts`` steps: (n, act_dim)."""
        return self.rng.uniform(self.action_low, self.action_high, size=(n, self.act_dim)).astype(np.float32)

    @torch.inference_mode()
    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        """Actions for a batch of observations (N, obs_dim) → (N, act_dim), or one (obs_dim,) → (act_dim,).

        ``explore`` adds the exploration noise and clips to the action bounds.
        """
        obs = np.asarray(obs, dtype=np.float32)
        single = obs.ndim == 1
        obs_t = torch.from_numpy(obs.reshape(-1, self.obs_dim)).to(self.device)
        action = self.actor(obs_t).cpu().numpy()
        if explore:
            action = action + self.action_scale * self.noise.sample(self.rng, len(action))
            action = np.clip(action, self.action_low, self.action_high)
        action = action.astype(np.float32)
        return action[0] if single else action

    def reset_noise(self, done: np.ndarray | None = None) -> None:
        """Restart the exploration noise of the envs whose episode ended (all when None)."""
        self.noise.reset(done)

    # ---- learning --------------------------------------------------------------------------

    @property
    def in_warmstart(self) -> bool:
        """True while updates train the actor by behaviour cloning (feed them offline batches)."""
        return self.counters.updates < self.config.bc_warmstart_steps

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One critic step, and every ``policy_delay``-th call an actor step plus soft target update.

        Raises `NonFiniteBatchError` (before any optimizer step) if the batch holds NaN or Inf.
        Returns 0-d tensors: ``critic_loss``, ``q_mean``, and ``actor_loss`` (or ``bc_loss``
        during the warm start) on the calls that update the actor; with ``bc_weight`` and offline
        rows also ``bc_loss`` and ``bc_accepted``, the share of offline rows imitated.
        """
        check_finite(batch)
        cfg = self.config
        obs, action, reward, next_obs, discount = (
            torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32)).to(self.device)
            for a in (batch.obs, batch.action, batch.reward, batch.next_obs, batch.discount))

        # ---- critic: regress Q(s, a) on r + discount · min_i Q_target_i(s', π_target(s')) ----
        with torch.no_grad():
            next_action = self.actor_target(next_obs)
            if cfg.policy_noise > 0:  # TD3 target policy smoothing
                noise = torch.randn(next_action.shape, generator=self.torch_rng, device=self.device)
                noise = (noise * cfg.policy_noise).clamp_(-cfg.noise_clip, cfg.noise_clip) * self.action_scale
                next_action = (next_action + noise).clamp_(self.action_low, self.action_high)
            next_q = self.critic_target(next_obs, next_action).amin(dim=0)  # min over the heads
            target_q = torch.addcmul(reward, discount, next_q)  # reward + discount * next_q
        q = self.critic(obs, action)  # (num_q, B)
        critic_loss = F.mse_loss(q, target_q.expand_as(q)) * q.shape[0]  # sum over heads, mean over batch
        zero_grad(self.critic_optimizer)
        critic_loss.backward()
        adam_step(self.critic_optimizer)
        self.counters.updates += 1
        metrics = {"critic_loss": critic_loss.detach(), "q_mean": q.detach().mean()}

        # ---- actor (delayed): maximise Q1(s, π(s)) (and imitate the pilot where the critic prefers it),
        # or only imitate the pilot during the warm start ----
        warm = self.counters.updates <= cfg.bc_warmstart_steps
        if warm or self.counters.updates % cfg.policy_delay == 0:
            pi = self.actor(obs)
            if warm:
                actor_loss = F.mse_loss(pi, action)
                metrics["bc_loss"] = actor_loss.detach()
            else:
                q_pi = self.critic(obs, pi, heads=1)[0]  # Q1 only, as in TD3: (B,)
                actor_loss = -q_pi.mean()
                metrics["actor_loss"] = actor_loss.detach()
                if cfg.bc_weight > 0 and batch.n_offline:  # imitate the recorded actions the critic prefers
                    imitation, metrics["bc_loss"], metrics["bc_accepted"] = imitation_term(
                        self.critic, obs, action, pi, q_pi, batch.n_offline, cfg.bc_weight)
                    actor_loss = actor_loss + imitation
            zero_grad(self.actor_optimizer)
            # Gradients for the actor only: the critic's weight gradients are never computed.
            actor_loss.backward(inputs=self._actor_params)
            adam_step(self.actor_optimizer)
            self.counters.actor_updates += 1
            self.soft_update_targets()
        return metrics

    @torch.no_grad()
    def soft_update_targets(self) -> None:
        """θ_target ← θ_target + τ (θ − θ_target) for every parameter, in one call."""
        torch._foreach_lerp_(self._target_params, self._online_params, self.config.tau)

    # ---- saving ----------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit-exactly: networks, optimizers, noise, RNGs, counters.

        Tensors stay tensors; everything else is JSON-ready (see `flightrl.train.checkpoint`).
        """
        return {
            "dims": {"obs_dim": self.obs_dim, "act_dim": self.act_dim,
                     "action_low": self.action_low, "action_high": self.action_high},
            "config": self.config.to_dict(),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "noise": self.noise.state_dict(),
            "rng": self.rng.bit_generator.state,
            "torch_rng": self.torch_rng.get_state(),
            "counters": asdict(self.counters),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore `state_dict` (same dims and network sizes: see `describe_mismatch`)."""
        problems = describe_mismatch(self.state_dict(), state)
        if problems:
            raise CheckpointError(f"agent state does not fit this agent: {'; '.join(problems)}",
                                where="DDPGAgent.load_state_dict", fix="build the agent with the saved config")
        for name in ("actor", "critic", "actor_target", "critic_target"):
            getattr(self, name).load_state_dict(state[name])
        # Optimizers keep the tensors they are given: copy them, or two agents would share moments.
        self.actor_optimizer.load_state_dict(copy.deepcopy(state["actor_optimizer"]))
        self.critic_optimizer.load_state_dict(copy.deepcopy(state["critic_optimizer"]))
        self.noise.load_state_dict(state["noise"])
        self.rng.bit_generator.state = state["rng"]
        self.torch_rng.set_state(state["torch_rng"])
        self.counters = _Counters(**state["counters"])

    def init_from(self, other: DDPGAgent) -> None:
        """Transfer learning (``flightrl train --init RUN_DIR``): start from ``other``'s networks and
        targets, keeping this agent's fresh optimizers, noise, RNGs and counters."""
        problems = describe_mismatch(self.state_dict(), other.state_dict())
        if problems:
            raise CheckpointError(f"the initial policy does not fit this agent: {'; '.join(problems)}",
                                  where="--init", fix="start from a run with the same observation and network sizes")
        for name in ("actor", "critic", "actor_target", "critic_target"):
            getattr(self, name).load_state_dict(getattr(other, name).state_dict())

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> DDPGAgent:
        """A new agent built from the saved dims and config, then restored."""
        dims = state["dims"]
        agent = cls(dims["obs_dim"], dims["act_dim"], DDPGConfig.from_dict(state["config"]),
                    action_low=dims["action_low"], action_high=dims["action_high"])
        agent.load_state_dict(state)
        return agent


class MultiSeedDDPG:
    """Several seeds of `DDPGAgent` trained in lockstep, as one ensemble: each layer of all the seeds'
    networks is one batched matmul (``torch.baddbmm``), and one fused Adam step updates all seeds.

    Each seed learns exactly what a separate ``DDPGAgent(obs_dim, act_dim, replace(config, seed=s))``
    fed the same batches would learn (to float rounding: a batched matmul sums in another order):
    the same initial weights, exploration noise, TD3 target noise, and per-seed losses whose
    gradients never mix (the loss summed over seeds has each seed's loss as its gradient). What it
    saves is per-update overhead, paid once for all seeds, and bigger matmuls keep both cores busy
    (see ``tools/bench_ddpg.py --seeds``).

    ``agents[i]`` is seed i's `DDPGAgent` (its noise, RNGs and config); `sync_agents` copies the
    ensemble's networks, targets and Adam moments into them, to checkpoint or export one seed.
    Shapes: ``act`` takes (S, N, obs_dim); ``update`` takes one `Batch` per seed.
    """

    def __init__(self, obs_dim: int, act_dim: int, config: DDPGConfig | None = None, *,
                 seeds: Sequence[int] = (0, 1), action_low: float = -1.0, action_high: float = 1.0):
        config = config or DDPGConfig()
        self.config, self.seeds = config, list(seeds)
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.action_low, self.action_high = float(action_low), float(action_high)
        self.device = torch.device(config.device)
        # Built only to start from the very weights (and RNG streams) a separate agent per seed has.
        self.agents = [DDPGAgent(obs_dim, act_dim, replace(config, seed=s), action_low=action_low,
                                 action_high=action_high) for s in self.seeds]
        num, num_q = len(self.seeds), 2 if config.twin_critics else 1
        with torch.random.fork_rng(devices=[]):  # their own init is overwritten: leave the caller's RNG alone
            self.actor = EnsembleActor(num, obs_dim, act_dim, config.hidden, action_low, action_high).to(self.device)
            self.critic = Critic(obs_dim, act_dim, config.hidden, num_q=num_q, layernorm=config.critic_layernorm,
                                 num_seeds=num).to(self.device)
        for i, agent in enumerate(self.agents):
            self.actor.load_member(i, agent.actor)
            self._critic_member(i, agent.critic, into_agent=False)
        _add_targets_and_optimizers(self, config)
        self.counters = _Counters()

    @torch.no_grad()
    def _critic_member(self, i: int, critic: Critic, into_agent: bool, ensemble: Critic | None = None) -> None:
        """Copy seed i's heads between the ensemble critic and one agent's critic (member h·S + i ↔ h)."""
        ensemble = ensemble or self.critic
        num = len(self.seeds)
        for ens, single in zip(ensemble.parameters(), critic.parameters(), strict=True):
            for h in range(critic.num_q):
                if into_agent:
                    single[h].copy_(ens[h * num + i])
                else:
                    ens[h * num + i].copy_(single[h])

    @property
    def action_scale(self) -> float:
        return (self.action_high - self.action_low) / 2

    @property
    def in_warmstart(self) -> bool:
        return self.counters.updates < self.config.bc_warmstart_steps

    def random_action(self, n: int) -> np.ndarray:
        """(S, n, act_dim) uniform random actions, each seed from its own RNG."""
        return np.stack([agent.random_action(n) for agent in self.agents])

    @torch.inference_mode()
    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        """Actions (S, N, act_dim) for each seed's observations (S, N, obs_dim)."""
        obs_t = torch.from_numpy(np.asarray(obs, dtype=np.float32)).to(self.device)
        action = self.actor(obs_t).cpu().numpy()
        if explore:
            noise = np.stack([a.noise.sample(a.rng, action.shape[1]) for a in self.agents])
            action = np.clip(action + self.action_scale * noise, self.action_low, self.action_high)
        return action.astype(np.float32)

    def reset_noise(self, done: np.ndarray | None = None) -> None:
        """``done``: (S, N) episode ends per seed and env (None: restart all)."""
        for i, agent in enumerate(self.agents):
            agent.reset_noise(None if done is None else done[i])

    def update(self, batches: Sequence[Batch]) -> dict[str, torch.Tensor]:
        """One `DDPGAgent.update` for every seed, seed i on ``batches[i]``; metrics are (S,) tensors."""
        if len(batches) != len(self.seeds):
            raise ConfigError(f"{len(batches)} batches for {len(self.seeds)} seeds", where="MultiSeedDDPG.update",
                              fix="pass one batch per seed")
        for batch in batches:
            check_finite(batch)
        k = batches[0].n_offline
        if any(batch.n_offline != k for batch in batches):
            raise ConfigError(f"offline rows per batch differ: {[b.n_offline for b in batches]}",
                              where="MultiSeedDDPG.update", fix="draw every seed's batch with the same split")
        cfg = self.config
        obs, action, reward, next_obs, discount = (
            torch.from_numpy(np.stack([np.asarray(getattr(b, name), dtype=np.float32) for b in batches])).to(self.device)
            for name in ("obs", "action", "reward", "next_obs", "discount"))  # (S, B, ·)

        with torch.no_grad():
            next_action = self.actor_target(next_obs)
            if cfg.policy_noise > 0:  # each seed draws from its own generator, as its own agent would
                noise = torch.stack([torch.randn(next_action.shape[1:], generator=a.torch_rng, device=self.device)
                                     for a in self.agents])
                noise = (noise * cfg.policy_noise).clamp_(-cfg.noise_clip, cfg.noise_clip) * self.action_scale
                next_action = (next_action + noise).clamp_(self.action_low, self.action_high)
            next_q = self.critic_target(next_obs, next_action).min(dim=0).values  # (S, B)
            target_q = reward + discount * next_q
        q = self.critic(obs, action)  # (num_q, S, B)
        per_seed = (q - target_q).square().mean(dim=-1).sum(dim=0)  # (S,): each seed's DDPGAgent critic loss
        zero_grad(self.critic_optimizer)
        per_seed.sum().backward()
        adam_step(self.critic_optimizer)
        self.counters.updates += 1
        metrics = {"critic_loss": per_seed.detach(), "q_mean": q.detach().mean(dim=(0, 2))}

        warm = self.counters.updates <= cfg.bc_warmstart_steps
        if warm or self.counters.updates % cfg.policy_delay == 0:
            pi = self.actor(obs)
            if warm:
                actor_loss = (pi - action).square().mean(dim=(1, 2))
                metrics["bc_loss"] = actor_loss.detach()
            else:
                q_pi = self.critic(obs, pi, heads=1)[0]  # (S, B)
                actor_loss = -q_pi.mean(dim=-1)
                metrics["actor_loss"] = actor_loss.detach()
                if cfg.bc_weight > 0 and k:
                    imitation, metrics["bc_loss"], metrics["bc_accepted"] = imitation_term(
                        self.critic, obs, action, pi, q_pi, k, cfg.bc_weight)
                    actor_loss = actor_loss + imitation
            zero_grad(self.actor_optimizer)
            actor_loss.sum().backward(inputs=self._actor_params)
            adam_step(self.actor_optimizer)
            self.counters.actor_updates += 1
            torch._foreach_lerp_(self._target_params, self._online_params, cfg.tau)
        return metrics

    @torch.no_grad()
    def sync_agents(self) -> list[DDPGAgent]:
        """Copy every seed's networks, targets, Adam moments and counters into ``agents`` and return them."""
        for i, agent in enumerate(self.agents):
            self.actor.member_into(i, agent.actor)
            self.actor_target.member_into(i, agent.actor_target)
            self._critic_member(i, agent.critic, into_agent=True)
            self._critic_member(i, agent.critic_target, into_agent=True, ensemble=self.critic_target)
            agent.counters = _Counters(**asdict(self.counters))
            self._moments_into(i, agent)
        return self.agents

    def _moments_into(self, i: int, agent: DDPGAgent) -> None:
        """Seed i's Adam state (step, exp_avg, exp_avg_sq) into its agent's optimizers."""
        num = len(self.seeds)
        # Actor: ensemble weights are (S, in, out), nn.Linear's (out, in); biases (S, 1, out).
        for ens, single in zip(self.actor.layers, [*agent.actor.hidden, agent.actor.mu], strict=True):
            for ens_p, single_p, member in ((ens.weight, single.weight, lambda v: v[i].T),
                                            (ens.bias, single.bias, lambda v: v[i, 0])):
                state = self.actor_optimizer.state.get(ens_p)
                if state:
                    agent.actor_optimizer.state[single_p] = {
                        k: (v if k == "step" else member(v)).clone() for k, v in state.items()}
        # Critic: the same layout, with seed i's heads at members h·S + i.
        for ens_p, single_p in zip(self.critic.parameters(), agent.critic.parameters(), strict=True):
            state = self.critic_optimizer.state.get(ens_p)
            if state:
                heads = range(agent.critic.num_q)
                agent.critic_optimizer.state[single_p] = {
                    k: (v.clone() if k == "step" else torch.stack([v[h * num + i] for h in heads]))
                    for k, v in state.items()}


def q_filtered_bc(pi: torch.Tensor, recorded: torch.Tensor, q_recorded: torch.Tensor, q_pi: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Behaviour cloning where the pilot was better (Nair et al. 2018's Q filter), over the last row axis.

    Rows (..., K): ``pi`` and ``recorded`` actions (..., K, act_dim), their values ``q_recorded`` and
    ``q_pi``. Returns the mean over rows of 1[Q(s, a_recorded) > Q(s, π(s))]·‖π(s) − a_recorded‖²
    and the share of rows kept. Once the actor beats the pilot everywhere, the loss is 0.
    """
    keep = (q_recorded > q_pi).to(pi.dtype)
    return (keep * (pi - recorded).square().sum(dim=-1)).mean(dim=-1), keep.mean(dim=-1)


def imitation_term(critic, obs: torch.Tensor, action: torch.Tensor, pi: torch.Tensor, q_pi: torch.Tensor, k: int,
                   weight: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The actor loss's Q-filtered imitation of the batch's first ``k`` (recorded) rows, scaled by
    ``weight`` times the batch's mean |Q1(s, π(s))|, and its ``bc_loss`` and ``bc_accepted`` metrics.

    Rows are the second-to-last axis of ``obs``/``action``/``pi`` and the last of ``q_pi``, so one
    agent's (B, ·) batch and an ensemble's (S, B, ·) batches both fit (each seed gets its own term).
    """
    with torch.no_grad():
        q_recorded = critic(obs[..., :k, :], action[..., :k, :], heads=1)[0]
    bc, accepted = q_filtered_bc(pi[..., :k, :], action[..., :k, :], q_recorded, q_pi[..., :k].detach())
    return weight * q_pi.detach().abs().mean(dim=-1) * bc, bc.detach(), accepted


def describe_mismatch(expected: dict[str, Any], saved: dict[str, Any]) -> list[str]:
    """What differs between two agents' structure (dims, hidden sizes, critic heads, LayerNorm)."""
    problems = []
    for key in ("obs_dim", "act_dim"):
        if expected["dims"][key] != saved["dims"][key]:
            problems.append(f"{key} {saved['dims'][key]} saved, {expected['dims'][key]} here")
    for key in ("hidden", "twin_critics", "critic_layernorm"):
        a, b = expected["config"].get(key), saved["config"].get(key)
        if key == "hidden":
            a, b = list(a), list(b)
        if a != b:
            problems.append(f"{key} {b} saved, {a} here")
    return problems


def check_finite(batch: Batch) -> None:
    """Raise `NonFiniteBatchError` naming each field with NaN/Inf values and how many."""
    fields_ = Batch.ARRAYS
    # Fast path, every update: a NaN or Inf anywhere makes the sum non-finite (float64: no overflow).
    if np.isfinite(sum(np.add.reduce(getattr(batch, name), axis=None, dtype=np.float64) for name in fields_)):
        return
    bad = []
    for name in fields_:
        values = np.asarray(getattr(batch, name))
        nan, inf = int(np.isnan(values).sum()), int(np.isinf(values).sum())
        if nan or inf:
            bad.append(f"{name}: {nan} NaN, {inf} Inf of {values.size}")
    if bad:
        raise NonFiniteBatchError(f"non-finite values in the training batch ({'; '.join(bad)}); no update was made",
                                  where="replay batch",
                                  fix="check the env's observations/rewards and the recording the offline data came from")


__all__ = ["DDPGAgent", "DDPGConfig", "GaussianNoise", "MultiSeedDDPG", "NonFiniteBatchError", "OrnsteinUhlenbeckNoise",
           "adam_step", "check_finite", "describe_mismatch", "q_filtered_bc", "zero_grad"]
