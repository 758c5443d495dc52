"""One set of equations for one env and for thousands: the maths namespace they are written against.

The dynamics, geometry and detection functions in this package take an ``xp`` argument and call
only ``xp.sin``, ``xp.clip``, ``xp.where``... plus plain arithmetic. Passing ``numpy`` runs them
over batches (the vector env: one numpy call per equation for all N envs); passing ``SCALAR``
runs the very same lines on Python floats, which is ~50× cheaper than numpy for a single env
(numpy spends about a microsecond per call on a 1-element array).
"""

from __future__ import annotations

import math
import operator
from types import SimpleNamespace


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _where(condition: bool, if_true, if_false):
    return if_true if condition else if_false


SCALAR = SimpleNamespace(
    sin=math.sin, cos=math.cos, tan=math.tan, sqrt=math.sqrt, exp=math.exp, hypot=math.hypot,
    radians=math.radians, degrees=math.degrees, floor=math.floor,
    minimum=min, maximum=max, clip=_clip, where=_where, logical_not=operator.not_,
)
"""The numpy functions the shared equations use, for Python floats and bools."""
