"""Landing pads of the common styles, drawn and placed into frames with an exact box.

The pad detector's labelled test set (``tools/pad_testset.py``) and its tests render these onto
real aerial frames: each style is a texture (RGBA, alpha = what is painted) and an outline (the
pad's edge, in texture pixels), placed by a plane homography (``place_pad``) that gives the
exact box of the projected outline.

Styles (``PAD_STYLES``):

* ``h_dark_disc``: a white (or yellow) H on a dark disc, with or without a white rim ring.
* ``h_dark_square``: a white H on a dark square, with or without a white border.
* ``h_light_square``: a dark or red H on a white or yellow square, sometimes inside a ring.
* ``h_circle``: a painted helipad: a ring and an H in white or yellow straight on the ground.
* ``fiducial``: an ArUco or AprilTag marker (OpenCV's dictionaries) on a white square.
* ``platform_square``: a plain square platform with a centre mark (a cross, an X or a ring).
* ``platform_disc``: a plain round platform with a centre mark.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

PAD_STYLES = ("h_dark_disc", "h_dark_square", "h_light_square", "h_circle", "fiducial", "platform_square",
              "platform_disc")
FIDUCIAL_DICTIONARIES = ("DICT_4X4_50", "DICT_5X5_100", "DICT_6X6_250", "DICT_APRILTAG_36h11")
"""The marker families drawn on fiducial pads (and looked for by the detector)."""

_DARK = [(40, 42, 48), (30, 60, 150), (20, 100, 40), (150, 30, 30), (22, 22, 24), (70, 72, 78)]
_LIGHT_H = [(245, 245, 245), (235, 235, 228), (240, 210, 40)]
_LIGHT = [(245, 245, 245), (235, 232, 220), (242, 205, 30), (210, 210, 210)]
_INK = [(25, 25, 25), (200, 30, 30), (30, 40, 130), (60, 60, 60)]
_SUB = 4  # cv2 sub-pixel drawing: coordinates in 1/16 pixel


@dataclass
class PadTexture:
    """A pad drawn flat: ``rgba`` (N×N×4, alpha = painted) and its ``outline`` ((K, 2) texture pixels)."""

    style: str
    rgba: np.ndarray
    outline: np.ndarray


def _fix(v: float) -> int:
    return int(round(v * (1 << _SUB)))


# Drawing takes continuous coordinates (the texture spans 0…N); cv2 draws at pixel indices.
def _circle(img, c: float, radius: float, colour, thickness: int = -1) -> None:
    cv2.circle(img, (_fix(c - 0.5), _fix(c - 0.5)), _fix(radius), colour, thickness, cv2.LINE_AA, _SUB)


def _poly(img, points, colour) -> None:
    points = (np.asarray(points, float) - 0.5) * (1 << _SUB)
    cv2.fillPoly(img, [np.round(points).astype(np.int32)], colour, cv2.LINE_AA, _SUB)


def _disc_outline(n: int, points: int = 96) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, points, endpoint=False)
    return np.stack([n / 2 + n / 2 * np.cos(a), n / 2 + n / 2 * np.sin(a)], -1)


def _square_outline(n: int) -> np.ndarray:
    return np.array([[0, 0], [n, 0], [n, n], [0, n]], float)


def draw_h(img, rng: np.random.Generator, colour, scale: float) -> None:
    """A block H centred in ``img``, ``scale`` of its size tall, with random proportions."""
    n = img.shape[0]
    c = n / 2
    height = scale * n
    width = height * rng.uniform(0.7, 0.95)
    post, bar = width * rng.uniform(0.2, 0.26), height * rng.uniform(0.18, 0.26)
    x0, y0 = c - width / 2, c - height / 2
    colour = (*colour, 255)
    _poly(img, [(x0, y0), (x0 + post, y0), (x0 + post, y0 + height), (x0, y0 + height)], colour)
    x1 = x0 + width - post
    _poly(img, [(x1, y0), (x1 + post, y0), (x1 + post, y0 + height), (x1, y0 + height)], colour)
    _poly(img, [(x0, c - bar / 2), (x0 + width, c - bar / 2), (x0 + width, c + bar / 2), (x0, c + bar / 2)], colour)


def draw_centre_mark(img, rng: np.random.Generator, colour, kind: str | None = None) -> None:
    """A cross, an X or a ring centred in ``img``, 0.3–0.45 of its size."""
    n = img.shape[0]
    c = n / 2
    kind = kind or str(rng.choice(["cross", "x", "ring"]))
    size = n * rng.uniform(0.3, 0.45)
    colour = (*colour, 255)
    if kind == "ring":
        _circle(img, c, size / 2 * 0.85, colour, max(2, int(size * 0.16)))
        return
    half, arm = size / 2, size * rng.uniform(0.14, 0.2) / 2
    bars = [[(-half, -arm), (half, -arm), (half, arm), (-half, arm)], [(-arm, -half), (arm, -half), (arm, half),
                                                                      (-arm, half)]]
    angle = math.pi / 4 if kind == "x" else 0.0
    rotation = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    for points in bars:
        _poly(img, np.asarray(points) @ rotation.T + c, colour)


def _pick(rng: np.random.Generator, colours):
    return tuple(int(v) for v in colours[int(rng.integers(len(colours)))])


def h_pad(style: str, rng: np.random.Generator, n: int) -> PadTexture:
    """The four H styles."""
    img = np.zeros((n, n, 4), np.uint8)
    c = n / 2
    if style == "h_circle":
        paint = _pick(rng, _LIGHT_H)
        _circle(img, c, n / 2 - n * 0.03, (*paint, 255), max(2, int(n * rng.uniform(0.04, 0.08))))
        draw_h(img, rng, paint, rng.uniform(0.45, 0.6))
        return PadTexture(style, img, _disc_outline(n))
    if style == "h_light_square":
        ground, ink = _pick(rng, _LIGHT), _pick(rng, _INK)
        img[:] = (*ground, 255)
        if rng.random() < 0.35:  # a ring around the H, as on many printed pads
            _circle(img, c, n * 0.4, (*ink, 255), max(2, int(n * 0.04)))
        draw_h(img, rng, ink, rng.uniform(0.45, 0.6))
        return PadTexture(style, img, _square_outline(n))
    base, paint = _pick(rng, _DARK), _pick(rng, _LIGHT_H)
    rim = rng.random() < 0.5
    if style == "h_dark_disc":
        _circle(img, c, n / 2, (*(paint if rim else base), 255))
        _circle(img, c, n / 2 * (0.86 if rim else 1.0), (*base, 255))
        outline = _disc_outline(n)
    else:
        img[:] = (*(paint if rim else base), 255)
        border = int(n * 0.06) if rim else 0
        img[border : n - border, border : n - border, :3] = base
        outline = _square_outline(n)
    if rim and rng.random() < 0.5:
        _circle(img, c, n * 0.38, (*paint, 255), max(2, int(n * 0.02)))
    draw_h(img, rng, paint, rng.uniform(0.45, 0.58))
    return PadTexture(style, img, outline)


def fiducial_pad(rng: np.random.Generator, n: int) -> PadTexture:
    """An ArUco or AprilTag marker of a random family and id, with a white margin of ½–1½ cells."""
    name = FIDUCIAL_DICTIONARIES[int(rng.integers(len(FIDUCIAL_DICTIONARIES)))]
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    cells = dictionary.markerSize + 2  # the code and its black border
    margin = rng.uniform(0.5, 1.5)
    marker_px = int(round(n * cells / (cells + 2 * margin)))
    marker = cv2.aruco.generateImageMarker(dictionary, int(rng.integers(min(dictionary.bytesList.shape[0], 50))),
                                           marker_px, borderBits=1)
    img = np.full((n, n, 4), 255, np.uint8)
    img[..., :3] = _pick(rng, _LIGHT[:2])
    off = (n - marker_px) // 2
    img[off : off + marker_px, off : off + marker_px, :3] = np.where(marker[..., None] > 127, img[0, 0, :3], 0)
    return PadTexture("fiducial", img, _square_outline(n))


def platform_pad(style: str, rng: np.random.Generator, n: int) -> PadTexture:
    """A plain square or round platform, light or dark, with a contrasting centre mark."""
    img = np.zeros((n, n, 4), np.uint8)
    light = rng.random() < 0.6
    ground = _pick(rng, _LIGHT + [(230, 120, 30)] if light else _DARK)
    mark = _pick(rng, _INK if light else _LIGHT_H)
    if style == "platform_disc":
        _circle(img, n / 2, n / 2, (*ground, 255))
        outline = _disc_outline(n)
    else:
        img[:] = (*ground, 255)
        outline = _square_outline(n)
    draw_centre_mark(img, rng, mark)
    return PadTexture(style, img, outline)


def pad_texture(style: str, rng: np.random.Generator, pixels: int = 256) -> PadTexture:
    if style not in PAD_STYLES:
        raise ValueError(f"unknown pad style {style!r}; one of {', '.join(PAD_STYLES)}")
    if style == "fiducial":
        return fiducial_pad(rng, pixels)
    if style.startswith("platform"):
        return platform_pad(style, rng, pixels)
    return h_pad(style, rng, pixels)


def pad_homography(n: int, size_px: float, yaw_deg: float, tilt_deg: float, centre: tuple[float, float],
                   distance: float = 8.0) -> np.ndarray:
    """3×3 map from texture pixels to image pixels: the pad on the ground seen by a pinhole camera
    whose axis is ``tilt_deg`` off the pad's normal, at ``distance`` pad widths, turned ``yaw_deg``
    about the normal, scaled so the projected outline spans about ``size_px`` at its widest."""
    yaw, tilt = math.radians(yaw_deg), math.radians(tilt_deg)
    rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, math.cos(tilt), -math.sin(tilt)], [0, math.sin(tilt), math.cos(tilt)]])
    r = rx @ rz
    # Plane point (X, Y) in pad widths → camera: r·(X, Y, 0) + (0, 0, distance); then K.
    plane = np.column_stack([r[:, 0], r[:, 1], [0, 0, distance]])
    tex = np.array([[1 / n, 0, -0.5], [0, 1 / n, -0.5], [0, 0, 1]])
    h = plane @ tex
    h = h / h[2, 2]
    corners = cv2.perspectiveTransform(_square_outline(n)[None], h)[0]
    span = max(np.ptp(corners[:, 0]), np.ptp(corners[:, 1]))
    scale = size_px / span
    return np.array([[scale, 0, centre[0]], [0, scale, centre[1]], [0, 0, 1]]) @ h


def place_pad(frame: np.ndarray, pad: PadTexture, homography: np.ndarray) -> np.ndarray:
    """Blend the pad into ``frame`` (in place) and return its exact box (cx, cy, w, h), continuous pixels."""
    n = pad.rgba.shape[0]
    # Continuous coordinates (the image spans 0…W) from pixel indices and back: ± 0.5.
    outline = cv2.perspectiveTransform(pad.outline[None].astype(np.float64) - 0.5, homography)[0] + 0.5
    x0, y0 = np.floor(outline.min(0)).astype(int) - 2
    x1, y1 = np.ceil(outline.max(0)).astype(int) + 2
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, frame.shape[1]), min(y1, frame.shape[0])
    # Draw from a copy about twice the pad's size in pixels: a 256-px texture squeezed straight
    # into 20 pixels would alias.
    span = max(np.ptp(outline[:, 0]), np.ptp(outline[:, 1]))
    k = min(1.0, 2.0 * span / n)
    texture = pad.rgba if k >= 1.0 else cv2.resize(pad.rgba, None, fx=k, fy=k, interpolation=cv2.INTER_AREA)
    s = n / texture.shape[0]
    scale = np.array([[s, 0, 0.5 * s - 0.5], [0, s, 0.5 * s - 0.5], [0, 0, 1]])  # small index → texture index
    shift = np.array([[1.0, 0, -x0], [0, 1, -y0], [0, 0, 1]])
    warped = cv2.warpPerspective(texture, shift @ homography @ scale, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 0))
    alpha = warped[..., 3:4].astype(np.float32) / 255
    roi = frame[y0:y1, x0:x1].astype(np.float32)
    frame[y0:y1, x0:x1] = np.clip(roi * (1 - alpha) + warped[..., :3] * alpha, 0, 255).astype(np.uint8)
    lo, hi = outline.min(0), outline.max(0)
    return np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[0] - lo[0], hi[1] - lo[1]])


# --- scenes: a pad in a frame, seen through a camera ----------------------------------------------


@dataclass
class SceneParams:
    """How one labelled frame is made: the pad, its pose, and what the camera does to it."""

    style: str
    size_px: float
    """Widest extent of the pad's square texture as projected, pixels: a square pad's box; a round pad's box is
    0.71–1 of it (its disc inside the square, turned by the yaw)."""
    yaw_deg: float
    tilt_deg: float
    """View angle off the pad's normal (0 = straight down)."""
    distance: float
    """Camera distance in pad widths (perspective strength)."""
    centre: tuple[float, float]
    gain: float
    """Exposure: the frame's values are multiplied by this (after ``gamma``)."""
    gamma: float
    shadow: float
    """0 = none; else the factor a soft shadow edge darkens one side of the pad by."""
    blur_sigma: float
    motion_px: float
    """Length of a linear motion blur (0 = none), in a random direction ``motion_deg``."""
    motion_deg: float
    noise: float
    jpeg_quality: int


