"""Checkpoints a killed run resumes from bit-exactly.

The files are named in `flightrl.train.run_dir` (``checkpoints/step-<n>/``: model.safetensors,
state.json, buffer-<name>.npz; ``checkpoints/latest``; ``best/``).

Crash safety: a checkpoint is written into ``ckpt-<n>.tmp/``, renamed into place with
``os.replace`` once complete, and only then does ``latest`` move to it (itself replaced
atomically). A crash at any point leaves ``latest`` naming a whole checkpoint.

A *policy* (`save_policy` / `load_policy`) is the agent alone, no buffers or loop state: what
evaluation and export need. ``best/`` is one, rewritten by the training loop whenever validation
improves (SB3's EvalCallback keeps the same). `load_policy(run_dir, "best")` falls back to the
latest checkpoint for a run that has no ``best/`` yet.

What "everything" means: the agent (`DDPGAgent.state_dict`, or a TD3+BC or IQL agent's: its ``kind`` picks the
class on load), the replay buffers, the torch
global RNG, any RNGs of the caller (numpy Generators, torch Generators, or an env's RNG state as
a JSON-ready dict) and the caller's counters (env steps, episodes...). Restoring them all and
running on gives the same weights as a run that was never interrupted (tests/test_checkpoint.py).
"""

from __future__ import annotations

import functools
import json
import os
import shutil
from dataclasses import asdict, dataclass, field, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from flightrl.agents.buffers import ReplayBuffer
from flightrl.agents.ddpg import DDPGAgent, describe_mismatch
from flightrl.agents.registry import agent_from_state
from flightrl.errors import CheckpointError, reason
from flightrl.fileio import write_text_atomic
from flightrl.train.run_dir import BEST_DIR as BEST
from flightrl.train.run_dir import LATEST_FILE as LATEST
from flightrl.train.run_dir import (
    MODEL_FILE,
    STATE_FILE,
    buffer_file,
    checkpoints_dir,
    latest_checkpoint,
    policy_folder,
)

FORMAT_VERSION = 2
"""1: the loop's state as the loop kept it then; 2: the loop's state objects (`flightrl.train.loop`) and the
split agent config. A format-1 policy (best/, or the agent of a checkpoint) still loads."""


@dataclass
class Checkpoint:
    """A loaded checkpoint: the restored agent and buffers plus what the training loop saved."""

    path: Path
    step: int
    agent: DDPGAgent
    buffers: dict[str, ReplayBuffer] = field(default_factory=dict)
    rngs: dict[str, Any] = field(default_factory=dict)  # as passed to save: Generators restored, dicts as saved
    counters: dict[str, Any] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)  # the run's config, as a dict


def save_checkpoint(run_dir: str | os.PathLike, agent: DDPGAgent, buffers: dict[str, ReplayBuffer] | None = None,
                    rngs: dict[str, Any] | None = None, counters: dict[str, Any] | None = None,
                    config: Any = None, *, step: int | None = None, keep_last: int | None = 2) -> Path:
    """Write a complete checkpoint and point ``latest`` at it; returns its folder.

    ``step`` defaults to ``counters["step"]``, else the agent's update count. ``config`` is the
    run's config (a dataclass or a dict), saved for the record. ``keep_last`` older checkpoints
    are kept (None keeps all).
    """
    counters = dict(counters or {})
    step = int(step if step is not None else counters.get("step", agent.counters.updates))
    root = checkpoints_dir(run_dir)
    root.mkdir(parents=True, exist_ok=True)
    tmp, final = root / f"ckpt-{step}.tmp", root / f"step-{step}"
    shutil.rmtree(tmp, ignore_errors=True)  # left by an earlier crash
    tmp.mkdir()
    try:
        tensors: dict[str, torch.Tensor] = {}
        state = {
            "format": FORMAT_VERSION,
            "step": step,
            "agent": _split_tensors(agent.state_dict(), "agent", tensors),
            "rngs": _save_rngs({"torch_global": torch.get_rng_state(), **(rngs or {})}, tensors),
            "counters": counters,
            "config": _as_dict(config),
            "buffers": sorted(buffers or {}),
        }
        save_file(tensors, tmp / MODEL_FILE)
        (tmp / STATE_FILE).write_text(json.dumps(state, indent=1))
        for name, buffer in (buffers or {}).items():
            buffer.save(tmp / buffer_file(name))
        if final.exists():  # the same step saved again: the new one wins
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    write_text_atomic(root / LATEST, final.name)  # last: only now does the new checkpoint count
    if keep_last is not None:
        for old in sorted(_steps(root))[:-keep_last]:
            if old != step:
                shutil.rmtree(root / f"step-{old}", ignore_errors=True)
    return final


