"""The networks of DDPG/TD3: a deterministic actor and a (twin) Q critic; and IQL's state value.

The actor is a plain MLP so that it exports to ONNX and to numpy weights unchanged
(`flightrl.train.export`). The critic is an *ensemble*: its Q heads (one for DDPG, two for TD3's
twin critics) keep their weights stacked as ``(num_q, in, out)`` tensors and run together in one
batched matrix multiply per layer, instead of one small matmul per head.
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


class Critic(nn.Module):
    """(obs, action) → Q values of shape (num_q, B): ``num_q`` = 2 for TD3's twin critics.

    ``layernorm`` adds LayerNorm after every hidden layer (RLPD: keeps Q bounded when training on
    offline data with a high update-to-data ratio). Head h is ensemble member h, so that the
    first heads (TD3's actor needs only Q1) are the first members: a slice, no copy.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256),
                 num_q: int = 1, layernorm: bool = False):
        super().__init__()
        self.num_q = num_q
        sizes = [obs_dim + act_dim, *hidden]
        self.hidden = nn.ModuleList(EnsembleLinear(num_q, a, b) for a, b in zip(sizes[:-1], sizes[1:], strict=True))
        self.norms = nn.ModuleList(EnsembleLayerNorm(num_q, b) for b in hidden) if layernorm else None
        self.q = EnsembleLinear(num_q, sizes[-1], 1)

    def forward(self, obs: torch.Tensor, action: torch.Tensor, heads: int | None = None) -> torch.Tensor:
        """Q values (heads, B) of the first ``heads`` heads (all by default; TD3's actor needs only Q1)."""
        heads = heads or self.num_q
        x = torch.cat([obs, action], dim=-1)  # (B, obs_dim + act_dim)
        batch = x.shape[0]
        x = x.expand(heads, *x.shape)  # every head sees the same input: a view, no copy
        for i, layer in enumerate(self.hidden):
            x = layer(x, heads)
            if self.norms is not None:
                x = self.norms[i](x, heads)
            # In place: a fresh (heads, B, width) buffer per layer costs more than the ReLU itself
            # on CPU, and the matmul's (or LayerNorm's) backward needs only its inputs.
            x = F.relu(x, inplace=True)
        return self.q(x, heads).view(heads, batch)


class Value(nn.Module):
    """obs → V(s) of shape (B,): IQL's state-value network (an MLP with ReLU, LayerNorm after each hidden layer
    with ``layernorm``, as the critic's)."""

    def __init__(self, obs_dim: int, hidden: Sequence[int] = (256, 256), layernorm: bool = False):
        super().__init__()
        sizes = [obs_dim, *hidden]
        layers: list[nn.Module] = []
        for a, b in zip(sizes[:-1], sizes[1:], strict=True):
            layers += [nn.Linear(a, b), *([nn.LayerNorm(b)] if layernorm else []), nn.ReLU()]
        self.net = nn.Sequential(*layers, nn.Linear(sizes[-1], 1))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs).squeeze(-1)
