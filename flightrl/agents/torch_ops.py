"""The one place flightrl calls torch's private ops: a fast Adam step and a one-call soft update.

`DDPGAgent.update` steps two small Adam optimizers and moves its target networks every actor
update. torch's public calls for these spend more Python time than the kernels themselves take
on networks this size, so the fast path calls the kernels directly: ``torch._fused_adam_`` (and
``torch._foreach_add_`` for the step counts) instead of ``optimizer.step()``, and
``torch._foreach_lerp_`` instead of one ``lerp_`` per tensor. Private ops may change or vanish
in any torch release, so the fast path is used only where it is known to give the public path's
numbers to the bit: a torch version inside `KNOWN_TORCH` (the project's pin) that has all three
ops. Anywhere else every call goes through torch's public API: the same numbers, a little slower.

`FAST_PATH` says which path is active; `select_path` chooses it (once, at import). Tests set
``FAST_PATH`` to force either path.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence

import torch

KNOWN_TORCH = ((2, 7), (2, 12))
"""[lowest, first unknown) torch (major, minor) whose private ops the fast path matches bit for bit;
the same range as pyproject.toml's ``torch>=2.7,<2.12`` (a test keeps them in step)."""
PRIVATE_OPS = ("_fused_adam_", "_foreach_add_", "_foreach_lerp_")
"""The private torch functions the fast path calls."""


def torch_version(version: str) -> tuple[int, int] | None:
    """(major, minor) of a torch version string such as ``"2.11.0+cu130"``; None if unreadable."""
    match = re.match(r"(\d+)\.(\d+)", str(version))
    return (int(match[1]), int(match[2])) if match else None


def fast_path_available(version: str | None = None) -> bool:
    """True if torch ``version`` (default: the installed one) is in `KNOWN_TORCH` and the
    installed torch has every one of `PRIVATE_OPS`."""
    parsed = torch_version(torch.__version__ if version is None else version)
    low, high = KNOWN_TORCH
    return parsed is not None and low <= parsed < high and all(hasattr(torch, name) for name in PRIVATE_OPS)


def select_path(version: str | None = None) -> bool:
    """Set `FAST_PATH` from `fast_path_available` (``version``: pretend torch is that one) and return it."""
    global FAST_PATH
    FAST_PATH = fast_path_available(version)
    return FAST_PATH


FAST_PATH: bool = fast_path_available()
"""True: `adam_step` and `lerp_` call torch's private kernels; False: torch's public API."""


def adam(params: Iterable[torch.nn.Parameter], lr: float) -> torch.optim.Adam:
    """Adam with one fused kernel for all parameters where torch has it (CPU since 2.4)."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # older torch or a device without a fused kernel
        return torch.optim.Adam(params, lr=lr, foreach=True)


def zero_grad(optimizer: torch.optim.Optimizer) -> None:
    """``optimizer.zero_grad(set_to_none=True)`` without its wrappers (profiler, dynamo guards)."""
    for group in optimizer.param_groups:
        for p in group["params"]:
            p.grad = None


def adam_step(optimizer: torch.optim.Adam) -> None:
    """``optimizer.step()``; on the fast path, for the fused Adam of `adam`, straight to its kernel.

    torch's step spends ~50-100 µs of Python per call on bookkeeping that a fixed training loop
    does not need (its profiler and hook wrapper, grouping tensors by device, lazy state checks):
    more than the kernel itself takes for small networks. The fast path makes exactly the two
    calls torch's fused path makes (step counts + 1, then ``torch._fused_adam_``), so the numbers
    are the same to the bit. Whatever it does not cover (the first step, which creates the state;
    a parameter without gradient; several groups; AMSGrad; a non-fused optimizer) goes through
    ``optimizer.step()``, as does every step when `FAST_PATH` is off.
    """
    group = optimizer.param_groups[0]
    params = group["params"]
    grads = [p.grad for p in params]
    states = [optimizer.state.get(p) for p in params]
    plain = (FAST_PATH and len(optimizer.param_groups) == 1 and group["fused"] and not group["amsgrad"]
             and not group.get("decoupled_weight_decay", False))
    if not (plain and all(states) and all(g is not None for g in grads)):
        optimizer.step()
        return
    steps = [state["step"] for state in states]
    torch._foreach_add_(steps, 1)
    beta1, beta2 = group["betas"]
    torch._fused_adam_(params, grads, [state["exp_avg"] for state in states],
                       [state["exp_avg_sq"] for state in states], [], steps, amsgrad=False, lr=group["lr"],
                       beta1=beta1, beta2=beta2, weight_decay=group["weight_decay"], eps=group["eps"],
                       maximize=group["maximize"], grad_scale=None, found_inf=None)


@torch.no_grad()
def lerp_(targets: Sequence[torch.Tensor], sources: Sequence[torch.Tensor], weight: float) -> None:
    """``t ← t + weight·(s − t)`` for each pair, in place, outside autograd (the soft target update):
    one ``torch._foreach_lerp_`` on the fast path, else ``lerp_`` tensor by tensor (the same kernel)."""
    if FAST_PATH:
        torch._foreach_lerp_(targets, sources, weight)
        return
    for target, source in zip(targets, sources, strict=True):
        target.lerp_(source, weight)


__all__ = ["FAST_PATH", "KNOWN_TORCH", "adam", "adam_step", "fast_path_available", "lerp_", "select_path",
           "torch_version", "zero_grad"]
