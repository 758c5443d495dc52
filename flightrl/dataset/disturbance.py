"""The recorded disturbance: a side file inside the dataset folder, beside ``meta/flightrl.json``.

``flightrl fidelity DATASET --update`` measures, for every episode, the camera's angular rate that
the recorded gimbal motion does not explain (``flightrl.fidelity.disturbance``), fits a model of it
(``flightrl.fidelity.spectrum``) and writes both here; the replay environment's ``wind="recorded"``
replays the series and ``wind="fitted"`` draws new ones from the model (``flightrl.env.disturbance``).
The dataset's features are untouched: lerobot neither reads nor needs these two files.

- ``meta/flightrl_disturbance.npz``: ``rate_dps`` (M, 2) yaw and pitch rate (deg/s, DESIGN.md's
  gimbal axes), ``roll_dps`` (M,) the image roll a 2-axis gimbal cannot make, ``valid`` (M,) whether
  the step was measured (False: too few image features, interpolated), ``bounds`` (E, 2) each dataset
  episode's rows. An episode of n frames has n − 1 rows: row k is the mean rate from frame k to k + 1.
- ``meta/flightrl_disturbance.json``: ``version``, ``fps``, ``method`` (how it was measured) and per
  episode the fitted model of each axis (``AxisModel``) and a summary.

Both are written atomically (``flightrl.fileio``), the series first, so a reader finding the JSON
finds the series it describes (its ``series_sha256``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightrl.errors import DatasetError

SERIES_FILE = "meta/flightrl_disturbance.npz"
MODEL_FILE = "meta/flightrl_disturbance.json"
VERSION = 1
AXES = ("yaw", "pitch")
UPDATE_FIX = "measure it first: `flightrl fidelity DATASET --update`"


@dataclass
class AxisModel:
    """One axis of a fitted disturbance: tones + coloured noise + gusts, and the statistics it was fitted to.

    A draw is ``mean + Σ tone_amp cos(2π tone_hz t + φ) + Σ noise_amp cos(2π (noise_hz + δ) t + φ)
    + gusts``: phases φ uniform, each noise component's frequency jittered by δ within its
    band (``noise_width_hz``), gusts half-sine pulses, one per ``1 / gust_rate_per_s`` seconds at a random
    moment, each a copy of one recorded gust (peak and duration) picked at random
    (``flightrl.env.disturbance``).
    """

    mean_dps: float = 0.0
    rms_dps: float = 0.0
    """Root mean square of the recorded series (mean included)."""
    std_dps: float = 0.0
    quantiles_dps: list[float] = field(default_factory=list)
    """The recorded series at QUANTILES: its amplitude distribution."""
    dominant_hz: list[float] = field(default_factory=list)
    """The strongest spectral peaks, strongest first (the tones, else the spectrum's maximum)."""
    tone_hz: list[float] = field(default_factory=list)
    tone_amp_dps: list[float] = field(default_factory=list)
    noise_hz: list[float] = field(default_factory=list)
    """Centre frequency of each coloured-noise component."""
    noise_amp_dps: list[float] = field(default_factory=list)
    """Amplitude of each component: its band's power is amp² / 2."""
    noise_width_hz: list[float] = field(default_factory=list)
    """Width of each component's band: its frequency is drawn inside it."""
    gust_rate_per_s: float = 0.0
    gust_count: int = 0
    gust_peak_dps: list[float] = field(default_factory=list)
    """Each recorded gust's peak (signed), deg/s."""
    gust_duration_s: list[float] = field(default_factory=list)
    band_edges_hz: list[float] = field(default_factory=list)
    band_power: list[float] = field(default_factory=list)
    """Power (deg²/s²) of the recorded series in each band between band_edges_hz."""


QUANTILES = (0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99)


@dataclass
class EpisodeDisturbance:
    episode: int
    steps: int
    valid_share: float
    yaw: AxisModel
    pitch: AxisModel
    summary: dict[str, Any] = field(default_factory=dict)
    """roll RMS, the gimbal motion removed, the second estimate's agreement where the log has one."""

    def axis(self, name: str) -> AxisModel:
        return getattr(self, name)


@dataclass
class Disturbance:
    """Everything in the two side files, as arrays and dataclasses."""

    fps: float
    rate_dps: np.ndarray
    roll_dps: np.ndarray
    valid: np.ndarray
    bounds: np.ndarray
    episodes: list[EpisodeDisturbance]
    method: dict[str, Any] = field(default_factory=dict)

    def series(self, ep: int) -> np.ndarray:
        """(n − 1, 2) yaw, pitch disturbance rate of dataset episode ``ep`` (deg/s)."""
        start, stop = self.bounds[ep]
        return self.rate_dps[start:stop]


def _series_bytes(d: Disturbance) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, rate_dps=np.asarray(d.rate_dps, np.float64), roll_dps=np.asarray(d.roll_dps, np.float64),
             valid=np.asarray(d.valid, bool), bounds=np.asarray(d.bounds, np.int64))
    return buffer.getvalue()


