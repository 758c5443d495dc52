"""`flightrl train --algo dagger`: the student flies, the full-state oracle labels every state it visits, and the
student regresses on the labels (DAgger; the agent is `flightrl.agents.dagger`).

The loop is `flightrl train`'s own (`flightrl.train.train._train_ddpg`) with two changes: the action stored with
each transition is the teacher's label (`OracleTeacher.labels`), not the one flown, and the teacher flies the
warm-up (``--learning-starts``; DAgger's first iteration, β = 1) where DDPG flies at random; after it the
student flies its own deterministic actions (β = 0), so its mistakes are in the data with the teacher's
answer to them. The recording is not mixed in: its actions are the recorded pilot's, not the teacher's.

With ``--residual BASE`` the student learns the correction on top of the tuned base that makes the oracle's
command, ``(oracle − base) / scale`` clipped to the residual's range, and flies base + scale × its output.
"""

from __future__ import annotations

import numpy as np

from flightrl.agents.oracle import FullStateOracle
from flightrl.train.residual import ResidualVectorEnv


class OracleTeacher:
    """Labels for the training envs' current states (`labels`, before each step): the full-state oracle's action,
    or with a residual env the residual that, added to the base's command, gives it."""

    def __init__(self, envs):
        self.envs = envs
        self.residual = isinstance(envs, ResidualVectorEnv)
        self.oracle = FullStateOracle()
        self.oracle.attach(envs.envs if self.residual else envs)

    def labels(self) -> np.ndarray:
        """(num_envs, 2) in [−1, 1]: what the teacher would command now (the oracle reads the world, not the obs)."""
        target = self.oracle.act(None)
        if not self.residual:
            return target
        return np.clip((target - self.envs.base_action()) / self.envs.scale, -1.0, 1.0).astype(np.float32)


__all__ = ["OracleTeacher"]
