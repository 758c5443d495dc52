"""SPEC §10 metrics over (N, T) arrays, and a rollout's info feeding them."""

from __future__ import annotations

import numpy as np
import pytest

from flightrl.env import metrics
from flightrl.env.vector_env import GimbalTrackVectorEnv


@pytest.fixture(scope="module")
def flight(env_flight):
    return env_flight


def test_metrics_on_hand_made_arrays():
    err = np.array([[[0.5, -1.0], [-0.25, 0.0], [np.nan, np.nan]],
                    [[1.0, 2.0], [0.0, -0.5], [0.1, 0.1]]])  # 2 episodes, 3 steps; the first ended early
    assert metrics.total_error_m(err) == pytest.approx(
        {"x_total_error_m": 1.85, "y_total_error_m": 3.6, "total_error_m": 5.45})
    assert metrics.mean_pixel_error(np.array([[3.0, 5.0, np.nan], [1.0, 1.0, 0.0]])) == pytest.approx(2.0)
    assert metrics.engaged_fraction(np.array([[1.0, 0.0, np.nan], [1.0, 1.0, 0.0]])) == pytest.approx(0.6)
    assert metrics.out_of_frame_events(np.array([[False, True, False], [True, False, True]])) == 3
    cmd = np.array([[[10.0, -20.0], [0.0, 5.0]]])
    assert metrics.control_effort_deg(cmd, dt=0.1) == pytest.approx(3.5)
    u, v, front = np.array([50.0, 48.0, 0.0]), np.array([32.0, 36.0, 0.0]), np.array([True, True, False])
    np.testing.assert_allclose(metrics.pixel_error(u, v, front, 96, 64), [2.0, 4.0, np.hypot(96, 64)])


def test_summary_of_a_vector_rollout_has_the_eval_json_names(flight):
    envs = GimbalTrackVectorEnv(4, flight, wind="mixed", terminate_on_out_of_frame=False, terminate_on_engage=False,
                                episode_steps=50)
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    rows = {k: [] for k in ("aim_error_m", "pixel_error", "engaged", "out_of_frame", "command_dps")}
    for _ in range(50):
        _, _, _, truncated, info = envs.step(rng.uniform(-0.3, 0.3, (4, 2)).astype(np.float32))
        for k in rows:
            rows[k].append(info[k])
    assert truncated.all()
    arrays = {k: np.stack(v, 1) for k, v in rows.items()}  # (N, T, ...)
    out = metrics.summary(arrays["aim_error_m"], arrays["pixel_error"], arrays["engaged"], arrays["out_of_frame"],
                          arrays["command_dps"], dt=envs.config.dt)
    assert set(out) == {"x_total_error_m", "y_total_error_m", "total_error_m", "steps", "mean_pixel_error",
                        "engaged_fraction", "out_of_frame_events", "control_effort"}
    assert out["steps"] == 200
    assert out["total_error_m"] == pytest.approx(np.abs(arrays["aim_error_m"]).sum())
    assert out["control_effort"] == pytest.approx(np.abs(arrays["command_dps"]).sum() * 0.1)
    assert 0 < out["control_effort"] <= 50 * 4 * 2 * 0.3 * 120 * 0.1
