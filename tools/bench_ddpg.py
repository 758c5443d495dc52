"""Benchmark: DDPG and TD3 gradient updates per second, flightrl's `DDPGAgent` vs CleanRL-style updates.

Each pair runs the same algorithm on the same batches (obs 11, action 2 as in the gimbal env,
256×256 networks, batch 256, actor every 2nd update as CleanRL's ``policy_frequency=2``):

- DDPG: one critic; the reference is CleanRL's ``ddpg_continuous_action.py`` update.
- TD3: twin critics + target smoothing; the reference is CleanRL's ``td3_continuous_action.py``
  update (two separate Q networks).

The references are written out here: separate modules, plain ``torch.optim.Adam`` (for-loop
kernels on CPU), a Python loop for the soft target update and ``.item()`` every update.
flightrl's agent computes the same losses and gradients; it differs only in mechanics:

- Adam: one fused kernel per optimizer (``fused=True``), called straight
  (`flightrl.agents.torch_ops.adam_step`: the same two kernel calls torch's fused step makes,
  without its ~50-100 µs of per-call Python), and gradients cleared without ``zero_grad``'s wrappers;
- one foreach lerp for all target networks (`flightrl.agents.torch_ops.lerp_`) instead of a loop
  of three ops per tensor;
- the twin critics as one batched (``baddbmm``) ensemble, whose parameters are used whole (a
  slice, even of all members, costs its backward a zero-filled gradient and a copy);
- critic LayerNorm (training config) as one fused ``F.layer_norm`` per member, gain and offset
  included, instead of a shared normalisation and an ensemble ``addcmul`` (whose backward costs
  three full-size multiplies);
- the actor's backward skips the critic's weight gradients, the actor loss uses Q1 alone;
- in-place ReLU, the TD3 target as one ``addcmul``, no ``.item()``, a one-pass NaN check.

Training config (``--algo train``, part of ``all``): what ``flightrl train`` runs
(``TrainConfig().agent``, `flightrl.agents.config.AgentConfig`'s defaults: 128×128, TD3 + critic
LayerNorm; batch ``TrainConfig().batch_size``, 256) on one torch thread, flightrl today vs
flightrl at git revision ``--previous`` (default: the last one before this speed work), both
loaded side by side. The DDPG and TD3 pairs use CleanRL's settings (`flightrl.agents.config.cleanrl_ddpg`).

    .venv/bin/python tools/bench_ddpg.py [--algo ddpg|td3|train|both|all] [--chunk 20]
                                         [--rounds 30] [--threads N] [--previous REV]
    .venv/bin/python tools/bench_ddpg.py --pendulum 10000     # sanity: DDPG learns Pendulum-v1

Timings alternate between the two in short chunks (reference, flightrl, reference, ...) so that
load from other processes hits both alike; best and median over the chunks are reported, and
updates per CPU-second of this process (less sensitive to a shared machine).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from flightrl.agents.buffers import Batch
from flightrl.agents.config import LOOP_KEYS_OF_V1, cleanrl_ddpg
from flightrl.agents.ddpg import DDPGAgent

OBS_DIM, ACT_DIM, HIDDEN, BATCH = 11, 2, 256, 256
PREVIOUS = "e99aab4"  # the last revision of flightrl/agents/ before the update was made faster
# CleanRL's loop settings, for the Pendulum sanity run (the agent's are `cleanrl_ddpg`'s).
PENDULUM_GAMMA, PENDULUM_BATCH, PENDULUM_LEARNING_STARTS = 0.99, 256, 1000


# ---- the CleanRL-style reference ----------------------------------------------------------


class QNetwork(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc1 = nn.Linear(OBS_DIM + ACT_DIM, HIDDEN)
        self.fc2 = nn.Linear(HIDDEN, HIDDEN)
        self.fc3 = nn.Linear(HIDDEN, 1)

    def forward(self, x, a):
        x = torch.cat([x, a], 1)
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        return self.fc3(x)


class ReferenceActor(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc1 = nn.Linear(OBS_DIM, HIDDEN)
        self.fc2 = nn.Linear(HIDDEN, HIDDEN)
        self.fc_mu = nn.Linear(HIDDEN, ACT_DIM)
        self.register_buffer("action_scale", torch.ones(ACT_DIM))
        self.register_buffer("action_bias", torch.zeros(ACT_DIM))

    def forward(self, x):
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        return torch.tanh(self.fc_mu(x)) * self.action_scale + self.action_bias


class CleanRLStyleDDPG:
    def __init__(self, lr=3e-4, gamma=0.99, tau=0.005, policy_frequency=2):
        self.actor, self.qf1 = ReferenceActor(), QNetwork()
        self.target_actor, self.qf1_target = ReferenceActor(), QNetwork()
        self.target_actor.load_state_dict(self.actor.state_dict())
        self.qf1_target.load_state_dict(self.qf1.state_dict())
        self.q_optimizer = torch.optim.Adam(list(self.qf1.parameters()), lr=lr)
        self.actor_optimizer = torch.optim.Adam(list(self.actor.parameters()), lr=lr)
        self.gamma, self.tau, self.policy_frequency = gamma, tau, policy_frequency
        self.global_step = 0

    def update(self, batch: Batch) -> dict[str, float]:
        obs, actions = torch.tensor(batch.obs), torch.tensor(batch.action)
        next_obs, rewards = torch.tensor(batch.next_obs), torch.tensor(batch.reward)
        dones = (torch.tensor(batch.discount) == 0).float()
        with torch.no_grad():
            next_state_actions = self.target_actor(next_obs)
            qf1_next_target = self.qf1_target(next_obs, next_state_actions)
            next_q_value = rewards.flatten() + (1 - dones.flatten()) * self.gamma * qf1_next_target.view(-1)
        qf1_a_values = self.qf1(obs, actions).view(-1)
        qf1_loss = F.mse_loss(qf1_a_values, next_q_value)
        self.q_optimizer.zero_grad()
        qf1_loss.backward()
        self.q_optimizer.step()
        metrics = {"qf1_loss": qf1_loss.item(), "qf1_values": qf1_a_values.mean().item()}
        if self.global_step % self.policy_frequency == 0:
            actor_loss = -self.qf1(obs, self.actor(obs)).mean()
            self.actor_optimizer.zero_grad()
            actor_loss.backward()
            self.actor_optimizer.step()
            for param, target_param in zip(self.actor.parameters(), self.target_actor.parameters(), strict=True):
                target_param.data.copy_(self.tau * param.data + (1 - self.tau) * target_param.data)
            for param, target_param in zip(self.qf1.parameters(), self.qf1_target.parameters(), strict=True):
                target_param.data.copy_(self.tau * param.data + (1 - self.tau) * target_param.data)
            metrics["actor_loss"] = actor_loss.item()
        self.global_step += 1
        return metrics


class CleanRLStyleTD3(CleanRLStyleDDPG):
    """CleanRL's ``td3_continuous_action.py`` update: two separate Q networks, target smoothing."""

    def __init__(self, policy_noise=0.2, noise_clip=0.5, **kwargs):
        super().__init__(**kwargs)
        self.qf2, self.qf2_target = QNetwork(), QNetwork()
        self.qf2_target.load_state_dict(self.qf2.state_dict())
        self.q_optimizer = torch.optim.Adam(list(self.qf1.parameters()) + list(self.qf2.parameters()), lr=3e-4)
        self.policy_noise, self.noise_clip = policy_noise, noise_clip

    def update(self, batch: Batch) -> dict[str, float]:
        obs, actions = torch.tensor(batch.obs), torch.tensor(batch.action)
        next_obs, rewards = torch.tensor(batch.next_obs), torch.tensor(batch.reward)
        dones = (torch.tensor(batch.discount) == 0).float()
        with torch.no_grad():
            clipped_noise = (torch.randn_like(actions) * self.policy_noise).clamp(
                -self.noise_clip, self.noise_clip) * self.target_actor.action_scale
            next_state_actions = (self.target_actor(next_obs) + clipped_noise).clamp(-1.0, 1.0)
            qf1_next_target = self.qf1_target(next_obs, next_state_actions)
            qf2_next_target = self.qf2_target(next_obs, next_state_actions)
            min_qf_next_target = torch.min(qf1_next_target, qf2_next_target)
            next_q_value = rewards.flatten() + (1 - dones.flatten()) * self.gamma * min_qf_next_target.view(-1)
        qf1_a_values = self.qf1(obs, actions).view(-1)
        qf2_a_values = self.qf2(obs, actions).view(-1)
        qf_loss = F.mse_loss(qf1_a_values, next_q_value) + F.mse_loss(qf2_a_values, next_q_value)
        self.q_optimizer.zero_grad()
        qf_loss.backward()
        self.q_optimizer.step()
        metrics = {"qf_loss": qf_loss.item(), "qf1_values": qf1_a_values.mean().item()}
        if self.global_step % self.policy_frequency == 0:
            actor_loss = -self.qf1(obs, self.actor(obs)).mean()
            self.actor_optimizer.zero_grad()
            actor_loss.backward()
            self.actor_optimizer.step()
            for online, target in ((self.actor, self.target_actor), (self.qf1, self.qf1_target),
                                   (self.qf2, self.qf2_target)):
                for param, target_param in zip(online.parameters(), target.parameters(), strict=True):
                    target_param.data.copy_(self.tau * param.data + (1 - self.tau) * target_param.data)
            metrics["actor_loss"] = actor_loss.item()
        self.global_step += 1
        return metrics


