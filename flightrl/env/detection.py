"""The simulated detector: the target's true box by projection, then the dataset's own noise.

The true box: the target's square footprint (``pad_size_m``) on the ground, its four corners
projected through the pinhole camera; the box centre is the projection of the target's centre
(so a gimbal aimed at the target sees it exactly at the image centre) and its size the corners'
extent. The target is *in frame* when its centre projects inside the image, in front of the
camera.

The noise, from ``FlightData.metadata.detector.stats`` (SPEC §7):

- misses come in runs: a two-state chain that loses a seen target with probability
  ``p_lose`` and finds a lost one with ``p_recover = 1 / mean_miss_run``;
  ``p_lose = miss_rate / (1 − miss_rate) · p_recover`` makes the long-run miss share equal the
  dataset's ``miss_rate``;
- the centre jitters frame to frame: ``center_jitter`` is the std of the frame-to-frame change,
  so each frame's own error has std ``center_jitter / √2``; we draw it uniform (same std) so the
  single and vector envs draw identical numbers with plain arithmetic (see ``noise``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightrl.env.geometry import Pose
from flightrl.env.mathops import ARRAY


@dataclass(frozen=True)
class DetectorNoise:
    p_lose: float = 0.0
    p_recover: float = 1.0
    jitter_halfwidth: float = 0.0
    """Half-width of the uniform centre error, normalised image units."""

    @classmethod
    def from_stats(cls, stats, enabled: bool = True) -> DetectorNoise:
        if not enabled:
            return cls()
        miss = min(max(float(stats.miss_rate), 0.0), 0.99)
        run = max(float(stats.mean_miss_run), 1.0)
        p_recover = 1.0 / run
        p_lose = min(miss / (1.0 - miss) * p_recover, 1.0)
        jitter_std = float(stats.center_jitter) / math.sqrt(2.0)
        return cls(p_lose=p_lose, p_recover=p_recover, jitter_halfwidth=math.sqrt(3.0) * jitter_std)


def target_in_image(tx, ty, cam_x, cam_y, cam_z, pose: Pose, half_size: float, f_px: float, width: int,
                    height: int, xp=ARRAY):
    """Projected target: centre (u, v) px, box (w, h) px, centre in front of the camera, centre inside the image.

    geometry.camera_frame and to_pixel, written out inline: this runs every step of every env.
    """
    sy, cy, sp, cp = pose
    east, north, up = tx - cam_x, ty - cam_y, -cam_z
    forward = east * sy + north * cy
    right, down, depth = east * cy - north * sy, forward * sp - up * cp, forward * cp + up * sp
    inv = f_px / xp.maximum(depth, 1e-6)
    u, v = width * 0.5 + right * inv, height * 0.5 + down * inv
    # The footprint's corners (±s, ±s) from the centre move `forward` and `right` by ±a or ±b,
    # a = s (sin ψ + cos ψ), b = s (sin ψ − cos ψ); down and depth follow forward (× sin θ, cos θ).
    # The box is the corners' extent (the image-centre offset cancels in it).
    a, b = half_size * (sy + cy), half_size * (sy - cy)
    depth_a, depth_b, down_a, down_b = cp * a, cp * b, sp * a, sp * b
    inv0 = f_px / xp.maximum(depth - depth_a, 1e-6)  # south-west: forward − a, right + b
    inv1 = f_px / xp.maximum(depth + depth_b, 1e-6)  # south-east: forward + b, right + a
    inv2 = f_px / xp.maximum(depth + depth_a, 1e-6)  # north-east: forward + a, right − b
    inv3 = f_px / xp.maximum(depth - depth_b, 1e-6)  # north-west: forward − b, right − a
    u0, u1, u2, u3 = (right + b) * inv0, (right + a) * inv1, (right - b) * inv2, (right - a) * inv3
    v0, v1, v2, v3 = (down - down_a) * inv0, (down + down_b) * inv1, (down + down_a) * inv2, (down - down_b) * inv3
    box_w = xp.max4(u0, u1, u2, u3) - xp.min4(u0, u1, u2, u3)
    box_h = xp.max4(v0, v1, v2, v3) - xp.min4(v0, v1, v2, v3)
    front = depth > 1e-6
    in_frame = front & (u >= 0.0) & (u < width) & (v >= 0.0) & (v < height)
    return u, v, box_w, box_h, front, in_frame


def detector_missing(was_missing, u_draw, noise: DetectorNoise, xp=ARRAY):
    """The miss chain's next state from one uniform draw."""
    return xp.where(was_missing, u_draw >= noise.p_recover, u_draw < noise.p_lose)


def jitter(u_draw, noise: DetectorNoise):
    """Centre error (normalised units) from a uniform draw in [0, 1)."""
    return (2.0 * u_draw - 1.0) * noise.jitter_halfwidth
