"""The gimbal camera's view, synthesised from a flight's real frames (conventions: docs/DESIGN.md).

The replay environment moves a virtual gimbal camera over a flat ground; this module draws what
that camera would see, from pixels a real camera recorded:

1. **Ground texture** (built once). One recorded frame is back-projected onto the ground plane
   through its recorded pose (gimbal yaw/pitch, hover altitude): the result is a top-down image
   of the ground with a known metres-per-pixel affine. The target's own box is inpainted away
   first, so the ground never shows a second, static copy of the target.
2. **Target patch** (built once). The recorded target's box, rectified onto the ground the same
   way, with a feathered alpha mask so its edges blend into the ground.
3. **Per frame**: the ground texture is warped into the image by the camera's ground→image
   homography composed with the texture's pixel→ground affine (one ``cv2.warpPerspective``,
   mirrored at its borders so the camera never sees void), rows above the horizon are sky, and
   the patch is warped onto the projection of its four ground corners inside their bounding
   rectangle only.

Wind shake needs nothing here: it is already in the camera position and gimbal angles the
environment passes in ``RenderState``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from flightrl.dataset import schema
from flightrl.env import camera
from flightrl.errors import DatasetError

# cv2.warpPerspective stores source coordinates as int16, so texture coordinates must stay
# within about ±32767 pixels of the texture origin; we keep them well inside that.
_MAX_TEXTURE_COORD = 25_000.0

# Pixel coordinates here are continuous, as in camera.project: an image spans 0…W, pixel i covers
# [i, i+1). OpenCV's warps index pixel centres at integers, so they see coordinates shifted by ½.
_INDEX_TO_CONTINUOUS = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])
_CONTINUOUS_TO_INDEX = np.array([[1.0, 0.0, -0.5], [0.0, 1.0, -0.5], [0.0, 0.0, 1.0]])


@dataclass
class RenderState:
    """Everything the renderer needs for one frame; the environment fills it (``render_state()``)."""

    cam_pos: np.ndarray
    """(3,) world metres (x east, y north, z up): the drone's camera, wind drift included."""
    yaw_deg: float
    """Gimbal yaw, degrees, positive turning right, 0 = north (DESIGN.md)."""
    pitch_deg: float
    """Gimbal pitch, degrees, 0 = horizon, −90 = straight down (DESIGN.md)."""
    target_xy: np.ndarray
    """(2,) the target's ground position (m)."""
    target_size_m: float
    """Physical size of the target's footprint: its longer side, metres."""
    visible: bool = True
    """Whether the target exists in this frame (drawn whenever True: the detector may still miss it)."""

    @classmethod
    def of_sim(cls, s, altitude_m: float, target_size_m: float, row: int | None = None) -> RenderState:
        """The frame of a replay env's state (``flightrl.env.sim.SimState``): a single env's floats, or row
        ``row`` of a vector env's arrays. Wind drift and shake are already in the pose."""
        def at(x):
            return float(x if row is None else x[row])

        return cls(cam_pos=np.array((at(s.dx), at(s.dy), altitude_m + at(s.dz))), yaw_deg=at(s.yaw),
                   pitch_deg=at(s.pitch), target_xy=np.array((at(s.target_x), at(s.target_y))),
                   target_size_m=target_size_m, visible=True)


@dataclass
class RenderConfig:
    sky_rgb: tuple[int, int, int] = (178, 196, 214)
    """Plain colour for everything above the horizon (and the far ground beyond ``min_depression_deg``)."""
    min_depression_deg: float = 2.0
    """Rows whose ray dips less than this below the horizon are sky: the ground there is a few
    texels smeared over many pixels, and its texture coordinates would overflow cv2's range."""
    feather: float = 0.2
    """Soft edge of a target given as an image (``from_images``), share of its shorter side (0 = hard)."""
    texture_max_side: int = 1024
    """Largest side of the ground texture, pixels (memory and cache footprint of the warp)."""
    tiled_cover: float = 8.0
    """The mirrored texture is tiled in memory to span this many altitudes a side (views read inside it, fast) ..."""
    tiled_max_mb: float = 32.0
    """... within this much memory; beyond it the warp wraps around, correct but slower."""
    texture_range: float = 4.0
    """The texture keeps recorded ground up to this many altitudes ahead of the recording camera."""
    source_min_depression_deg: float = 10.0
    """Recorded rows closer to the horizon than this are left out of the texture (too foreshortened)."""
    patch_margin: float = 0.15
    """Ground kept around a recorded target's box (share of its size per side), faded out by the mask."""
    erase_margin: float = 0.35
    """The target's box is grown by this share of its size before being inpainted out of the ground."""


