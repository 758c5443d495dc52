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


class Axes(NamedTuple):
    """Camera axes in the world frame: optical axis d, image-right r (no z part), image-down b."""

    dx: object
    dy: object
    dz: object
    rx: object
    ry: object
    bx: object
    by: object
    bz: object


DEG = np.pi / 180.0


def camera_axes(yaw_deg, pitch_deg, xp=ARRAY) -> Axes:
    psi, theta = yaw_deg * DEG, pitch_deg * DEG
    sp, cp, st, ct = xp.sin(psi), xp.cos(psi), xp.sin(theta), xp.cos(theta)
    return Axes(ct * sp, ct * cp, st, cp, -sp, st * sp, st * cp, -ct)


def aim_point(cam_x, cam_y, cam_z, axes: Axes, xp=ARRAY):
    """Where the optical axis meets the ground z = 0 (capped at MAX_AIM_RANGE_M for a raised axis)."""
    # Distance along the axis to the ground; an axis pointing up would give a negative one.
    along = cam_z / xp.maximum(-axes.dz, cam_z / MAX_AIM_RANGE_M)
    return cam_x + axes.dx * along, cam_y + axes.dy * along


def camera_frame(px, py, cam_x, cam_y, cam_z, axes: Axes):
    """The ground point (px, py, 0) in camera coordinates: (right, down, depth along the axis), metres."""
    rx, ry, rz = px - cam_x, py - cam_y, -cam_z
    return (rx * axes.rx + ry * axes.ry, rx * axes.bx + ry * axes.by + rz * axes.bz,
            rx * axes.dx + ry * axes.dy + rz * axes.dz)


def to_pixel(right, down, depth, f_px, width, height, xp=ARRAY):
    """Pinhole projection of camera coordinates to pixels (u right, v down)."""
    # Points behind the camera are divided by a tiny positive depth; callers mask them with depth > 0.
    inv = f_px / xp.maximum(depth, 1e-6)
    return width * 0.5 + right * inv, height * 0.5 + down * inv


def ground_to_pixel(px, py, cam_x, cam_y, cam_z, axes: Axes, f_px, width, height, xp=ARRAY):
    """Pixel (u right, v down) of the ground point (px, py, 0), and its depth along the axis (> 0: in front)."""
    right, down, depth = camera_frame(px, py, cam_x, cam_y, cam_z, axes)
    u, v = to_pixel(right, down, depth, f_px, width, height, xp)
    return u, v, depth


def look_at(cam_pos, ground_xy) -> tuple[np.ndarray, np.ndarray]:
    """Gimbal (yaw, pitch) in degrees whose optical axis passes through the ground point(s) (inverse of aim_point)."""
    cam_pos = np.asarray(cam_pos, dtype=np.float64)
    rel = np.asarray(ground_xy, dtype=np.float64) - cam_pos[..., :2]
    yaw = np.degrees(np.arctan2(rel[..., 0], rel[..., 1]))
    pitch = -np.degrees(np.arctan2(cam_pos[..., 2], np.hypot(rel[..., 0], rel[..., 1])))
    return yaw, pitch