def save_disturbance(root: str | Path, d: Disturbance) -> tuple[Path, Path]:
    """Write both side files into dataset ``root`` (atomically, the series first); returns their paths."""
    from flightrl.fileio import atomic_open, write_json_atomic

    root = Path(root)
    blob = _series_bytes(d)
    with atomic_open(root / SERIES_FILE, "wb") as f:
        f.write(blob)
    doc = {"version": VERSION, "fps": d.fps, "series_sha256": hashlib.sha256(blob).hexdigest(), "method": d.method,
           "episodes": [dataclasses.asdict(e) for e in d.episodes]}
    write_json_atomic(root / MODEL_FILE, doc)
    return root / SERIES_FILE, root / MODEL_FILE


def _axis(data: dict) -> AxisModel:
    return AxisModel(**data)


def load_disturbance(root: str | Path) -> Disturbance | None:
    """The dataset's measured disturbance, or None when it has none; DatasetError when the files are broken."""
    root = Path(root)
    model, series = root / MODEL_FILE, root / SERIES_FILE
    if not model.is_file():
        return None
    fix = "measure it again: `flightrl fidelity DATASET --update`"
    try:
        doc = json.loads(model.read_text())
        blob = series.read_bytes()
    except (OSError, ValueError) as err:
        raise DatasetError(f"the disturbance files cannot be read: {err}", where=model, fix=fix) from err
    if doc.get("version") != VERSION:
        raise DatasetError(f"disturbance file version {doc.get('version')!r}, this flightrl reads {VERSION}",
                           where=model, fix=fix)
    if doc.get("series_sha256") != hashlib.sha256(blob).hexdigest():
        raise DatasetError("the disturbance series is not the one its model describes", where=series, fix=fix)
    try:
        with np.load(io.BytesIO(blob)) as z:
            arrays = {k: z[k] for k in ("rate_dps", "roll_dps", "valid", "bounds")}
        episodes = [EpisodeDisturbance(**{**e, "yaw": _axis(e["yaw"]), "pitch": _axis(e["pitch"])})
                    for e in doc["episodes"]]
    except (KeyError, TypeError, ValueError) as err:
        raise DatasetError(f"malformed disturbance files: {err}", where=model, fix=fix) from err
    return Disturbance(fps=float(doc["fps"]), episodes=episodes, method=doc.get("method", {}), **arrays)


def require_disturbance(flight, what: str) -> Disturbance:
    """The disturbance of a FlightData (or dataset folder), or a DatasetError saying how to measure it."""
    root = Path(getattr(flight, "root", flight))
    found = load_disturbance(root)
    if found is None:
        raise DatasetError(f"{what} needs the recording's measured disturbance; this dataset has none",
                           where=root / MODEL_FILE, fix=UPDATE_FIX)
    n_episodes = getattr(flight, "num_episodes", len(found.episodes))
    if len(found.bounds) != n_episodes:
        raise DatasetError(f"the disturbance file has {len(found.bounds)} episodes, the dataset {n_episodes}",
                           where=root / MODEL_FILE, fix="measure it again: `flightrl fidelity DATASET --update`")
    return found
