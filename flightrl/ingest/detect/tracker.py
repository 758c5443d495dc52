"""One target per episode: pick it once, then follow it through misses and distractors.

A detector gives any number of boxes per frame; the dataset holds one target. The tracker:

1. **Acquires** the target on the first frame that has a candidate: the most confident box of
   ``target_class`` when given (other classes are never considered), else the most confident
   box of any class. From then on only boxes of the acquired box's class can continue it. The
   pick is tentative for ``confirm_frames`` sightings: missed before that (a one-frame false
   detection), it is replaced by the frame's best candidate.
2. **Predicts** where it should be now with a constant-velocity model of the centre (velocity
   smoothed over frames, so one noisy box does not throw it off), its size held.
3. **Associates** the frame's boxes with the prediction: a box qualifies if it overlaps the
   predicted box (IoU ≥ ``iou_gate``) or its centre is within ``max_center_dist`` (a fraction of
   the image diagonal, widened up to twice that over a gap of ``max_missed`` frames) and its size is
   within a factor of two. Among qualifying boxes the one that best matches position *and*
   size wins; confidence only breaks ties. So a distractor elsewhere, or a smaller box, does not
   steal the identity.
4. **Coasts** through misses: while no box qualifies the tracker returns ``None`` but keeps the
   identity and extrapolates the prediction; a gap of up to ``max_missed`` frames resumes the
   same target. After a longer gap the target is declared lost and the next frame with a box
   acquires afresh (a new target, as at the start of an episode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightrl.dataset.schema import TARGET_NAMES, TCONF, TH, TVIS, TW, TX, TY
from flightrl.ingest.records import Box

VELOCITY_SMOOTHING = 0.5  # weight of the newest velocity measurement (exponential average)
MAX_SIZE_RATIO = 2.0  # a box more than 2× larger or smaller (per side) is another object


@dataclass
class _Track:
    cx: float
    cy: float
    w: float
    h: float
    class_id: str
    vx: float = 0.0
    vy: float = 0.0
    missed: int = 0
    """Frames since the target was last seen."""
    hits: int = 1
    """Frames the target has been seen in."""


def box_iou(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    """IoU of two (cx, cy, w, h) boxes."""
    ix = max(0.0, min(a[0] + a[2] / 2, b[0] + b[2] / 2) - max(a[0] - a[2] / 2, b[0] - b[2] / 2))
    iy = max(0.0, min(a[1] + a[3] / 2, b[1] + b[3] / 2) - max(a[1] - a[3] / 2, b[1] - b[3] / 2))
    inter = ix * iy
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0


class TargetTracker:
    """Follows one target through an episode; ``update`` once per frame, in order."""

    def __init__(
        self,
        target_class: str | None = None,
        *,
        iou_gate: float = 0.1,
        max_center_dist: float = 0.15,
        max_missed: int = 30,
        confirm_frames: int = 3,
    ):
        self.target_class = target_class
        self.iou_gate = iou_gate
        self.max_center_dist = max_center_dist
        """Gate on the centre distance, as a fraction of the image diagonal (one frame's motion)."""
        self.max_missed = max_missed
        self.confirm_frames = confirm_frames
        """Sightings before the identity is fixed; until then a miss lets another box take over."""
        self._track: _Track | None = None

    def reset(self) -> None:
        """Forget the target: the next box acquires a new one (a new episode)."""
        self._track = None

    @property
    def class_id(self) -> str | None:
        """The class of the target being followed, once acquired."""
        return self._track.class_id if self._track else None

    def update(self, boxes: list[Box], image_size: tuple[int, int]) -> Box | None:
        """The tracked target in this frame's boxes, or None while it is not seen.

        ``image_size`` is (width, height) in the boxes' pixels.
        """
        track = self._track
        if track is not None and track.missed > self.max_missed:
            track = self._track = None  # lost for too long: the next box is a new target
        if track is None:
            return self._acquire(boxes)

        predicted = self._predicted(track)
        best = self._associate(track, predicted, boxes, image_size)
        if best is None and track.hits < self.confirm_frames:
            # Not confirmed yet: the first pick may have been a one-frame false detection.
            return self._acquire(boxes) or self._miss(track)
        if best is None:
            return self._miss(track)
        self._correct(track, best)
        return best

    # --- the steps ------------------------------------------------------------------------------

    def _acquire(self, boxes: list[Box]) -> Box | None:
        candidates = [b for b in boxes if self.target_class is None or b.class_id == self.target_class]
        if not candidates:
            return None
        best = max(candidates, key=lambda b: b.confidence)
        self._track = _Track(best.cx, best.cy, best.w, best.h, best.class_id)
        return best

    @staticmethod
    def _predicted(track: _Track) -> tuple[float, float, float, float]:
        """Constant velocity over the frames since the last sighting (and the current one)."""
        steps = track.missed + 1
        return (track.cx + track.vx * steps, track.cy + track.vy * steps, track.w, track.h)

    def _associate(self, track, predicted, boxes, image_size) -> Box | None:
        diagonal = math.hypot(*image_size)
        # Uncertainty grows with each frame unseen: widen the gate with the gap, up to twice its
        # size at max_missed (more would let anything on screen take over a coasting track).
        gate = self.max_center_dist * diagonal * (1 + track.missed / max(self.max_missed, 1))
        size = math.sqrt(predicted[2] * predicted[3])
        best, best_cost = None, math.inf
        for box in boxes:
            if box.class_id != track.class_id:
                continue
            ratio = math.sqrt(max(box.w * box.h, 1e-9)) / max(size, 1e-9)
            if not 1 / MAX_SIZE_RATIO <= ratio <= MAX_SIZE_RATIO:
                continue
            overlap = box_iou(predicted, (box.cx, box.cy, box.w, box.h))
            distance = math.hypot(box.cx - predicted[0], box.cy - predicted[1])
            if overlap < self.iou_gate and distance > gate:
                continue
            # Position (in units of the gate) and relative size mismatch; confidence breaks ties.
            cost = distance / gate + (1 - overlap) + abs(math.log(ratio)) - 1e-3 * box.confidence
            if cost < best_cost:
                best, best_cost = box, cost
        return best

    @staticmethod
    def _miss(track: _Track) -> None:
        track.missed += 1
        return None

    @staticmethod
    def _correct(track: _Track, box: Box) -> None:
        steps = track.missed + 1
        vx, vy = (box.cx - track.cx) / steps, (box.cy - track.cy) / steps
        track.vx += VELOCITY_SMOOTHING * (vx - track.vx)
        track.vy += VELOCITY_SMOOTHING * (vy - track.vy)
        track.cx, track.cy, track.w, track.h = box.cx, box.cy, box.w, box.h
        track.missed = 0
        track.hits += 1


def track_boxes(
    boxes_per_frame: list[list[Box]], image_size: tuple[int, int], tracker: TargetTracker | None = None
) -> list[Box | None]:
    """Run a tracker (fresh: one episode) over a sequence of frames' boxes."""
    tracker = tracker or TargetTracker()
    tracker.reset()
    return [tracker.update(boxes, image_size) for boxes in boxes_per_frame]


def target_rows(tracked: list[Box | None], image_size: tuple[int, int]) -> np.ndarray:
    """Tracked boxes → (N, 6) ``observation.target`` rows (normalised box, confidence, visible)."""
    width, height = image_size
    rows = np.zeros((len(tracked), len(TARGET_NAMES)), np.float32)  # unseen: all zeros (DESIGN.md)
    for i, box in enumerate(tracked):
        if box is not None:
            rows[i, [TX, TY, TW, TH]] = box.cx / width, box.cy / height, box.w / width, box.h / height
            rows[i, TCONF], rows[i, TVIS] = box.confidence, 1.0
    return rows
