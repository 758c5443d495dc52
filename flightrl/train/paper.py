"""The paper's numbers (Ma et al., *Drones* 2024, 8, 174, Tables 5-13), for comparison only.

Their units and their simulator: a Unity scene with a 960 × 480 PTZ screen and a 4-action agent,
totals summed over their test's steps. Our totals come from the replay env of a real (or sample)
flight with a continuous-action DDPG, so only the *ranking* (who wins under which interference) is
comparable, never the magnitudes.

Each row is (X total error, Y total error, total error), as printed in the paper. Table 8 in the
paper's text stops after RLc 6, so RLc 7 and RLc 8 have no mixed-interference numbers (None).
"""

from __future__ import annotations

SOURCE = "Ma, Huang, Shen, Huang, Drones 2024, 8, 174 (Unity simulation, their units)"

# Table 5 and Table 10: the trained models (environment, reward mode).
MODELS = {
    1: ("none", "1"), 2: ("none", "2"), 3: ("none", "3"), 4: ("none", "4"),
    5: ("continuous", "1"), 6: ("continuous", "2"), 7: ("continuous", "3"), 8: ("continuous", "4"),
    9: ("none", "5"), 10: ("none", "7"), 11: ("continuous", "5"), 12: ("continuous", "6"),
}

# Which model each transfer-learning model started from (paper §4.6: "RLc 2, RLc 4, RLc 6, and RLc 7").
TRANSFER_FROM = {9: 2, 10: 4, 11: 6, 12: 7}

Row = tuple[float, float, float]

# Tables 6-8 (RLc 1-8) and 11-13 (RLc 9-12) merged, keyed by interference; "pid" is the same PID row
# the paper prints in both tables of an interference.
TOTAL_ERROR: dict[str, dict[str, Row | None]] = {
    "single": {  # Tables 6 and 11
        "pid": (1376.527, 1378.641, 2755.168),
        "1": (1639.447, 1771.039, 3410.486), "2": (1515.326, 1659.746, 3175.072),
        "3": (1757.004, 1947.581, 3704.585), "4": (1863.846, 1641.37, 3505.216),
        "5": (2436.504, 2419.995, 4856.499), "6": (1817.888, 2150.425, 3968.313),
        "7": (1987.844, 2248.281, 4236.125), "8": (2473.454, 2182.709, 4656.163),
        "9": (1843.629, 1628.196, 3471.825), "10": (1616.028, 1943.649, 3559.677),
        "11": (1540.768, 1919.177, 3459.945), "12": (2036.984, 2400.906, 4437.89),
    },
    "continuous": {  # Tables 7 and 12
        "pid": (2571.234, 2689.52, 5260.754),
        "1": (2067.507, 2531.231, 4598.738), "2": (1920.636, 2314.86, 4235.496),
        "3": (2140.647, 2583.775, 4724.422), "4": (2211.103, 2148.11, 4359.213),
        "5": (1837.215, 2730.256, 4567.471), "6": (1728.02, 2375.396, 4103.416),
        "7": (1557.849, 2447.863, 4005.712), "8": (2040.935, 2232.779, 4273.714),
        "9": (2223.737, 2221.629, 4445.366), "10": (1931.952, 2583.501, 4515.453),
        "11": (1539.821, 1795.958, 3335.779), "12": (1450.878, 2479.654, 3930.532),
    },
    "mixed": {  # Tables 8 and 13
        "pid": (2824.23, 3049.346, 5873.576),
        "1": (2182.383, 2873.302, 5055.685), "2": (2027.009, 2491.253, 4518.262),
        "3": (2248.814, 2873.627, 5122.441), "4": (2419.873, 2500.419, 4920.292),
        "5": (2098.563, 3113.346, 5211.909), "6": (1705.526, 2630.389, 4335.915),
        "7": None, "8": None,
        "9": (2342.0, 2494.434, 4836.434), "10": (2045.529, 2774.131, 4819.66),
        "11": (1581.889, 1969.969, 3551.858), "12": (1548.453, 2758.587, 4307.04),
    },
}

# Table numbers per (interference, stage): stage "base" is RLc 1-8, "transfer" is RLc 9-12.
TABLE_NUMBER = {("single", "base"): 6, ("continuous", "base"): 7, ("mixed", "base"): 8,
                ("single", "transfer"): 11, ("continuous", "transfer"): 12, ("mixed", "transfer"): 13}

# The paper's conclusions, which `flightrl reproduce` checks ours against.
OUTCOME = {"single": "pid", "continuous": "rl", "mixed": "rl"}


def paper_row(interference: str, controller: str) -> Row | None:
    """The paper's (X, Y, total) for 'pid' or an RLc number as a string, or None where it printed none."""
    return TOTAL_ERROR[interference].get(controller)
