"""Recorded flights as RL transitions: what the pilot (or the onboard tracker) did, in the env's terms.

Each dataset episode of n frames gives n − 1 transitions (obs_t, action_t, reward_t, obs_t+1).
The observation comes from the dataset's columns through the same ``observation`` function the
envs use (box held while lost, rates from the angle changes, previous action); the action is the
dataset's rate (deg/s) over the dataset's ``gimbal.max_rate_dps``, clipped to [−1, 1]
(DESIGN.md). The reward needs the aim error in metres: the target's ground track is rebuilt from
the boxes (``target.reconstruct_ground_track``) and compared with the aim point of the recorded
gimbal angles, with the same engage, out-of-frame and hold rules as the env. ``terminated`` is
where the env would end the episode (engage in modes table2/1-4, leaving the frame);
``truncated`` marks each dataset episode's last transition (the recording just stops).
"""

from __future__ import annotations

import numpy as np

from flightrl.dataset import schema
from flightrl.dataset.load import open_flight
from flightrl.env import camera, rewards, target
from flightrl.env.config import EnvConfig
from flightrl.env.detection import target_in_image
from flightrl.env.flights import FlightTable
from flightrl.env.geometry import aim_point, gimbal_pose
from flightrl.env.gimbal_env import resolve_config
from flightrl.env.mathops import SCALAR
from flightrl.env.observation import hold_last_seen, observation
from flightrl.errors import DatasetError

KEYS = ("obs", "action", "reward", "next_obs", "terminated", "truncated", "episode")


def transitions_from_dataset(dataset, reward_mode: str | None = None, config: EnvConfig | None = None
                             ) -> dict[str, np.ndarray]:
    """Transitions of every dataset episode with at least two boxed frames, of the flights the config flies
    (``flight_weights``: a held-out flight lends no transition).

    ``dataset``: folder or FlightData; ``reward_mode`` overrides the config's (default "4").
    Returns arrays keyed obs (M, 11) float32, action (M, 2) float32, reward (M,) float32,
    next_obs (M, 11), terminated (M,) bool, truncated (M,) bool, episode (M,) int64.
    """
    flight = open_flight(dataset)
    meta = flight.metadata
    where = str(getattr(flight, "root", "dataset"))
    if meta.gimbal.angles_source != "recorded":
        raise DatasetError(f"the gimbal angles were not recorded (angles_source={meta.gimbal.angles_source!r}), "
                           "so the recorded actions are all zero", where=f"{where}: meta/flightrl.json gimbal",
                           fix="ingest a recording with a gimbal angle topic (--gimbal-topic) or telemetry")
    cfg = resolve_config(flight, config, reward_mode, None, None, {"detection_noise": False})
    flown = FlightTable.build(cfg, flight).weight[flight.episode_flights()] > 0
    parts = [_episode(flight, ep, cfg) for ep in range(flight.num_episodes) if flown[ep]]
    parts = [p for p in parts if p is not None]
    if not parts:
        raise DatasetError("no episode has two frames with a target box, so no reward can be computed", where=where,
                           fix="ingest with a detector (--detector log|pad|yolo)")
    return {k: np.concatenate([p[k] for p in parts]) for k in KEYS}


def _episode(flight, ep: int, cfg: EnvConfig) -> dict[str, np.ndarray] | None:
    rows = flight.episode(ep)
    state, box, act_dps = flight.state[rows].astype(np.float64), flight.target[rows], flight.action[rows]
    n = len(state)
    meta = flight.episode_record(ep)  # the episode's own flight: its altitude, camera and gimbal
    track = target.reconstruct_ground_track(box, state, altitude_m=meta.altitude_m, hfov_deg=meta.camera.hfov_deg,
                                            width=flight.width, height=flight.height)
    if n < 2 or track is None:
        return None
    yaw, pitch = state[:, 0], state[:, 1]
    visible = box[:, schema.TVIS] > 0
    held = hold_last_seen(box[:, :4].astype(np.float64), visible)
    rates = np.zeros_like(state)
    rates[1:] = np.diff(state, axis=0) * flight.fps
    action = np.clip(act_dps / meta.gimbal.max_rate_dps, -1.0, 1.0).astype(np.float32)
    prev_action = np.concatenate([np.zeros((1, 2), np.float32), action[:-1]])
    obs = observation(2.0 * held[:, 0] - 1.0, 2.0 * held[:, 1] - 1.0, held[:, 2], held[:, 3], visible, yaw, pitch,
                      rates[:, 0], rates[:, 1], prev_action[:, 0], prev_action[:, 1],
                      pitch_limits_deg=cfg.pitch_limits_deg, max_rate_dps=cfg.max_rate_dps)

    # The same error, frame and engage rules as sim.sense, on the recorded camera (hovering at the origin).
    pose = gimbal_pose(yaw, pitch)
    aim_x, aim_y = aim_point(0.0, 0.0, meta.altitude_m, pose)
    f_px = camera.focal_px(flight.width, meta.camera.hfov_deg)
    *_, in_frame = target_in_image(track[:, 0], track[:, 1], 0.0, 0.0, meta.altitude_m, pose, cfg.pad_size_m / 2,
                                   f_px, flight.width, flight.height)
    dist = np.hypot(aim_x - track[:, 0], aim_y - track[:, 1])
    engaged = dist < cfg.engage_radius_m
    left = in_frame[:-1] & ~in_frame[1:]
    hold = np.zeros(n - 1, dtype=np.int64)
    count = 0
    for t in range(n - 1):  # the hold counter is sequential; episodes are short enough for a loop
        count = rewards.count_hold(count, bool(engaged[t + 1] and dist[t + 1] < cfg.hold_radius_m), SCALAR)
        hold[t] = count
        count = int(rewards.restart_hold(count, cfg.hold_steps, SCALAR))
    reward = rewards.reward(cfg.reward_mode, engaged=engaged[1:], out_of_frame=left, dist=dist[1:],
                            prev_dist=dist[:-1], hold_count=hold, hold_steps=cfg.hold_steps)
    terminated = (engaged[1:] & cfg.terminate_on_engage) | (left & cfg.terminate_on_out_of_frame)
    truncated = np.zeros(n - 1, dtype=bool)
    truncated[-1] = not terminated[-1]
    return {"obs": obs[:-1], "action": action[:-1], "reward": reward.astype(np.float32), "next_obs": obs[1:],
            "terminated": terminated, "truncated": truncated, "episode": np.full(n - 1, ep, dtype=np.int64)}
