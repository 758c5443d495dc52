"""Reward modes on hand-made situations (SPEC §3), the 500-step hold, and when episodes end."""

from __future__ import annotations

import numpy as np
import pytest

from flightrl.env import rewards
from flightrl.env.gimbal_env import GimbalTrackEnv
from flightrl.env.mathops import SCALAR

# SPEC §3, copied here by hand: (engage, out of frame, per step, closer, farther, hold bonus).
SPEC_TABLE = {
    "table2": (10, -5, -1, 5, -5, 0), "1": (10, -10, 0, 0, 0, 0), "2": (10, -10, -0.1, 0, 0, 0),
    "3": (10, -10, -0.1, 0.2, 0, 0), "4": (10, -10, -0.1, 0.2, -0.2, 0), "5": (2, -10, -0.1, 0, 0, 10),
    "6": (2, -10, -0.1, 0.2, 0, 10), "7": (2, -10, -0.1, 0.2, -0.2, 10),
}


@pytest.fixture(scope="module")
def flight(env_flight):
    return env_flight


def test_every_mode_of_the_spec_exists():
    assert set(rewards.REWARD_MODES) == set(SPEC_TABLE)


@pytest.mark.parametrize("mode", list(SPEC_TABLE))
def test_reward_of_each_situation_matches_the_spec_table(mode):
    engage, out, step, closer, farther, _ = SPEC_TABLE[mode]
    situations = {  # (engaged, left the frame, dist now, dist before) -> expected reward
        "engaged, closer": ((True, False, 0.05, 0.3), step + engage + closer),
        "closer": ((False, False, 1.0, 1.5), step + closer),
        "farther": ((False, False, 2.0, 1.5), step + farther),
        "still": ((False, False, 1.5, 1.5), step),
        "left the frame, farther": ((False, True, 4.0, 3.0), step + out + farther),
    }
    for name, ((engaged, left, dist, prev), expected) in situations.items():
        got = rewards.reward(mode, engaged=engaged, out_of_frame=left, dist=dist, prev_dist=prev)
        assert got == pytest.approx(expected), name
    # Batched: the same situations as arrays give the same rewards.
    cols = np.array([s for s, _ in situations.values()], dtype=object).T
    batched = rewards.reward(mode, engaged=cols[0].astype(bool), out_of_frame=cols[1].astype(bool),
                             dist=cols[2].astype(float), prev_dist=cols[3].astype(float))
    np.testing.assert_allclose(batched, [e for _, e in situations.values()])


@pytest.mark.parametrize("mode", ["5", "6", "7", "4"])
def test_hold_bonus_after_500_consecutive_held_steps_then_the_counter_restarts(mode):
    bonus = SPEC_TABLE[mode][5]
    held = np.ones(1300, dtype=bool)
    held[1100] = False  # one slip: the count starts again
    count, paid = 0, []
    for h in held:
        count = rewards.count_hold(count, bool(h), SCALAR)
        r = rewards.reward(mode, engaged=bool(h), out_of_frame=False, dist=0.05, prev_dist=0.05, hold_count=count)
        paid.append(r - rewards.reward(mode, engaged=bool(h), out_of_frame=False, dist=0.05, prev_dist=0.05))
        count = rewards.restart_hold(count, 500, SCALAR)
    paid = np.array(paid)
    expected = np.zeros(1300)
    if bonus:
        expected[[499, 999]] = bonus  # steps 500 and 1000; the slip at 1100 keeps 1101..1300 short of 500
    np.testing.assert_allclose(paid, expected)


def test_modes_1_to_4_end_on_engage_and_5_to_7_go_on(flight):
    for mode in rewards.REWARD_MODES:
        # An engage radius wider than the whole scene: the target is engaged from the first step.
        env = GimbalTrackEnv(flight, reward_mode=mode, wind="none", engage_radius_m=100.0, hold_radius_m=0.0)
        env.reset(seed=0)
        _, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        assert info["engaged"]
        assert terminated == (mode not in ("5", "6", "7")), mode
        engage, _, step, closer, farther, _ = SPEC_TABLE[mode]
        assert reward in (pytest.approx(step + engage + closer), pytest.approx(step + engage + farther),
                          pytest.approx(step + engage))


def test_leaving_the_frame_ends_the_episode_or_is_counted_once_per_exit(flight):
    env = GimbalTrackEnv(flight, reward_mode="4", wind="none", detection_noise=False)
    env.reset(seed=0)
    for _ in range(50):
        _, reward, terminated, _, info = env.step(np.array([1.0, 0.0], np.float32))
        if terminated:
            break
    assert terminated and info["out_of_frame"] and not info["in_frame"]
    assert reward in (pytest.approx(-0.1 - 10 - 0.2), pytest.approx(-0.1 - 10 + 0.2))

    env = GimbalTrackEnv(flight, reward_mode="4", wind="none", terminate_on_out_of_frame=False, episode_steps=400)
    env.reset(seed=0)
    events, in_frame = 0, []
    for _ in range(300):  # 300 steps of 12 degrees: ten full turns of the gimbal
        _, _, terminated, _, info = env.step(np.array([1.0, 0.0], np.float32))
        assert not terminated
        events += info["out_of_frame"]
        in_frame.append(info["in_frame"])
    exits = int(np.sum(np.array(in_frame[:-1]) & ~np.array(in_frame[1:])))
    assert events == exits and 9 <= events <= 10


def test_a_proportional_controller_engages_a_static_target(flight):
    # The sign conventions end to end: yaw toward err_x, pitch against err_y (DESIGN.md).
    env = GimbalTrackEnv(flight, reward_mode="2", wind="none", path="random", random_speed_max_mps=0.0,
                         detection_noise=False)
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        start = np.hypot(*info["aim_error_m"])
        for _ in range(200):
            obs, reward, terminated, truncated, info = env.step(np.array([2.0 * obs[0], -2.0 * obs[1]], np.float32))
            if terminated:
                break
        assert terminated and info["engaged"] and start > 0.1
        assert np.hypot(*info["aim_error_m"]) < 0.1
        assert reward == pytest.approx(-0.1 + 10)
