"""Counter-based random streams: every random number of an episode is a pure function of (key, step, channel).

Why not ``np.random.Generator`` per step: the vector env must equal N single envs seeded alike,
and N generators cost N Python calls per step. A counter-based stream (the idea behind JAX's
PRNG and numpy's Philox) gives each env its own independent stream while the vector env draws
all N envs' numbers in one numpy expression, and the single env draws a whole episode at reset.

Each episode has a 64-bit key. The first comes from the env's ``np_random`` (so
``reset(seed=s)`` fixes everything after it); each later episode's key is ``next_key`` of the
previous one. Number (key, step, channel) is SplitMix64's finaliser (Steele, Lea & Flood 2014)
of ``key + step·γ + channel·δ``: SplitMix64 itself is that finaliser over ``key + i·γ`` and
passes BigCrush; keys are random 63-bit numbers, so two envs' streams never meet in practice.
"""

from __future__ import annotations

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_CHANNEL_STRIDE = np.uint64(0xD1B54A32D192ED03)
_TO_UNIT = 2.0**-53

# Step channels: one uniform each per (episode, step).
WIND_X, WIND_Y, WIND_Z, MISS, JITTER_U, JITTER_V = range(6)
STEP_CHANNELS = 6
_PAIR_CHANNELS = np.arange(STEP_CHANNELS // 2, dtype=np.uint64)

# Reset draws use a counter no step reaches: the random start, the recorded episode, then one
# channel per single-wind gust (its direction).
RESET_COUNTER = 2**62
START_X, START_Y, HEADING, SPEED, EPISODE_PICK = range(5)
RESET_CHANNELS = 5

# Domain randomisation (`EnvConfig.lag_spread`) and the path of a mix (`EnvConfig.path` "square,circle") draw on a
# counter of their own, so that switching them on leaves every other draw of an episode as it was (the fitted path's
# phases use RESET_COUNTER + 3).
DOMAIN_COUNTER = RESET_COUNTER + 8
LAG_DRAW, PATH_PICK = range(2)


def _mix(z: np.ndarray) -> np.ndarray:
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def uniform(key, counter, channel) -> np.ndarray:
    """Uniform floats in [0, 1), one per broadcast element of (key, counter, channel)."""
    with np.errstate(over="ignore"):
        key = np.asarray(key, dtype=np.uint64)
        counter = np.asarray(counter, dtype=np.uint64)
        channel = np.asarray(channel, dtype=np.uint64)
        z = _mix(key + counter * _GOLDEN + channel * _CHANNEL_STRIDE)
        return (z >> np.uint64(11)).astype(np.float64) * _TO_UNIT


def step_uniforms(key, steps) -> np.ndarray:
    """(..., STEP_CHANNELS) uniforms for the given steps: key (...) or scalar, steps broadcast with it.

    Every step draws STEP_CHANNELS numbers for every env, so each 64-bit hash gives two of them
    (its high and low 32 bits): half the hashing, and 2^-32 resolution is plenty for noise.
    """
    key = np.asarray(key, dtype=np.uint64)[..., None]
    steps = np.asarray(steps, dtype=np.uint64)[..., None]
    with np.errstate(over="ignore"):
        z = _mix(key + steps * _GOLDEN + _PAIR_CHANNELS * _CHANNEL_STRIDE)
    pairs = np.empty(z.shape + (2,))  # (..., STEP_CHANNELS // 2, 2): assignment converts to float64
    pairs[..., 0] = z >> np.uint64(32)
    pairs[..., 1] = z & np.uint64(0xFFFFFFFF)
    pairs *= 2.0**-32
    return pairs.reshape(*z.shape[:-1], STEP_CHANNELS)


def reset_uniforms(key, gusts: int = 0) -> np.ndarray:
    """(..., RESET_CHANNELS + gusts) uniforms drawn once per episode (start, heading, speed, episode, gusts)."""
    key = np.asarray(key, dtype=np.uint64)[..., None]
    return uniform(key, RESET_COUNTER, np.arange(RESET_CHANNELS + gusts, dtype=np.uint64))


def next_key(key) -> np.ndarray:
    """The key of the episode after the one keyed ``key``."""
    with np.errstate(over="ignore"):
        return _mix(np.asarray(key, dtype=np.uint64) + _GOLDEN)


def key_from_rng(rng: np.random.Generator, size=None) -> np.ndarray:
    """A fresh episode key (or ``size`` of them) from a numpy generator (the env's ``np_random``)."""
    return rng.integers(0, 2**63, size=size, dtype=np.uint64, endpoint=False)
