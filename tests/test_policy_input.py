"""The policy input (flightrl.env.policy_input): the memory filters are a leaky, bounded error integral and the
servo model of the commanded rate; a recording's inputs (memory and drift observer) are exactly those the
step-by-step builder makes from the same observations; a --policy-memory (--policy-drift) run trains, resumes,
evaluates and exports with 19 (23) inputs; the history inputs (--policy-history K) stack the last K detections,
newest first. The drift observer against the env's true drift: tests/test_oracle.py."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flightrl.cli import main
from flightrl.env.policy_input import (
    DRIFT_INPUTS,
    FINE_ERROR_GAIN,
    HISTORY_FEATURES,
    INTEGRAL_GAIN,
    INTEGRAL_TAU_S,
    MEMORY_INPUTS,
    DriftSpec,
    MemorySpec,
    PolicyInput,
    memory_update,
    policy_input_dim,
    recorded_inputs,
)
from flightrl.train.train import train
from tests.test_offline import one_thread  # noqa: F401 - autouse fixture: one torch thread
from tests.test_train import actor_weights, killed_then_resumed, same_weights, small_config

SPEC = MemorySpec(dt=1 / 15, servo_tau_s=0.15)
DRIFT = DriftSpec(dt=1 / 15, servo_tau_s=0.15, max_rate_change=0.8, max_rate_dps=120.0, jitter_gain=1.0, mass_kg=1.5,
                  stiffness=15.0, damping=9.5, substeps=1)


def observations(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, size=(n, 11)).astype(np.float32)
    obs[:, 4] = rng.random(n) > 0.2  # the target is seen in ~80% of the frames
    return obs


def constant(err_x: float, visible: float = 1.0, prev_cmd: float = 0.0) -> np.ndarray:
    obs = np.zeros((1, 11), np.float32)
    obs[0, 0], obs[0, 4], obs[0, 9] = err_x, visible, prev_cmd
    return obs


def test_the_integral_leaks_is_bounded_and_waits_while_the_target_is_lost():
    integral, commanded = np.zeros((1, 2)), np.zeros((1, 2))
    leak = np.exp(-SPEC.dt / INTEGRAL_TAU_S)
    for k in range(1, 11):  # a small error held: the leaky sum, by hand
        integral, commanded = memory_update(integral, commanded, constant(0.01), SPEC)
        assert integral[0, 0] == pytest.approx(0.01 * SPEC.dt * (1 - leak ** k) / (1 - leak))
    held = integral.copy()
    integral, _ = memory_update(integral, commanded, constant(0.5, visible=0.0), SPEC)
    assert integral[0, 0] == pytest.approx(held[0, 0] * leak)  # not seen: nothing added, the old part leaks
    for _ in range(100):  # a large error held for ~7 s: the input saturates at 1 instead of winding up
        integral, _ = memory_update(integral, commanded, constant(0.9), SPEC)
    assert INTEGRAL_GAIN * integral[0, 0] == pytest.approx(1.0)
    integral, _ = memory_update(integral, commanded, constant(-0.9), SPEC)
    assert INTEGRAL_GAIN * integral[0, 0] < 1.0  # and comes back at once when the error turns


def test_the_commanded_rate_follows_the_gimbals_lag():
    integral, commanded = np.zeros((1, 2)), np.zeros((1, 2))
    alpha = 1 - np.exp(-SPEC.dt / SPEC.servo_tau_s)
    for k in range(1, 6):  # a step of the command: the first-order lag's response, by hand
        integral, commanded = memory_update(integral, commanded, constant(0.0, prev_cmd=0.8), SPEC)
        assert commanded[0, 0] == pytest.approx(0.8 * (1 - (1 - alpha) ** k))
    _, instant = memory_update(np.zeros((1, 2)), np.zeros((1, 2)), constant(0.0, prev_cmd=0.8),
                               MemorySpec(dt=SPEC.dt, servo_tau_s=0.0))
    assert instant[0, 0] == pytest.approx(0.8)  # no lag: the command itself


def test_the_history_stacks_the_last_detections_newest_first():
    builder = PolicyInput(False, history=3)
    first = builder.start(constant(0.01))[0, 11:].reshape(3, HISTORY_FEATURES)
    assert np.allclose(first, [[0.1, 0.0, 1.0]] * 3)  # an episode starts with its first detection, 3 times
    builder.advance(constant(0.02, visible=0.0), [False])
    x = builder.advance(constant(-0.5), [False])[0, 11:].reshape(3, HISTORY_FEATURES)
    assert np.allclose(x[:, 0], [-1.0, 0.02 * FINE_ERROR_GAIN, 0.1])  # newest first, magnified, clipped to ±1
    assert np.array_equal(x[:, 2], [1.0, 0.0, 1.0])  # and whether each was seen


@pytest.mark.parametrize("obs_delta, memory, drift, history", [
    (True, SPEC, None, 0), (False, SPEC, None, 0), (True, SPEC, DRIFT, 0), (False, None, DRIFT, 0),
    (True, SPEC, DRIFT, 5), (False, None, None, 3)])
def test_recorded_inputs_are_what_the_step_by_step_builder_makes(obs_delta, memory, drift, history):
    # Three recorded episodes of unequal length, as transitions_from_dataset lays them out.
    lengths = [7, 12, 4]
    obs = observations(sum(lengths) + len(lengths))
    rows, next_rows, first = [], [], []
    at = 0
    for n in lengths:
        rows.append(obs[at:at + n]), next_rows.append(obs[at + 1:at + n + 1]), first.append(np.arange(n) == 0)
        at += n + 1
    o, no, f = np.concatenate(rows), np.concatenate(next_rows), np.concatenate(first)
    x, next_x = recorded_inputs(o, no, f, obs_delta, memory, drift, history)
    assert x.shape == next_x.shape == (len(o), policy_input_dim(11, obs_delta, memory is not None, drift is not None,
                                                                history))
    expected, expected_next = [], []
    for ep_obs, ep_next in zip(rows, next_rows, strict=True):
        builder = PolicyInput(obs_delta, memory, drift, history)
        for i in range(len(ep_obs)):
            expected.append(builder.start(ep_obs[:1])[0] if i == 0 else builder.advance(ep_obs[i:i + 1], [False])[0])
            expected_next.append(builder.peek(ep_next[i:i + 1])[0])
    assert np.allclose(x, np.array(expected), atol=1e-6)
    assert np.allclose(next_x, np.array(expected_next), atol=1e-6)
    extra = (MEMORY_INPUTS if memory else 0) + (DRIFT_INPUTS if drift else 0) + HISTORY_FEATURES * history
    assert np.abs(x[:, -extra:]).max() <= 1.0 and np.abs(x[:, -extra:]).max() > 0.0
    plain, plain_next = recorded_inputs(o, no, f, obs_delta)  # without memory: the first inputs, unchanged
    assert np.array_equal(plain, x[:, :-extra]) and np.array_equal(plain_next, next_x[:, :-extra])


@pytest.mark.parametrize("drift, history", [(None, 0), (DRIFT, 0), (DRIFT, 4)])
def test_a_new_episode_forgets_only_its_own_env_and_a_saved_state_continues_exactly(drift, history):
    obs = observations(30, seed=1).reshape(10, 3, 11)
    builder = PolicyInput(True, SPEC, drift, history)
    builder.start(obs[0])
    for t in range(1, 5):
        builder.advance(obs[t], np.zeros(3, bool))
    copy = PolicyInput(True, SPEC, drift, history)
    copy.load_state_dict(json.loads(json.dumps(builder.state_dict())))
    fresh = PolicyInput(True, SPEC, drift, history)
    fresh.start(obs[5])
    new = np.array([False, True, False])
    x, x_copy = builder.advance(obs[5], new), copy.advance(obs[5], new)
    assert np.array_equal(x, x_copy)
    assert np.allclose(x[1], fresh.start(obs[5])[1])  # env 1 starts afresh
    assert not np.allclose(x[0, 15:19], fresh.start(obs[5])[0, 15:19])  # env 0 remembers (its memory inputs)
    for t in range(6, 10):
        assert np.array_equal(builder.advance(obs[t], np.zeros(3, bool)), copy.advance(obs[t], np.zeros(3, bool)))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from tests.factory import make_dataset

    return make_dataset(tmp_path_factory.mktemp("memory") / "ds")


@pytest.mark.parametrize("drift, history", [(False, 0), (True, 0), (True, 4)])
def test_an_offline_run_with_memory_clones_evaluates_and_exports(dataset, tmp_path, capsys, drift, history):
    out = tmp_path / "bc"
    code = main(["train", "--dataset", str(dataset), "--out", str(out), "--algo", "td3bc", "--td3bc-alpha", "0",
                 "--offline-only", "--policy-memory", "--steps", "20", "--eval-every", "10", "--eval-episodes", "1",
                 "--hidden", "8", "8", "--batch-size", "16", "--no-progress", *(["--policy-drift"] if drift else []),
                 "--policy-history", str(history)])
    assert code == 0
    saved = json.loads((out / "config.json").read_text())
    assert saved["policy_memory"] is True and saved["policy_drift"] is drift and saved["policy_history"] == history
    from flightrl.env.config import EnvConfig
    from flightrl.train.controllers import PolicyController, load_run_controller

    controller = load_run_controller(out, 2, EnvConfig.from_dict(saved["env"]))
    assert isinstance(controller, PolicyController) and controller.history.memory == MemorySpec(
        dt=1 / saved["env"]["fps"], servo_tau_s=saved["env"]["response_tau_s"])
    assert main(["eval", "--policy", str(out), "--dataset", str(dataset), "--episodes", "1", "--episode-steps", "10"]) == 0
    code = main(["export", str(out), "--onnx", str(tmp_path / "actor.onnx")])
    assert code == 0
    said = capsys.readouterr().out
    assert f"obs {policy_input_dim(11, True, memory=True, drift=drift, history=history)} -> action 2" in said
    assert "PolicyInput(obs_delta=True, memory=MemorySpec(" in said and ("DriftSpec" in said) is drift
    assert (f"history={history}" in said) is bool(history) and controller.history.history_len == history
    assert (controller.history.drift_spec == DriftSpec.for_env(EnvConfig.from_dict(saved["env"]))) if drift else \
        controller.history.drift_spec is None


@pytest.mark.slow
@pytest.mark.parametrize("drift, history", [(False, 0), (True, 0), (True, 4)])
def test_an_online_run_with_memory_resumes_to_the_same_weights(dataset, tmp_path, drift, history):
    cfg = dict(policy_memory=True, policy_drift=drift, policy_history=history, steps=120, checkpoint_every=40,
               eval_every=40)
    full = tmp_path / "full"
    train(small_config(dataset, full, **cfg), progress=False)
    out = tmp_path / "killed"
    killed_then_resumed(small_config(dataset, out, **cfg), "env_step", 100)
    assert same_weights(actor_weights(out), actor_weights(full))
    # the saved loop state holds the filters: without them the resumed inputs (and weights) would differ
    from flightrl.train.checkpoint import load_checkpoint

    loop = load_checkpoint(out, restore_torch_rng=False).rngs["loop"]
    assert {"integral", "commanded"} <= set(loop["input"]) and ("history" in loop["input"]) is bool(history)