@dataclass
class GroundTexture:
    """A top-down image of the ground and where it lies: texture (u, v, 1) → ground (x, y, 1), u, v continuous."""

    image: np.ndarray
    pixel_to_ground: np.ndarray

    @property
    def metres_per_pixel(self) -> float:
        return float(np.hypot(*self.pixel_to_ground[:2, 0]))


@dataclass
class TargetPatch:
    """The target's top-down look: RGBA uint8, alpha the soft mask (image up = north when drawn)."""

    rgba: np.ndarray
    size_m: tuple[float, float] = (1.0, 1.0)
    """The target's own (width, depth); only their ratio matters, the state gives the size."""
    margin: float = 0.0
    """Surroundings on each side, as a share of the target's size: the patch spans (1 + 2·margin)×."""


# --- pure helpers: geometry of the ground and of the horizon ---------------------------------------

def _heading_axes(yaw_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Ground unit vectors of a camera with this yaw: forward (image up) and right (image right)."""
    psi = np.radians(yaw_deg)
    return np.array([np.sin(psi), np.cos(psi)]), np.array([np.cos(psi), -np.sin(psi)])


def ground_rows(height: int, f_px: float, pitch_deg: float, min_depression_deg: float) -> tuple[int, int]:
    """Image rows [v0, v1) whose rays (through the row centres) dip at least ``min_depression_deg`` below the horizon.

    With no roll, each image row is one elevation angle: the ray through continuous row v rises
    at pitch − atan((v − H/2) / f). It meets the ground when that angle lies in (−180°, 0°); past
    −90° (pitch below −90) it looks backwards, which the same interval covers.
    """
    lo = pitch_deg + min_depression_deg          # atan(y) must exceed this ...
    hi = pitch_deg + 180.0 - min_depression_deg  # ... and stay below this
    v_lo = -np.inf if lo <= -90.0 else height / 2.0 + f_px * np.tan(np.radians(lo))
    v_hi = np.inf if hi >= 90.0 else height / 2.0 + f_px * np.tan(np.radians(hi))
    v0 = int(np.clip(np.ceil(v_lo - 0.5), 0, height))     # first row whose centre v + ½ is past v_lo
    v1 = int(np.clip(np.floor(v_hi - 0.5) + 1, 0, height))
    return v0, max(v0, v1)


def _translation(dx: float, dy: float) -> np.ndarray:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def ground_rectangle(width: int, height: int, hfov_deg: float, yaw_deg: float, pitch_deg: float,
                     altitude_m: float, *, range_m: float, min_depression_deg: float):
    """The largest heading-aligned ground rectangle a recorded frame covers, in metres.

    A roll-free camera sees a trapezoid on the ground, symmetric about its heading: every image
    row is a ground line across the heading. The rectangle spans the rows that reach the ground
    (steeply enough, within ``range_m``) and the narrower of the two rows' half-widths.
    Returns (forward_near, forward_far, half_width) relative to the camera's ground point.
    """
    f = camera.focal_px(width, hfov_deg)
    depression = max(min_depression_deg, np.degrees(np.arctan2(altitude_m, range_m)))
    v0, v1 = ground_rows(height, f, pitch_deg, depression)
    if v1 - v0 < 2:
        raise ValueError(f"a frame at pitch {pitch_deg:.1f}° shows no ground")
    us = np.array([0.0, width, 0.0, width])
    vs = np.array([v0, v0, v1 - 1, v1 - 1], dtype=np.float64)
    xy, valid = camera.pixel_ray_to_ground(us, vs, np.array([0.0, 0.0, altitude_m]), yaw_deg, pitch_deg,
                                           f, width, height)
    assert valid.all()
    forward, right = _heading_axes(yaw_deg)
    fwd, lat = xy @ forward, xy @ right
    half_width = min(abs(lat[1] - lat[0]), abs(lat[3] - lat[2])) / 2.0
    return float(min(fwd)), float(max(fwd)), float(half_width)


def _rectangle_affine(yaw_deg: float, origin_xy: np.ndarray, fwd_far: float, half_width: float,
                      px_per_m: float) -> np.ndarray:
    """Texture (continuous pixel) → ground affine for a heading-aligned rectangle: top = far edge, left = left."""
    forward, right = _heading_axes(yaw_deg)
    corner = origin_xy + fwd_far * forward - half_width * right
    m = 1.0 / px_per_m
    return np.array([[right[0] * m, -forward[0] * m, corner[0]],
                     [right[1] * m, -forward[1] * m, corner[1]],
                     [0.0, 0.0, 1.0]])


def rectify_to_ground(frame: np.ndarray, yaw_deg: float, pitch_deg: float, altitude_m: float, hfov_deg: float,
                      affine: np.ndarray, size_px: tuple[int, int]) -> np.ndarray:
    """Sample ``frame`` (recorded at this pose) over the ground pixels ``affine`` describes: a top-down image."""
    h, w = frame.shape[:2]
    f = camera.focal_px(w, hfov_deg)
    g2i = camera.ground_to_image_homography(np.array([0.0, 0.0, altitude_m]), yaw_deg, pitch_deg, f, w, h)
    index_map = _CONTINUOUS_TO_INDEX @ g2i @ affine @ _INDEX_TO_CONTINUOUS
    return cv2.warpPerspective(frame, index_map, size_px, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_REPLICATE)


# --- building the ground texture and the target patch ------------------------------------------------

def ground_texture_from_frame(frame: np.ndarray, yaw_deg: float, pitch_deg: float, altitude_m: float,
                              hfov_deg: float, config: RenderConfig | None = None) -> GroundTexture:
    """Back-project a recorded RGB frame onto the ground through its pose: a top-down texture.

    A frame that shows no ground (pitch at or above the horizon) is taken as a top-down view
    (an approximation: better a plausible texture than none).
    """
    config = config or RenderConfig()
    h, w = frame.shape[:2]
    try:
        near, far, half = ground_rectangle(w, h, hfov_deg, yaw_deg, pitch_deg, altitude_m,
                                           range_m=config.texture_range * altitude_m,
                                           min_depression_deg=config.source_min_depression_deg)
    except ValueError:
        return ground_texture_from_frame(frame, 0.0, -90.0, altitude_m, hfov_deg, config)
    # Keep the recorded detail where it is finest (the near edge), within the size cap.
    native_px_per_m = w / (2.0 * half)
    px_per_m = min(native_px_per_m, config.texture_max_side / max(2.0 * half, far - near))
    affine = _rectangle_affine(yaw_deg, np.zeros(2), far, half, px_per_m)
    size = (max(2, int(2.0 * half * px_per_m)), max(2, int((far - near) * px_per_m)))
    return GroundTexture(rectify_to_ground(frame, yaw_deg, pitch_deg, altitude_m, hfov_deg, affine, size), affine)


def ground_texture_from_image(image: np.ndarray, metres_per_pixel: float) -> GroundTexture:
    """An image already seen from straight above (orthophoto), north up, ``metres_per_pixel`` known."""
    h, w = image.shape[:2]
    m = metres_per_pixel
    affine = np.array([[m, 0.0, -w * m / 2.0], [0.0, -m, h * m / 2.0], [0.0, 0.0, 1.0]])
    return GroundTexture(np.ascontiguousarray(image[..., :3]), affine)


def tiled_mirror(texture: GroundTexture, cover_m: float, max_mb: float) -> np.ndarray:
    """The texture mirrored at its edges and tiled to about ``cover_m`` a side, as one image.

    Drawn with BORDER_WRAP this gives the same pixels as BORDER_REFLECT on the texture alone, but
    a view recentred on it reads inside the image, cv2's fast path, instead of its per-pixel
    border path (about twice as slow).
    """
    image = texture.image
    period = np.block([[[image], [image[:, ::-1]]], [[image[::-1]], [image[::-1, ::-1]]]])
    h, w = period.shape[:2]
    metres = texture.metres_per_pixel
    reps_y, reps_x = (max(1, int(np.ceil(cover_m / (n * metres)))) for n in (h, w))
    while reps_y * reps_x * period.nbytes > max_mb * 2**20 and max(reps_y, reps_x) > 1:
        reps_y, reps_x = max(1, reps_y - (reps_y >= reps_x)), max(1, reps_x - (reps_x > reps_y))
    return np.ascontiguousarray(np.tile(period, (reps_y, reps_x, 1)))


def soft_mask(height: int, width: int, feather: float) -> np.ndarray:
    """uint8 alpha: 255 inside, ramping smoothly to 0 over ``feather`` × the shorter side at the edges."""
    ramp = max(feather * min(height, width), 1e-6)
    ys = np.minimum(np.arange(height) + 0.5, height - 0.5 - np.arange(height)) / ramp
    xs = np.minimum(np.arange(width) + 0.5, width - 0.5 - np.arange(width)) / ramp
    edge = np.clip(np.minimum(ys[:, None], xs[None, :]), 0.0, 1.0)
    smooth = edge * edge * (3.0 - 2.0 * edge)  # smoothstep: no visible ring where the ramp ends
    return (255.0 * smooth + 0.5).astype(np.uint8)


def target_patch_from_image(rgb: np.ndarray, feather: float = 0.2, size_m: tuple[float, float] | None = None,
                            margin: float = 0.0) -> TargetPatch:
    """A target seen from straight above (image up = north); its aspect ratio is kept.

    ``margin``: the share of the target's size on each side that is surroundings, not target
    (the patch spans (1 + 2·margin) × the target); the soft edge then fades out the surroundings.
    """
    h, w = rgb.shape[:2]
    rgba = np.dstack([rgb[..., :3], soft_mask(h, w, feather)])
    inner = (w / max(h, w), h / max(h, w))
    return TargetPatch(np.ascontiguousarray(rgba), size_m or inner, margin)


def target_patch_from_frame(frame: np.ndarray, box: np.ndarray, yaw_deg: float, pitch_deg: float,
                            altitude_m: float, hfov_deg: float, margin: float = 0.15,
                            max_side: int = 256) -> TargetPatch:
    """Cut the target's box (cx, cy, w, h normalised) out of a recorded frame, rectified to top-down.

    The target's ground size is measured along the box's two centre lines (a box's corners lie
    off the target and would overstate it); the patch keeps ``margin`` of ground around it, which
    the soft mask fades out, so the target itself stays opaque.
    """
    h, w = frame.shape[:2]
    cx, cy, bw, bh = np.asarray(box[:4], dtype=np.float64) * [w, h, w, h]
    us = np.array([cx - bw / 2, cx + bw / 2, cx, cx])
    vs = np.array([cy, cy, cy - bh / 2, cy + bh / 2])
    f = camera.focal_px(w, hfov_deg)
    xy, valid = camera.pixel_ray_to_ground(us, vs, np.array([0.0, 0.0, altitude_m]), yaw_deg, pitch_deg, f, w, h)
    feather = margin / (1.0 + 2.0 * margin)
    if not valid.all():  # the box reaches above the horizon: take the image box as it is
        x0, y0 = int(max(cx - bw / 2, 0)), int(max(cy - bh / 2, 0))
        return target_patch_from_image(frame[y0:int(cy + bh / 2) + 1, x0:int(cx + bw / 2) + 1], feather)
    forward, right = _heading_axes(yaw_deg)
    width_m = float(abs((xy[1] - xy[0]) @ right))
    depth_m = float(abs((xy[3] - xy[2]) @ forward))
    centre = (xy[0] + xy[1]) / 2 @ right * right + (xy[2] + xy[3]) / 2 @ forward * forward
    grow = 1.0 + 2.0 * margin
    px_per_m = max_side / (grow * max(depth_m, width_m))
    affine = _rectangle_affine(yaw_deg, centre, grow * depth_m / 2, grow * width_m / 2, px_per_m)
    size = (max(2, int(round(grow * width_m * px_per_m))), max(2, int(round(grow * depth_m * px_per_m))))
    rgb = rectify_to_ground(frame, yaw_deg, pitch_deg, altitude_m, hfov_deg, affine, size)
    patch = target_patch_from_image(rgb, feather, size_m=(width_m, depth_m), margin=margin)
    if margin > 0:  # let the recorded surroundings show through as little as possible
        alpha = patch.rgba[..., 3].astype(np.float32) * background_matte(rgb, margin / grow)
        patch.rgba[..., 3] = (alpha + 0.5).astype(np.uint8)
    return patch


def background_matte(rgb: np.ndarray, band: float) -> np.ndarray:
    """float32 0…1: how unlike the surroundings each pixel is (0 = ground like the patch's border band).

    The band (``band`` × the size on each side) is ground around the target; pixels whose colour
    lies within the band's own spread of its median are ground too. A target box's corners
    then show the renderer's ground, not a square of the recorded one.
    """
    h, w = rgb.shape[:2]
    by, bx = max(1, int(band * h)), max(1, int(band * w))
    border = np.ones((h, w), bool)
    border[by:h - by, bx:w - bx] = False
    colour = rgb.astype(np.float32)
    ground = np.median(colour[border], axis=0)
    distance = np.linalg.norm(colour - ground, axis=2)
    spread = float(np.percentile(distance[border], 80))
    matte = np.clip((distance - spread) / (spread + 20.0), 0.0, 1.0)
    # Close the target's small holes and soften the matte's edge over a few pixels.
    k = max(3, (min(h, w) // 24) | 1)
    matte = cv2.morphologyEx(matte, cv2.MORPH_CLOSE, np.ones((k, k), np.uint8))
    return cv2.GaussianBlur(matte, (k, k), 0)


def landing_pad_patch(size_px: int = 128, feather: float = 0.1) -> TargetPatch:
    """A plain landing pad (orange square, white H): the target of a flight that recorded none."""
    img = np.full((size_px, size_px, 3), (235, 110, 20), np.uint8)
    s = size_px
    cv2.rectangle(img, (s // 4, s // 5), (s // 4 + s // 8, s - s // 5), (255, 255, 255), -1)
    cv2.rectangle(img, (3 * s // 4 - s // 8, s // 5), (3 * s // 4, s - s // 5), (255, 255, 255), -1)
    cv2.rectangle(img, (s // 4, s // 2 - s // 16), (3 * s // 4, s // 2 + s // 16), (255, 255, 255), -1)
    return target_patch_from_image(img, feather)


def erase_box(frame: np.ndarray, box: np.ndarray, margin: float) -> np.ndarray:
    """Cover the target's box (grown by ``margin``) with ground from beside it, so the ground holds no copy of it.

    The cover is the same-sized region beside the box (left, right, above or below) whose mean
    colour best matches the box's margin, blended in with a soft edge over the margin: it keeps the ground's texture,
    where inpainting would leave a smooth blob. A box with no room beside it is inpainted.
    """
    h, w = frame.shape[:2]
    cx, cy, bw, bh = np.asarray(box[:4], dtype=np.float64) * [w, h, w, h]
    bw, bh = bw * (1 + 2 * margin), bh * (1 + 2 * margin)
    x0, y0 = max(int(np.floor(cx - bw / 2)), 0), max(int(np.floor(cy - bh / 2)), 0)
    x1, y1 = min(int(np.ceil(cx + bw / 2)), w), min(int(np.ceil(cy + bh / 2)), h)
    if x1 <= x0 or y1 <= y0:
        return frame
    width, height = x1 - x0, y1 - y0
    sources = [(sx, sy) for sx, sy in ((x0 - width, y0), (x1, y0), (x0, y0 - height), (x0, y1))
               if sx >= 0 and sy >= 0 and sx + width <= w and sy + height <= h]
    if not sources:
        mask = np.zeros((h, w), np.uint8)
        mask[y0:y1, x0:x1] = 255
        return cv2.inpaint(frame, mask, 5, cv2.INPAINT_TELEA)
    # The neighbour whose colour best matches the ground right around the target (its margin).
    ring = np.ones((height, width), bool)
    ring[int(height * 0.2):int(height * 0.8), int(width * 0.2):int(width * 0.8)] = False
    around = frame[y0:y1, x0:x1][ring].mean(axis=0)
    sx, sy = min(sources, key=lambda xy: float(np.abs(
        frame[xy[1]:xy[1] + height, xy[0]:xy[0] + width].reshape(-1, frame.shape[2]).mean(axis=0) - around).sum()))
    out = frame.copy()
    alpha = soft_mask(height, width, margin / (1 + 2 * margin))[..., None].astype(np.float32) / 255.0
    cover = frame[sy:sy + height, sx:sx + width].astype(np.float32)
    region = out[y0:y1, x0:x1].astype(np.float32)
    # The soft edge spans the margin only: the box itself is wholly covered.
    out[y0:y1, x0:x1] = (region + alpha * (cover - region) + 0.5).astype(np.uint8)
    return out


# --- the renderer ------------------------------------------------------------------------------------

class SceneRenderer:
    """Draws the gimbal camera's view of a flight's ground and target for any camera pose.

    >>> renderer = SceneRenderer(load_flight(root), 960, 480, 80.0, altitude_m=10.0)  # doctest: +SKIP
    >>> rgb = renderer.render(env.render_state())                                    # doctest: +SKIP
    """

    def __init__(self, flight, width: int, height: int, hfov_deg: float, *, altitude_m: float,
                 episode: int = 0, frame: int | None = None, seed: int = 0, config: RenderConfig | None = None):
        config = config or RenderConfig()
        if not 0 <= episode < flight.num_episodes:
            raise DatasetError(f"no episode {episode} (the dataset has {flight.num_episodes})", where=flight.root,
                               fix=f"choose an episode in 0..{flight.num_episodes - 1}")
        start, stop = flight.episode_bounds[episode]
        state, target = flight.state[start:stop], flight.target[start:stop]
        record = flight.episode_record(episode)  # the camera and altitude the episode's frames were taken with
        rec_hfov, rec_alt = record.camera.hfov_deg, record.altitude_m
        rng = np.random.default_rng(seed)
        ground_i = self._pick_ground_frame(state, target, rng) if frame is None else int(frame)
        patch_i = self._pick_patch_frame(target, rng)
        wanted = [ground_i] + ([patch_i] if patch_i is not None else [])
        frames = dict(flight.frames(episode, wanted))
        if ground_i not in frames:
            raise DatasetError(f"frame {ground_i} of episode {episode} could not be decoded", where=flight.root,
                               fix="choose another --frame, or re-ingest the recording")

        ground_rgb = frames[ground_i]
        if target[ground_i, schema.TVIS] > 0:
            ground_rgb = erase_box(ground_rgb, target[ground_i], config.erase_margin)
        yaw, pitch = (float(a) for a in state[ground_i])
        texture = ground_texture_from_frame(ground_rgb, yaw, pitch, rec_alt, rec_hfov, config)
        if patch_i is None or patch_i not in frames:
            patch = landing_pad_patch(feather=config.feather)
        else:
            yaw, pitch = (float(a) for a in state[patch_i])
            patch = target_patch_from_frame(frames[patch_i], target[patch_i], yaw, pitch, rec_alt, rec_hfov,
                                            config.patch_margin)
        self.ground_frame, self.patch_frame = ground_i, patch_i
        self._setup(texture, patch, width, height, hfov_deg, altitude_m, config)

    @staticmethod
    def _pick_ground_frame(state: np.ndarray, target: np.ndarray, rng: np.random.Generator) -> int:
        """A frame looking down most steeply (most ground, least foreshortening), preferring one with a box
        (the box says where to erase the target); ``rng`` picks among equals."""
        steepness = np.abs(state[:, 1] + 90.0)
        candidates = np.flatnonzero(steepness <= steepness.min() + 2.0)
        with_box = candidates[target[candidates, schema.TVIS] > 0]
        return int(rng.choice(with_box if len(with_box) else candidates))

    @staticmethod
    def _pick_patch_frame(target: np.ndarray, rng: np.random.Generator, top: int = 5) -> int | None:
        """One of the most confident detections whose box lies wholly inside the frame, or None."""
        cx, cy, w, h = (target[:, i] for i in (schema.TX, schema.TY, schema.TW, schema.TH))
        inside = (cx - w / 2 > 0.01) & (cx + w / 2 < 0.99) & (cy - h / 2 > 0.01) & (cy + h / 2 < 0.99)
        ok = np.flatnonzero((target[:, schema.TVIS] > 0) & inside & (w > 0) & (h > 0))
        if len(ok) == 0:
            return None
        best = ok[np.argsort(-target[ok, schema.TCONF], kind="stable")[:top]]
        return int(rng.choice(best))

    @classmethod
    def from_images(cls, ground_rgb: np.ndarray, target_patch_rgb: np.ndarray, width: int, height: int,
                    hfov_deg: float, *, altitude_m: float, ground_yaw_deg: float = 0.0,
                    ground_pitch_deg: float = -90.0, ground_hfov_deg: float | None = None,
                    ground_altitude_m: float | None = None, config: RenderConfig | None = None) -> SceneRenderer:
        """A renderer from plain images: a ground photo taken at the given pose, a top-down target cut-out."""
        config = config or RenderConfig()
        texture = ground_texture_from_frame(ground_rgb, ground_yaw_deg, ground_pitch_deg,
                                            ground_altitude_m or altitude_m, ground_hfov_deg or hfov_deg, config)
        return cls.from_parts(texture, target_patch_from_image(target_patch_rgb, config.feather), width, height,
                              hfov_deg, altitude_m=altitude_m, config=config)

    @classmethod
    def from_parts(cls, texture: GroundTexture, patch: TargetPatch, width: int, height: int, hfov_deg: float,
                   *, altitude_m: float, config: RenderConfig | None = None) -> SceneRenderer:
        """A renderer from a prepared ground texture and target patch."""
        self = cls.__new__(cls)
        self.ground_frame = self.patch_frame = None
        self._setup(texture, patch, width, height, hfov_deg, altitude_m, config or RenderConfig())
        return self

    def _setup(self, texture: GroundTexture, patch: TargetPatch, width: int, height: int, hfov_deg: float,
               altitude_m: float, config: RenderConfig) -> None:
        self.width, self.height, self.hfov_deg = int(width), int(height), float(hfov_deg)
        self.f_px = camera.focal_px(self.width, self.hfov_deg)
        self.altitude_m = float(altitude_m)
        self.config = config
        self.texture, self.patch = texture, patch
        self._tex_inverse = np.linalg.inv(texture.pixel_to_ground)
        self._tiled = tiled_mirror(texture, config.tiled_cover * self.altitude_m, config.tiled_max_mb)
        # A pyramid of the patch, halving down to a few pixels: a far target is warped from the level
        # nearest its drawn size, so it is area-averaged rather than aliased by bilinear sampling.
        self._patch_levels = [patch.rgba]
        while min(self._patch_levels[-1].shape[:2]) >= 8:
            self._patch_levels.append(cv2.pyrDown(self._patch_levels[-1]))
        self._sky = np.array(config.sky_rgb, np.uint8)

    # -- per frame ------------------------------------------------------------------------------------

    def target_corners(self, state: RenderState) -> np.ndarray:
        """(4, 3) world corners of the drawn patch (the target's footprint, plus the patch's margin): NW, NE, SE, SW."""
        w_m, d_m = self.patch.size_m
        scale = state.target_size_m / max(w_m, d_m) * (1.0 + 2.0 * self.patch.margin)  # margin included
        hx, hy = w_m * scale / 2.0, d_m * scale / 2.0
        x, y = (float(c) for c in state.target_xy[:2])
        return np.array([[x - hx, y + hy, 0.0], [x + hx, y + hy, 0.0], [x + hx, y - hy, 0.0], [x - hx, y - hy, 0.0]])

    def render(self, state: RenderState) -> np.ndarray:
        """H×W×3 uint8 RGB: the camera's view of the ground with the target composited on it."""
        image = np.empty((self.height, self.width, 3), np.uint8)
        self._draw_ground(image, state)
        if state.visible:
            self._draw_target(image, state)
        return image

    def _draw_ground(self, image: np.ndarray, state: RenderState) -> None:
        cam = np.asarray(state.cam_pos, dtype=np.float64)
        height_above = max(float(cam[2]), 1e-3)
        # The far limit also keeps texture coordinates inside cv2's int16 range.
        far_px = _MAX_TEXTURE_COORD - max(self.texture.image.shape[:2])
        min_dep = max(self.config.min_depression_deg,
                      np.degrees(np.arctan2(height_above, far_px * self.texture.metres_per_pixel)))
        v0, v1 = ground_rows(self.height, self.f_px, state.pitch_deg, min_dep)
        image[:v0] = self._sky
        image[v1:] = self._sky
        if v1 <= v0:
            return
        g2i = camera.ground_to_image_homography(cam, state.yaw_deg, state.pitch_deg, self.f_px, self.width,
                                                self.height)
        # The middle of the visible ground: the aim point, or a point ahead when the axis nears the horizon.
        aim, valid = camera.aim_point(cam, state.yaw_deg, state.pitch_deg)
        ahead = aim - cam[:2] if valid else _heading_axes(state.yaw_deg)[0] * height_above
        distance = np.hypot(*ahead)
        centre = cam[:2] + ahead * min(1.0, 2.0 * height_above / max(distance, 1e-9))
        texture_to_image = _CONTINUOUS_TO_INDEX @ g2i @ self._recentred_affine(centre) @ _INDEX_TO_CONTINUOUS
        image[v0:v1] = cv2.warpPerspective(self._tiled, _translation(0.0, -v0) @ texture_to_image,
                                           (self.width, v1 - v0), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)

    def _recentred_affine(self, ground_xy: np.ndarray) -> np.ndarray:
        """The texture affine shifted by whole mirror periods so ``ground_xy`` lies mid-way in the tiled image.

        Mirroring repeats every two texture sizes, so the shift changes no pixel; it keeps the
        coordinates the warp sees inside the tiled image (fast) and small wherever the drone flies.
        """
        th, tw = self.texture.image.shape[:2]
        big_h, big_w = self._tiled.shape[:2]
        c, r, _ = self._tex_inverse @ np.array([ground_xy[0], ground_xy[1], 1.0])
        shift_c = 2 * tw * np.round((c - big_w / 2) / (2 * tw))
        shift_r = 2 * th * np.round((r - big_h / 2) / (2 * th))
        return self.texture.pixel_to_ground @ _translation(shift_c, shift_r)

    def _patch_level(self, drawn_px: float) -> np.ndarray:
        """The smallest pyramid level still at least as large as the target is drawn."""
        for finer, coarser in zip(self._patch_levels, self._patch_levels[1:], strict=False):
            if max(coarser.shape[:2]) < drawn_px:
                return finer
        return self._patch_levels[-1]

    def _draw_target(self, image: np.ndarray, state: RenderState) -> None:
        corners = self.target_corners(state)
        u, v, front = camera.project(corners, state.cam_pos, state.yaw_deg, state.pitch_deg, self.f_px,
                                     self.width, self.height)
        if not front.all():
            return  # the footprint reaches behind the camera: only near-horizon views, never tracking ones
        x0, y0 = max(int(np.floor(u.min())), 0), max(int(np.floor(v.min())), 0)
        x1, y1 = min(int(np.ceil(u.max())), self.width), min(int(np.ceil(v.max())), self.height)
        if x1 <= x0 or y1 <= y0:
            return  # out of view
        level = self._patch_level(max(u.max() - u.min(), v.max() - v.min()))
        ph, pw = level.shape[:2]
        # Patch edges (continuous 0…w, 0…h) go to the footprint's corners; OpenCV indexes pixel centres.
        patch_corners = np.float32([[-0.5, -0.5], [pw - 0.5, -0.5], [pw - 0.5, ph - 0.5], [-0.5, ph - 0.5]])
        quad = np.float32(np.stack([u - 0.5 - x0, v - 0.5 - y0], 1))
        m = cv2.getPerspectiveTransform(patch_corners, quad)
        warped = cv2.warpPerspective(level, m, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        alpha = warped[..., 3:4].astype(np.float32) * (1.0 / 255.0)
        roi = image[y0:y1, x0:x1]
        roi[:] = (roi + alpha * (warped[..., :3].astype(np.float32) - roi) + 0.5).astype(np.uint8)
