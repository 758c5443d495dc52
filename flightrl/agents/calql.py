"""Cal-QL (Nakamoto et al. 2023, "Cal-QL: Calibrated Offline RL Pre-Training for Efficient Online
Fine-Tuning"): conservative Q-learning (CQL, Kumar et al. 2020) whose push-down stops at the recorded
behaviour's own value, so that the critic stays on the scale of real returns and fine-tuning online does not
first have to unlearn an over-pessimistic critic.

One critic update on a batch (s, a, r, s', d) with the Monte Carlo return G(s, a) of each row (the discounted
sum of the rewards that followed, to its episode's end: `flightrl.agents.buffers.ReplayBuffer.returns_to_go`),
N = ``cql_samples``, A action components::

    TD      L_TD  = Σ_i mean (r + d · min_j Q̄_j(s', π̄(s') + ε) − Q_i(s, a))²        (TD3's, `DDPGAgent`)
    sample  a_u ~ U[−1, 1]^A,  a_π ~ N(π(s), σ²),  a_π' ~ N(π(s'), σ²)      N of each, σ = ``cql_sigma``
    bound   Q_i(s, a_π) ← max(Q_i(s, a_π), G),  Q_i(s, a_π') ← max(Q_i(s, a_π'), G)   (Cal-QL)
    gap     g_i   = log Σ exp(Q_i(s, a_x) − log p(a_x)) − log 3N − Q_i(s, a)       over the 3N samples
    loss    L_Q   = L_TD + α · Σ_i mean g_i                                        (α = ``cql_alpha``)

The samples are importance-weighted by their proposal's density p (uniform: 2^−A; Gaussian: its density at the
sample), as in the authors' code (the constant log 3N, which changes no gradient, makes g read as a difference of
Q values), whose actor is a tanh-Gaussian. flightrl's actors are deterministic (they
export and evaluate as DDPG's do): the Gaussian of fixed spread ``cql_sigma`` around π plays that policy's part,
and the actor maximises Q1(s, π(s)) (TD3's actor; no entropy term, no cloning term). Without the bound
(``calql_bound`` off) this is CQL. Online (``--finetune``) the same update goes on, as the paper's does: an
online row gets its return once its episode has ended; until then it has none and is not bounded.
"""

from __future__ import annotations

import math

import torch

from flightrl.agents.buffers import Batch
from flightrl.agents.ddpg import DDPGAgent


def conservative_gap(q_data: torch.Tensor, q_samples: torch.Tensor, log_density: torch.Tensor) -> torch.Tensor:
    """(heads, B): the importance-sampled logsumexp of Q over the sampled actions minus Q of the recorded action.

    ``q_data`` (heads, B); ``q_samples`` (heads, B, S) the Q of S sampled actions per state, already bounded;
    ``log_density`` (B, S) the log density of each sample under its proposal.
    """
    weighted = q_samples - log_density
    return torch.logsumexp(weighted, dim=-1) - math.log(q_samples.shape[-1]) - q_data


def gaussian_log_density(x: torch.Tensor, mean: torch.Tensor, sigma: float) -> torch.Tensor:
    """log N(x; mean, σ²I), summed over the last dimension."""
    return (-0.5 * ((x - mean) / sigma).square() - math.log(sigma) - 0.5 * math.log(2 * math.pi)).sum(dim=-1)


class CalQLAgent(DDPGAgent):
    """TD3's networks and critic update plus the conservative term (module docstring); the actor maximises Q1."""

    KIND = "calql"
    WANTS_RETURNS = True

    def critic_penalty(self, obs: torch.Tensor, next_obs: torch.Tensor, q: torch.Tensor, batch: Batch,
                       metrics: dict[str, torch.Tensor]) -> torch.Tensor | None:
        cfg = self.config
        if cfg.cql_alpha == 0:
            return None
        b, n, a = obs.shape[0], cfg.cql_samples, self.act_dim
        low, high, sigma = self.action_low, self.action_high, cfg.cql_sigma * self.action_scale
        with torch.no_grad():  # the proposals: the actor is not trained through this term
            means = torch.stack([self.actor(obs), self.actor(next_obs)], dim=1)  # (B, 2, A)
            uniform = low + (high - low) * torch.rand((b, n, a), generator=self.torch_rng, device=self.device)
            noise = torch.randn((b, 2, n, a), generator=self.torch_rng, device=self.device)
            around = (means[:, :, None] + sigma * noise).clamp(low, high).reshape(b, 2 * n, a)
            log_density = torch.cat([torch.full((b, n), -a * math.log(high - low), device=self.device),
                                     gaussian_log_density(around, means.repeat_interleave(n, dim=1), sigma)], dim=1)
        actions = torch.cat([uniform, around], dim=1)  # (B, 3N, A)
        states = obs[:, None].expand(b, 3 * n, obs.shape[-1])
        q_samples = self.critic(states.reshape(b * 3 * n, -1), actions.reshape(b * 3 * n, a)).reshape(-1, b, 3 * n)
        if cfg.calql_bound and batch.return_to_go is not None:
            # Cal-QL: a policy action's Q counts at least the return the data's own behaviour got from there
            # (none for a row whose episode is still running: NaN)
            bound = torch.as_tensor(batch.return_to_go, device=self.device).nan_to_num(nan=-torch.inf)
            policy = torch.arange(3 * n, device=self.device) >= n  # the samples around π(s) and π(s')
            q_samples = torch.where(policy, torch.maximum(q_samples, bound[None, :, None]), q_samples)
        gap = conservative_gap(q, q_samples, log_density)
        metrics["cql_gap"] = gap.detach().mean()
        return cfg.cql_alpha * gap.mean() * gap.shape[0]  # summed over heads, as the TD loss is

    def actor_objective(self, obs: torch.Tensor, action: torch.Tensor, pi: torch.Tensor, n_offline: int,
                        metrics: dict[str, torch.Tensor]) -> torch.Tensor:
        actor_loss = -self.critic(obs, pi, heads=1)[0].mean()
        metrics["actor_loss"] = actor_loss.detach()
        return actor_loss


__all__ = ["CalQLAgent", "conservative_gap", "gaussian_log_density"]
