"""One set of equations for one env and for thousands: the maths namespace they are written against.

The dynamics, geometry and detection functions in this package take an ``xp`` argument and call
only ``xp.sin``, ``xp.clip``, ``xp.where``... plus plain arithmetic. Passing ``ARRAY`` runs them
over batches (the vector env: one numpy call per equation for all N envs); passing ``SCALAR``
runs the very same lines on Python floats, which is ~50× cheaper than numpy for a single env
(numpy spends about a microsecond per call on a 1-element array).
"""

from __future__ import annotations

import math
import operator
from types import SimpleNamespace

import numpy as np


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _where(condition: bool, if_true, if_false):
    return if_true if condition else if_false


SCALAR = SimpleNamespace(
    sin=math.sin, cos=math.cos, tan=math.tan, sqrt=math.sqrt, exp=math.exp, hypot=math.hypot,
    radians=math.radians, degrees=math.degrees, floor=math.floor,
    minimum=min, maximum=max, clip=_clip, where=_where, logical_not=operator.not_, max4=max, min4=min,
)
"""The functions the shared equations use, for Python floats and bools."""

ARRAY = SimpleNamespace(
    sin=np.sin, cos=np.cos, tan=np.tan, sqrt=np.sqrt, exp=np.exp, hypot=np.hypot, radians=np.radians,
    degrees=np.degrees, floor=np.floor, minimum=np.minimum, maximum=np.maximum, where=np.where,
    clip=lambda x, lo, hi: np.minimum(np.maximum(x, lo), hi),  # np.clip's wrapper costs more than the work
    logical_not=np.logical_not,
    max4=lambda a, b, c, d: np.maximum(np.maximum(a, b), np.maximum(c, d)),
    min4=lambda a, b, c, d: np.minimum(np.minimum(a, b), np.minimum(c, d)),
)
"""The same functions for numpy arrays (elementwise, broadcasting)."""
