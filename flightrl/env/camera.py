"""Pinhole gimbal camera over a ground plane: pure, batched numpy (conventions: docs/DESIGN.md).

Every function takes arrays with a leading batch axis (or scalars) and broadcasts, so the single
env, the vector env, the renderer and the dataset conversions share one implementation.
"""

from __future__ import annotations

import numpy as np


def focal_px(width: float, hfov_deg: float) -> float:
    """Focal length in pixels for an image ``width`` wide with horizontal field of view ``hfov_deg``."""
    return (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)


def camera_basis(yaw_deg, pitch_deg):
    """Optical axis d, image-right r and image-down b as (..., 3) unit vectors in the world frame."""
    psi, theta = np.radians(yaw_deg), np.radians(pitch_deg)
    sp, cp, st, ct = np.sin(psi), np.cos(psi), np.sin(theta), np.cos(theta)
    zero = np.zeros_like(sp * ct)
    d = np.stack([ct * sp, ct * cp, st + zero], -1)
    r = np.stack([cp + zero, -sp + zero, zero], -1)
    b = np.stack([st * sp, st * cp, -ct + zero], -1)
    return d, r, b


def aim_point(cam_pos, yaw_deg, pitch_deg):
    """Where the optical axis meets the ground z = 0: (..., 2) xy and a validity mask (axis below horizon)."""
    cam_pos = np.asarray(cam_pos, dtype=np.float64)
    d, _, _ = camera_basis(yaw_deg, pitch_deg)
    valid = d[..., 2] < -1e-6
    scale = np.where(valid, cam_pos[..., 2] / np.where(valid, -d[..., 2], 1.0), np.inf)
    return cam_pos[..., :2] + d[..., :2] * scale[..., None], valid


def project(points, cam_pos, yaw_deg, pitch_deg, f_px: float, width: int, height: int):
    """Project world points (..., 3) to pixels: returns u, v and a mask of points in front of the camera."""
    d, r, b = camera_basis(yaw_deg, pitch_deg)
    rel = np.asarray(points, dtype=np.float64) - np.asarray(cam_pos, dtype=np.float64)
    z = np.sum(rel * d, -1)
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    u = width / 2.0 + f_px * np.sum(rel * r, -1) / zs
    v = height / 2.0 + f_px * np.sum(rel * b, -1) / zs
    return u, v, front


def in_image(u, v, width: int, height: int, front=True):
    return front & (u >= 0) & (u < width) & (v >= 0) & (v < height)


def pixel_ray_to_ground(u, v, cam_pos, yaw_deg, pitch_deg, f_px: float, width: int, height: int):
    """Back-project pixels to the ground plane z = 0: (..., 2) xy and a validity mask (ray hits the ground)."""
    d, r, b = camera_basis(yaw_deg, pitch_deg)
    x = (np.asarray(u, dtype=np.float64) - width / 2.0) / f_px
    y = (np.asarray(v, dtype=np.float64) - height / 2.0) / f_px
    ray = d + x[..., None] * r + y[..., None] * b
    cam_pos = np.asarray(cam_pos, dtype=np.float64)
    valid = ray[..., 2] < -1e-9
    t = np.where(valid, cam_pos[..., 2] / np.where(valid, -ray[..., 2], 1.0), np.inf)
    return cam_pos[..., :2] + ray[..., :2] * t[..., None], valid


def ground_to_image_homography(cam_pos, yaw_deg, pitch_deg, f_px: float, width: int, height: int) -> np.ndarray:
    """3×3 H mapping ground (x, y, 1) to image (u, v, 1) up to scale, for one camera pose."""
    d, r, b = (np.asarray(v, dtype=np.float64) for v in camera_basis(yaw_deg, pitch_deg))
    c = np.asarray(cam_pos, dtype=np.float64)
    K = np.array([[f_px, 0.0, width / 2.0], [0.0, f_px, height / 2.0], [0.0, 0.0, 1.0]])
    R = np.stack([r, b, d])  # world → camera rotation (rows: camera axes)
    t = -R @ c
    # Ground points have z = 0, so the projection K [R | t] drops R's third column.
    return K @ np.column_stack([R[:, 0], R[:, 1], t])
