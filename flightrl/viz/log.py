"""Small rerun logging functions, one per kind of thing the viewer shows.

Every function takes the recording stream and the entity prefix of one episode (``""`` for a
dataset episode, ``"eval/pid"``, ``"eval/ddpg"`` ... for evaluation episodes), so the entity
tree of an episode reads::

    <prefix>/camera/image                JPEG frames (EncodedImage)
    <prefix>/camera/image/target         the target's box
    <prefix>/camera/image/centre         the image-centre crosshair (static)
    <prefix>/camera/image/aim_error      arrow from the centre to the target: the pixel error
    <prefix>/gimbal/yaw, gimbal/pitch    angles (deg)
    <prefix>/gimbal/command/yaw_rate, …/pitch_rate   commanded rates (deg/s)
    <prefix>/aircraft/roll, aircraft/pitch, aircraft/yaw   the aircraft's attitude (deg), where the
                                         dataset has ``observation.aircraft``
    <prefix>/error/pixel, error/aim_x, error/aim_y   errors (px, m)
    <prefix>/reward                      reward per step (env episodes)
    <prefix>/ground/target_path, ground/aim_path     whole-episode paths (static)
    <prefix>/ground/target, ground/aim, ground/drone current positions
    <prefix>/ground/wind                 wind force arrow at the drone
    <prefix>/events                      engage / out-of-frame as text

Two timelines: ``frame`` (sequence: the frame index) and ``time`` (duration: seconds).
Series, boxes, arrows and ground points go in with ``send_columns`` (one call per entity); images per frame.
"""

from __future__ import annotations

from collections.abc import Iterable

import cv2
import numpy as np
import rerun as rr

from flightrl.viz.trace import EpisodeTrace

FRAME_TIMELINE = "frame"
TIME_TIMELINE = "time"

TARGET_COLOR = (255, 80, 40)
AIM_COLOR = (40, 200, 255)
DRONE_COLOR = (240, 240, 240)
CROSSHAIR_COLOR = (255, 235, 0)
WIND_COLOR = (120, 255, 120)
YAW_COLOR = (230, 160, 30)
PITCH_COLOR = (80, 150, 255)
ROLL_COLOR = (200, 90, 210)

WIND_ARROW_M_PER_N = 0.2
"""Length of the wind arrow on the ground view per newton of force (m/N): 5 N draws 1 m."""


def entity(prefix: str, path: str) -> str:
    return f"{prefix}/{path}" if prefix else path


def ground_view(xy: np.ndarray) -> np.ndarray:
    """World ground (x east, y north) to rerun 2-D coordinates (y down): north is drawn up."""
    xy = np.asarray(xy, dtype=np.float64)
    return np.stack([xy[..., 0], -xy[..., 1]], -1)


def set_step_time(rec: rr.RecordingStream, trace: EpisodeTrace, step: int) -> None:
    rec.set_time(FRAME_TIMELINE, sequence=int(trace.frame_index[step]))
    rec.set_time(TIME_TIMELINE, duration=float(trace.time_s[step]))


def time_columns(trace: EpisodeTrace, steps: np.ndarray | None = None) -> list[rr.TimeColumn]:
    steps = np.arange(trace.num_steps) if steps is None else steps
    return [rr.TimeColumn(FRAME_TIMELINE, sequence=trace.frame_index[steps]),
            rr.TimeColumn(TIME_TIMELINE, duration=trace.time_s[steps])]


def log_series(rec: rr.RecordingStream, path: str, trace: EpisodeTrace, values: np.ndarray, *, name: str,
               color: tuple[int, int, int] | None = None) -> None:
    """One scalar time series over the whole episode, named and coloured (one send_columns call)."""
    values = np.asarray(values, dtype=np.float64)
    rec.log(path, rr.SeriesLines(names=name, colors=color), static=True)
    rec.send_columns(path, indexes=time_columns(trace), columns=rr.Scalars.columns(scalars=values))


# -- the camera image and what is drawn on it ----------------------------------------------------------


def log_image_frame(rec: rr.RecordingStream, prefix: str, trace: EpisodeTrace) -> None:
    """The image's outline and centre crosshair (static), so the view has the image's extent without frames."""
    w, h = trace.width, trace.height
    rec.log(entity(prefix, "camera/image/frame"),
            rr.LineStrips2D([[(0, 0), (w, 0), (w, h), (0, h), (0, 0)]], colors=(90, 90, 90)), static=True)
    arm = max(0.08 * min(w, h), 4.0)
    cx, cy = w / 2, h / 2
    rec.log(entity(prefix, "camera/image/centre"),
            rr.LineStrips2D([[(cx - arm, cy), (cx + arm, cy)], [(cx, cy - arm), (cx, cy + arm)]],
                            colors=CROSSHAIR_COLOR, radii=rr.Radius.ui_points(2.0)), static=True)


