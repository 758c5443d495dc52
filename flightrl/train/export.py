"""The trained actor for onboard computers: as ONNX, or as plain numpy weights.

- `export_onnx`: the actor network as an ONNX graph (opset 17, any batch size), for
  onnxruntime / TensorRT on the drone's companion computer.
- `export_numpy` + `NumpyPolicy`: the same MLP as a handful of arrays in an ``.npz`` and a
  20-line numpy forward pass, for machines where neither torch nor onnxruntime is installed.
  This module imports torch only inside the export functions, so
  ``from flightrl.train.export import NumpyPolicy`` stays numpy-only.

Both take a `DDPGAgent` or a run folder: its best policy (``RUN_DIR/best/``, else the latest
checkpoint), or the latest checkpoint with ``checkpoint="latest"``.
"""

from __future__ import annotations

import copy
import json
import os
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from flightrl.fileio import atomic_open, atomic_path

if TYPE_CHECKING:
    from flightrl.agents.ddpg import DDPGAgent

ONNX_OPSET = 17
NUMPY_FORMAT = "flightrl-actor-mlp-v1"


def _agent(run_dir_or_agent, checkpoint: str = "best") -> DDPGAgent:
    from flightrl.agents.ddpg import DDPGAgent
    from flightrl.train.checkpoint import load_policy

    if isinstance(run_dir_or_agent, DDPGAgent):
        return run_dir_or_agent
    return load_policy(run_dir_or_agent, checkpoint).agent


def export_onnx(run_dir_or_agent, path: str | os.PathLike, *, opset: int = ONNX_OPSET,
                checkpoint: str = "best") -> Path:
    """Write the actor as ONNX: input ``obs`` (batch, obs_dim) float32 → output ``action`` (batch, act_dim).

    ``checkpoint`` ("best" or "latest") picks the policy when a run folder is given.
    """
    import onnx
    import torch

    agent = _agent(run_dir_or_agent, checkpoint)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    actor = copy.deepcopy(agent.actor).cpu().eval()  # a copy: the agent keeps its device
    dummy = torch.zeros(1, agent.obs_dim)
    with atomic_path(path) as tmp:
        # the TorchScript exporter is deprecated in favour of dynamo (which needs onnxscript)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(actor, (dummy,), str(tmp), dynamo=False, opset_version=opset,
                              input_names=["obs"], output_names=["action"],
                              dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}})
        model = onnx.load(str(tmp))
        onnx.helper.set_model_props(model, {"producer": "flightrl", "obs_dim": str(agent.obs_dim),
                                            "act_dim": str(agent.act_dim),
                                            "action_range": f"{agent.action_low},{agent.action_high}"})
        onnx.checker.check_model(model)
        onnx.save(model, str(tmp))
    return path


def export_numpy(run_dir_or_agent, path: str | os.PathLike, *, checkpoint: str = "best") -> Path:
    """Write the actor's layers as ``w<i>`` (in, out) and ``b<i>`` arrays plus the action scale."""
    agent = _agent(run_dir_or_agent, checkpoint)
    policy = NumpyPolicy.from_actor_arrays({k: v.detach().cpu().numpy() for k, v in agent.actor.state_dict().items()})
    arrays = {"action_scale": policy.action_scale, "action_bias": policy.action_bias}
    for i, (w, b) in enumerate(zip(policy.weights, policy.biases, strict=True)):
        arrays[f"w{i}"], arrays[f"b{i}"] = w, b
    meta = {"format": NUMPY_FORMAT, "layers": len(policy.weights), "hidden_activation": "relu", "output": "tanh",
            "obs_dim": agent.obs_dim, "act_dim": agent.act_dim}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta)), **arrays)
    return path


