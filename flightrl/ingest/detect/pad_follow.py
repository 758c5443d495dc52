"""Landing pads followed through a flight (``--detector pad``): the whole frame searched on a
cadence, a small window around each pad found searched in between, and the pad's look matched
in the frames between two window searches.

The pad detector's whole-frame search costs about 100 ms of CPU on a 960×480 frame (README,
Detection). In a flight the pad moves little from one frame to the next, so once it is found
it is looked for in a window around where it is heading (``window`` pad sizes each side of its
centre predicted from its motion; ``first_window`` around where it was, until it has been found
in two frames and its motion is known), reduced so that the pad is at most ``window_pad_px``
across, and searched with the whole frame's reduction and neighbourhood
(``PadDetector.detect_one(frame_width=)``):
the same detector on a few thousand pixels, a fraction of the cost, and it finds a pad about as
often as the whole-frame search does (README, Detection). The whole frame is still searched:

* while no pad is followed, every ``search_every``-th frame (every ``idle_search_every``-th once none has
  been for ``idle_after`` frames, counted from the flight's start too) and on the last frame of each batch.
  A pad found there is followed backwards through the frames of the batch before it, so a pad
  that came into view between two searches is reported from the frame it did;
* while pads are followed, every ``refresh_every``-th frame, for a pad that came into view
  beside them and to put the followed boxes back on the whole-frame search's.

Between two window searches (one frame in ``verify_every``) the pad is found by matching how it
looked where the detector last found it: a grey patch ``template_px`` across, correlated
(normalised) with a window of a pad size each way, a fraction of a millisecond where a window
search is 15–20 ms. A match counts if it correlates at ``min_match`` or better, is about as bright
and contrasted as the patch (the correlation is blind to both) and lies wholly in the frame; its
box is the detector's size, averaged over its last two boxes. A failed match leaves the frame to the
window search. Every box a match gives is the detector's within ``verify_every`` − 1 frames.

With a core to spare, the whole-frame searches a batch will need if nothing is found or lost in
it are started ahead on other threads (a search is a pure function of its frame: the boxes are
the same).

A followed pad missed in its window (the detector misses a pad in some frames of a flight it
finds in the others: noise, blur, a glint) is looked for along its motion; found again within
``coast`` frames, the frames it was missed in get the box between the two (at 0.9 of the lower
confidence) when they are in the same batch; missed longer, it is dropped. Frames arrive in
order, across ``detect`` calls; ``reset()`` forgets every pad (a new episode: the frames before
are not its past).
"""

from __future__ import annotations

import math
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace

import cv2
import numpy as np

from flightrl.ingest.detect.pad import PadDetector
from flightrl.ingest.detect.yolo import cpu_threads
from flightrl.ingest.records import Box