def log_camera_images(rec: rr.RecordingStream, prefix: str, trace: EpisodeTrace,
                      frames: Iterable, *, jpeg_quality: int = 75, stride: int = 1) -> int:
    """JPEG-compressed camera frames; ``frames``: H×W×3 uint8 RGB arrays in step order, or (step, rgb) pairs.

    Every ``stride``-th frame is logged (the viewer holds the last one in between). Returns the
    number of images logged.
    """
    logged = 0
    for position, item in enumerate(frames):
        step, rgb = item if isinstance(item, tuple) else (position, item)
        if step % stride or step >= trace.num_steps:
            continue
        set_step_time(rec, trace, step)
        rec.log(entity(prefix, "camera/image"), jpeg_image(rgb, jpeg_quality))
        logged += 1
    return logged


def log_camera_video(rec: rr.RecordingStream, prefix: str, trace: EpisodeTrace, video_path, start_s: float) -> int:
    """The dataset's own MP4 as the camera image: the file once (static), then a frame reference per step.

    Nothing is re-encoded, so the recording is as small as the video. The episode's step i shows
    the video frame nearest ``start_s + time_s[i]`` (lerobot keeps several episodes in one file).
    Decoding H.264 needs WebCodecs in the web viewer, FFmpeg on PATH for the native one.
    """
    path = entity(prefix, "camera/image")
    asset = rr.AssetVideo(path=video_path)
    rec.log(path, asset, static=True)
    frame_ns = asset.read_frame_timestamps_nanos()
    wanted_ns = np.round((start_s + trace.time_s) * 1e9).astype(np.int64)
    nearest = np.clip(np.searchsorted(frame_ns, wanted_ns), 1, len(frame_ns) - 1)
    nearest -= (wanted_ns - frame_ns[nearest - 1]) < (frame_ns[nearest] - wanted_ns)
    rec.send_columns(path, indexes=time_columns(trace), columns=rr.VideoFrameReference.columns_nanos(frame_ns[nearest]))
    return trace.num_steps


