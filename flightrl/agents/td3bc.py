"""TD3+BC (Fujimoto & Gu 2021, "A Minimalist Approach to Offline Reinforcement Learning"): TD3 whose actor
also clones the recorded actions, so that it can learn from a fixed dataset without drifting to actions the
data never tried.

Reading order: the actor loss (`td3bc_actor_loss`), then `TD3BCAgent`: `flightrl.agents.ddpg.DDPGAgent`
(TD3's twin critics, target smoothing and delayed actor; `AgentConfig`'s settings) with this actor loss in
place of DDPG's. The critic update is TD3's, unchanged.

The actor loss on a batch of B rows whose first K are recorded (A action components)::

    λ   = α / mean_B |Q1(s, π(s))|                 (a scale: no gradient flows through it)
    L_π = −λ · mean_B Q1(s, π(s))  +  (1 / (B·A)) · Σ_{K recorded rows} Σ_A (π(s) − a)²

Offline only (``flightrl train --algo td3bc --offline-only``) every row is recorded (K = B), and the second
term is the paper's code's ``F.mse_loss(π(s), a)``. Online (``--finetune``) the online rows add nothing
to it, so the cloning fades with the recorded share of the batch (``--offline-ratio``,
``--offline-ratio-decay-steps``) and TD3+BC becomes TD3 once the recording has left the mix. ``α = 0``
(``--td3bc-alpha 0``) is plain behaviour cloning (the critic still learns; the actor ignores it).

The paper's optional state normalisation is not done: flightrl's observations are scaled to about [−1, 1]
by design (docs/DESIGN.md, Observation vector).
"""

from __future__ import annotations

import torch

from flightrl.agents.ddpg import DDPGAgent


def td3bc_actor_loss(q_pi: torch.Tensor, pi: torch.Tensor, recorded: torch.Tensor, k: int, alpha: float
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """TD3+BC's actor loss (above) and its two terms, detached: (loss, −λ·mean Q, cloning term).

    ``q_pi`` (B,): Q1(s, π(s)); ``pi`` and ``recorded`` (B, A): the actor's and the batch's actions, of which
    the first ``k`` rows are recorded.
    """
    lam = alpha / q_pi.detach().abs().mean().clamp_min(1e-8)
    rl = -lam * q_pi.mean()
    bc = (pi[:k] - recorded[:k]).square().sum() / pi.numel()
    return rl + bc, rl.detach(), bc.detach()


class TD3BCAgent(DDPGAgent):
    """TD3 with TD3+BC's actor loss; everything else (acting, critic, saving, ``--init``) is `DDPGAgent`'s."""

    KIND = "td3bc"

    def actor_objective(self, obs: torch.Tensor, action: torch.Tensor, pi: torch.Tensor, n_offline: int,
                        metrics: dict[str, torch.Tensor]) -> torch.Tensor:
        q_pi = self.critic(obs, pi, heads=1)[0]  # Q1 only, as in TD3: (B,)
        loss, metrics["actor_loss"], metrics["bc_loss"] = td3bc_actor_loss(q_pi, pi, action, n_offline,
                                                                            self.config.td3bc_alpha)
        return loss


__all__ = ["TD3BCAgent", "td3bc_actor_loss"]
