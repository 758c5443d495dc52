"""torch_ops: the fast path (torch's private kernels) gives the public path's numbers to the bit,
and an unknown torch, or one without the private ops, gets the public path."""

from __future__ import annotations

import copy
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch

from flightrl.agents import torch_ops
from flightrl.agents.buffers import Batch
from flightrl.agents.config import cleanrl_ddpg
from flightrl.agents.ddpg import DDPGAgent


@pytest.fixture
def restore_path():
    """Put `torch_ops.FAST_PATH` back however a test changed it."""
    before = torch_ops.FAST_PATH
    yield
    torch_ops.FAST_PATH = before


@pytest.fixture
def step_calls(monkeypatch):
    """How many times ``torch.optim.Adam.step`` (the public call) ran."""
    calls = {"step": 0}
    public_step = torch.optim.Adam.step

    def counted(self, *args, **kwargs):
        calls["step"] += 1
        return public_step(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.Adam, "step", counted)
    return calls


def train_small_network(fast: bool | None, steps: int = 6) -> tuple[torch.nn.Module, torch.optim.Adam]:
    """A few Adam steps of a small MLP through `torch_ops.adam_step` on the chosen path (None: the
    selected one), with a state reload half way (the fast path must use the reloaded state tensors)."""
    if fast is not None:
        torch_ops.FAST_PATH = fast
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(5, 16), torch.nn.ReLU(), torch.nn.Linear(16, 2))
    optimizer = torch_ops.adam(net.parameters(), lr=1e-2)
    data = torch.Generator().manual_seed(1)
    for i in range(steps):
        x, y = torch.randn(32, 5, generator=data), torch.randn(32, 2, generator=data)
        torch_ops.zero_grad(optimizer)
        torch.nn.functional.mse_loss(net(x), y).backward()
        torch_ops.adam_step(optimizer)
        if i == steps // 2:  # new state tensors (a copy: torch's load keeps the tensors it is given)
            optimizer.load_state_dict(copy.deepcopy(optimizer.state_dict()))
    return net, optimizer


def test_installed_torch_takes_the_fast_path():
    assert torch_ops.fast_path_available()
    assert torch_ops.FAST_PATH


def test_known_range_is_pyprojects_torch_pin():
    pyproject = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    (pin,) = [d for d in pyproject["project"]["dependencies"] if re.match(r"torch\b", d)]
    (low, high) = torch_ops.KNOWN_TORCH
    assert pin.replace(" ", "") == f"torch>={low[0]}.{low[1]},<{high[0]}.{high[1]}"


def test_adam_fast_and_public_paths_agree_bit_for_bit(restore_path, step_calls):
    fast_net, fast_opt = train_small_network(fast=True)
    assert step_calls["step"] == 1  # only the first step (it creates the state) went through torch's step
    public_net, public_opt = train_small_network(fast=False)
    assert step_calls["step"] == 1 + 6
    for a, b in zip(fast_net.parameters(), public_net.parameters(), strict=True):
        assert torch.equal(a, b)
    fast_state, public_state = fast_opt.state_dict()["state"], public_opt.state_dict()["state"]
    assert fast_state.keys() == public_state.keys() and len(fast_state) == 4
    for key, state in public_state.items():
        for moment in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(fast_state[key][moment], state[moment])
    assert int(public_state[0]["step"]) == 6


def test_adam_step_leaves_a_parameter_without_gradient_to_torch(restore_path, step_calls):
    _, optimizer = train_small_network(fast=True)
    params = optimizer.param_groups[0]["params"]
    for p in params:
        p.grad = torch.ones_like(p)
    params[1].grad = None
    before = params[1].detach().clone()
    torch_ops.adam_step(optimizer)
    assert step_calls["step"] == 2  # torch's own step, which skips that parameter
    assert torch.equal(params[1], before) and int(optimizer.state[params[0]]["step"]) == 7