def jpeg_image(rgb: np.ndarray, quality: int = 75) -> rr.EncodedImage:
    """An RGB frame as a JPEG-encoded rerun image (OpenCV's libjpeg-turbo: ~1.5x faster than Pillow's here)."""
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(np.asarray(rgb), cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - imencode fails only on empty or non-image arrays
        raise ValueError(f"cannot JPEG-encode an array of shape {np.shape(rgb)}")
    return rr.EncodedImage(contents=data.tobytes(), media_type="image/jpeg")


def log_target_boxes(rec: rr.RecordingStream, prefix: str, trace: EpisodeTrace, label: str = "target") -> None:
    """The target's box and the aim-error arrow (centre → target) per frame; none while the target is unseen.

    One ``send_columns`` call each: a step where the target is seen holds one box (one arrow), a
    step where it is not holds none, so the viewer draws nothing there.
    """
    seen = np.asarray(trace.visible, dtype=bool)
    if not seen.any():
        return
    box = trace.box_px[seen]
    k = len(box)
    centre = np.array([trace.width / 2, trace.height / 2])
    texts = [label] * k if trace.confidence is None else [f"{label} {c:.2f}" for c in trace.confidence[seen]]
    lengths = seen.astype(np.int32)
    rec.send_columns(entity(prefix, "camera/image/target"), indexes=time_columns(trace),
                     columns=rr.Boxes2D.columns(centers=box[:, :2], half_sizes=box[:, 2:] / 2, labels=texts,
                                                colors=np.tile(TARGET_COLOR, (k, 1))).partition(lengths))
    rec.send_columns(entity(prefix, "camera/image/aim_error"), indexes=time_columns(trace),
                     columns=rr.Arrows2D.columns(origins=np.tile(centre, (k, 1)), vectors=box[:, :2] - centre,
                                                 colors=np.tile(AIM_COLOR, (k, 1)),
                                                 labels=[f"{e:.0f} px" for e in trace.pixel_error[seen]]
                                                 ).partition(lengths))


# -- time series ---------------------------------------------------------------------------------------


def axis_colors(color: tuple[int, int, int] | None) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    """Colours of the yaw (x) and pitch (y) series: fixed ones, or shades of one controller's colour."""
    if color is None:
        return YAW_COLOR, PITCH_COLOR
    return tuple(color), tuple(int(c * 0.55) for c in color)


def log_gimbal(rec: rr.RecordingStream, prefix: str, trace: EpisodeTrace, name: str = "",
               color: tuple[int, int, int] | None = None) -> None:
    """Gimbal yaw and pitch (deg) and the commanded rates (deg/s)."""
    tag = f"{name} " if name else ""
    yaw_c, pitch_c = axis_colors(color)
    log_series(rec, entity(prefix, "gimbal/yaw"), trace, trace.yaw_deg, name=f"{tag}yaw (deg)", color=yaw_c)
    log_series(rec, entity(prefix, "gimbal/pitch"), trace, trace.pitch_deg, name=f"{tag}pitch (deg)", color=pitch_c)
    log_series(rec, entity(prefix, "gimbal/command/yaw_rate"), trace, trace.command_dps[:, 0],
               name=f"{tag}yaw rate cmd (deg/s)", color=yaw_c)
    log_series(rec, entity(prefix, "gimbal/command/pitch_rate"), trace, trace.command_dps[:, 1],
               name=f"{tag}pitch rate cmd (deg/s)", color=pitch_c)


def log_aircraft(rec: rr.RecordingStream, prefix: str, trace: EpisodeTrace, name: str = "",
                 color: tuple[int, int, int] | None = None) -> None:
    """The aircraft's roll, pitch and yaw (deg) beside the gimbal's angles; nothing without them."""
    if trace.aircraft_deg is None:
        return
    tag = f"{name} " if name else ""
    yaw_c, pitch_c = axis_colors(color)
    roll_c = ROLL_COLOR if color is None else tuple(int(c * 0.3) for c in color)
    for axis, (label, axis_color) in enumerate((("roll", roll_c), ("pitch", pitch_c), ("yaw", yaw_c))):
        log_series(rec, entity(prefix, f"aircraft/{label}"), trace, trace.aircraft_deg[:, axis],
                   name=f"{tag}aircraft {label} (deg)", color=axis_color)


def log_errors(rec: rr.RecordingStream, prefix: str, trace: EpisodeTrace, name: str = "",
               color: tuple[int, int, int] | None = None) -> None:
    """Pixel error (px), aim error along X and Y (m) and, for env episodes, the reward."""
    tag = f"{name} " if name else ""
    x_c, y_c = axis_colors(color)
    log_series(rec, entity(prefix, "error/pixel"), trace, trace.pixel_error, name=f"{tag}pixel error (px)", color=x_c)
    error = trace.aim_error_m
    log_series(rec, entity(prefix, "error/aim_x"), trace, error[:, 0], name=f"{tag}aim error x (m)", color=x_c)
    log_series(rec, entity(prefix, "error/aim_y"), trace, error[:, 1], name=f"{tag}aim error y (m)", color=y_c)
    if trace.reward is not None:
        log_series(rec, entity(prefix, "reward"), trace, trace.reward, name=f"{tag}reward", color=x_c)


def log_events(rec: rr.RecordingStream, prefix: str, trace: EpisodeTrace) -> None:
    """Text events: the target leaving the image, engaging (first step of each engaged run)."""
    path = entity(prefix, "events")
    for flags, text, level in ((trace.out_of_frame, "target left the image", rr.TextLogLevel.WARN),
                               (trace.engaged, "engaged", rr.TextLogLevel.INFO)):
        if flags is None:
            continue
        starts = np.flatnonzero(flags & ~np.concatenate([[False], flags[:-1]]))
        for step in starts:
            set_step_time(rec, trace, int(step))
            rec.log(path, rr.TextLog(text, level=level))


# -- the top-down ground view --------------------------------------------------------------------------


def _strips(xy: np.ndarray) -> list[np.ndarray]:
    """A path as line strips, broken where it is unknown (NaN)."""
    ok = np.isfinite(xy).all(-1)
    runs, current = [], []
    for point, good in zip(ground_view(xy), ok, strict=True):
        if good:
            current.append(point)
        elif current:
            runs.append(np.array(current))
            current = []
    if current:
        runs.append(np.array(current))
    return [r for r in runs if len(r) > 1]


def log_ground(rec: rr.RecordingStream, prefix: str, trace: EpisodeTrace) -> None:
    """Whole-episode target and aim paths (static), and per frame the target, aim point, drone and wind."""
    rec.log(entity(prefix, "ground/target_path"), rr.LineStrips2D(_strips(trace.target_xy), colors=TARGET_COLOR,
                                                                  labels="target path"), static=True)
    rec.log(entity(prefix, "ground/aim_path"), rr.LineStrips2D(_strips(trace.aim_xy), colors=AIM_COLOR,
                                                               labels="aim path"), static=True)
    _log_points(rec, entity(prefix, "ground/target"), trace, ground_view(trace.target_xy), TARGET_COLOR, 0.15)
    _log_points(rec, entity(prefix, "ground/aim"), trace, ground_view(trace.aim_xy), AIM_COLOR, 0.1)
    if trace.drone_pos is None:
        return
    drone = ground_view(trace.drone_pos[:, :2])
    _log_points(rec, entity(prefix, "ground/drone"), trace, drone, DRONE_COLOR, 0.2)
    if trace.wind_force is not None:
        wind = ground_view(trace.wind_force[:, :2]) * WIND_ARROW_M_PER_N
        rec.send_columns(entity(prefix, "ground/wind"), indexes=time_columns(trace),
                         columns=rr.Arrows2D.columns(origins=drone, vectors=wind,
                                                     colors=np.tile(WIND_COLOR, (len(drone), 1))))


def _log_points(rec: rr.RecordingStream, path: str, trace: EpisodeTrace, xy: np.ndarray,
                color: tuple[int, int, int], radius: float) -> None:
    """One point per step where ``xy`` is known (one send_columns call); the viewer holds it over gaps."""
    known = np.flatnonzero(np.isfinite(xy).all(-1))
    if len(known):
        rec.send_columns(path, indexes=time_columns(trace, known),
                         columns=rr.Points2D.columns(positions=xy[known], colors=np.tile(color, (len(known), 1)),
                                                     radii=np.full(len(known), radius, np.float32)))
