"""Reward modes of SPEC §3, as pure batched functions.

| mode   | engage | out of frame | per step | closer | farther | extra |
| table2 | +10    | −5           | −1       | +5     | −5      |       |
| 1      | +10    | −10          |          |        |         |       |
| 2      | +10    | −10          | −0.1     |        |         |       |
| 3      | +10    | −10          | −0.1     | +0.2   |         |       |
| 4      | +10    | −10          | −0.1     | +0.2   | −0.2    |       |
| 5      | +2     | −10          | −0.1     |        |         | +10 after 500 held steps |
| 6      | +2     | −10          | −0.1     | +0.2   |         | same  |
| 7      | +2     | −10          | −0.1     | +0.2   | −0.2    | same  |

Our reading of the table, used by every env and by ``transitions_from_dataset``:

- *engage* is paid on every step the target is within the engage radius of the aim point
  (modes table2/1–4 end the episode there; 5–7 go on and pay it for each step held);
- *out of frame* is paid once, on the step the target leaves the image (an event);
- *closer* / *farther*: the aim point's distance to the target decreased / increased this step;
- *hold* (modes 5–7): +10 on the step that completes ``hold_steps`` (500) consecutive steps with
  error below ``hold_radius_m`` (0.1 m); the counter then restarts (``count_hold``,
  ``restart_hold``).
"""

from __future__ import annotations

from dataclasses import dataclass

from flightrl.env.mathops import ARRAY

REWARD_MODES = ("table2", "1", "2", "3", "4", "5", "6", "7")
HOLD_MODES = ("5", "6", "7")
"""Transfer-learning modes (paper §4.6): the episode goes on while the target is held."""


@dataclass(frozen=True)
class RewardWeights:
    engage: float
    out_of_frame: float
    step: float = 0.0
    closer: float = 0.0
    farther: float = 0.0
    hold: float = 0.0


REWARD_TABLE = {
    "table2": RewardWeights(engage=10.0, out_of_frame=-5.0, step=-1.0, closer=5.0, farther=-5.0),
    "1": RewardWeights(engage=10.0, out_of_frame=-10.0),
    "2": RewardWeights(engage=10.0, out_of_frame=-10.0, step=-0.1),
    "3": RewardWeights(engage=10.0, out_of_frame=-10.0, step=-0.1, closer=0.2),
    "4": RewardWeights(engage=10.0, out_of_frame=-10.0, step=-0.1, closer=0.2, farther=-0.2),
    "5": RewardWeights(engage=2.0, out_of_frame=-10.0, step=-0.1, hold=10.0),
    "6": RewardWeights(engage=2.0, out_of_frame=-10.0, step=-0.1, closer=0.2, hold=10.0),
    "7": RewardWeights(engage=2.0, out_of_frame=-10.0, step=-0.1, closer=0.2, farther=-0.2, hold=10.0),
}


def ends_on_engage(mode: str) -> bool:
    """Whether an episode of this mode ends when the target is engaged (SPEC §3)."""
    return mode not in HOLD_MODES


def count_hold(hold_count, held, xp=ARRAY):
    """Consecutive held steps including this one (0 when this step is not held)."""
    return xp.where(held, hold_count + 1, 0)


def restart_hold(hold_count, hold_steps: int, xp=ARRAY):
    """The counter after a completed hold has been paid: it starts again from 0."""
    return xp.where(hold_count >= hold_steps, 0, hold_count)


def reward(mode: str, *, engaged, out_of_frame, dist, prev_dist, hold_count=0, hold_steps: int = 500,
           weights: RewardWeights | None = None):
    """Reward of one step, for floats or arrays (SPEC §3).

    ``out_of_frame``: the target left the image this step (an event). ``hold_count``: consecutive
    held steps including this one (``count_hold``); the hold bonus is paid when it reaches
    ``hold_steps``. ``weights`` overrides the mode's row of ``REWARD_TABLE``.
    """
    w = weights or REWARD_TABLE[mode]
    r = w.step + w.engage * engaged + w.out_of_frame * out_of_frame
    # Only the terms this mode pays: a zero weight would still cost a comparison per env.
    if w.closer:
        r = r + w.closer * (dist < prev_dist)
    if w.farther:
        r = r + w.farther * (dist > prev_dist)
    if w.hold:
        r = r + w.hold * (hold_count >= hold_steps)
    return r