# ---- timing ---------------------------------------------------------------------------------


def random_batches(count: int, seed: int = 0) -> list[Batch]:
    rng = np.random.default_rng(seed)
    return [Batch(obs=rng.normal(size=(BATCH, OBS_DIM)).astype(np.float32),
                  action=rng.uniform(-1, 1, (BATCH, ACT_DIM)).astype(np.float32),
                  reward=rng.normal(size=BATCH).astype(np.float32),
                  next_obs=rng.normal(size=(BATCH, OBS_DIM)).astype(np.float32),
                  discount=np.where(rng.random(BATCH) < 0.02, 0.0, 0.99).astype(np.float32))
            for _ in range(count)]


def time_chunk(update, batches: list[Batch], updates: int, offset: int) -> tuple[float, float]:
    """(wall seconds, process CPU seconds) for ``updates`` calls of ``update``."""
    wall, cpu = time.perf_counter(), time.process_time()
    for i in range(updates):
        update(batches[(offset + i) % len(batches)])
    return time.perf_counter() - wall, time.process_time() - cpu


def previous_agent(rev: str) -> type | None:
    """`DDPGAgent` as flightrl had it at git revision ``rev``: its ``ddpg.py`` and ``networks.py``
    read with ``git show`` and loaded as modules of their own, beside today's. None without git."""
    root = Path(__file__).resolve().parents[1]
    modules = {}
    for name in ("networks", "ddpg"):
        path = f"flightrl/agents/{name}.py"
        try:
            source = subprocess.run(["git", "-C", str(root), "show", f"{rev}:{path}"], check=True,
                                    capture_output=True, text=True).stdout
        except (OSError, subprocess.CalledProcessError) as err:
            print(f"(no training-config comparison: cannot read {rev}:{path}: {err})")
            return None
        module = types.ModuleType(f"_previous_{name}")
        sys.modules[module.__name__] = module  # dataclasses look their class's module up
        source = source.replace("from flightrl.agents.networks import", "from _previous_networks import")
        exec(compile(source, f"{rev}:{path}", "exec"), module.__dict__)  # our own git history, not input
        modules[name] = module
    return modules["ddpg"].DDPGAgent


