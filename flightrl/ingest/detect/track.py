"""``--detector track``: any target, no weights: follow the user's one box through the flight.

The user draws one box (``--init-box X Y W H``, pixels, top-left corner) on the frame at
``--init-time S`` (seconds from the flight's first frame). ``BoxTracker`` follows it forward to
the end of the flight and backward to its start, frame to frame:

1. **Motion**: corners (``goodFeaturesToTrack``) inside the box are followed into the next
   frame by pyramidal Lucas–Kanade optical flow, and back again; points that do not return to
   within ``fb_error`` pixels are dropped (forward–backward check). A similarity transform
   (shift, scale, rotation) fitted to the rest with RANSAC moves and scales the box.
2. **Score**: the normalised cross-correlation (``cv2.matchTemplate``, TM_CCOEFF_NORMED) of the
   user's template, resized to the box, with the frame around the box (±``search`` of its size,
   which also re-centres the box on the best match). The score is the box's confidence.
3. **Lost**: too few points followed, or a score under ``lost_score``: the frame has no box
   (the target is marked not visible) and the tracker **re-detects**: template matching of
   the user's template (and the last confident view of the target) over the whole frame at a
   few scales around the last size; a match scoring ``found_score`` or more resumes tracking.

All of it runs on grey frames reduced to at most ``work_width`` pixels wide. Frames before the
init time are held (JPEG-compressed, reduced) until the forward pass ends, then tracked in
reverse. Class ``target``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from flightrl.errors import ConfigError
from flightrl.ingest.records import Box

TARGET_CLASS = "target"


@dataclass
class BoxTrackerConfig:
    init_box: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    """The user's box: x, y (top-left corner), width, height, in pixels of the flight's frames."""
    init_time: float = 0.0
    """Seconds from the flight's first frame to the frame the box was drawn on."""
    work_width: int = 640
    """Frames are tracked reduced to at most this width."""
    max_points: int = 60
    fb_error: float = 1.0
    """Most forward–backward error (working pixels) of a followed point."""
    min_points: int = 5
    lost_score: float = 0.35
    """Below this template score the target is lost."""
    found_score: float = 0.6
    """Re-detection accepts a template match scoring at least this."""
    search: float = 0.25
    """Template refinement searches ± this fraction of the box around the flow's estimate."""


@dataclass
class _State:
    box: np.ndarray | None
    """cx, cy, w, h in working pixels, w and h along the target's own axes; None while lost."""
    angle: float = 0.0
    """The target's roll since the init frame (radians, image axes)."""
    score: float = 0.0


class BoxTracker:
    """``--detector track``: ``follow(frames, times)`` once, then ``detect`` hands out the boxes
    row by row, in the order the frames were given (the pipeline's pass 2)."""

    name = "track"
    one_target = True
    """Its boxes are already one target per frame: the pipeline uses them as they are."""

    def __init__(self, init_box, init_time: float = 0.0, **options):
        if init_box is None or len(init_box) != 4 or not (init_box[2] > 0 and init_box[3] > 0):
            raise ConfigError("--detector track needs the target's box on one frame", where="--init-box",
                              fix="pass --init-box X Y W H (pixels, top-left corner, width and height > 0) "
                                  "and --init-time S for the frame it was drawn on")
        self.config = BoxTrackerConfig(init_box=tuple(float(v) for v in init_box), init_time=float(init_time),
                                       **options)
        self.settings = asdict(self.config)
        self._boxes: list[Box | None] | None = None
        self._next = 0

    # --- the interface the pipeline uses ---------------------------------------------------------

    def follow(self, frames: Iterable[tuple[int, np.ndarray]], times: np.ndarray) -> list[Box | None]:
        """Track through every (row, RGB frame), rows 0…N−1 in order; ``times``: each row's seconds
        from the first. Returns (and keeps for ``detect``) one box or None per row."""
        times = np.asarray(times, float)
        start = int(np.argmin(np.abs(times - self.config.init_time))) if len(times) else 0
        self._boxes = track_sequence(frames, start, self.config, len(times))
        self._next = 0
        return self._boxes

    def detect(self, images: list[np.ndarray]) -> list[list[Box]]:
        if self._boxes is None:
            raise RuntimeError("BoxTracker.follow must run over the flight before detect")
        out = []
        for _ in images:
            box = self._boxes[self._next] if self._next < len(self._boxes) else None
            out.append([box] if box is not None else [])
            self._next += 1
        return out