def draw_scene_params(style: str, rng: np.random.Generator, width: int, height: int,
                      size_range: tuple[float, float] = (16.0, 220.0), tilt_max: float = 55.0) -> SceneParams:
    """Random pose and degradations, each drawn independently (sizes log-uniform)."""
    size = float(math.exp(rng.uniform(math.log(size_range[0]), math.log(size_range[1]))))
    margin = size * 0.6 + 4
    return SceneParams(
        style=style, size_px=size, yaw_deg=float(rng.uniform(0, 360)), tilt_deg=float(rng.uniform(0, tilt_max)),
        distance=float(rng.uniform(4, 15)),
        centre=(float(rng.uniform(margin, width - margin)), float(rng.uniform(margin, height - margin))),
        gain=float(rng.uniform(0.55, 1.5)), gamma=float(rng.uniform(0.8, 1.25)),
        shadow=float(rng.uniform(0.45, 0.75)) if rng.random() < 0.25 else 0.0,
        blur_sigma=float(rng.uniform(0.3, 1.3)) if rng.random() < 0.5 else 0.0,
        motion_px=float(rng.uniform(2, 6)) if rng.random() < 0.3 else 0.0, motion_deg=float(rng.uniform(0, 180)),
        noise=float(rng.uniform(0, 4)), jpeg_quality=int(rng.integers(35, 96)),
    )  # fmt: skip