def previous_config(train) -> object:
    """``train``'s agent settings as the config class of the revision `previous_agent` loaded: its
    ``DDPGConfig`` (before the split it also held the loop's settings, so those are passed too) or, in
    a later revision, its ``AgentConfig``. Only the keys that revision knew (the bench's batches hold
    no recorded rows, so e.g. bc_weight is idle)."""
    module = sys.modules["_previous_ddpg"]
    old_config = getattr(module, "DDPGConfig", None) or module.AgentConfig
    values = {**{key: getattr(train, key) for key in LOOP_KEYS_OF_V1}, **train.agent.to_dict()}
    known = {f.name for f in dataclasses.fields(old_config)}
    return old_config.from_dict({k: v for k, v in values.items() if k in known})


def training_config(args, batches: list[Batch]) -> None:
    """``flightrl train``'s agent on one thread: today's update vs the one at ``args.previous``."""
    from flightrl.train.config import TrainConfig

    old_agent = previous_agent(args.previous)
    if old_agent is None:
        return
    train = TrainConfig()
    config = train.agent
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        previous = old_agent(OBS_DIM, ACT_DIM, previous_config(train))
        today = DDPGAgent(OBS_DIM, ACT_DIM, config)
        print(f"Training config (TrainConfig().agent: hidden {config.hidden}, twin critics "
              f"{config.twin_critics}, critic LayerNorm {config.critic_layernorm}; TrainConfig().batch_size "
              f"{train.batch_size}; the bench's batches hold {BATCH}), 1 torch thread")
        compare("  DDPGAgent.update today vs at " + args.previous, previous.update, today.update, batches, args,
                names=(f"flightrl@{args.previous}", "flightrl"), target="")
    finally:
        torch.set_num_threads(threads)


