"""Export: ONNX and numpy actors give the torch actor's actions; the CLI reads a run folder."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import onnx
import onnxruntime
import pytest
import torch

from flightrl.agents.buffers import Batch
from flightrl.agents.config import cleanrl_ddpg
from flightrl.agents.ddpg import DDPGAgent
from flightrl.cli import main
from flightrl.train.checkpoint import save_checkpoint, save_policy
from flightrl.train.export import NumpyPolicy, export_numpy, export_onnx

OBS_DIM, ACT_DIM = 11, 2  # the gimbal env's sizes


@pytest.fixture(scope="module")
def trained_agent():
    """An agent moved away from its initialisation by a few updates, with a non-unit action range."""
    agent = DDPGAgent(OBS_DIM, ACT_DIM, cleanrl_ddpg(hidden=(64, 48), policy_delay=1, actor_lr=1e-2),
                      action_low=-2.0, action_high=1.0)
    rng = np.random.default_rng(0)
    for _ in range(5):
        agent.update(Batch(obs=rng.normal(size=(64, OBS_DIM)).astype(np.float32),
                           action=rng.uniform(-2, 1, (64, ACT_DIM)).astype(np.float32),
                           reward=rng.normal(size=64).astype(np.float32),
                           next_obs=rng.normal(size=(64, OBS_DIM)).astype(np.float32),
                           discount=np.full(64, 0.99, np.float32)))
    return agent


def observations(n: int, seed: int = 1) -> np.ndarray:
    return (3 * np.random.default_rng(seed).normal(size=(n, OBS_DIM))).astype(np.float32)


def test_onnx_actor_matches_torch_for_any_batch_size(trained_agent, tmp_path):
    path = export_onnx(trained_agent, tmp_path / "actor.onnx")
    model = onnx.load(str(path))
    assert max(op.version for op in model.opset_import if op.domain in ("", "ai.onnx")) >= 17
    assert {p.key: p.value for p in model.metadata_props}["obs_dim"] == str(OBS_DIM)
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    for n in (1, 37, 512):
        obs = observations(n, seed=n)
        (action,) = session.run(["action"], {"obs": obs})
        expected = trained_agent.act(obs)
        assert action.shape == (n, ACT_DIM)
        np.testing.assert_allclose(action, expected, atol=1e-5, rtol=0)
    assert trained_agent.act(observations(512)).min() < -1.0  # the [-2, 1] range really is exported


def test_numpy_policy_matches_torch(trained_agent, tmp_path):
    policy = NumpyPolicy.load(export_numpy(trained_agent, tmp_path / "actor.npz"))
    obs = observations(300)
    np.testing.assert_allclose(policy.act(obs), trained_agent.act(obs), atol=1e-5, rtol=0)
    np.testing.assert_allclose(policy.act(obs[0]), trained_agent.act(obs[0]), atol=1e-5, rtol=0)
    assert (policy.obs_dim, policy.act_dim) == (OBS_DIM, ACT_DIM)


def test_numpy_policy_runs_without_torch(trained_agent, tmp_path):
    path = export_numpy(trained_agent, tmp_path / "actor.npz")
    obs = observations(4)
    np.save(tmp_path / "obs.npy", obs)
    script = (
        "import sys, numpy as np\n"
        "from flightrl.train.export import NumpyPolicy\n"
        f"a = NumpyPolicy.load({str(path)!r}).act(np.load({str(tmp_path / 'obs.npy')!r}))\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
        f"np.save({str(tmp_path / 'out.npy')!r}, a)\n"
    )
    subprocess.run([sys.executable, "-c", script], check=True, cwd=str(tmp_path.parent), env=_env())
    np.testing.assert_allclose(np.load(tmp_path / "out.npy"), trained_agent.act(obs), atol=1e-5)


def _env():
    import os
    from pathlib import Path

    env = dict(os.environ)
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[1])
    return env


def test_export_cli_reads_the_latest_checkpoint(trained_agent, tmp_path, capsys):
    run_dir = tmp_path / "run"
    save_checkpoint(run_dir, trained_agent, step=5)
    onnx_path, npz_path = tmp_path / "out" / "actor.onnx", tmp_path / "out" / "actor.npz"
    assert main(["export", str(run_dir), "--onnx", str(onnx_path), "--npz", str(npz_path)]) == 0
    printed = capsys.readouterr().out
    assert "max |onnx - torch|" in printed and "latest policy" in printed  # no best/: the latest checkpoint
    obs = observations(16)
    (action,) = onnxruntime.InferenceSession(str(onnx_path)).run(["action"], {"obs": obs})
    np.testing.assert_allclose(action, trained_agent.act(obs), atol=1e-5, rtol=0)
    np.testing.assert_allclose(NumpyPolicy.load(npz_path).act(obs), action, atol=1e-5, rtol=0)


def test_export_cli_takes_best_by_default_and_latest_on_request(trained_agent, tmp_path, capsys):
    run_dir = tmp_path / "run"
    save_checkpoint(run_dir, trained_agent, step=200)
    earlier = DDPGAgent(OBS_DIM, ACT_DIM, cleanrl_ddpg(hidden=(64, 48), seed=7), action_low=-2.0, action_high=1.0)
    save_policy(run_dir, earlier, {"env_step": 120, "total_error_m": 3.5})
    obs = observations(16)
    assert np.abs(earlier.act(obs) - trained_agent.act(obs)).max() > 1e-2  # two different policies

    def exported(*flags):
        path = tmp_path / f"actor{len(flags)}.onnx"
        assert main(["export", str(run_dir), "--onnx", str(path), *flags]) == 0
        (action,) = onnxruntime.InferenceSession(str(path)).run(["action"], {"obs": obs})
        return action, capsys.readouterr().out

    action, printed = exported()
    np.testing.assert_allclose(action, earlier.act(obs), atol=1e-5, rtol=0)
    assert "best policy" in printed and "env step 120" in printed and "3.5 m" in printed
    action, printed = exported("--checkpoint", "latest")
    np.testing.assert_allclose(action, trained_agent.act(obs), atol=1e-5, rtol=0)
    assert "latest policy" in printed and "env step 200" in printed
    # The Python API picks the same way.
    np.testing.assert_allclose(NumpyPolicy.load(export_numpy(run_dir, tmp_path / "b.npz")).act(obs), earlier.act(obs),
                               atol=1e-5, rtol=0)
    latest = NumpyPolicy.load(export_numpy(run_dir, tmp_path / "l.npz", checkpoint="latest"))
    np.testing.assert_allclose(latest.act(obs), trained_agent.act(obs), atol=1e-5, rtol=0)


def test_export_cli_with_a_damaged_best_says_which_folder_and_what_to_do(trained_agent, tmp_path, capsys):
    run_dir = tmp_path / "run"
    save_checkpoint(run_dir, trained_agent, step=200)
    save_policy(run_dir, trained_agent, {"env_step": 120})
    (run_dir / "best" / "model.safetensors").write_bytes(b"not tensors")
    assert main(["export", str(run_dir), "--onnx", str(tmp_path / "a.onnx")]) == 2
    err = capsys.readouterr().err
    assert str(run_dir / "best") in err and "--checkpoint latest" in err
    assert not (tmp_path / "a.onnx").exists()
    assert main(["export", str(run_dir), "--onnx", str(tmp_path / "a.onnx"), "--checkpoint", "latest"]) == 0


def test_export_cli_without_a_checkpoint_says_so(tmp_path, capsys):
    (tmp_path / "empty_run").mkdir()
    assert main(["export", str(tmp_path / "empty_run"), "--onnx", str(tmp_path / "a.onnx")]) == 2
    err = capsys.readouterr().err
    assert "no checkpoint" in err and "flightrl train" in err
    assert not (tmp_path / "a.onnx").exists()
    assert main(["export", str(tmp_path / "missing"), "--onnx", str(tmp_path / "a.onnx")]) == 2
    assert "run folder not found" in capsys.readouterr().err


def test_torch_stays_usable_after_export(trained_agent, tmp_path):
    export_onnx(trained_agent, tmp_path / "a.onnx")
    assert trained_agent.actor.training  # the agent's own actor is left as it was
    assert torch.is_grad_enabled()