def track_sequence(frames: Iterable[tuple[int, np.ndarray]], start: int, config: BoxTrackerConfig,
                   count: int | None = None) -> list[Box | None]:
    """One box or None per frame: forward from frame ``start`` (where ``config.init_box`` was
    drawn), then backward from it over the frames before, held compressed meanwhile."""
    held: list[bytes] = []
    boxes: dict[int, Box | None] = {}
    follower: _Follower | None = None
    last = -1
    for row, image in frames:
        last = max(last, row)
        if follower is None:
            follower = _Follower(image.shape[1], image.shape[0], config)
        gray = follower.reduce(image)
        if row < start:
            held.append(cv2.imencode(".jpg", gray, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes())
        elif row == start:
            boxes[row] = follower.begin(gray)
        else:
            boxes[row] = follower.step(gray)
    if follower is not None and held:
        follower.restart()
        for row in range(len(held) - 1, -1, -1):
            boxes[row] = follower.step(cv2.imdecode(np.frombuffer(held[row], np.uint8), cv2.IMREAD_GRAYSCALE))
    total = count if count is not None else last + 1
    return [boxes.get(row) for row in range(total)]


class _Follower:
    """Frame-to-frame tracking on reduced grey frames (see the module docstring)."""

    def __init__(self, width: int, height: int, config: BoxTrackerConfig):
        self.config = config
        self.scale = min(1.0, config.work_width / width)
        self.size = (max(1, round(width * self.scale)), max(1, round(height * self.scale)))
        x, y, w, h = (v * self.scale for v in config.init_box)
        self.init = np.array([x + w / 2, y + h / 2, w, h])
        self.template: np.ndarray | None = None
        self.recent: np.ndarray | None = None
        self.prev = self.first = None
        self.state = _State(None)

    def reduce(self, image: np.ndarray) -> np.ndarray:
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
        return gray if self.scale == 1.0 else cv2.resize(gray, self.size, interpolation=cv2.INTER_AREA)

    def begin(self, gray: np.ndarray) -> Box | None:
        self.template = self.recent = upright_patch(gray, self.init, 0.0)
        self.prev = self.first = gray
        self.state = _State(self.init.copy(), 0.0, 1.0)
        return self._box()

    def restart(self) -> None:
        """Back to the init frame, to run backward from it."""
        self.prev, self.state = self.first, _State(self.init.copy(), 0.0, 1.0)
        self.recent = self.template

    def step(self, gray: np.ndarray) -> Box | None:
        if self.template is None:
            return None
        state = self.state
        if state.box is not None:
            moved = _flow(self.prev, gray, state, self.config)
            state = _State(None, state.angle) if moved is None else self._verify(gray, moved)
        if state.box is None:
            state = self._redetect(gray)
        self.prev, self.state = gray, state
        if state.box is not None and state.score >= self.config.found_score:
            self.recent = upright_patch(gray, state.box, state.angle)
        return self._box()

    def _verify(self, gray: np.ndarray, state: _State) -> _State:
        """Re-centre the box on the best template match near it; lost below ``lost_score``."""
        best = _match(gray, [self.template, self.recent], state, self.config.search)
        if best is None or best.score < self.config.lost_score:
            return _State(None, state.angle)
        return best

    def _redetect(self, gray: np.ndarray) -> _State:
        """Template matching over the whole frame at three sizes around the last, on a copy
        reduced so the template is about 16 pixels on its short side; the best place is then
        matched again at full size around it."""
        last = self.state.box if self.state.box is not None else self.init
        k = max(1.0, min(last[2], last[3]) / 16)
        coarse = gray if k == 1.0 else cv2.resize(gray, None, fx=1 / k, fy=1 / k, interpolation=cv2.INTER_AREA)
        best = None
        for scale in (0.8, 1.0, 1.25):
            guess = _State(np.array([coarse.shape[1] / 2, coarse.shape[0] / 2, last[2] * scale / k,
                                     last[3] * scale / k]), self.state.angle)
            found = _match(coarse, [self.template, self.recent], guess, None)
            if found is not None and (best is None or found.score > best.score):
                best = found
        if best is not None:
            at = _State(np.array([*(best.box[:2] + 0.5) * k - 0.5, *best.box[2:] * k]), best.angle)
            best = _match(gray, [self.template, self.recent], at, self.config.search)
        if best is None or best.score < self.config.found_score:
            return _State(None, self.state.angle)
        return best

    def _box(self) -> Box | None:
        if self.state.box is None:
            return None
        cx, cy, w, h = self.state.box / self.scale
        c, s = abs(math.cos(self.state.angle)), abs(math.sin(self.state.angle))
        return Box(float(cx), float(cy), float(w * c + h * s), float(w * s + h * c),
                   float(np.clip(self.state.score, 0.0, 1.0)), TARGET_CLASS)


def _rotation(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def upright_patch(gray: np.ndarray, box: np.ndarray, angle: float, size: tuple[int, int] | None = None,
                  border: int = cv2.BORDER_REPLICATE) -> np.ndarray:
    """The pixels of ``box`` (cx, cy, w, h) turned upright (the target's roll ``angle`` undone),
    sampled sub-pixel; ``size`` (width, height) of the patch, default the box's, 8×8 at least."""
    w, h = size or (max(8, int(round(box[2]))), max(8, int(round(box[3]))))
    r = _rotation(angle)
    # patch (u, v) ← image centre + R (u − w/2, v − h/2), in pixel indices (centres at +0.5).
    offset = np.array([box[0] - 0.5, box[1] - 0.5]) - r @ np.array([(w - 1) / 2, (h - 1) / 2])
    matrix = np.column_stack([r, offset])
    return cv2.warpAffine(gray, matrix, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=border)


def _flow(prev: np.ndarray, gray: np.ndarray, state: _State, config: BoxTrackerConfig) -> _State | None:
    """The box moved into ``gray`` by the optical flow of corners inside it (None: too few followed)."""
    cx, cy, w, h = state.box
    corners = cv2.boxPoints(((cx, cy), (w, h), math.degrees(state.angle)))
    x0, y0 = np.maximum(np.floor(corners.min(0)).astype(int), 0)
    x1, y1 = np.minimum(np.ceil(corners.max(0)).astype(int) + 1, [prev.shape[1], prev.shape[0]])
    if x1 - x0 < 6 or y1 - y0 < 6:
        return None
    # Corners of the box only: goodFeaturesToTrack costs per pixel of what it is given.
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillConvexPoly(mask, np.round(corners - [x0, y0]).astype(np.int32), 255)
    points = cv2.goodFeaturesToTrack(prev[y0:y1, x0:x1], config.max_points, 0.01, max(2.0, min(w, h) / 10),
                                     mask=mask)
    if points is None or len(points) < config.min_points:
        return None
    points = points + np.float32([x0, y0])
    window = (max(9, int(min(w, h) / 3)) | 1,) * 2
    lk = {"winSize": window, "maxLevel": 3,
          "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)}
    ahead, ok, _ = cv2.calcOpticalFlowPyrLK(prev, gray, points, None, **lk)
    back, ok_back, _ = cv2.calcOpticalFlowPyrLK(gray, prev, ahead, None, **lk)
    good = (ok[:, 0] == 1) & (ok_back[:, 0] == 1) & (np.linalg.norm(back - points, axis=2)[:, 0] < config.fb_error)
    if good.sum() < config.min_points:
        return None
    matrix, inliers = cv2.estimateAffinePartial2D(points[good], ahead[good], method=cv2.RANSAC,
                                                  ransacReprojThreshold=2.0)
    if matrix is None or inliers.sum() < config.min_points:
        return None
    scale = math.sqrt(abs(np.linalg.det(matrix[:, :2])))
    if not 0.7 < scale < 1.4:
        return None
    centre = matrix[:, :2] @ np.array([cx, cy]) + matrix[:, 2]
    turn = math.atan2(matrix[1, 0], matrix[0, 0])
    return _State(np.array([centre[0], centre[1], w * scale, h * scale]), state.angle + turn, state.score)


def _match(gray: np.ndarray, templates, state: _State, search: float | None) -> _State | None:
    """The best normalised cross-correlation of ``templates`` (resized to the box) with the frame
    turned upright by the box's roll, within ± ``search`` of the box around its centre, or over
    the whole frame (``search`` None): the box re-centred there, with that score."""
    box = state.box
    w, h = max(8, int(round(box[2]))), max(8, int(round(box[3])))
    if search is None:
        span = int(math.hypot(*gray.shape)) + 2
        region_size = (span, span)
        centre = np.array([gray.shape[1] / 2, gray.shape[0] / 2])
        border = cv2.BORDER_CONSTANT
    else:
        region_size = (w + 2 * (int(search * w) + 2), h + 2 * (int(search * h) + 2))
        centre = box[:2]
        border = cv2.BORDER_REPLICATE
    region = upright_patch(gray, np.array([*centre, 0, 0]), state.angle, region_size, border)
    best: _State | None = None
    for template in templates:
        if template is None or w >= region.shape[1] or h >= region.shape[0]:
            continue
        scores = cv2.matchTemplate(region, cv2.resize(template, (w, h), interpolation=cv2.INTER_AREA),
                                   cv2.TM_CCOEFF_NORMED)
        _, score, _, (bx, by) = cv2.minMaxLoc(scores)
        if best is None or score > best.score:
            offset = np.array([bx + w / 2 - region_size[0] / 2, by + h / 2 - region_size[1] / 2])
            at = centre + _rotation(state.angle) @ offset
            best = _State(np.array([at[0], at[1], box[2], box[3]]), state.angle, float(score))
    return best