class NumpyPolicy:
    """The exported actor, numpy only: ``NumpyPolicy.load("actor.npz").act(obs)``."""

    def __init__(self, weights: list[np.ndarray], biases: list[np.ndarray], action_scale: np.ndarray,
                 action_bias: np.ndarray):
        self.weights, self.biases = weights, biases
        self.action_scale, self.action_bias = action_scale, action_bias
        self.obs_dim, self.act_dim = weights[0].shape[0], weights[-1].shape[1]

    @classmethod
    def load(cls, path: str | os.PathLike) -> NumpyPolicy:
        from flightrl.errors import CheckpointError

        path = Path(path)
        if not path.is_file():
            raise CheckpointError("exported policy not found", where=path, fix="run `flightrl export RUN_DIR --npz FILE`")
        with np.load(path) as data:
            meta = json.loads(str(data["meta"])) if "meta" in data else {}
            if meta.get("format") != NUMPY_FORMAT:
                raise CheckpointError(f"not a flightrl numpy policy (format {meta.get('format')!r})", where=path,
                                      fix="export it again with `flightrl export`")
            n = meta["layers"]
            return cls([data[f"w{i}"] for i in range(n)], [data[f"b{i}"] for i in range(n)],
                       data["action_scale"], data["action_bias"])

    @classmethod
    def from_actor_arrays(cls, arrays: dict[str, np.ndarray], prefix: str = "") -> NumpyPolicy:
        """The actor from its state-dict arrays (`flightrl.agents.networks.Actor`: ``hidden.<i>.weight``,
        ``hidden.<i>.bias``, ``mu.*``, ``action_scale``, ``action_bias``), keys after ``prefix``."""
        names = [f"{prefix}hidden.{i}" for i in range(sum(k.startswith(f"{prefix}hidden.") for k in arrays) // 2)]
        names.append(f"{prefix}mu")
        weights = [np.ascontiguousarray(arrays[f"{n}.weight"].T) for n in names]  # x @ w, as numpy writes it
        biases = [np.array(arrays[f"{n}.bias"]) for n in names]
        return cls(weights, biases, np.array(arrays[f"{prefix}action_scale"]), np.array(arrays[f"{prefix}action_bias"]))

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions for (N, obs_dim) → (N, act_dim), or (obs_dim,) → (act_dim,); float32."""
        x = np.asarray(obs, dtype=np.float32)
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            x = np.maximum(x @ w + b, 0.0)
        x = np.tanh(x @ self.weights[-1] + self.biases[-1])
        return (x * self.action_scale + self.action_bias).astype(np.float32)


def onnx_max_error(run_dir_or_agent, path: str | os.PathLike, *, samples: int = 256, seed: int = 0,
                   checkpoint: str = "best") -> float:
    """Largest |onnxruntime − torch| action difference on random observations (a parity check)."""
    import onnxruntime

    agent = _agent(run_dir_or_agent, checkpoint)
    obs = np.random.default_rng(seed).normal(size=(samples, agent.obs_dim)).astype(np.float32)
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    (onnx_action,) = session.run(["action"], {"obs": obs})
    return float(np.abs(onnx_action - agent.act(obs)).max())


def load_saved_actor(run_dir: str | os.PathLike, which: str = "best", *, obs_dim: int | None = None
                     ) -> tuple[NumpyPolicy, str, int]:
    """A run's saved actor as a `NumpyPolicy`, read without torch: (policy, "best" | "latest", env step).

    What ``flightrl eval`` and the viewer fly: the same numpy forward pass `export_numpy` ships for
    onboard use, so evaluating a run never pays for importing torch. Its actions equal the torch
    actor's to float32 rounding (~1e-7), so a rollout's errors agree to ~1e-6 m.
    """
    from safetensors import SafetensorError
    from safetensors.numpy import load_file

    from flightrl.errors import CheckpointError, reason
    from flightrl.train import run_dir as names

    folder, which = names.policy_folder(run_dir, which)
    fix = ("delete it to use the latest checkpoint (or pass --checkpoint latest)" if which == "best"
           else "the files are damaged; train again or restore the folder")
    try:
        state = json.loads((folder / names.STATE_FILE).read_text())
        policy = NumpyPolicy.from_actor_arrays(load_file(folder / names.MODEL_FILE), prefix="agent.actor.")
        step = int(state["step"])
    except (OSError, ValueError, KeyError, TypeError, SafetensorError) as err:
        raise CheckpointError(f"cannot read the policy in {folder.name}/: {reason(err)}", where=folder, fix=fix) from err
    if obs_dim is not None and policy.obs_dim != obs_dim:
        raise CheckpointError(f"the saved actor takes {policy.obs_dim} inputs, {obs_dim} expected", where=folder,
                              fix="evaluate it with the run's own config (obs_delta, policy_memory, policy_drift, "
                                  "policy_history), or train a new run")
    return policy, which, step