def test_lerp_fast_path_equals_per_tensor_lerp(restore_path):
    gen = torch.Generator().manual_seed(0)
    shapes = [(16, 5), (16,), (2, 16, 1), (1, 1, 7)]
    targets = [torch.randn(s, generator=gen) for s in shapes]
    sources = [torch.randn(s, generator=gen) for s in shapes]
    for tau in (0.005, 0.25, 0.75):  # lerp's two formulas: weight below and above 0.5
        fast, public = [t.clone() for t in targets], [t.clone() for t in targets]
        torch_ops.FAST_PATH = True
        torch_ops.lerp_(fast, sources, tau)
        torch_ops.FAST_PATH = False
        torch_ops.lerp_(public, sources, tau)
        for f, p, t, s in zip(fast, public, targets, sources, strict=True):
            assert torch.equal(f, p)
            assert torch.equal(p, torch.lerp(t, s, tau))
            torch.testing.assert_close(p, t + tau * (s - t))


def test_lerp_updates_parameters_in_place_outside_autograd(restore_path):
    online = torch.nn.Linear(3, 2)
    target = copy.deepcopy(online).requires_grad_(False)
    with torch.no_grad():
        for p in online.parameters():
            p.add_(1.0)
    for fast in (True, False):
        torch_ops.FAST_PATH = fast
        before = [t.clone() for t in target.parameters()]
        torch_ops.lerp_(list(target.parameters()), list(online.parameters()), 0.5)
        for t, b, o in zip(target.parameters(), before, online.parameters(), strict=True):
            assert torch.equal(t, torch.lerp(b, o.detach(), 0.5)) and t.grad_fn is None


@pytest.mark.parametrize("version", ["2.12.0", "3.0.0+cpu", "2.6.0", "1.13.1", "nightly"])
def test_an_unknown_torch_version_selects_the_public_path(version, restore_path, step_calls, monkeypatch):
    assert torch_ops.select_path(version) is False and torch_ops.FAST_PATH is False
    train_small_network(fast=None)
    assert step_calls["step"] == 6  # every step through optimizer.step()
    target = torch.zeros(3)
    with monkeypatch.context() as patch:
        patch.setattr(torch, "_foreach_lerp_", None)  # the public soft update must not call it
        torch_ops.lerp_([target], [torch.ones(3)], 0.5)
    assert torch.equal(target, torch.full((3,), 0.5))
    assert torch_ops.select_path(torch.__version__) is True  # the installed torch: back to the fast path


@pytest.mark.parametrize("name", torch_ops.PRIVATE_OPS)
def test_a_missing_private_op_selects_the_public_path(name, monkeypatch):
    monkeypatch.delattr(torch, name)
    assert not torch_ops.fast_path_available()
    assert not torch_ops.fast_path_available("2.11.0")


def test_torch_version_parsing():
    assert torch_ops.torch_version("2.11.0+cu130") == (2, 11)
    assert torch_ops.torch_version("2.7.1") == (2, 7)
    assert torch_ops.torch_version("2.12.0.dev20260101") == (2, 12)
    assert torch_ops.torch_version("nightly") is None


def test_ddpg_agent_learns_the_same_on_both_paths(restore_path):
    """TD3 with LayerNorm and target smoothing, several actor updates: the agent's whole state
    (networks, targets, Adam moments) is the same whichever path did the arithmetic."""
    config = cleanrl_ddpg(hidden=(16, 16), twin_critics=True, critic_layernorm=True, policy_noise=0.2, policy_delay=2)
    states = []
    for fast in (True, False):
        torch_ops.FAST_PATH = fast
        agent, rng = DDPGAgent(3, 2, config), np.random.default_rng(0)
        for _ in range(8):
            agent.update(Batch(obs=rng.normal(size=(32, 3)).astype(np.float32),
                               action=rng.uniform(-1, 1, (32, 2)).astype(np.float32),
                               reward=rng.normal(size=32).astype(np.float32),
                               next_obs=rng.normal(size=(32, 3)).astype(np.float32),
                               discount=np.full(32, 0.99, np.float32)))
        states.append(agent.state_dict())
    fast, public = states
    for name in ("actor", "critic", "actor_target", "critic_target"):
        for key, value in public[name].items():
            assert torch.equal(fast[name][key], value), (name, key)
    for name in ("actor_optimizer", "critic_optimizer"):
        for key, state in public[name]["state"].items():
            for moment, value in state.items():
                assert torch.equal(fast[name]["state"][key][moment], value), (name, key, moment)