def _damaged_is_a_checkpoint_error(load):
    """``load`` with what a damaged (but parseable) state.json or tensor file makes the restore raise, a key
    or value or shape that is not the saver's, turned into a one-line CheckpointError (issue 17)."""

    @functools.wraps(load)
    def wrapper(run_dir, *args, **kwargs):
        try:
            return load(run_dir, *args, **kwargs)
        except (KeyError, ValueError, TypeError, IndexError, AttributeError, RuntimeError, OverflowError) as err:
            raise CheckpointError(f"the checkpoint's files are damaged ({reason(err)})",
                                  where=run_dir, fix="restore the run folder, or train again") from err

    return wrapper


@_damaged_is_a_checkpoint_error
def load_checkpoint(run_dir: str | os.PathLike, agent: DDPGAgent | None = None, *,
                    obs_dim: int | None = None, act_dim: int | None = None,
                    restore_torch_rng: bool = True, load_buffers: bool = True) -> Checkpoint:
    """Restore the latest checkpoint of ``run_dir``.

    With ``agent``, its weights and state are replaced in place (its dims and network sizes must
    match: CheckpointError says what differs); without, a new agent is built from the saved
    config. ``obs_dim``/``act_dim`` check the saved agent fits an env. The torch global RNG is
    set back too (``restore_torch_rng``). ``load_buffers=False`` skips the replay buffers (evaluation
    and export need only the agent).
    """
    path = latest_checkpoint(run_dir)
    state, tensors = _read(path, fix="the file is damaged; delete this checkpoint folder and checkpoints/latest, "
                                     "or train again")
    agent = _restore_agent(path, state, tensors, agent, obs_dim, act_dim)
    rngs = _load_rngs(state["rngs"], tensors)
    torch_global = rngs.pop("torch_global")
    if restore_torch_rng:
        torch.set_rng_state(torch_global)
    names = state["buffers"] if load_buffers else []
    buffers = {name: ReplayBuffer.load(path / buffer_file(name)) for name in names}
    return Checkpoint(path=path, step=state["step"], agent=agent, buffers=buffers, rngs=rngs,
                      counters=state["counters"], config=state["config"])


# ---- policies: the agent alone (best/), for evaluation and export ------------------------------------


@dataclass
class Policy:
    """A trained agent as evaluation and export load it, and where it came from."""

    agent: DDPGAgent
    which: str  # "best" or "latest": what was actually loaded (a run without best/ gives "latest")
    step: int  # env steps trained when it was saved
    path: Path
    meta: dict[str, Any] = field(default_factory=dict)  # best/: the validation that chose it

    def describe(self) -> str:
        text = f"{self.which} policy ({self.path}, env step {self.step}"
        if "total_error_m" in self.meta:
            text += f", validation total error {self.meta['total_error_m']:.1f} m per episode"
        return text + ")"