@dataclass
class FollowConfig:
    search_every: int = 8
    """Frames between whole-frame searches while no pad is followed but one was in the last ``idle_after`` frames
    (lost, or out of view for a moment: it is likely back soon, and a pad the detector finds in only some frames
    needs the chances). At 30 fps, a pad in view for under ~¼ s between two searches can be missed."""
    idle_search_every: int = 16
    """…and while none has been followed for ``idle_after`` frames: the whole-frame searches are then most of the
    CPU, and 16 instead of 8 found as many pads on rendered flights, about twice as fast through frames without a
    pad (README, Detection). A pad found is followed back through the batch of ``2 × idle_search_every`` frames."""
    idle_after: int = 60
    """Frames without a followed pad after which the searches slow to ``idle_search_every``. A flight's first frames
    count as just after a pad was seen: a pad in view from the start, moving fast, is found at frame 8, not 16."""
    refresh_every: int = 60
    """Frames between whole-frame searches while pads are followed (a second pad coming into view beside one is found
    within 2 s at 30 fps). 60, not 30: on rendered flights (seeds 0, 1, 3, 6) as many pads found, fewer false boxes,
    1.03–1.18× the frames per CPU-second (README, Detection)."""
    coast: int = 6
    """A followed pad not found for this many frames is dropped."""
    window: float = 1.5
    """The window reaches this many pad sizes from the pad's predicted centre, each way."""
    first_window: float = 3.0
    """…and this many around where a pad was found, until it has been found in two frames and its motion is known:
    a pad moving fast (a pad size a frame and more) has left a window of ``window`` sizes (README, Detection)."""
    min_window_px: int = 40
    """…and at least this many pixels (a small pad needs ground around it to stand out from)."""
    window_pad_px: int = 64
    """The window is reduced so that the pad is at most this many pixels across: the detector finds
    pads of 45–110 px best, and the cost is the window's area."""
    max_size_change: float = 1.6
    """A box is the followed pad if it is centred in the window and its size is within this factor
    of the pad's (the nearest such box to the predicted centre)."""
    verify_every: int = 5
    """Between window searches the pad is found by matching its look when the detector last found it
    (normalised cross-correlation of a grey patch, a fraction of a millisecond): the detector searches
    its window every this many frames (1: every frame, no matching)."""
    min_match: float = 0.7
    """The lowest correlation a match may have; below it the window is searched at once."""
    template_px: int = 32
    """The matched patch is the pad reduced to this many pixels across (the match's cost is its area)."""


@dataclass(frozen=True)
class _Look:
    patch: np.ndarray
    """The pad's grey patch, ``template_px`` across."""
    confidence: float
    """The detector's confidence in it."""
    w: float
    h: float
    """The pad's size: the detector's box sizes, each the mean of its own and the one before (they jitter by a
    few pixels from frame to frame; a matched pad keeps one size until the detector's next box)."""


@dataclass
class _Followed:
    box: Box
    """Where the pad was last found."""
    velocity: tuple[float, float] = (0.0, 0.0)
    """Pixels per frame between the last two frames it was found in."""
    since: int = 0
    """Frames since it was found at ``box``."""
    look: _Look | None = None
    """How the pad looked where the detector last found it (None: not yet taken)."""
    matched: int = 0
    """Frames in a row it was found by matching its ``look`` since the detector last found it."""
    moving: bool = False
    """Whether ``velocity`` was measured (found in two frames); until then it is looked for in a wider window."""

    def predicted(self, ahead: int = 1) -> Box:
        steps = self.since + ahead
        return replace(self.box, cx=self.box.cx + steps * self.velocity[0], cy=self.box.cy + steps * self.velocity[1])


