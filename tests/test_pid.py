"""PID and IBVS baselines: limits, anti-windup, derivative filter, signs, and the gain search on the real env."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flightrl.agents.pid import IBVSController, IBVSGains, PIDController, PIDGains
from flightrl.train.tuning import TuningConfig, load_tuning, save_tuning, score, tune_pid, tuned_gains
from tests.factory import make_dataset

DT = 0.1


def obs_with_error(err_x, err_y, visible=1.0, n=1):
    obs = np.zeros((n, 11), np.float32)
    obs[:, 0], obs[:, 1], obs[:, 4] = err_x, err_y, visible
    return obs


def test_output_is_clipped_to_the_limit():
    pid = PIDController(PIDGains(kp=(50.0, 50.0), output_limit=0.7), DT, num_envs=3)
    action = pid.act(np.concatenate([obs_with_error(0.9, -0.9), obs_with_error(-0.5, 0.5),
                                     obs_with_error(0.001, 0.0)]))
    assert np.all(np.abs(action) <= 0.7 + 1e-7)
    assert np.allclose(np.abs(action[:2]), 0.7)  # the large errors saturate
    assert abs(action[2, 0]) < 0.7  # the tiny one does not


def test_signs_follow_the_image_convention():
    """Target right of centre → turn right (yaw > 0); below centre → pitch down (pitch rate < 0)."""
    pid = PIDController(PIDGains(), DT)
    yaw, pitch = pid.act(obs_with_error(0.3, 0.2))[0]
    assert yaw > 0 and pitch < 0
    ibvs = IBVSController(IBVSGains())
    yaw, pitch = ibvs.act(obs_with_error(-0.3, -0.2))[0]
    assert yaw < 0 and pitch > 0


def test_integral_stops_growing_at_saturation():
    pid = PIDController(PIDGains(kp=(0.0, 0.0), ki=(1.0, 1.0), kd=(0.0, 0.0), output_limit=0.5), DT)
    integrals = []
    for _ in range(100):
        action = pid.act(obs_with_error(1.0, 0.0))
        integrals.append(pid.integral[0, 0])
    assert action[0, 0] == pytest.approx(0.5)
    # Without anti-windup the integral would reach 100 · 1.0 · DT = 10; it stops once ki·I passes the limit.
    assert max(integrals) <= 0.5 + DT + 1e-9
    assert integrals[-1] == integrals[-20]
    # After the error flips sign, the command leaves saturation within a few steps (a wound-up
    # integral of 10 would take ~100 steps to unwind).
    flipped = [pid.act(obs_with_error(-1.0, 0.0))[0, 0] for _ in range(3)]
    assert flipped[-1] < 0.5


def test_integral_pauses_while_the_target_is_not_seen():
    pid = PIDController(PIDGains(kp=(0.0, 0.0), ki=(1.0, 1.0), kd=(0.0, 0.0)), DT)
    pid.act(obs_with_error(0.2, 0.0))
    before = pid.integral.copy()
    for _ in range(10):
        pid.act(obs_with_error(0.2, 0.0, visible=0.0))
    assert np.array_equal(pid.integral, before)


def test_derivative_is_low_pass_filtered():
    tau = 0.2
    gains = {"kp": (0.0, 0.0), "kd": (1.0, 1.0), "output_limit": 100.0}  # no clipping in this test
    filtered = PIDController(PIDGains(**gains, derivative_tau_s=tau), DT)
    raw = PIDController(PIDGains(**gains, derivative_tau_s=0.0), DT)
    for c in (filtered, raw):
        c.act(obs_with_error(0.0, 0.0))
    step_raw = raw.act(obs_with_error(0.5, 0.0))[0, 0]
    step_filtered = filtered.act(obs_with_error(0.5, 0.0))[0, 0]
    assert step_raw == pytest.approx(0.5 / DT)  # the raw derivative kick
    alpha = DT / (tau + DT)
    assert filtered.derivative[0, 0] == pytest.approx(alpha * 0.5 / DT)
    assert abs(step_filtered) < abs(step_raw)
    # With the error now constant the filtered derivative decays geometrically by (1 − α) per step.
    d1 = filtered.derivative[0, 0]
    filtered.act(obs_with_error(0.5, 0.0))
    assert filtered.derivative[0, 0] == pytest.approx(d1 * (1 - alpha))


def test_reset_mask_clears_only_those_envs():
    pid = PIDController(PIDGains(ki=(1.0, 1.0)), DT, num_envs=2)
    for _ in range(5):
        pid.act(obs_with_error(0.3, 0.1, n=2))
    pid.reset(np.array([True, False]))
    assert np.all(pid.integral[0] == 0) and np.all(pid.integral[1] != 0)
    assert not pid.has_prev[0] and pid.has_prev[1]


def test_ibvs_is_proportional_to_the_angular_error():
    ibvs = IBVSController(IBVSGains(gain=1.0, hfov_deg=60.0, max_rate_dps=100.0))
    small, double = ibvs.act(np.concatenate([obs_with_error(0.01, 0.0), obs_with_error(0.02, 0.0)]))[:, 0]
    assert double == pytest.approx(2 * small, rel=1e-3)
    # err_x = 1 is the image edge, half the field of view away: rate = λ · 30° / max rate.
    edge = ibvs.act(obs_with_error(1.0, 0.0))[0, 0]
    assert edge == pytest.approx(30.0 / 100.0, rel=1e-5)


def test_gains_round_trip_through_dict_and_vector():
    g = PIDGains(kp=(1.5, 2.5), ki=(0.1, 0.2), kd=(0.01, 0.02), derivative_tau_s=0.03)
    assert PIDGains.from_dict(g.to_dict()) == g
    assert PIDGains.from_vector(g.to_vector(), derivative_tau_s=0.03) == g


def test_feedforward_gains_round_trip_through_json():
    ff = PIDGains(kp=(1.5, 2.5), k_rate=(-1.0, -0.5), k_command=(0.9, 0.4), servo_tau_s=0.05)
    assert PIDGains.from_dict(json.loads(json.dumps(ff.to_dict()))) == ff


def random_observations(steps, n, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1.0, 1.0, (steps, n, 11)).astype(np.float32)
    obs[..., 4] = rng.uniform(size=(steps, n)) > 0.2  # visible most of the time
    return obs


def test_zero_feedforward_gains_ignore_the_rate_and_command_inputs():
    """With k_rate = k_command = 0 the controller is the plain PID: the measured rates and the previous command
    (obs[7:11]) change nothing, whatever the servo model."""
    obs = random_observations(60, 4)
    blind = obs.copy()
    blind[..., 7:11] = 0.0
    a = PIDController(PIDGains(ki=(0.5, 0.5)), DT, 4)
    b = PIDController(PIDGains(ki=(0.5, 0.5), servo_tau_s=0.05), DT, 4)
    for o, o_blind in zip(obs, blind, strict=True):
        assert np.array_equal(a.act(o), b.act(o_blind))
    assert not PIDGains().has_feedforward and PIDGains(k_rate=(0.0, -1.0)).has_feedforward


def test_feedforward_turns_against_a_rate_disturbance():
    """The gimbal turning though it was not told to (measured rate > commanded) is opposed at once; a gimbal
    turning as commanded gets no feed-forward."""
    ff = PIDGains(kp=(0.0, 0.0), kd=(0.0, 0.0), k_rate=(-1.0, -1.0), k_command=(1.0, 1.0))
    disturbed = obs_with_error(0.0, 0.0)
    disturbed[0, 7:9] = (0.2, -0.1)  # measured yaw rate +0.2, pitch −0.1 (of the max rate); no command given
    yaw, pitch = PIDController(ff, DT).act(disturbed)[0]
    assert yaw == pytest.approx(-0.2) and pitch == pytest.approx(0.1)
    as_told = obs_with_error(0.0, 0.0)
    as_told[0, 7:11] = (0.3, -0.4, 0.3, -0.4)  # turning at the previous command
    assert np.allclose(PIDController(ff, DT).act(as_told), 0.0, atol=1e-7)
    # With the servo model the commanded rate lags the command as the gimbal does: a step of command with the
    # gimbal's first-order response measured is no disturbance either.
    tau = 0.05
    lagged = PIDController(PIDGains(kp=(0.0, 0.0), kd=(0.0, 0.0), k_rate=(-1.0, -1.0), k_command=(1.0, 1.0),
                                    servo_tau_s=tau), DT)
    alpha, rate = 1.0 - np.exp(-DT / tau), 0.0
    for _ in range(5):
        rate += alpha * (0.5 - rate)
        o = obs_with_error(0.0, 0.0)
        o[0, 7:11] = (rate, 0.0, 0.5, 0.0)
        assert lagged.act(o)[0, 0] == pytest.approx(0.0, abs=1e-6)


def test_per_env_gains_equal_separate_controllers():
    """One controller with a gain set per env (a population) acts exactly as one controller per env."""
    gains = [PIDGains(), PIDGains(kp=(3.0, 0.5), ki=(1.0, 0.2), kd=(0.0, 0.1), derivative_tau_s=0.2, output_limit=0.6),
             PIDGains(kp=(5.0, 2.0), ki=(4.0, 1.5), k_rate=(-1.3, -1.0), k_command=(1.2, 0.7), servo_tau_s=0.05)]
    obs = random_observations(80, 3, seed=1)
    together = PIDController(gains, DT, 3)
    alone = [PIDController(g, DT) for g in gains]
    for t, o in enumerate(obs):
        if t == 40:  # a per-env reset in the middle
            together.reset(np.array([False, True, False]))
            alone[1].reset()
        expected = np.concatenate([c.act(o[i:i + 1]) for i, c in enumerate(alone)])
        assert np.array_equal(together.act(o), expected)
    with pytest.raises(ValueError, match="gain sets"):
        PIDController(gains, DT, 4)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    from flightrl.dataset.load import load_flight

    return load_flight(make_dataset(tmp_path_factory.mktemp("pid") / "ds"))


@pytest.fixture(scope="module")
def train_config(flight):
    from flightrl.env.config import EnvConfig, make_config

    return make_config(flight, EnvConfig(path="random", wind="continuous"))


SMALL_SEARCH = TuningConfig(episodes=4, episode_steps=80, random_samples=8, refine_rounds=1)


@pytest.mark.slow
def test_tuned_pid_beats_the_untuned_gains_on_unseen_seeds(flight, train_config, tmp_path):
    result = tune_pid(flight, train_config, SMALL_SEARCH)
    assert result.total_error_m <= result.untuned_error_m
    assert result.evaluations == len(result.history) > SMALL_SEARCH.random_samples
    # Judged on other seeds than the search used, the tuned gains still win.
    held_out = TuningConfig(episodes=4, episode_steps=80, seed=777)
    from flightrl.train.tuning import scoring_config

    cfg = scoring_config(flight, train_config, held_out)
    assert score(result.gains, flight, cfg, held_out) < score(PIDGains(), flight, cfg, held_out)
    # Saved and loaded, the gains are the same numbers.
    path = save_tuning(tmp_path / "pid.json", result, train_config, SMALL_SEARCH)
    assert load_tuning(path).gains == result.gains


@pytest.mark.slow
def test_tuned_gains_are_cached(flight, train_config, tmp_path):
    first, path, cached = tuned_gains(flight, train_config, SMALL_SEARCH, cache_dir=tmp_path)
    assert not cached and path.is_file()
    again, path2, cached2 = tuned_gains(flight, train_config, SMALL_SEARCH, cache_dir=tmp_path)
    assert cached2 and path2 == path and again.gains == first.gains