def render_scene(background: np.ndarray, params: SceneParams, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(RGB frame as decoded from its JPEG, exact pad box cx, cy, w, h) for one labelled frame."""
    jpeg, box = render_scene_jpeg(background, params, rng)
    return decode_jpeg(jpeg), box


def decode_jpeg(jpeg: bytes) -> np.ndarray:
    """An RGB frame from its JPEG file, as a camera stream delivers it."""
    return cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)[..., ::-1].copy()


def render_scene_jpeg(background: np.ndarray, params: SceneParams, rng: np.random.Generator) -> tuple[bytes, np.ndarray]:
    """(the frame's JPEG file, exact pad box cx, cy, w, h): ``background`` (RGB) with the pad in it."""
    frame = background.copy()
    pad = pad_texture(params.style, rng)
    homography = pad_homography(pad.rgba.shape[0], params.size_px, params.yaw_deg, params.tilt_deg,
                                params.centre, params.distance)
    box = place_pad(frame, pad, homography)
    shadow = _shadow(frame.shape[:2], params.centre, params.size_px, params.shadow, rng) if params.shadow else None
    return _through_camera(frame, params, shadow, rng), box


def _through_camera(frame: np.ndarray, params: SceneParams, shadow: np.ndarray | None,
                    rng: np.random.Generator) -> bytes:
    """The frame as the camera delivers it: shadow, exposure, blur, sensor noise, JPEG."""
    image = frame.astype(np.float32) / 255
    if shadow is not None:
        image *= shadow[..., None]
    image = np.clip(image, 0, 1) ** params.gamma * params.gain * 255
    image = np.clip(image, 0, 255)
    if params.blur_sigma:
        image = cv2.GaussianBlur(image, (0, 0), params.blur_sigma)
    if params.motion_px:
        image = cv2.filter2D(image, -1, _motion_kernel(params.motion_px, params.motion_deg))
    image = image + params.noise * rng.standard_normal(image.shape, dtype=np.float32)
    image = np.clip(image + 0.5, 0, 255).astype(np.uint8)
    ok, jpeg = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, params.jpeg_quality])
    return jpeg.tobytes()


