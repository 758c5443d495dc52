"""Replay buffers: a numpy ring buffer with n-step returns, and the offline/online mixer (RLPD).

Layout. A buffer holds ``num_envs`` parallel streams of transitions, stored time-major:
``obs[row, env]``. One step of a vector env (``add_batch``) writes one row, so the transition
that follows ``(row, env)`` in time is ``(row + 1, env)``: that is what makes n-step returns work
with vector envs. Gymnasium's default autoreset ("next step") spends the step after an episode
end on the reset, which is no transition: pass ``valid=False`` for those envs and that slot is
never sampled. A single stream (``num_envs=1``) also takes one transition (``add``) or a whole
recorded flight at once (``extend``).

Terminated and truncated are stored separately because they mean different things for the
target: at a *termination* the future is worth nothing (no bootstrap); at a *truncation* (time
limit, end of the recording) the episode was cut, the future still exists, so the target
bootstraps from ``next_obs``, which must be the real final observation, not the reset one.

What a sample returns is a `Batch` whose ``discount`` folds all of this in:
``target = reward + discount * Q(next_obs, π(next_obs))``, with ``discount = γ^k`` (k steps
summed) or 0 after a termination.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from flightrl.errors import CheckpointError, ConfigError


@dataclass
class Batch:
    """Transitions ready for a TD update (numpy, float32; B = batch size)."""

    obs: np.ndarray  # (B, obs_dim)
    action: np.ndarray  # (B, act_dim)
    reward: np.ndarray  # (B,) n-step discounted sum of rewards
    next_obs: np.ndarray  # (B, obs_dim) observation after the last summed step
    discount: np.ndarray  # (B,) γ^k, or 0 where the episode terminated within the k steps
    n_offline: int = 0  # the first n_offline rows are recorded transitions (`MixedSampler`)
    return_to_go: np.ndarray | None = None  # (B,) each row's Monte Carlo return (Cal-QL), NaN while its episode runs

    ARRAYS = ("obs", "action", "reward", "next_obs", "discount")

    def __len__(self) -> int:
        return len(self.reward)

    @staticmethod
    def concat(*batches: Batch) -> Batch:
        """One batch made of several, in order; its ``n_offline`` is the first one's (put a recorded part first)."""
        returns = None
        if all(b.return_to_go is not None for b in batches):
            returns = np.concatenate([b.return_to_go for b in batches])
        return Batch(**{name: np.concatenate([getattr(b, name) for b in batches]) for name in Batch.ARRAYS},
                     n_offline=batches[0].n_offline, return_to_go=returns)