class PadFollower:
    """``detect(frames) -> boxes per frame`` for consecutive frames of a flight; see the module."""

    name = "pad"

    def __init__(self, detector: PadDetector | None = None, config: FollowConfig | None = None):
        self.detector = detector or PadDetector()
        self.follow = config or FollowConfig()
        self.settings = {**self.detector.settings, "follow": asdict(self.follow)}
        self.batch_frames = 2 * max(self.follow.search_every, self.follow.idle_search_every)
        """Frames the pipeline hands over at once: a found pad is followed back through them."""
        self._threads = self.detector.config.threads or cpu_threads()
        self._pool: ThreadPoolExecutor | None = None  # made at the first search ahead
        self._ahead: dict[int, Future] = {}
        self.reset()

    def reset(self) -> None:
        self._followed: list[_Followed] = []
        self._since_search = 0
        self._since_followed = 0  # a flight starts at the active cadence: its pad may be in view from the first frame

    def detect_flight(self, frames: list[np.ndarray]) -> list[list[Box]]:
        """Boxes per frame of one flight's frames, in order, handed over ``batch_frames`` at a time as ingest
        does (from a fresh start)."""
        self.reset()
        out: list[list[Box]] = []
        for start in range(0, len(frames), self.batch_frames):
            out += self.detect(frames[start : start + self.batch_frames])
        return out

    def detect(self, images: list[np.ndarray]) -> list[list[Box]]:
        out: list[list[Box]] = [[] for _ in images]
        last = len(images) - 1
        self._search_ahead(images)
        for i in range(len(images)):
            self._followed = [g for f in self._followed if (g := self._advance(images, i, f, out, 1))]
            self._since_search += 1
            self._since_followed = 0 if self._followed else self._since_followed + 1
            if self._search_due(self._since_search, i == last, self._since_followed):
                self._search(images, i, out)
            out[i] = [f.box for f in self._followed if f.since == 0]
        for future in self._ahead.values():  # searches the batch turned out not to need
            future.cancel()
        self._ahead = {}
        return out

    def _search_ahead(self, images: list[np.ndarray]) -> None:
        """With a core to spare, start the whole-frame searches this batch will need if nothing is
        found or lost in it, on a second thread: they are the costly part while no pad is followed
        (and OpenCV releases the GIL)."""
        if self._threads < 2:
            return
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self._threads, thread_name_prefix="pad-search")
        since, last = self._since_search, len(images) - 1
        for i in range(len(images)):
            since += 1
            if self._search_due(since, i == last, self._since_followed + i + 1):
                self._ahead[i] = self._pool.submit(self.detector.detect_one, images[i])
                since = 0

    def _search_due(self, since_search: int, last_of_batch: bool, since_followed: int) -> bool:
        """Whether a frame is searched whole, ``since_search`` frames after the last such search and
        ``since_followed`` after a pad was last followed. With nothing followed a batch's last frame is too: a pad
        found later cannot be followed back into this batch."""
        if self._followed:
            return since_search >= self.follow.refresh_every
        idle = since_followed >= self.follow.idle_after
        return since_search >= (self.follow.idle_search_every if idle else self.follow.search_every) or last_of_batch

    # --- the whole frame ----------------------------------------------------------------------

    def _search(self, images: list[np.ndarray], i: int, out: list[list[Box]]) -> None:
        """Search frame ``i`` whole; its pads replace the followed boxes they overlap, the others
        are followed from here on, and back through the frames before ``i`` in this batch."""
        self._since_search = 0
        ahead = self._ahead.pop(i, None)
        for box in ahead.result() if ahead is not None else self.detector.detect_one(images[i]):
            k = self._nearest([f.predicted(0) for f in self._followed], box)  # they are at frame i already
            if k is not None:
                followed = self._followed[k]
                look = self._look(images[i], box, followed.look)
                self._followed[k] = replace(_arrive(followed, box, i, out, 1), look=look)
            elif len(self._followed) < self.detector.config.max_pads:
                self._followed.append(_Followed(box, look=self._look(images[i], box)))
                self._back(images, i, box, out)

    def _back(self, images: list[np.ndarray], i: int, box: Box, out: list[list[Box]]) -> None:
        """Follow a pad found in frame ``i`` back through frames i-1, i-2, … of this batch, until it is
        lost or a frame already has it."""
        back: _Followed | None = _Followed(box, look=self._look(images[i], box))
        for j in range(i - 1, -1, -1):
            if self._nearest(out[j], back.predicted()) is not None:
                return
            back = self._advance(images, j, back, out, -1)
            if back is None:
                return
            if back.since == 0:
                out[j] = out[j] + [back.box]

    # --- the window around a followed pad -----------------------------------------------------

    def _advance(self, images: list[np.ndarray], j: int, followed: _Followed, out: list[list[Box]],
                 direction: int) -> _Followed | None:
        """The pad one frame on, looked for in its window of frame ``j`` (going forward: +1, back: -1);
        None once it has not been found for ``coast`` frames."""
        around = followed.predicted()
        if followed.look is not None and followed.matched + 1 < self.follow.verify_every:
            box = self._matched(images[j], around, followed.look)
            if box is not None:
                return replace(_arrive(followed, box, j, out, direction), look=followed.look,
                               matched=followed.matched + 1)
        box = self._in_window(images[j], around, wide=not followed.moving)
        if box is not None:
            return replace(_arrive(followed, box, j, out, direction), look=self._look(images[j], box, followed.look))
        if followed.since + 1 >= self.follow.coast:
            return None
        return replace(followed, since=followed.since + 1)

    def _in_window(self, image: np.ndarray, around: Box, wide: bool = False) -> Box | None:
        """The detector's pad in a window of ``image`` around ``around`` that can be the same pad and is
        nearest it (``_nearest``), in image pixels; None if there is none. ``wide``: the pad's motion is not known
        yet (``first_window``)."""
        cfg = self.follow
        size, reach = self._reach(around, wide)
        width = image.shape[1]
        window = _crop(image, around.cx - reach, around.cy - reach, around.cx + reach, around.cy + reach, clip=True)
        if window is None or min(window.shape[:2]) < 16:  # the pad has left the frame
            return None
        x0, y0 = max(int(around.cx - reach), 0), max(int(around.cy - reach), 0)  # the window's corner, as cut
        scale = min(1.0, cfg.window_pad_px / size)
        if scale < 1.0:
            window = cv2.resize(window, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        found = self.detector.detect_one(np.ascontiguousarray(window), frame_width=round(width * scale))
        boxes = [replace(b, cx=(b.cx + 0.5) / scale - 0.5 + x0, cy=(b.cy + 0.5) / scale - 0.5 + y0, w=b.w / scale,
                         h=b.h / scale) for b in found]
        k = self._nearest(boxes, around, wide)
        return None if k is None else boxes[k]

    def _look(self, image: np.ndarray, box: Box, before: _Look | None = None) -> _Look | None:
        """The pad's look at ``box``, its patch reduced to ``template_px`` across, its size averaged with the
        look ``before`` it; None where the box leaves the frame."""
        patch = _crop(image, box.cx - box.w / 2, box.cy - box.h / 2, box.cx + box.w / 2, box.cy + box.h / 2)
        if patch is None:
            return None
        px = self.follow.template_px
        w, h = (box.w, box.h) if before is None else ((box.w + before.w) / 2, (box.h + before.h) / 2)
        return _Look(cv2.resize(_grey(patch), (px, px), interpolation=cv2.INTER_AREA), box.confidence, w, h)

    def _matched(self, image: np.ndarray, around: Box, look: _Look) -> Box | None:
        """The pad found by matching its ``look`` in its window around ``around``: the box it was predicted at,
        moved to the best match, at the detector's confidence times the match's correlation; None if the best
        match is below ``min_match``, is not as bright and contrasted as the look (``_same_light``) or is not
        wholly in the frame (a pad leaving the frame is the detector's to find or not: it would match the part
        still in view)."""
        height, width = image.shape[:2]
        reach = max(around.w, around.h)  # a pad size each way of its predicted centre: it moves little in a frame
        x0, y0 = int(around.cx - reach), int(around.cy - reach)
        x1, y1 = int(math.ceil(around.cx + reach)), int(math.ceil(around.cy + reach))
        inside = _crop(image, x0, y0, x1, y1, clip=True)
        if inside is None:
            return None
        sx, sy = self.follow.template_px / around.w, self.follow.template_px / around.h
        grey = _grey(inside)
        # Beyond the frame the window is the ground's mean grey, so that the look can be matched partly outside.
        window = cv2.copyMakeBorder(grey, max(-y0, 0), max(y1 - height, 0), max(-x0, 0), max(x1 - width, 0),
                                    cv2.BORDER_CONSTANT, value=float(grey.mean()))
        window = cv2.resize(window, None, fx=sx, fy=sy, interpolation=cv2.INTER_AREA)
        template = look.patch
        if window.shape[0] < template.shape[0] or window.shape[1] < template.shape[1]:
            return None
        scores = cv2.matchTemplate(window, template, cv2.TM_CCOEFF_NORMED)
        _, score, _, (mx, my) = cv2.minMaxLoc(scores)
        cx, cy = x0 + (mx + template.shape[1] / 2) / sx, y0 + (my + template.shape[0] / 2) / sy
        patch = window[my : my + template.shape[0], mx : mx + template.shape[1]]
        in_frame = look.w / 2 <= cx <= width - look.w / 2 and look.h / 2 <= cy <= height - look.h / 2
        if not (score >= self.follow.min_match and in_frame and _same_light(patch, template)):
            return None
        return replace(around, cx=cx, cy=cy, w=look.w, h=look.h, confidence=look.confidence * score)

    def _reach(self, around: Box, wide: bool = False) -> tuple[float, float]:
        """(the pad's size, how far from its centre the window reaches), pixels; ``wide``: before its motion is
        known."""
        size = max(around.w, around.h)
        return size, max((self.follow.first_window if wide else self.follow.window) * size, self.follow.min_window_px)

    def _nearest(self, boxes: list[Box], around: Box, wide: bool = False) -> int | None:
        """Index of the box nearest ``around``'s centre that can be the same pad: its centre within
        the window's reach, its size within ``max_size_change`` of ``around``'s; None if none can."""
        cfg = self.follow
        size, reach = self._reach(around, wide)
        best, nearest = None, math.inf
        for k, b in enumerate(boxes):
            distance = math.hypot(b.cx - around.cx, b.cy - around.cy)
            if distance <= min(reach, nearest) and 1 / cfg.max_size_change <= max(b.w, b.h) / size <= cfg.max_size_change:
                best, nearest = k, distance
        return best


def _crop(image: np.ndarray, x0: float, y0: float, x1: float, y1: float, clip: bool = False) -> np.ndarray | None:
    """``image[y0:y1, x0:x1]`` in whole pixels; cut to the frame with ``clip``, else None where it leaves it."""
    height, width = image.shape[:2]
    x0, y0, x1, y1 = int(x0), int(y0), int(math.ceil(x1)), int(math.ceil(y1))
    if clip:
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
    elif x0 < 0 or y0 < 0 or x1 > width or y1 > height:
        return None
    return image[y0:y1, x0:x1] if x1 - x0 >= 4 and y1 - y0 >= 4 else None


def _same_light(patch: np.ndarray, template: np.ndarray, factor: float = 1.5) -> bool:
    """Whether ``patch`` is about as bright and as contrasted as ``template`` (means within half the template's
    spread and 8 grey levels, spreads within ``factor`` of each other): the correlation is blind to both, and a
    bright pad's look correlates with the ground it was on once it has gone (0.57–0.61 where the pad scores
    0.8–0.96, README, Detection)."""
    mean, std = cv2.meanStdDev(patch)
    t_mean, t_std = cv2.meanStdDev(template)
    mean, std, t_mean, t_std = float(mean[0, 0]), float(std[0, 0]), float(t_mean[0, 0]), float(t_std[0, 0])
    return abs(mean - t_mean) <= 0.5 * t_std + 8 and t_std / factor <= std + 1 and std <= factor * t_std + 1


def _grey(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image


def _arrive(followed: _Followed, box: Box, j: int, out: list[list[Box]], direction: int) -> _Followed:
    """The pad found at ``box`` in frame ``j``: the frames since it was last found (behind ``j`` in the
    direction of travel) get the boxes between, when they are in ``out``; its motion is updated."""
    gap = followed.since + 1
    for k in range(1, gap):
        g = j - direction * k
        if 0 <= g < len(out):
            out[g] = out[g] + [_between(followed.box, box, (gap - k) / gap)]
    old = followed.box
    return _Followed(box, ((box.cx - old.cx) / gap, (box.cy - old.cy) / gap), moving=True)


def _between(a: Box, b: Box, share: float) -> Box:
    """The box ``share`` of the way from ``a`` to ``b``, at 0.9 of their lower confidence."""
    def mix(u: float, v: float) -> float:
        return u + share * (v - u)

    return replace(a, cx=mix(a.cx, b.cx), cy=mix(a.cy, b.cy), w=mix(a.w, b.w), h=mix(a.h, b.h),
                   confidence=0.9 * min(a.confidence, b.confidence))