# --- flights: one pad followed through a moving camera's frames ---------------------------------------


def render_flight(background: np.ndarray, params: SceneParams, frames: int, rng: np.random.Generator,
                  leave: tuple[float, float] = (0.55, 0.65), period: int | None = None) -> tuple[list[bytes], np.ndarray]:
    """(JPEG frames, (frames, 4) exact boxes cx, cy, w, h; NaN where the pad is not wholly in view).

    The camera drifts over the pad: it wanders ±30% of the frame about the frame's middle,
    its size breathes ±25% (altitude), it turns ±30° and its tilt sways ±5°; between the
    ``leave`` fractions of the flight the camera looks away and the pad is out of view. The
    motion repeats every ``period`` frames (default: the flight's length). The ground moves with
    the pad (the same turn, scale and shift). One texture, shadow and set of
    degradations for the flight; fresh sensor noise in every frame."""
    height, width = background.shape[:2]
    pad = pad_texture(params.style, rng)
    n = pad.rgba.shape[0]
    phases = rng.uniform(0, 2 * math.pi, 5)
    out, boxes = [], np.full((frames, 4), np.nan)
    shadow_seed = int(rng.integers(2**31))
    for t in range(frames):
        phase = 2 * math.pi * t / max((period or frames) - 1, 1)
        zoom = 1 + 0.25 * math.sin(phase + phases[0])
        turn = 30 * math.sin(0.75 * phase + phases[1])
        tilt = float(np.clip(params.tilt_deg + 5 * math.sin(1.5 * phase + phases[2]), 0, 60))
        centre = (width / 2 * (1 + 0.6 * math.sin(phase + phases[3])),
                  height / 2 * (1 + 0.6 * math.sin(2 * phase + phases[4])))
        ground = cv2.getRotationMatrix2D((width / 2, height / 2), -turn, zoom)  # the pad's ground turns about it
        ground[:, 2] += np.subtract(centre, (width / 2, height / 2))
        frame = cv2.warpAffine(background, ground, (width, height), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT)
        homography = pad_homography(n, params.size_px * zoom, params.yaw_deg + turn, tilt, centre, params.distance)
        outline = cv2.perspectiveTransform(pad.outline[None].astype(np.float64) - 0.5, homography)[0] + 0.5
        lo, hi = outline.min(0), outline.max(0)
        away = leave[0] <= t / max(frames - 1, 1) < leave[1]
        if not away and hi[0] > 0 and hi[1] > 0 and lo[0] < width and lo[1] < height:
            box = place_pad(frame, pad, homography)
            if lo[0] >= 0 and lo[1] >= 0 and hi[0] <= width and hi[1] <= height:
                boxes[t] = box
        shadow = (_shadow(frame.shape[:2], centre, params.size_px * zoom, params.shadow,
                          np.random.default_rng(shadow_seed)) if params.shadow else None)
        out.append(_through_camera(frame, params, shadow, rng))
    return out, boxes


def _shadow(shape, centre, size: float, factor: float, rng: np.random.Generator) -> np.ndarray:
    """A soft shadow edge (a few pixels of penumbra) crossing the pad near its centre."""
    angle = rng.uniform(0, 2 * math.pi)
    offset = rng.uniform(-0.3, 0.3) * size
    ys, xs = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float32)
    signed = (xs - centre[0]) * math.cos(angle) + (ys - centre[1]) * math.sin(angle) - offset
    penumbra = max(1.0, 0.05 * size)
    return 1 - (1 - factor) / (1 + np.exp(np.clip(-signed / penumbra, -50, 50)))


def _motion_kernel(length: float, angle_deg: float) -> np.ndarray:
    k = int(math.ceil(length)) | 1
    kernel = np.zeros((k, k), np.float32)
    c = (k - 1) / 2
    dx, dy = math.cos(math.radians(angle_deg)) * length / 2, math.sin(math.radians(angle_deg)) * length / 2
    cv2.line(kernel, (_fix(c - dx), _fix(c - dy)), (_fix(c + dx), _fix(c + dy)), 1.0, 1, cv2.LINE_AA, _SUB)
    return kernel / kernel.sum()
