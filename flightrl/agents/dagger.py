"""DAgger with a privileged teacher (Ross, Gordon & Bagnell 2011; "learning by cheating", Chen et al. 2019): the
student is an actor of the observation alone, trained by regression on the actions a teacher that reads the
replay world's true state would take in the states the student itself visits.

Reading order: `DAggerAgent.update` (one regression step), then the loop that labels the student's own flying
(`flightrl.train.dagger`). The teacher is the full-state oracle (`flightrl.agents.oracle`): it knows the target's
next position, the airframe's drift and the gust schedule, which no onboard controller does; the student learns
the action that is best on average given what it sees (the regression's minimiser is the teacher's action's mean
given the student's input). The student is an ordinary actor (the same network as DDPG's): it is validated,
evaluated, exported and flown as one, and needs nothing privileged once trained.

No critic and no reward: the batch's ``action`` column holds the teacher's labels, and the loss is
``mean (π(s) − a_teacher)²``: an update is the actor's step alone, without TD3's critic steps.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from flightrl.agents import torch_ops
from flightrl.agents.buffers import Batch
from flightrl.agents.ddpg import DDPGAgent, check_finite


class DAggerAgent(DDPGAgent):
    """The actor of `DDPGAgent` (its acting, saving and export) trained by regression on teacher labels."""

    KIND = "dagger"
    NETWORKS = ("actor", "actor_target")
    OPTIMIZERS = ("actor_optimizer",)

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._actor_target_params = list(self.actor_target.parameters())  # loading a state copies into these

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One Adam step on ``mean (π(s) − a)²``, ``a`` the batch's teacher labels. Returns ``bc_loss``."""
        check_finite(batch)
        obs, label = (torch.from_numpy(batch.obs).to(self.device), torch.from_numpy(batch.action).to(self.device))
        loss = F.mse_loss(self.actor(obs), label)
        torch_ops.zero_grad(self.actor_optimizer)
        loss.backward()
        torch_ops.adam_step(self.actor_optimizer)
        self.counters.updates += 1
        self.counters.actor_updates += 1
        self.soft_update_targets()
        return {"bc_loss": loss.detach()}

    def soft_update_targets(self) -> None:
        """The actor's target follows it (unused by the regression; kept so a DAgger policy continues as DDPG's)."""
        torch_ops.lerp_(self._actor_target_params, self._actor_params, self.config.tau)


__all__ = ["DAggerAgent"]
