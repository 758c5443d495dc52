"""The two networks of DDPG/TD3: a deterministic actor and a (twin) Q critic.

The actor is a plain MLP so that it exports to ONNX and to numpy weights unchanged
(`flightrl.train.export`). The critic is an *ensemble*: its Q heads (one for DDPG, two for TD3's
twin critics) keep their weights stacked as ``(num_q, in, out)`` tensors and run together in one
batched matrix multiply per layer, instead of one small matmul per head.

The same trick trains several seeds at once (`flightrl.agents.ddpg.MultiSeedDDPG`): `EnsembleActor`
holds one actor per seed, and ``Critic(num_seeds=S)`` one critic (with its heads) per seed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


class Actor(nn.Module):
    """obs → action: MLP with ReLU, then ``tanh`` scaled into [action_low, action_high]."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256),
                 action_low: float | Sequence[float] = -1.0, action_high: float | Sequence[float] = 1.0):
        super().__init__()
        sizes = [obs_dim, *hidden]
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:], strict=True))
        self.mu = nn.Linear(sizes[-1], act_dim)
        low = torch.as_tensor(action_low, dtype=torch.float32).expand(act_dim)
        high = torch.as_tensor(action_high, dtype=torch.float32).expand(act_dim)
        # Buffers, not parameters: saved with the weights, never trained, exported as constants.
        self.register_buffer("action_scale", (high - low) / 2)
        self.register_buffer("action_bias", (high + low) / 2)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs
        for layer in self.hidden:
            x = F.relu(layer(x), inplace=True)  # in place: nn.Linear's backward needs its input, not its output
        return torch.tanh(self.mu(x)) * self.action_scale + self.action_bias


def _first_members(stacked: torch.Tensor, first: int | None) -> torch.Tensor:
    """The first ``first`` members of a stacked parameter; the parameter itself when that is all of
    them. (A slice, even a full one, costs its backward a zero-filled gradient plus a copy.)"""
    return stacked if first is None or first >= stacked.shape[0] else stacked[:first]


class EnsembleLinear(nn.Module):
    """``num`` independent linear layers applied at once: (num, B, in) → (num, B, out).

    ``first`` runs only the first ``first`` members (the weights are sliced, a view)."""

    def __init__(self, num: int, in_features: int, out_features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(num, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(num, 1, out_features))
        # The same initialisation as nn.Linear (uniform ±1/sqrt(fan_in) for weight and bias).
        bound = 1.0 / math.sqrt(in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor, first: int | None = None) -> torch.Tensor:
        weight, bias = _first_members(self.weight, first), _first_members(self.bias, first)
        return torch.baddbmm(bias, x, weight)


class EnsembleLayerNorm(nn.Module):
    """LayerNorm over the features with a separate gain and offset for each ensemble member."""

    def __init__(self, num: int, features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(num, 1, features))
        self.bias = nn.Parameter(torch.zeros(num, 1, features))

    def forward(self, x: torch.Tensor, first: int | None = None) -> torch.Tensor:
        if first == 1 or self.weight.shape[0] == 1:  # one member (DDPG's critic, TD3's Q1 for the actor)
            return F.layer_norm(x, x.shape[-1:], self.weight[0, 0], self.bias[0, 0])
        weight = _first_members(self.weight, first).flatten(1)  # (members, features)
        bias = _first_members(self.bias, first).flatten(1)
        # One F.layer_norm per member, gain and offset included: its kernel normalises and scales
        # in one pass, forward and backward. Normalising all members at once and then scaling with
        # an ensemble-wide addcmul computes the same numbers, but that addcmul's backward costs
        # three full-size multiplies and two reductions (measured: ~13% of a whole TD3+LayerNorm update).
        members = zip(x.unbind(0), weight.unbind(0), bias.unbind(0), strict=True)
        return torch.stack([F.layer_norm(xm, xm.shape[-1:], w, b) for xm, w, b in members])


class EnsembleActor(nn.Module):
    """``num`` independent `Actor` networks (one per seed): (num, B, obs_dim) → (num, B, act_dim).

    `load_member` / `member_into` copy one member from / into a plain `Actor` (whose nn.Linear
    weights are stored transposed, as (out, in))."""

    def __init__(self, num: int, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256),
                 action_low: float = -1.0, action_high: float = 1.0):
        super().__init__()
        sizes = [obs_dim, *hidden, act_dim]
        self.layers = nn.ModuleList(EnsembleLinear(num, a, b) for a, b in zip(sizes[:-1], sizes[1:], strict=True))
        self.action_scale = (action_high - action_low) / 2
        self.action_bias = (action_high + action_low) / 2

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs
        for layer in self.layers[:-1]:
            x = F.relu(layer(x), inplace=True)  # in place: one activation buffer fewer per layer
        return torch.tanh(self.layers[-1](x)) * self.action_scale + self.action_bias

    def _linears(self, actor: Actor) -> list[nn.Linear]:
        return [*actor.hidden, actor.mu]

    @torch.no_grad()
    def load_member(self, i: int, actor: Actor) -> None:
        for ens, lin in zip(self.layers, self._linears(actor), strict=True):
            ens.weight[i].copy_(lin.weight.T)
            ens.bias[i, 0].copy_(lin.bias)

    @torch.no_grad()
    def member_into(self, i: int, actor: Actor) -> None:
        for ens, lin in zip(self.layers, self._linears(actor), strict=True):
            lin.weight.copy_(ens.weight[i].T)
            lin.bias.copy_(ens.bias[i, 0])


