"""The camera maths of ``camera.py`` in component form, for floats (one env) or arrays (N envs).

``camera.py`` is the reference (it stacks 3-vectors); the equations here are the same ones
written per component so they run on Python floats as well (see ``mathops``). The tests check
that both agree. Conventions: docs/DESIGN.md (yaw positive right, pitch negative down).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from flightrl.env.mathops import ARRAY

MAX_AIM_RANGE_M = 1000.0
"""An axis at or above the horizon never meets the ground: its aim point is taken this far out."""


class Pose(NamedTuple):
    """A gimbal pose as the sines and cosines every camera formula needs (floats or arrays)."""

    sin_yaw: object
    cos_yaw: object
    sin_pitch: object
    cos_pitch: object


DEG = np.pi / 180.0


def gimbal_pose(yaw_deg, pitch_deg, xp=ARRAY) -> Pose:
    psi, theta = yaw_deg * DEG, pitch_deg * DEG
    return Pose(xp.sin(psi), xp.cos(psi), xp.sin(theta), xp.cos(theta))


def aim_point(cam_x, cam_y, cam_z, pose: Pose, xp=ARRAY):
    """Where the optical axis d = (cos θ sin ψ, cos θ cos ψ, sin θ) meets the ground z = 0.

    An axis at or above the horizon is capped at MAX_AIM_RANGE_M along the axis.
    """
    along = cam_z / xp.maximum(-pose.sin_pitch, cam_z / MAX_AIM_RANGE_M)
    horizontal = pose.cos_pitch * along
    return cam_x + pose.sin_yaw * horizontal, cam_y + pose.cos_yaw * horizontal


def camera_frame(px, py, cam_x, cam_y, cam_z, pose: Pose):
    """The ground point (px, py, 0) in camera coordinates (right, down, depth along the axis), metres.

    With ``forward`` the point's horizontal distance along the gimbal's heading, the dot products
    with r = (cos ψ, −sin ψ, 0), b = (sin θ sin ψ, sin θ cos ψ, −cos θ) and d (DESIGN.md) are:
    right = e cos ψ − n sin ψ, down = forward sin θ − up cos θ, depth = forward cos θ + up sin θ.
    """
    east, north, up = px - cam_x, py - cam_y, -cam_z
    forward = east * pose.sin_yaw + north * pose.cos_yaw
    return (east * pose.cos_yaw - north * pose.sin_yaw, forward * pose.sin_pitch - up * pose.cos_pitch,
            forward * pose.cos_pitch + up * pose.sin_pitch)


def to_pixel(right, down, depth, f_px, width, height, xp=ARRAY):
    """Pinhole projection of camera coordinates to pixels (u right, v down)."""
    # Points behind the camera are divided by a tiny positive depth; callers mask them with depth > 0.
    inv = f_px / xp.maximum(depth, 1e-6)
    return width * 0.5 + right * inv, height * 0.5 + down * inv


def ground_to_pixel(px, py, cam_x, cam_y, cam_z, pose: Pose, f_px, width, height, xp=ARRAY):
    """Pixel (u right, v down) of the ground point (px, py, 0), and its depth along the axis (> 0: in front)."""
    right, down, depth = camera_frame(px, py, cam_x, cam_y, cam_z, pose)
    u, v = to_pixel(right, down, depth, f_px, width, height, xp)
    return u, v, depth


def look_at(cam_pos, ground_xy) -> tuple[np.ndarray, np.ndarray]:
    """Gimbal (yaw, pitch) in degrees whose optical axis passes through the ground point(s) (inverse of aim_point)."""
    cam_pos = np.asarray(cam_pos, dtype=np.float64)
    rel = np.asarray(ground_xy, dtype=np.float64) - cam_pos[..., :2]
    yaw = np.degrees(np.arctan2(rel[..., 0], rel[..., 1]))
    pitch = -np.degrees(np.arctan2(cam_pos[..., 2], np.hypot(rel[..., 0], rel[..., 1])))
    return yaw, pitch