def save_policy(run_dir: str | os.PathLike, agent: DDPGAgent, meta: dict[str, Any], *, name: str = BEST) -> Path:
    """Write ``RUN_DIR/<name>/`` (the agent's tensors and ``meta``) so that a crash never leaves it half-written.

    The folder is written as ``<name>.tmp/``; the previous one steps aside as ``<name>.old/`` and
    the new one moves in with ``os.replace``. Linux cannot swap two folders in one rename, so a
    crash between the two renames leaves only ``<name>.old/``, complete: `load_policy` reads it then.
    """
    run_dir = Path(run_dir)
    final, tmp, old = run_dir / name, run_dir / f"{name}.tmp", run_dir / f"{name}.old"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        tensors: dict[str, torch.Tensor] = {}
        state = {"format": FORMAT_VERSION, "kind": "policy", "step": int(meta.get("env_step", 0)),
                 "agent": _split_tensors(agent.state_dict(), "agent", tensors), "meta": meta}
        save_file(tensors, tmp / MODEL_FILE)
        (tmp / STATE_FILE).write_text(json.dumps(state, indent=1))
        if final.exists():
            shutil.rmtree(old, ignore_errors=True)
            os.replace(final, old)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    shutil.rmtree(old, ignore_errors=True)
    return final


@_damaged_is_a_checkpoint_error
def load_policy(run_dir: str | os.PathLike, which: str = BEST, *, obs_dim: int | None = None,
                act_dim: int | None = None) -> Policy:
    """The agent of ``RUN_DIR/best/`` (``which="best"``) or of the latest checkpoint (``"latest"``).

    ``best`` falls back to the latest checkpoint when the run has no ``best/`` yet (a run from
    before best/ existed, or one killed before its first validation); `Policy.which` says what was
    loaded. A ``best/`` that cannot be read is a CheckpointError, never a silent fallback. The torch
    global RNG is left alone (loading a policy must not change a caller's random sequence).
    """
    path, which = policy_folder(run_dir, which)
    if which == LATEST:
        ckpt = load_checkpoint(run_dir, obs_dim=obs_dim, act_dim=act_dim, restore_torch_rng=False,
                               load_buffers=False)
        return Policy(agent=ckpt.agent, which=LATEST, step=ckpt.step, path=ckpt.path)
    fix = (f"delete {path} to use the latest checkpoint (or pass --checkpoint latest); "
           "training on with --resume writes it again at the next better validation")
    state, tensors = _read(path, fix=fix)
    if state.get("kind") != "policy" or "meta" not in state:
        raise CheckpointError("best/ does not hold a flightrl policy", where=path, fix=fix)
    agent = _restore_agent(path, state, tensors, None, obs_dim, act_dim)
    return Policy(agent=agent, which=BEST, step=state["step"], path=path, meta=state["meta"])


# ---- plumbing: tensors apart from JSON, RNG states, atomic files -----------------------------


def _read(path: Path, *, fix: str) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """state.json and model.safetensors of a checkpoint or policy folder; CheckpointError when damaged."""
    try:
        state = json.loads((path / STATE_FILE).read_text())
        tensors = load_file(path / MODEL_FILE)
    except (OSError, ValueError, SafetensorError) as err:  # missing file, bad JSON, truncated tensors
        raise CheckpointError(f"cannot read {path.name}/: {err}", where=path, fix=fix) from err
    if not isinstance(state, dict) or "agent" not in state:
        raise CheckpointError(f"{STATE_FILE} holds no agent", where=path / STATE_FILE, fix=fix)
    return state, tensors


def _restore_agent(path: Path, state: dict[str, Any], tensors: dict[str, torch.Tensor], agent: DDPGAgent | None,
                   obs_dim: int | None, act_dim: int | None) -> DDPGAgent:
    """The saved agent, into ``agent`` in place or a new one; CheckpointError when sizes differ."""
    try:
        agent_state = _join_tensors(state["agent"], tensors)
        saved = agent_state["dims"]
    except KeyError as err:  # a tensor or field named in state.json is missing from the files
        raise CheckpointError(f"checkpoint is incomplete: {err} is missing", where=path,
                              fix="the files are damaged; train again or restore the folder") from err
    wanted = {"obs_dim": obs_dim, "act_dim": act_dim}
    problems = [f"{key} {saved[key]} saved, {value} expected" for key, value in wanted.items()
                if value is not None and value != saved[key]]
    if agent is not None:
        problems += describe_mismatch(agent.state_dict(), agent_state)
    if problems:
        raise CheckpointError(f"checkpoint is from another config: {'; '.join(problems)}", where=path,
                              fix="use the same observation/action sizes and network sizes, or train a new run")
    if agent is None:
        return agent_from_state(agent_state)  # DDPG, TD3+BC or IQL: the state's kind says
    agent.load_state_dict(agent_state)
    return agent


