"""The learning algorithms by name: ``flightrl train --algo`` builds one, a saved state's ``kind`` rebuilds it.

Every agent is a `flightrl.agents.ddpg.DDPGAgent` (the same ``act``, ``update(batch)``, ``state_dict``,
``init_from``): the training loop, checkpoints, evaluation and export take any of them.
"""

from __future__ import annotations

from typing import Any

from flightrl.agents.calql import CalQLAgent
from flightrl.agents.config import AgentConfig
from flightrl.agents.dagger import DAggerAgent
from flightrl.agents.ddpg import DDPGAgent
from flightrl.agents.iql import IQLAgent
from flightrl.agents.td3bc import TD3BCAgent
from flightrl.errors import CheckpointError

AGENTS: dict[str, type[DDPGAgent]] = {"ddpg": DDPGAgent, "td3bc": TD3BCAgent, "iql": IQLAgent, "calql": CalQLAgent,
                                     "dagger": DAggerAgent}
"""the classes of `flightrl.agents.config.ALGOS`, in its order (a test holds them equal)"""


def agent_class(kind: str) -> type[DDPGAgent]:
    """The agent class of ``kind`` (an ``--algo`` choice, or the ``kind`` a saved state names)."""
    if kind not in AGENTS:
        raise CheckpointError(f"unknown agent kind {kind!r}", where="agent state",
                              fix=f"this flightrl knows {', '.join(AGENTS)}; upgrade it to read this run")
    return AGENTS[kind]


def make_agent(algo: str, obs_dim: int, act_dim: int, config: AgentConfig) -> DDPGAgent:
    """A fresh agent of ``algo`` (``--algo``)."""
    return agent_class(algo)(obs_dim, act_dim, config)


def agent_from_state(state: dict[str, Any]) -> DDPGAgent:
    """The agent a `DDPGAgent.state_dict` (of any kind) describes, restored; a state without ``kind`` is DDPG's."""
    return agent_class(state.get("kind", "ddpg")).from_state_dict(state)


__all__ = ["AGENTS", "agent_class", "agent_from_state", "make_agent"]