class Critic(nn.Module):
    """(obs, action) → Q values of shape (num_q, B): ``num_q`` = 2 for TD3's twin critics.

    ``layernorm`` adds LayerNorm after every hidden layer (RLPD: keeps Q bounded when training on
    offline data with a high update-to-data ratio).

    ``num_seeds`` = S > 1 holds S independent critics (one per seed) as one ensemble: inputs
    (S, B, ·) → Q values (num_q, S, B). Members are ordered head-major (member h·S + s is head h of
    seed s), so that the Q1 heads of all seeds are the first S members: a slice, no copy.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256),
                 num_q: int = 1, layernorm: bool = False, num_seeds: int = 1):
        super().__init__()
        self.num_q, self.num_seeds = num_q, num_seeds
        members = num_q * num_seeds
        sizes = [obs_dim + act_dim, *hidden]
        self.hidden = nn.ModuleList(EnsembleLinear(members, a, b) for a, b in zip(sizes[:-1], sizes[1:], strict=True))
        self.norms = nn.ModuleList(EnsembleLayerNorm(members, b) for b in hidden) if layernorm else None
        self.q = EnsembleLinear(members, sizes[-1], 1)

    def forward(self, obs: torch.Tensor, action: torch.Tensor, heads: int | None = None) -> torch.Tensor:
        """Q values (heads, B), or (heads, S, B) for S seeds, of the first ``heads`` heads (all by
        default; TD3's actor needs only Q1)."""
        heads = heads or self.num_q
        x = torch.cat([obs, action], dim=-1)
        *seeds, batch, features = x.shape  # seeds: [] for one critic, [S] for S seeds
        # Every head sees the same input: expand is a view (the reshape copies only for S seeds × 2 heads).
        x = x.expand(heads, *x.shape).reshape(heads * self.num_seeds, batch, features)
        members = heads * self.num_seeds
        for i, layer in enumerate(self.hidden):
            x = layer(x, members)
            if self.norms is not None:
                x = self.norms[i](x, members)
            # In place: a fresh (members, B, width) buffer per layer costs more than the ReLU itself
            # on CPU, and the matmul's (or LayerNorm's) backward needs only its inputs.
            x = F.relu(x, inplace=True)
        return self.q(x, members).view(heads, *seeds, batch)