def _split_tensors(tree: Any, prefix: str, tensors: dict[str, torch.Tensor]) -> Any:
    """``tree`` as JSON, each tensor replaced by {"__tensor__": key} and stored in ``tensors``.

    Dicts with integer keys (optimizer states) are kept as {"__int_keys__": [[k, v], ...]}.
    """
    if isinstance(tree, torch.Tensor):
        tensors[prefix] = tree.detach().cpu().contiguous().clone()
        return {"__tensor__": prefix}
    if isinstance(tree, dict):
        if tree and all(isinstance(k, int) for k in tree):
            return {"__int_keys__": [[k, _split_tensors(v, f"{prefix}.{k}", tensors)] for k, v in tree.items()]}
        return {k: _split_tensors(v, f"{prefix}.{k}", tensors) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return [_split_tensors(v, f"{prefix}.{i}", tensors) for i, v in enumerate(tree)]
    return tree


def _join_tensors(tree: Any, tensors: dict[str, torch.Tensor]) -> Any:
    """The inverse of `_split_tensors`."""
    if isinstance(tree, dict):
        if set(tree) == {"__tensor__"}:
            return tensors[tree["__tensor__"]]
        if set(tree) == {"__int_keys__"}:
            return {int(k): _join_tensors(v, tensors) for k, v in tree["__int_keys__"]}
        return {k: _join_tensors(v, tensors) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_join_tensors(v, tensors) for v in tree]
    return tree


def _save_rngs(rngs: dict[str, Any], tensors: dict[str, torch.Tensor]) -> dict[str, Any]:
    saved = {}
    for name, rng in rngs.items():
        if isinstance(rng, np.random.Generator):
            saved[name] = {"kind": "numpy", "state": rng.bit_generator.state}
        elif isinstance(rng, torch.Generator):
            tensors[f"rng.{name}"] = rng.get_state()
            saved[name] = {"kind": "torch_generator", "device": str(rng.device)}
        elif isinstance(rng, torch.Tensor):  # a torch RNG state (torch.get_rng_state())
            tensors[f"rng.{name}"] = rng.clone()
            saved[name] = {"kind": "torch_state"}
        else:  # an env's RNG state or any JSON-ready value
            saved[name] = {"kind": "json", "state": rng}
    return saved


def _load_rngs(saved: dict[str, Any], tensors: dict[str, torch.Tensor]) -> dict[str, Any]:
    rngs = {}
    for name, entry in saved.items():
        kind = entry["kind"]
        if kind == "numpy":
            bit_generator = getattr(np.random, entry["state"]["bit_generator"])()
            bit_generator.state = entry["state"]
            rngs[name] = np.random.Generator(bit_generator)
        elif kind == "torch_generator":
            rngs[name] = torch.Generator(device=entry["device"])
            rngs[name].set_state(tensors[f"rng.{name}"])
        elif kind == "torch_state":
            rngs[name] = tensors[f"rng.{name}"]
        else:
            rngs[name] = entry["state"]
    return rngs


def _as_dict(config: Any) -> Any:
    if config is None or isinstance(config, dict):
        return config or {}
    if hasattr(config, "to_dict"):
        return config.to_dict()
    if is_dataclass(config):
        return json.loads(json.dumps(asdict(config), default=str))
    raise TypeError(f"config must be a dataclass or a dict, not {type(config).__name__}")


def _steps(root: Path) -> list[int]:
    return [int(p.name.removeprefix("step-")) for p in root.glob("step-*") if p.name.removeprefix("step-").isdigit()]
