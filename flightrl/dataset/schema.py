"""The data contract: feature names, units, shapes. The one place they are spelled.

A flightrl dataset is a LeRobot v3.0 dataset whose frames carry the gimbal camera image, the
gimbal angles, the tracked target's box and the gimbal rate command. Everything else (writer,
validator, loader, replay environment, viewer) derives from the constants here.

Angle conventions (see docs/DESIGN.md): yaw in degrees, positive turning right (clockwise seen
from above, as DJI and most gimbal SDKs report it), unwrapped (may exceed ±180); pitch in
degrees, 0 = horizon, negative looking down, −90 = straight down.
"""

from __future__ import annotations

SCHEMA_VERSION = "flightrl/2"
"""meta/flightrl.json's format: 2 holds one record per flight and each episode's flight (many flights, issue 15);
1 (one flight, the whole file its record) is upgraded on load (``metadata.upgrade_v1``)."""
SCHEMA_V1 = "flightrl/1"
CODEBASE_VERSION = "v3.0"  # lerobot's dataset format version this schema is written for

IMAGE = "observation.images.gimbal"
STATE = "observation.state"
TARGET = "observation.target"
ACTION = "action"
AIRCRAFT = "observation.aircraft"
"""Optional: the aircraft's attitude, where the source has it (flight logs, GPMF). Datasets without
it are as valid; every reader takes both."""
FLIGHT_ID = "flight_id"
"""int64 (1,) per frame: the flight the frame came from, the first 48 bits of its source's sha256
(``metadata.flight_id_of``; 48 bits, so lerobot's float64 stats of it stay exact integers). A per-frame
feature, so lerobot's merge, split and delete_episodes carry it. Datasets written before it have none:
they hold one flight."""
FLIGHT_ID_FEATURE = {"dtype": "int64", "shape": (1,), "names": [FLIGHT_ID]}

STATE_NAMES = ("gimbal_yaw_deg", "gimbal_pitch_deg")
TARGET_NAMES = ("center_x", "center_y", "width", "height", "confidence", "visible")
ACTION_NAMES = ("yaw_rate_dps", "pitch_rate_dps")
AIRCRAFT_NAMES = ("aircraft_roll_deg", "aircraft_pitch_deg", "aircraft_yaw_deg")
"""Roll positive right wing down, pitch positive nose up, yaw a heading (clockwise, unwrapped), degrees."""

# Column positions inside observation.target, so no code indexes it with bare numbers.
TX, TY, TW, TH, TCONF, TVIS = range(6)

METADATA_FILE = "meta/flightrl.json"  # flight metadata, beside lerobot's own meta/info.json

# Defaults of the domain (SPEC §1); datasets record their own values in the flight metadata.
PITCH_LIMITS_DEG = (-110.0, 70.0)
DEFAULT_HFOV_DEG = 80.0
DEFAULT_FIXED_ANGLES_DEG = (0.0, -90.0)  # yaw, pitch: a camera looking straight down


def features(height: int, width: int, *, aircraft: bool = False, flight_id: bool = False) -> dict[str, dict]:
    """The LeRobot features dict for a flightrl dataset with frames of height × width (with the
    optional ``observation.aircraft`` when ``aircraft``, and the per-frame ``flight_id`` when ``flight_id``)."""
    spec = {
        IMAGE: {"dtype": "video", "shape": (height, width, 3), "names": ["height", "width", "channels"]},
        STATE: {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": list(STATE_NAMES)},
        TARGET: {"dtype": "float32", "shape": (len(TARGET_NAMES),), "names": list(TARGET_NAMES)},
        ACTION: {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": list(ACTION_NAMES)},
    }
    if aircraft:
        spec[AIRCRAFT] = {**OPTIONAL_FEATURES[AIRCRAFT], "names": list(AIRCRAFT_NAMES)}
    if flight_id:
        spec[FLIGHT_ID] = {**FLIGHT_ID_FEATURE, "names": list(FLIGHT_ID_FEATURE["names"])}
    return spec


NUMERIC_FEATURES = (STATE, TARGET, ACTION)
"""The numeric features every flightrl dataset has."""
OPTIONAL_FEATURES = {
    AIRCRAFT: {"dtype": "float32", "shape": (len(AIRCRAFT_NAMES),), "names": list(AIRCRAFT_NAMES)},
}
"""Numeric features a dataset may have; a reader takes a dataset with or without each."""
NUMERIC_NAMES = {STATE: STATE_NAMES, TARGET: TARGET_NAMES, ACTION: ACTION_NAMES, AIRCRAFT: AIRCRAFT_NAMES}