def pendulum_sanity(steps: int, seed: int = 0) -> None:
    """Train on gymnasium's Pendulum-v1 with the loop of `flightrl.agents.ddpg`'s docstring and
    print the greedy return (random ≈ −1200, solved ≈ −150 to −200)."""
    import gymnasium as gym

    from flightrl.agents.buffers import ReplayBuffer

    env = gym.make("Pendulum-v1")
    agent = DDPGAgent(3, 1, cleanrl_ddpg(seed=seed), action_low=-2.0, action_high=2.0)
    buffer = ReplayBuffer(steps, 3, 1, gamma=PENDULUM_GAMMA, seed=seed)
    obs, _ = env.reset(seed=seed)
    start = time.perf_counter()
    for step in range(steps):
        action = agent.random_action(1)[0] if step < PENDULUM_LEARNING_STARTS else agent.act(obs, explore=True)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        buffer.add(obs, action, reward, next_obs, terminated, truncated)
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
        if step >= PENDULUM_LEARNING_STARTS:
            agent.update(buffer.sample(PENDULUM_BATCH))
    returns = []
    for episode in range(5):
        obs, _ = env.reset(seed=1000 + episode)
        done, total = False, 0.0
        while not done:
            obs, reward, terminated, truncated, _ = env.step(agent.act(obs))
            total, done = total + reward, terminated or truncated
        returns.append(total)
    print(f"Pendulum-v1: {steps} steps in {time.perf_counter() - start:.0f} s; greedy return over 5 episodes "
          f"{np.mean(returns):.0f} ± {np.std(returns):.0f} (random ≈ -1200)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--chunk", type=int, default=20, help="updates per timed chunk")
    parser.add_argument("--rounds", type=int, default=30, help="alternating chunks of each contender")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    parser.add_argument("--algo", choices=("ddpg", "td3", "train", "both", "all"), default="all",
                        help="which update to time: both = ddpg + td3; all = both + the training config")
    parser.add_argument("--previous", default=PREVIOUS, metavar="REV",
                        help="git revision whose DDPGAgent the training config is compared with")
    parser.add_argument("--pendulum", type=int, default=0, metavar="STEPS",
                        help="instead: train STEPS env steps on Pendulum-v1 and print the return")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.pendulum:
        pendulum_sanity(args.pendulum)
        return
    torch.manual_seed(0)
    batches = random_batches(32)
    print(f"DDPG/TD3 updates/s: obs {OBS_DIM}, action {ACT_DIM}, hidden {HIDDEN}x{HIDDEN}, batch {BATCH}, "
          f"actor every 2nd update; {args.rounds} rounds x {args.chunk} updates each; torch {torch.__version__}, "
          f"torch.get_num_threads() = {torch.get_num_threads()}")
    ddpg = cleanrl_ddpg(hidden=(HIDDEN, HIDDEN), policy_delay=2)
    td3 = cleanrl_ddpg(hidden=(HIDDEN, HIDDEN), policy_delay=2, twin_critics=True, policy_noise=0.2)
    algos = {"DDPG": (ddpg, CleanRLStyleDDPG), "TD3 (twin critics)": (td3, CleanRLStyleTD3)}
    if args.algo not in ("both", "all"):
        algos = {name: v for name, v in algos.items() if name.lower().startswith(args.algo)}
    for title, (config, reference) in algos.items():
        compare(f"{title}: DDPGAgent.update", reference().update, DDPGAgent(OBS_DIM, ACT_DIM, config).update,
                batches, args)
    if args.algo in ("train", "all"):
        training_config(args, batches)


def compare(title: str, reference, ours, batches: list[Batch], args, *,
            names: tuple[str, str] = ("cleanrl-style", "flightrl"), target: str = " (target >= 1.3x)") -> None:
    """Alternating timed chunks of the two; prints updates/s and the ratios."""
    contenders = dict(zip(names, (reference, ours), strict=True))
    for update in contenders.values():  # warm up allocator and kernels
        time_chunk(update, batches, 10, 0)
    # Short chunks, alternating, many rounds: a load spike from other processes hits a few chunks
    # of both contenders, and the per-chunk best and median stay meaningful.
    wall: dict[str, list[float]] = {name: [] for name in contenders}
    cpu: dict[str, list[float]] = {name: [] for name in contenders}
    for r in range(args.rounds):
        for name, update in contenders.items():
            w, c = time_chunk(update, batches, args.chunk, r * args.chunk)
            wall[name].append(args.chunk / w)
            cpu[name].append(args.chunk / max(c, 1e-9))
    print(title + " (updates/s)")
    for name in contenders:
        print(f"  {name:18s} wall: best {max(wall[name]):7.1f}  median {statistics.median(wall[name]):7.1f}   "
              f"per CPU-second: median {statistics.median(cpu[name]):7.1f}")
    slow, fast = names
    best = max(wall[fast]) / max(wall[slow])
    median = statistics.median(wall[fast]) / statistics.median(wall[slow])
    per_cpu = statistics.median(cpu[fast]) / statistics.median(cpu[slow])
    print(f"  speed-up {fast} / {slow}: wall best {best:.2f}x, wall median {median:.2f}x, "
          f"per CPU-second {per_cpu:.2f}x{target}", flush=True)


if __name__ == "__main__":
    main()