class ReplayBuffer:
    """Ring buffer of ``capacity`` transitions in ``num_envs`` streams, with n-step returns."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, *, num_envs: int = 1,
                 n_step: int = 1, gamma: float = 0.99, seed: int | None = 0):
        if capacity < num_envs:
            raise ConfigError(f"buffer capacity {capacity} is smaller than num_envs {num_envs}",
                              where="capacity", fix="give the buffer room for at least one step of every env")
        if n_step < 1:
            raise ConfigError(f"n_step must be at least 1, got {n_step}", where="n_step", fix="use 1 for plain TD")
        self.obs_dim, self.act_dim, self.num_envs = obs_dim, act_dim, num_envs
        self.n_step, self.gamma = n_step, gamma
        self.rows = capacity // num_envs
        shape = (self.rows, num_envs)
        self.obs = np.zeros((*shape, obs_dim), np.float32)
        self.action = np.zeros((*shape, act_dim), np.float32)
        self.reward = np.zeros(shape, np.float32)
        self.next_obs = np.zeros((*shape, obs_dim), np.float32)
        self.terminated = np.zeros(shape, bool)
        self.truncated = np.zeros(shape, bool)
        self.valid = np.ones(shape, bool)  # False: an autoreset step, kept for the layout, never sampled
        self.pos = 0  # the row written next
        self.full = False
        self.rng = np.random.default_rng(seed)
        # Each row's discounted return to the end of its episode (its terminated or truncated row; 1-step rewards,
        # the buffer's γ: G_t = r_t + γ·G_{t+1}), filled in once, when the episode ends: NaN while it runs.
        # Cal-QL's lower bound. And the row each stream's running episode started at.
        self.returns_to_go = np.full(shape, np.nan, np.float32)
        self.episode_start = np.zeros(num_envs, np.int64)

    @property
    def capacity(self) -> int:
        return self.rows * self.num_envs

    def __len__(self) -> int:
        """Transitions stored."""
        return (self.rows if self.full else self.pos) * self.num_envs

    # ---- writing -------------------------------------------------------------------------

    def add_batch(self, obs, action, reward, next_obs, terminated, truncated, valid=None) -> None:
        """One step of a vector env: every argument has a leading dimension ``num_envs``.

        ``valid`` (num_envs,) marks the envs whose step is a real transition; False for an
        autoreset step (the step after terminated/truncated in gymnasium's "next step" mode).
        """
        row = np.array([self.pos])
        valid = np.ones(self.num_envs, bool) if valid is None else np.asarray(valid, bool).reshape(self.num_envs)
        self.valid[row] = valid
        # An invalid slot also ends n-step chains, whatever the env reported for it.
        self._write(row, obs, action, reward, next_obs, terminated, np.asarray(truncated, bool) | ~valid)

    def add(self, obs, action, reward, next_obs, terminated, truncated) -> None:
        """One transition of a single env (a buffer with ``num_envs=1``)."""
        self._require_single_stream("add")
        self.extend(np.asarray(obs)[None], np.asarray(action)[None], np.atleast_1d(reward),
                    np.asarray(next_obs)[None], np.atleast_1d(terminated), np.atleast_1d(truncated))

    def extend(self, obs, action, reward, next_obs, terminated, truncated) -> None:
        """K consecutive transitions of one stream (a recorded flight): leading dimension K.

        Mark the last transition of every episode terminated or truncated, so that n-step
        returns stop there.
        """
        self._require_single_stream("extend")
        k = len(reward)
        if k > self.rows:  # only the newest `rows` transitions survive a wrap-around
            obs, action, reward, next_obs, terminated, truncated = (
                np.asarray(a)[-self.rows:] for a in (obs, action, reward, next_obs, terminated, truncated))
            k = self.rows
        rows = (self.pos + np.arange(k)) % self.rows
        self.valid[rows] = True
        add_env_axis = lambda a: np.asarray(a)[:, None]  # noqa: E731 - (K, ...) → (K, 1, ...)
        self._write(rows, *(add_env_axis(a) for a in (obs, action, reward, next_obs, terminated, truncated)))

    def _write(self, rows, obs, action, reward, next_obs, terminated, truncated) -> None:
        self.obs[rows] = obs
        self.action[rows] = action
        self.reward[rows] = reward
        self.next_obs[rows] = next_obs
        self.terminated[rows] = terminated
        self.truncated[rows] = truncated
        self.returns_to_go[rows] = np.nan
        end = self.pos + len(rows)
        self.full = self.full or end >= self.rows
        self.pos = end % self.rows
        self._close_episodes_in(np.asarray(rows).reshape(-1))

    def _close_episodes_in(self, rows: np.ndarray) -> None:
        """`_close_episodes` at each of ``rows`` (in order) where an episode ended."""
        ended = self.terminated[rows] | self.truncated[rows]
        for row, flags in zip(rows[ended.any(axis=1)], ended[ended.any(axis=1)], strict=True):
            self._close_episodes(int(row), flags)

    def _close_episodes(self, row: int, ended: np.ndarray) -> None:
        """Fill in the returns of the episodes that ended at ``row`` (per stream), back to their first row."""
        for env in np.flatnonzero(ended):
            length = (row - self.episode_start[env]) % self.rows + 1
            after = 0.0
            for r in (row - np.arange(length)) % self.rows:  # newest first: G_t = r_t + γ·G_{t+1}
                after = float(self.reward[r, env]) + self.gamma * after
                self.returns_to_go[r, env] = after
            self.episode_start[env] = (row + 1) % self.rows

    def _require_single_stream(self, method: str) -> None:
        if self.num_envs != 1:
            raise ConfigError(f"ReplayBuffer.{method} writes a single stream but this buffer has "
                              f"num_envs={self.num_envs}", where=method, fix="use add_batch, one vector-env step per call")

    # ---- sampling ------------------------------------------------------------------------

    def _rebuild_returns(self) -> None:
        """`returns` and `episode_start` from the stored rows (after `load`): the numbers writing them made (a
        return depends only on the rows after it, so an episode whose first rows the ring overwrote sums the same)."""
        stored = self.rows if self.full else self.pos
        self.returns_to_go[:] = np.nan
        self.episode_start[:] = self.pos if self.full else 0
        self._close_episodes_in((self.pos + np.arange(stored)) % self.rows if self.full else np.arange(stored))

    def sample(self, batch_size: int, *, with_returns: bool = False) -> Batch:
        """``batch_size`` transitions drawn uniformly (with replacement), n-step returns assembled; with
        ``with_returns`` also their ``returns_to_go`` (as ``Batch.return_to_go``)."""
        if len(self) == 0:
            raise ConfigError("cannot sample from an empty replay buffer", where="ReplayBuffer.sample",
                              fix="add transitions first (or wait for learning_starts)")
        flat = self.rng.integers(0, len(self), size=batch_size)
        for _ in range(100):  # redraw autoreset slots (rare: at most one per episode)
            bad = ~self.valid.reshape(-1)[flat]
            if not bad.any():
                break
            flat[bad] = self.rng.integers(0, len(self), size=int(bad.sum()))
        else:
            raise ConfigError("the replay buffer holds (almost) no valid transitions", where="ReplayBuffer.sample",
                              fix="pass valid=False only for autoreset steps")
        rows, envs = flat // self.num_envs, flat % self.num_envs
        batch = self.gather(rows, envs)
        if with_returns:
            batch.return_to_go = self.returns_to_go[rows, envs]
        return batch

    def gather(self, rows: np.ndarray, envs: np.ndarray) -> Batch:
        """The n-step transitions starting at (rows, envs).

        Step k of the return is taken only while the episode goes on (no terminated/truncated
        flag at steps before k) and while row + k has already been written.
        """
        # How many rows after `rows` exist, in ring order (the newest row is pos - 1).
        ahead = (self.pos - 1 - rows) % self.rows if self.full else self.pos - 1 - rows
        reward = np.zeros(len(rows), np.float32)
        discount = np.ones(len(rows), np.float32)
        last = rows.copy()  # the row whose next_obs the target bootstraps from
        alive = np.ones(len(rows), bool)
        for k in range(self.n_step):
            row = (rows + k) % self.rows
            alive &= ahead >= k
            reward += np.where(alive, discount * self.reward[row, envs], 0.0).astype(np.float32)
            discount = np.where(alive, discount * self.gamma, discount).astype(np.float32)
            last = np.where(alive, row, last)
            alive &= ~(self.terminated[row, envs] | self.truncated[row, envs])
        discount *= ~self.terminated[last, envs]
        return Batch(obs=self.obs[rows, envs], action=self.action[rows, envs], reward=reward,
                     next_obs=self.next_obs[last, envs], discount=discount.astype(np.float32))

    # ---- saving --------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> Path:
        """Write the stored transitions, position and RNG state to one ``.npz`` file."""
        path = Path(path)
        stored = self.rows if self.full else self.pos
        meta = {"obs_dim": self.obs_dim, "act_dim": self.act_dim, "num_envs": self.num_envs, "rows": self.rows,
                "n_step": self.n_step, "gamma": self.gamma, "pos": self.pos, "full": self.full,
                "rng": self.rng.bit_generator.state}
        with open(path, "wb") as f:  # a file object, so numpy does not append ".npz" to the name
            np.savez(f, meta=np.array(json.dumps(meta)),
                     **{name: getattr(self, name)[:stored] for name in _ARRAYS})
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> ReplayBuffer:
        """The buffer `save` wrote, ready to sample exactly as the saved one would have."""
        path = Path(path)
        if not path.is_file():
            raise CheckpointError("replay buffer file not found", where=path, fix="check the run folder")
        try:
            with np.load(path) as data:
                meta = json.loads(str(data["meta"]))
                buf = cls(meta["rows"] * meta["num_envs"], meta["obs_dim"], meta["act_dim"],
                          num_envs=meta["num_envs"], n_step=meta["n_step"], gamma=meta["gamma"])
                for name in _ARRAYS:
                    stored = data[name]
                    if len(stored) > buf.rows:
                        raise ValueError(f"{name} holds {len(stored)} rows, the buffer {buf.rows}")
                    getattr(buf, name)[: len(stored)] = stored
            buf.pos, buf.full = int(meta["pos"]), bool(meta["full"])
            if not 0 <= buf.pos < max(buf.rows, 1):
                raise ValueError(f"position {buf.pos} is outside its {buf.rows} rows")
            buf.rng.bit_generator.state = meta["rng"]
            buf._rebuild_returns()
        except CheckpointError:
            raise
        except Exception as err:  # noqa: BLE001 - truncated zip, bad JSON, wrong shapes: all "damaged"
            # (BadZipFile, EOFError, KeyError, ValueError, TypeError, MemoryError... np.load raises them all)
            reason = str(err).strip().splitlines()[0] if str(err).strip() else "no details"
            raise CheckpointError(f"the replay buffer file is damaged ({type(err).__name__}: {reason})", where=path,
                                  fix="restore the file, or delete this checkpoint folder and checkpoints/latest "
                                      "and train again") from err
        return buf


_ARRAYS = ("obs", "action", "reward", "next_obs", "terminated", "truncated", "valid")


class MixedSampler:
    """Batches mixing recorded flights (offline) with fresh experience (online), as in RLPD.

    ``round(ratio * B)`` transitions come from the offline buffer and the rest from the online
    one, so the proportion is exact in every batch. With ``returns`` the rows come with their Monte Carlo
    returns (``Batch.return_to_go``, NaN for an online episode still running; Cal-QL's lower bound). With ``decay_steps > 0`` the ratio falls
    linearly from ``offline_ratio`` at step 0 to 0 at ``decay_steps``.
    """

    def __init__(self, offline: ReplayBuffer | None, online: ReplayBuffer, offline_ratio: float = 0.5,
                 decay_steps: int = 0, *, returns: bool = False):
        if not 0.0 <= offline_ratio <= 1.0:
            raise ConfigError(f"offline_ratio must be in [0, 1], got {offline_ratio}", where="--offline-ratio",
                              fix="use 0 for online only, 1 for offline only")
        self.offline, self.online = offline, online
        self.offline_ratio, self.decay_steps = offline_ratio, decay_steps
        self.returns = returns  # every row carries its return_to_go (Cal-QL)

    def ratio(self, step: int) -> float:
        """The share of offline transitions at ``step`` (0 when there is no offline data)."""
        if self.offline is None or len(self.offline) == 0:
            return 0.0
        if self.decay_steps > 0:
            return self.offline_ratio * max(0.0, 1.0 - step / self.decay_steps)
        return self.offline_ratio

    def split(self, batch_size: int, step: int = 0) -> tuple[int, int]:
        """(offline, online) counts of a batch at ``step``; all offline while online is empty."""
        n_offline = round(self.ratio(step) * batch_size)
        if len(self.online) == 0:
            n_offline = batch_size if self.ratio(0) > 0 else 0
        return n_offline, batch_size - n_offline

    def sample(self, batch_size: int, step: int = 0) -> Batch:
        """A batch whose first ``split(...)[0]`` rows are offline (its ``n_offline``), the rest online."""
        n_offline, n_online = self.split(batch_size, step)
        parts = []
        if n_offline:
            parts.append(replace(self.offline.sample(n_offline, with_returns=self.returns), n_offline=n_offline))
        if n_online:
            parts.append(self.online.sample(n_online, with_returns=self.returns))
        return parts[0] if len(parts) == 1 else Batch.concat(*parts)
