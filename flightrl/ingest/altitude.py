"""The flight's hover altitude (``FlightMetadata.altitude_m``): the flag, else the recording's telemetry,
else the default.

The replay env flies each flight at one height, so a flight's telemetry (a ROS relative-altitude topic,
a telemetry CSV's ``altitude_m`` column, a DJI SRT's height, a flight log's local position) becomes one
number: its median over the dataset's frames, each frame taking the nearest sample in time. Samples at
or below the ground (≤ 0) or not finite are dropped first (a rangefinder's 0 on the pad, a NaN gap), and
a flight whose height spreads widely (the 10th–90th percentile range above ``SPREAD_WARNING`` of the
median) is kept with a warning, for no single hover height describes it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from flightrl.ingest.records import AltitudeRecord
from flightrl.ingest.sync import nearest_index

DEFAULT_ALTITUDE_M = 10.0
SPREAD_WARNING = 0.3
"""(p90 − p10) / median above which the altitude is said to vary a lot."""


@dataclass(frozen=True)
class FlightAltitude:
    """The altitude recorded for a flight, where it came from, and what ingest says about it."""

    altitude_m: float
    source: str
    """``flag`` | ``telemetry:<topic or column>`` | ``default`` (``FlightMetadata.altitude_source``)."""
    note: str
    """One line for the ingest's report: the altitude and how it was found."""
    warning: str | None = None
    """Set when the telemetry varies a lot over the flight, or does not reach its frames."""


def flight_altitude(flag_m: float | None, records: Sequence[AltitudeRecord], name: str | None,
                    frame_times: np.ndarray) -> FlightAltitude:
    """The flight's altitude by precedence: ``flag_m`` (``--altitude``), the median of the telemetry
    ``records`` (from ``name``) over ``frame_times``, the default. When the flag wins, the telemetry's
    median is still named in the note (a user may want to know the two disagree), without its warnings."""
    telemetry = telemetry_altitude(records, name, frame_times) if records else None
    if flag_m is not None:
        note = f"altitude {flag_m:g} m: --altitude" + (f" (the telemetry's median, {telemetry.altitude_m:.2f} m from "
                                                     f"{name}, not used)" if telemetry else "")
        return FlightAltitude(float(flag_m), "flag", note)
    if telemetry is not None:
        return telemetry
    why = f"{name} holds no height above 0 m" if records else "no altitude telemetry in the recording"
    return FlightAltitude(DEFAULT_ALTITUDE_M, "default",
                          f"altitude {DEFAULT_ALTITUDE_M:g} m: the default ({why}; pass --altitude M)")


def telemetry_altitude(records: Sequence[AltitudeRecord], name: str | None,
                       frame_times: np.ndarray) -> FlightAltitude | None:
    """The median of the plausible samples at the frames (nearest sample to each frame inside the samples'
    span, one period either side); None when no sample is plausible. Samples that reach no frame (another
    clock) give the median of all of them, with a warning."""
    t = np.array([r.t for r in records], dtype=np.float64)
    h = np.array([r.altitude_m for r in records], dtype=np.float64)
    keep = np.isfinite(t) & np.isfinite(h) & (h > 0)
    if not keep.any():
        return None
    order = np.argsort(t[keep], kind="stable")
    t, h = t[keep][order], h[keep][order]
    frames = np.asarray(frame_times, dtype=np.float64)
    period = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    inside = frames[(frames >= t[0] - period - 1e-9) & (frames <= t[-1] + period + 1e-9)]
    warnings = []
    if len(inside):
        at_frames = h[nearest_index(t, inside)]
        what = f"the median of {name} over {len(inside)} frames"
    else:
        at_frames = h
        what = f"the median of {name}'s {len(h)} samples"
        warnings.append(f"altitude: {name}'s samples ({t[0]:.3f}–{t[-1]:.3f} s) reach none of the camera frames "
                        f"({frames[0]:.3f}–{frames[-1]:.3f} s); their median over the whole recording is used")
    median = float(np.median(at_frames))
    p10, p90 = (float(v) for v in np.percentile(at_frames, [10, 90]))
    if p90 - p10 > SPREAD_WARNING * median:
        warnings.append(f"altitude: {name} varies a lot over the flight ({p10:.2f}–{p90:.2f} m from the 10th to the "
                        f"90th percentile, median {median:.2f} m): the env flies it at the median; pass --altitude M "
                        "to choose the height, or split the recording")
    return FlightAltitude(median, f"telemetry:{name}",
                          f"altitude {median:.2f} m: {what} ({p10:.2f}–{p90:.2f} m, 10th–90th percentile)",
                          "; ".join(warnings) or None)
