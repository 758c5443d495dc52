"""IQL, Implicit Q-Learning (Kostrikov, Nair & Levine 2021, "Offline Reinforcement Learning with Implicit
Q-Learning"): offline RL that never evaluates an action the data did not take.

Instead of maximising Q over actions (which, offline, finds the actions the critic has never seen and
over-values), IQL fits a state value V(s) to an upper expectile of Q(s, a) over the recorded actions, backs Q
up through V(s'), and extracts the policy by imitating the recorded actions weighted by their advantage.

One update on a batch (s, a, r, s', d), d = γ^k or 0 after a termination (the n-step discount of
`flightrl.agents.buffers.Batch`), Q̄ the target critic, A action components::

    1. value    u   = min_i Q̄_i(s, a) − V(s)
                L_V = mean |τ − 1(u < 0)| · u²                         (expectile τ, ``iql_expectile``)
    2. actor    w   = min(exp(β · (min_i Q̄_i(s, a) − V(s))), w_max)  (V after step 1; ``iql_beta``, ``iql_max_weight``)
                L_π = mean w · Σ_A (π(s) − a)²
    3. critic   L_Q = Σ_i mean (r + d · V(s') − Q_i(s, a))²
    4. targets  Q̄  ← Q̄ + τ_polyak · (Q − Q̄)                          (``tau``)

in the order of the authors' code. Step 2 is advantage-weighted regression for flightrl's deterministic
actor: a Gaussian policy of fixed spread whose log-likelihood is the squared error up to a constant, so the
actor exports and evaluates as DDPG's does (`flightrl.train.export`). Every update trains all three
networks (``policy_delay`` is not used); the value network has the critic's widths and LayerNorm
(``hidden``, ``critic_layernorm``) and learning rate (``critic_lr``).

`IQLAgent` is `flightrl.agents.ddpg.DDPGAgent` for acting (the actor plus exploration noise, online),
saving and ``--init``, with its own networks (no actor target; a value network) and this update. Online
(``--finetune``) it goes on with the same update on batches mixing recorded and new transitions, as the
paper's fine-tuning does.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F

from flightrl.agents import torch_ops
from flightrl.agents.buffers import Batch
from flightrl.agents.config import AgentConfig
from flightrl.agents.ddpg import DDPGAgent, check_finite
from flightrl.agents.networks import Value


def expectile_loss(u: torch.Tensor, expectile: float) -> torch.Tensor:
    """mean |τ − 1(u < 0)| · u²: the asymmetric squared error whose minimiser is the τ-expectile (τ = 0.5: the mean)."""
    weight = torch.where(u < 0, 1.0 - expectile, expectile)
    return (weight * u.square()).mean()


def awr_weights(advantage: torch.Tensor, beta: float, max_weight: float) -> torch.Tensor:
    """min(exp(β · A), w_max): how much the actor imitates each recorded action."""
    return torch.exp(beta * advantage).clamp(max=max_weight)


class IQLAgent(DDPGAgent):
    """Actor, twin critic and its target, value network, their optimizers; exploration noise and counters."""

    KIND = "iql"
    NETWORKS = ("actor", "critic", "critic_target", "value")
    OPTIMIZERS = ("actor_optimizer", "critic_optimizer", "value_optimizer")

    def __init__(self, obs_dim: int, act_dim: int, config: AgentConfig | None = None, *,
                 action_low: float = -1.0, action_high: float = 1.0):
        super().__init__(obs_dim, act_dim, config, action_low=action_low, action_high=action_high)
        cfg = self.config
        del self.actor_target  # the actor regresses on recorded actions: nothing bootstraps from it
        with torch.random.fork_rng(devices=[]):  # seeded apart from the actor's and critic's draws
            torch.manual_seed(cfg.seed + 1)
            self.value = Value(obs_dim, cfg.hidden, cfg.critic_layernorm).to(self.device)
        self.value_optimizer = torch_ops.adam(self.value.parameters(), cfg.critic_lr)
        self._online_params = list(self.critic.parameters())  # the soft update moves the critic's target only
        self._target_params = list(self.critic_target.parameters())

    @property
    def in_warmstart(self) -> bool:
        """Never: IQL's actor is a (weighted) cloning of the recorded actions from its first update."""
        return False

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One IQL step (value, actor, critic, target; the module docstring); returns 0-d tensors: ``value_loss``,
        ``actor_loss``, ``critic_loss``, ``q_mean``. Raises `NonFiniteBatchError` before any step on NaN or Inf."""
        check_finite(batch)
        cfg = self.config
        obs, action, reward, next_obs, discount = self.tensors(batch)

        # ---- 1. value: V(s) towards the τ-expectile of the target critic's min Q(s, a) over recorded actions ----
        with torch.no_grad():
            q_target = self.critic_target(obs, action).amin(dim=0)  # (B,)
        value_loss = expectile_loss(q_target - self.value(obs), cfg.iql_expectile)
        self._step(self.value_optimizer, value_loss, self.value.parameters())

        # ---- 2. actor: imitate the recorded actions, weighted by exp(β · advantage) ----
        with torch.no_grad():
            weight = awr_weights(q_target - self.value(obs), cfg.iql_beta, cfg.iql_max_weight)
            target_q = torch.addcmul(reward, discount, self.value(next_obs))  # for step 3: r + d · V(s')
        actor_loss = (weight * (self.actor(obs) - action).square().sum(dim=-1)).mean()
        self._step(self.actor_optimizer, actor_loss, self._actor_params)

        # ---- 3. critic: regress every Q head on r + d · V(s') (no max over actions anywhere) ----
        q = self.critic(obs, action)  # (num_q, B)
        critic_loss = F.mse_loss(q, target_q.expand_as(q)) * q.shape[0]  # sum over heads, mean over batch
        self._step(self.critic_optimizer, critic_loss, self.critic.parameters())

        # ---- 4. the critic's target moves towards it ----
        self.soft_update_targets()
        self.counters.updates += 1
        self.counters.actor_updates += 1
        return {"value_loss": value_loss.detach(), "actor_loss": actor_loss.detach(),
                "critic_loss": critic_loss.detach(), "q_mean": q.detach().mean(), "adv_weight_mean": weight.mean()}

    @staticmethod
    def _step(optimizer: torch.optim.Adam, loss: torch.Tensor, params: Any) -> None:
        torch_ops.zero_grad(optimizer)
        loss.backward(inputs=list(params))
        torch_ops.adam_step(optimizer)


__all__ = ["IQLAgent", "awr_weights", "expectile_loss"]
