"""EpisodeTrace: one episode as the viewer draws it, whatever it came from.

A dataset episode and a replay-environment episode hold the same quantities in different
forms: the dataset has gimbal angles, boxes (normalised) and rate actions; the environment
reports, per step, an info dict (``GimbalTrackEnv._info``) with ground positions, the wind and
the errors. ``EpisodeTrace`` is the common, plain-numpy form the logging functions read, so the
viewer has one drawing path for both. Pure numpy: no rerun here.

Ground quantities a dataset lacks are derived with the pinhole model of docs/DESIGN.md: the
aim point is where the optical axis meets the ground (camera at ``(0, 0, altitude)``), the
target's ground position is its box centre back-projected onto the ground.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from flightrl.dataset import schema
from flightrl.env import camera
from flightrl.errors import DatasetError

# The info keys of GimbalTrackEnv the viewer reads (all others are ignored).
INFO_KEYS = ("aim_error_m", "pixel_error", "engaged", "out_of_frame", "target_xy", "aim_xy", "wind_force",
             "command_dps", "yaw_deg", "pitch_deg", "drone_pos")


@dataclass
class EpisodeTrace:
    """Per-step arrays of one episode (T steps); optional ones are None when the source lacks them."""

    width: int
    """Camera image width (px)."""
    height: int
    """Camera image height (px)."""
    fps: float
    frame_index: np.ndarray
    """(T,) int64: the ``frame`` timeline."""
    time_s: np.ndarray
    """(T,) float64: the ``time`` timeline (seconds from the episode's start)."""
    yaw_deg: np.ndarray
    """(T,) gimbal yaw (DESIGN.md: positive right, unwrapped)."""
    pitch_deg: np.ndarray
    """(T,) gimbal pitch (0 horizon, negative down)."""
    command_dps: np.ndarray
    """(T, 2) commanded yaw and pitch rate, deg/s."""
    box_px: np.ndarray
    """(T, 4) target box centre x, centre y, width, height in pixels (zeros where not visible)."""
    visible: np.ndarray
    """(T,) bool: the target is in the image (dataset: the detector saw it)."""
    aim_xy: np.ndarray
    """(T, 2) ground point the camera looks at (m; NaN when the axis is above the horizon)."""
    target_xy: np.ndarray
    """(T, 2) target's ground position (m; NaN where unknown)."""
    pixel_error: np.ndarray
    """(T,) distance of the target from the image centre (px; NaN where not visible)."""
    confidence: np.ndarray | None = None
    """(T,) detector confidence (dataset episodes)."""
    reward: np.ndarray | None = None
    """(T,) reward received on arriving at the step (NaN at the reset step)."""
    wind_force: np.ndarray | None = None
    """(T, 3) wind force on the airframe (N)."""
    drone_pos: np.ndarray | None = None
    """(T, 3) drone (camera) position (m), wind drift included."""
    engaged: np.ndarray | None = None
    """(T,) bool: target within the engage radius."""
    out_of_frame: np.ndarray | None = None
    """(T,) bool: the target left the image at this step."""
    dataset_episode: int | None = None
    """The dataset episode an env episode was drawn from (its flight's ground and camera), for re-rendering."""
    aircraft_deg: np.ndarray | None = None
    """(T, 3) aircraft roll, pitch, yaw (deg; flightrl's signs, yaw unwrapped): a dataset's optional
    ``observation.aircraft``."""

    @property
    def num_steps(self) -> int:
        return len(self.frame_index)

    @property
    def aim_error_m(self) -> np.ndarray:
        """(T, 2) aim point minus target, metres (the paper's X and Y error)."""
        return self.aim_xy - self.target_xy

    # -- persistence: a run folder keeps its evaluation episodes as .npz -------------------------------

    def save(self, path: str | Path) -> Path:
        """Write the trace as a compressed ``.npz`` (arrays only; None fields are left out)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f.name: np.asarray(getattr(self, f.name)) for f in fields(self) if getattr(self, f.name) is not None}
        np.savez_compressed(path, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> EpisodeTrace:
        try:
            with np.load(path) as data:
                values = {k: data[k] for k in data.files}
        except (OSError, ValueError) as err:
            raise DatasetError(f"cannot read episode trace: {err}", where=path,
                               fix="write it with EpisodeTrace.save or flightrl.viz.save_eval_episodes") from err
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise DatasetError(f"not an episode trace (unknown arrays {unknown})", where=path,
                               fix="write it with EpisodeTrace.save")
        for key in ("width", "height", "dataset_episode"):
            if key in values:
                values[key] = int(values[key])
        values["fps"] = float(values["fps"])
        return cls(**values)


def _stack(infos: list[dict] | dict, key: str) -> np.ndarray | None:
    """One info key over the steps, as an array (None if the key is absent)."""
    if isinstance(infos, dict):
        return None if key not in infos else np.asarray(infos[key])
    if not infos or key not in infos[0]:
        return None
    return np.asarray([info[key] for info in infos])


def target_box_px(target_xy, cam_pos, yaw_deg, pitch_deg, *, width: int, height: int, hfov_deg: float,
                  size_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The image box of a square ground target of side ``size_m``: (T, 4) cx, cy, w, h in px, and in-image mask.

    The box bounds the projections of the square's four corners, as a detector's box bounds
    the target; it is clipped to the image.
    """
    target_xy = np.asarray(target_xy, dtype=np.float64)
    half = size_m / 2.0
    offsets = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    corners = np.concatenate([target_xy[:, None, :] + offsets, np.zeros((len(target_xy), 4, 1))], -1)
    f = camera.focal_px(width, hfov_deg)
    u, v, front = camera.project(corners, np.asarray(cam_pos)[:, None, :], np.asarray(yaw_deg)[:, None],
                                 np.asarray(pitch_deg)[:, None], f, width, height)
    cu, cv, cfront = camera.project(np.concatenate([target_xy, np.zeros((len(target_xy), 1))], -1), cam_pos,
                                    yaw_deg, pitch_deg, f, width, height)
    inside = camera.in_image(cu, cv, width, height, cfront) & front.all(-1)
    x0, x1 = np.clip(u.min(-1), 0, width), np.clip(u.max(-1), 0, width)
    y0, y1 = np.clip(v.min(-1), 0, height), np.clip(v.max(-1), 0, height)
    box = np.stack([(x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0], -1)
    return np.where(inside[:, None], box, 0.0), inside


def trace_from_infos(infos: list[dict] | dict, *, width: int, height: int, fps: float, hfov_deg: float,
                     rewards=None, target_size_m: float = 1.0, dataset_episode: int | None = None) -> EpisodeTrace:
    """An env episode as a trace.

    ``infos``: the info dicts of ``reset`` then of every ``step`` (a list of dicts, or a dict of
    per-step arrays with the same keys). ``rewards``: one per ``step`` (len(infos) − 1 values,
    the reset step gets NaN) or one per info. Image size, fps, field of view and target size
    are the env's resolved config (``env.unwrapped.config``: width, height, fps, hfov_deg,
    pad_size_m).
    """
    yaw, pitch = _stack(infos, "yaw_deg"), _stack(infos, "pitch_deg")
    target_xy, aim_xy = _stack(infos, "target_xy"), _stack(infos, "aim_xy")
    if yaw is None or target_xy is None or aim_xy is None:
        raise ValueError(f"infos lack the GimbalTrackEnv keys the viewer needs ({', '.join(INFO_KEYS)})")
    n = len(yaw)
    drone_pos = _stack(infos, "drone_pos")
    if drone_pos is None:
        raise ValueError("infos lack 'drone_pos' (GimbalTrackEnv reports it every step)")
    box, inside = target_box_px(target_xy, drone_pos, yaw, pitch, width=width, height=height, hfov_deg=hfov_deg,
                                size_m=target_size_m)
    # The env's pixel error is the target centre's; without it, the box centre's (its bounds' centre).
    pixel_error = _stack(infos, "pixel_error")
    if pixel_error is None:
        pixel_error = np.hypot(box[:, 0] - width / 2, box[:, 1] - height / 2)
    pixel_error = np.where(inside, pixel_error.astype(np.float64), np.nan)
    reward = None
    if rewards is not None:
        reward = np.asarray(rewards, dtype=np.float64)
        if len(reward) == n - 1:
            reward = np.concatenate([[np.nan], reward])
        if len(reward) != n:
            raise ValueError(f"{len(reward)} rewards for {n} infos: pass one per step (len(infos) - 1) or one per info")
    command = _stack(infos, "command_dps")
    flags = {k: (None if (a := _stack(infos, k)) is None else a.astype(bool)) for k in ("engaged", "out_of_frame")}
    wind = _stack(infos, "wind_force")
    steps = np.arange(n)
    return EpisodeTrace(
        width=int(width), height=int(height), fps=float(fps), frame_index=steps.astype(np.int64),
        time_s=steps / float(fps), yaw_deg=yaw.astype(np.float64), pitch_deg=pitch.astype(np.float64),
        command_dps=(np.zeros((n, 2)) if command is None else command.astype(np.float64)),
        box_px=box, visible=inside, aim_xy=aim_xy.astype(np.float64), target_xy=target_xy.astype(np.float64),
        pixel_error=pixel_error, reward=reward, wind_force=None if wind is None else wind.astype(np.float64),
        drone_pos=drone_pos.astype(np.float64), dataset_episode=dataset_episode, **flags,
    )


def trace_from_flight(flight, episode: int) -> EpisodeTrace:
    """A dataset episode (``flightrl.dataset.load.FlightData``) as a trace, ground positions derived."""
    if not 0 <= episode < flight.num_episodes:
        raise DatasetError(f"no episode {episode}: the dataset has {flight.num_episodes}", where="--episode",
                           fix=f"choose 0 … {flight.num_episodes - 1}")
    rows = flight.episode(episode)
    w, h = flight.width, flight.height
    yaw, pitch = flight.state[rows, 0].astype(np.float64), flight.state[rows, 1].astype(np.float64)
    target = flight.target[rows].astype(np.float64)
    visible = target[:, schema.TVIS] > 0
    box = target[:, [schema.TX, schema.TY, schema.TW, schema.TH]] * [w, h, w, h] * visible[:, None]
    altitude = float(flight.metadata.altitude_m)
    hfov = float(flight.metadata.camera.hfov_deg)
    cam = np.array([0.0, 0.0, altitude])
    aim, aim_ok = camera.aim_point(cam, yaw, pitch)
    ground, ground_ok = camera.pixel_ray_to_ground(box[:, 0], box[:, 1], cam, yaw, pitch, camera.focal_px(w, hfov), w, h)
    timestamp = flight.timestamp[rows]
    aircraft = getattr(flight, "aircraft", None)
    return EpisodeTrace(
        width=w, height=h, fps=flight.fps, frame_index=flight.frame_index[rows].astype(np.int64),
        time_s=(timestamp - timestamp[0]).astype(np.float64), yaw_deg=yaw, pitch_deg=pitch,
        command_dps=flight.action[rows].astype(np.float64), box_px=box, visible=visible,
        aim_xy=np.where(aim_ok[:, None], aim, np.nan),
        target_xy=np.where((visible & ground_ok)[:, None], ground, np.nan),
        pixel_error=np.where(visible, np.hypot(box[:, 0] - w / 2, box[:, 1] - h / 2), np.nan),
        confidence=target[:, schema.TCONF],
        aircraft_deg=None if aircraft is None else aircraft[rows].astype(np.float64),
    )
