"""DDPG with the TD3 and RLPD refinements as switches, as a library (after CleanRL's
``ddpg_continuous_action.py``).

Reading order: `AgentConfig` (`flightrl.agents.config`: every knob, one line each), the exploration noises, then
`DDPGAgent`: ``act`` (what the training loop calls every env step) and ``update`` (one gradient
step on one batch; the loop calls it ``utd_ratio`` times per env step).

How a training loop uses it (``flightrl/train/train.py``; ``cfg`` a `TrainConfig`, whose ``agent``
is the agent's config and whose other fields are the loop's)::

    agent = DDPGAgent(obs_dim, act_dim, cfg.agent)
    online = ReplayBuffer(cfg.buffer_size, obs_dim, act_dim, num_envs=N, n_step=cfg.n_step,
                          gamma=cfg.gamma, seed=cfg.seed)
    sampler = MixedSampler(offline, online, cfg.offline_ratio, cfg.offline_ratio_decay_steps)
    while agent.in_warmstart:                                   # optional: learn the pilot first
        agent.update(offline.sample(cfg.batch_size))
    for step in range(total_steps):                             # vector steps: N env steps each
        action = agent.random_action(N) if step * N < cfg.learning_starts else agent.act(obs, explore=True)
        next_obs, reward, terminated, truncated, info = envs.step(action)
        # The buffer needs the real last observation of an ended episode, not the reset one:
        # GimbalTrackVectorEnv autoresets in the same step and gives it as info["final_obs"].
        # (An env in gymnasium's "next step" mode: pass valid=False for each env's reset step.)
        online.add_batch(obs, action, reward, info["final_obs"], terminated, truncated)
        agent.reset_noise(terminated | truncated)               # OU noise restarts with the episode
        obs = next_obs
        if step * N >= cfg.learning_starts:
            for _ in range(cfg.utd_ratio):
                metrics = agent.update(sampler.sample(cfg.batch_size, step * N))

``update`` returns its metrics as 0-d tensors so that nothing waits on a ``.item()`` per
update; call ``float()`` on them when you log. Its Adam steps and soft target update go through
`flightrl.agents.torch_ops`, the one module that touches torch's private ops.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from flightrl.agents import torch_ops
from flightrl.agents.buffers import Batch
from flightrl.agents.config import AgentConfig, default_critic_layernorm
from flightrl.agents.networks import Actor, Critic
from flightrl.errors import CheckpointError, FlightrlError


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


@dataclass
class _Counters:
    updates: int = 0  # critic updates done (behaviour-cloning warm start included)
    actor_updates: int = 0  # actor (and target) updates done


class DDPGAgent:
    """Actor, critic, their targets and optimizers, exploration noise and counters.

    Actions live in [action_low, action_high] (the env's Box; flightrl's is [−1, 1]²). TD3+BC and IQL
    (`flightrl.agents.td3bc`, `flightrl.agents.iql`) are subclasses: the same acting, saving and ``--init``
    over their own `NETWORKS`, with their own update; ``kind`` in the saved state names the class.
    """

    KIND = "ddpg"
    NETWORKS = ("actor", "critic", "actor_target", "critic_target")
    """the modules saved, restored and transferred by ``--init``"""
    OPTIMIZERS = ("actor_optimizer", "critic_optimizer")
    WANTS_RETURNS = False
    """whether ``update`` reads the recorded rows' Monte Carlo returns (``Batch.return_to_go``; Cal-QL does)"""

    def __init__(self, obs_dim: int, act_dim: int, config: AgentConfig | None = None, *,
                 action_low: float = -1.0, action_high: float = 1.0):
        config = config or AgentConfig()
        if config.critic_layernorm is None:  # auto: this algorithm's own (the saved config holds the answer)
            config = replace(config, critic_layernorm=default_critic_layernorm(self.KIND, config.td3bc_alpha))
        self.config = config
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.action_low, self.action_high = float(action_low), float(action_high)
        self.device = torch.device(config.device)
        # Network init draws from a forked global RNG: seeded here, the caller's RNG untouched.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            self.actor = Actor(obs_dim, act_dim, config.hidden, action_low, action_high).to(self.device)
            self.critic = Critic(obs_dim, act_dim, config.hidden, num_q=2 if config.twin_critics else 1,
                                 layernorm=config.critic_layernorm).to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_optimizer = torch_ops.adam(self.actor.parameters(), config.actor_lr)
        self.critic_optimizer = torch_ops.adam(self.critic.parameters(), config.critic_lr)
        # Flat lists for the one-call soft update (parameters only: the actor's action-scale
        # buffers never change, and deepcopy gave the targets the same ones).
        self._online_params = [*self.actor.parameters(), *self.critic.parameters()]
        self._target_params = [*self.actor_target.parameters(), *self.critic_target.parameters()]
        self._actor_params = list(self.actor.parameters())
        self._critic_target_pair = (list(self.critic_target.parameters()), list(self.critic.parameters()))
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

    def tensors(self, batch: Batch) -> tuple[torch.Tensor, ...]:
        """``obs``, ``action``, ``reward``, ``next_obs``, ``discount`` of a batch as float32 tensors on the device."""
        return tuple(torch.from_numpy(np.ascontiguousarray(getattr(batch, name), dtype=np.float32)).to(self.device)
                     for name in Batch.ARRAYS)

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One critic step, and every ``policy_delay``-th call an actor step plus soft target update.

        Raises `NonFiniteBatchError` (before any optimizer step) if the batch holds NaN or Inf.
        Returns 0-d tensors: ``critic_loss``, ``q_mean``, and ``actor_loss`` (or ``bc_loss``
        during the warm start) on the calls that update the actor; with ``bc_weight`` and offline
        rows also ``bc_loss`` and ``bc_accepted``, the share of offline rows imitated.
        """
        check_finite(batch)
        cfg = self.config
        obs, action, reward, next_obs, discount = self.tensors(batch)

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
        metrics: dict[str, torch.Tensor] = {}
        penalty = self.critic_penalty(obs, next_obs, q, batch, metrics)
        if penalty is not None:
            critic_loss = critic_loss + penalty
        torch_ops.zero_grad(self.critic_optimizer)
        critic_loss.backward()
        torch_ops.adam_step(self.critic_optimizer)
        self.counters.updates += 1
        metrics |= {"critic_loss": critic_loss.detach(), "q_mean": q.detach().mean()}

        # ---- actor (delayed): maximise Q1(s, π(s)) (and imitate the pilot where the critic prefers it),
        # or only imitate the pilot during the warm start ----
        warm = self.counters.updates <= cfg.bc_warmstart_steps
        if not warm and self.counters.updates <= cfg.bc_warmstart_steps + cfg.critic_only_updates:
            if self.counters.updates % cfg.policy_delay == 0:  # the critic's target follows it; the actor waits
                torch_ops.lerp_(*self._critic_target_pair, cfg.tau)
            return metrics
        if warm or self.counters.updates % cfg.policy_delay == 0:
            pi = self.actor(obs)
            if warm:
                actor_loss = F.mse_loss(pi, action)
                metrics["bc_loss"] = actor_loss.detach()
            else:
                actor_loss = self.actor_objective(obs, action, pi, batch.n_offline, metrics)
            torch_ops.zero_grad(self.actor_optimizer)
            # Gradients for the actor only: the critic's weight gradients are never computed.
            actor_loss.backward(inputs=self._actor_params)
            torch_ops.adam_step(self.actor_optimizer)
            self.counters.actor_updates += 1
            self.soft_update_targets()
        return metrics

    def critic_penalty(self, obs: torch.Tensor, next_obs: torch.Tensor, q: torch.Tensor, batch: Batch,
                       metrics: dict[str, torch.Tensor]) -> torch.Tensor | None:
        """A term added to the critic's loss (None: none). Cal-QL's conservative term (`flightrl.agents.calql`)."""
        return None

    def actor_objective(self, obs: torch.Tensor, action: torch.Tensor, pi: torch.Tensor, n_offline: int,
                        metrics: dict[str, torch.Tensor]) -> torch.Tensor:
        """The actor's loss after the warm start: −Q1(s, π(s)), plus the Q-filtered imitation of the batch's
        first ``n_offline`` (recorded) rows with ``bc_weight``. TD3+BC (`flightrl.agents.td3bc`) replaces it."""
        q_pi = self.critic(obs, pi, heads=1)[0]  # Q1 only, as in TD3: (B,)
        actor_loss = -q_pi.mean()
        metrics["actor_loss"] = actor_loss.detach()
        if self.config.bc_weight > 0 and n_offline:  # imitate the recorded actions the critic prefers
            imitation, metrics["bc_loss"], metrics["bc_accepted"] = imitation_term(
                self.critic, obs, action, pi, q_pi, n_offline, self.config.bc_weight)
            actor_loss = actor_loss + imitation
        return actor_loss

    def soft_update_targets(self) -> None:
        """θ_target ← θ_target + τ (θ − θ_target) for every parameter, in one call."""
        torch_ops.lerp_(self._target_params, self._online_params, self.config.tau)

    # ---- saving ----------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit-exactly: networks, optimizers, noise, RNGs, counters.

        Tensors stay tensors; everything else is JSON-ready (see `flightrl.train.checkpoint`).
        """
        return {
            "kind": self.KIND,
            "dims": {"obs_dim": self.obs_dim, "act_dim": self.act_dim,
                     "action_low": self.action_low, "action_high": self.action_high},
            "config": self.config.to_dict(),
            **{name: getattr(self, name).state_dict() for name in (*self.NETWORKS, *self.OPTIMIZERS)},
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
        for name in self.NETWORKS:
            getattr(self, name).load_state_dict(state[name])
        # Optimizers keep the tensors they are given: copy them, or two agents would share moments.
        for name in self.OPTIMIZERS:
            getattr(self, name).load_state_dict(copy.deepcopy(state[name]))
        self.noise.load_state_dict(state["noise"])
        self.rng.bit_generator.state = state["rng"]
        self.torch_rng.set_state(state["torch_rng"])
        self.counters = _Counters(**state["counters"])

    def init_from(self, other: DDPGAgent) -> None:
        """Transfer learning (``flightrl train --init RUN_DIR``, and ``--finetune``): start from ``other``'s
        networks and targets, keeping this agent's fresh optimizers, noise, RNGs and counters.

        ``other`` may be of another kind with the same network sizes (a TD3+BC or IQL policy continued by
        TD3): a target network it does not have starts as a copy of its online network, and a critic it does
        not have (a DAgger student's, continued by RL) starts fresh; any other network it lacks (IQL's value
        network, from a DDPG run) is a CheckpointError."""
        problems = describe_mismatch(self.state_dict(), other.state_dict(), same_kind=False)
        fresh = [] if "critic" in other.NETWORKS else [name for name in self.NETWORKS if name.startswith("critic")]
        missing = [name for name in self.NETWORKS
                   if name not in other.NETWORKS and not name.endswith("_target") and name not in fresh]
        if missing:
            problems.append(f"a {other.KIND} policy has no {' or '.join(missing)} network")
        if problems:
            raise CheckpointError(f"the initial policy does not fit this agent: {'; '.join(problems)}",
                                  where="--init", fix="start from a run with the same observation and network sizes")
        for name in (n for n in self.NETWORKS if n not in fresh):
            source = name if name in other.NETWORKS else name.removesuffix("_target")
            getattr(self, name).load_state_dict(getattr(other, source).state_dict())

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> DDPGAgent:
        """A new agent built from the saved dims and config, then restored."""
        dims = state["dims"]
        agent = cls(dims["obs_dim"], dims["act_dim"], AgentConfig.from_dict(state["config"]),
                    action_low=dims["action_low"], action_high=dims["action_high"])
        agent.load_state_dict(state)
        return agent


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

    Shapes: ``obs``, ``action``, ``pi`` (B, ·); ``q_pi`` (B,), the actor's Q1 values.
    """
    with torch.no_grad():
        q_recorded = critic(obs[:k], action[:k], heads=1)[0]
    bc, accepted = q_filtered_bc(pi[:k], action[:k], q_recorded, q_pi[:k].detach())
    return weight * q_pi.detach().abs().mean() * bc, bc.detach(), accepted


def describe_mismatch(expected: dict[str, Any], saved: dict[str, Any], *, same_kind: bool = True) -> list[str]:
    """What differs between two agents' structure (algorithm, dims, hidden sizes, critic heads, LayerNorm);
    ``same_kind=False`` allows another algorithm's agent (``--init``). A state without ``kind`` is DDPG's
    (saved before the offline algorithms)."""
    problems = []
    if same_kind and expected.get("kind", "ddpg") != saved.get("kind", "ddpg"):
        problems.append(f"algorithm {saved.get('kind', 'ddpg')} saved, {expected.get('kind', 'ddpg')} here")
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


__all__ = ["AgentConfig", "DDPGAgent", "GaussianNoise", "NonFiniteBatchError", "OrnsteinUhlenbeckNoise",
           "check_finite", "describe_mismatch", "q_filtered_bc"]
