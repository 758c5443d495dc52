"""Which flight each replay episode flies (issue 15, SPEC §12).

A dataset may hold many flights, each with its own altitude, field of view and detector (the records
under ``flights`` in ``meta/flightrl.json``). Every replay episode draws one: a flight (each equally
likely, or as ``EnvConfig.flight_weights`` says), then one of that flight's dataset episodes, whose
disturbance, target track and frames it replays. The episode flies at its flight's altitude and field
of view (``EnvConfig.flight_geometry``; the config's own ``altitude_m`` and ``hfov_deg`` for every
flight when that is off) with its flight's detection noise (a flight ingested without boxes takes the dataset's, pooled).

``FlightTable`` holds those per-flight numbers as arrays (index = position in
``FlightMetadata.records()``); ``params_for`` gives the ``SimParams`` of one flight (single env) or of N
envs' flights (vector env: the same equations over arrays of N); ``choose`` draws among candidate
episodes from one uniform per episode key. A one-flight dataset takes exactly the draws and numbers it
took before flights existed.
"""

from __future__ import annotations

import dataclasses
import fnmatch
from dataclasses import dataclass
from pathlib import PurePath

import numpy as np

from flightrl.env import camera
from flightrl.env.detection import DetectorNoise
from flightrl.errors import ConfigError


def flight_names(records) -> list[str]:
    """Each flight's name for people: its recording's file name (its id where two share a name)."""
    names = [PurePath(r.source.path).name or str(r.flight_id) for r in records]
    return [f"{n} ({r.flight_id})" if names.count(n) > 1 else n for n, r in zip(names, records, strict=True)]


def _matches(pattern: str, record, name: str) -> bool:
    """A flight named on the command line: by id, file name, stem or path (shell patterns allowed)."""
    path = PurePath(record.source.path)
    return any(fnmatch.fnmatchcase(candidate, pattern)
               for candidate in (str(record.flight_id), name, path.name, path.stem, str(path)))


def resolve_flight_weights(weights: dict[str, float] | None, records) -> dict[str, float] | None:
    """``weights`` keyed by flight names or patterns (`_matches`) → keyed by flight id (str), every flight
    listed; flights no key names weigh 0. None stays None (every flight equally). Raises ConfigError for a
    name that matches no flight, a negative or non-finite weight, or weights that leave no flight."""
    if weights is None:
        return None
    names = flight_names(records)
    out = {str(r.flight_id): 0.0 for r in records}
    for pattern, weight in weights.items():
        weight = float(weight)
        if not np.isfinite(weight) or weight < 0:
            raise ConfigError(f"flight weight {pattern}={weight} must be a number >= 0", where="--flight-weights",
                              fix="give weights such as a.bag=2,b.mcap=1")
        hits = [r for r, n in zip(records, names, strict=True) if _matches(str(pattern), r, n)]
        if not hits:
            raise ConfigError(f"no flight of the dataset is called {pattern!r}", where="--flights / --flight-weights",
                              fix=f"name flights by file name, stem or id: {', '.join(names[:8])}"
                                  f"{' …' if len(names) > 8 else ''}")
        for r in hits:
            out[str(r.flight_id)] = weight
    if not any(w > 0 for w in out.values()):
        raise ConfigError("the flight weights leave no flight to fly", where="--flights / --flight-weights",
                          fix="give at least one flight a weight > 0")
    return out


def parse_flight_weights(flights: str | None, weights: str | None, exclude: str | None) -> dict[str, float] | None:
    """The command line's ``--flights A,B`` (each weight 1), ``--flight-weights A=2,B=1`` and
    ``--exclude-flights C`` (weight 0; with nothing else, every other flight weight 1) as one dict, or None."""
    out: dict[str, float] = {}
    if flights:
        out.update({name.strip(): 1.0 for name in flights.split(",") if name.strip()})
    for item in (weights or "").split(","):
        if item.strip():
            name, sep, value = item.partition("=")
            try:
                out[name.strip()] = float(value) if sep else float("nan")
            except ValueError:
                out[name.strip()] = float("nan")
            if not np.isfinite(out[name.strip()]):
                raise ConfigError(f"--flight-weights item {item.strip()!r} is not NAME=WEIGHT",
                                  where="--flight-weights", fix="give weights such as a.bag=2,b.mcap=1")
    if exclude:
        if not out:
            out["*"] = 1.0
        out.update({name.strip(): 0.0 for name in exclude.split(",") if name.strip()})
    return out or None


@dataclass(frozen=True)
class FlightTable:
    """The dataset's flights as the replay world uses them (arrays indexed by flight)."""

    altitude: np.ndarray
    """(F,) hover height (m) each flight's episodes fly at."""
    f_px: np.ndarray
    """(F,) focal length (px) of each flight's camera."""
    noise: list[DetectorNoise]
    """Each flight's detection noise (its own DetectionStats)."""
    center: np.ndarray
    """(F, 2) the nominal aim point at each flight's altitude: the centre of its target paths."""
    weight: np.ndarray
    """(F,) chance that an episode flies each flight (sums to 1)."""
    episode_flight: np.ndarray
    """(E,) each dataset episode's flight."""

    @classmethod
    def build(cls, config, flight=None) -> FlightTable:
        """The table of ``flight``'s flights under a resolved EnvConfig (None: one flight, the config's numbers)."""
        c = config
        records = flight.metadata.records() if flight is not None else [None]
        per_flight = flight is not None and c.flight_geometry
        altitude = np.array([r.altitude_m if per_flight else c.altitude_m for r in records], dtype=np.float64)
        hfov = np.array([r.camera.hfov_deg if per_flight else c.hfov_deg for r in records], dtype=np.float64)
        stats = [None] if flight is None else [flight.metadata.detector.stats] if len(records) == 1 else \
            [_detector_stats(r, records) for r in records]
        noise = [DetectorNoise.from_stats(s, c.detection_noise) if s is not None else DetectorNoise() for s in stats]
        center = np.array([camera.aim_point(np.array([0.0, 0.0, a]), c.nominal_yaw_deg, c.nominal_pitch_deg)[0][:2]
                           for a in altitude], dtype=np.float64)
        if c.flight_weights is None or records == [None]:
            weight = np.ones(len(records))
        else:
            weight = np.array([float(c.flight_weights.get(str(r.flight_id), 0.0)) for r in records])
        episodes = flight.episode_flights() if flight is not None else np.zeros(1, dtype=np.int64)
        return cls(altitude=altitude, f_px=np.array([camera.focal_px(c.width, h) for h in hfov]), noise=noise,
                   center=center, weight=weight / weight.sum(), episode_flight=episodes)

    @property
    def count(self) -> int:
        return len(self.altitude)

    def params_for(self, base, flights):
        """``base`` (a World's SimParams) with the altitude, focal length and detection noise of ``flights``:
        one flight index (floats, for the single env) or an (N,) array of them (arrays, for the vector env)."""
        if self.count == 1:
            return base
        if np.ndim(flights) == 0:
            k = int(flights)
            return dataclasses.replace(base, altitude=float(self.altitude[k]), f_px=float(self.f_px[k]),
                                       noise=self.noise[k])
        flights = np.asarray(flights, dtype=np.int64)
        fields = {name: np.array([getattr(n, name) for n in self.noise])[flights]
                  for name in ("p_lose", "p_recover", "jitter_halfwidth")}
        return dataclasses.replace(base, altitude=self.altitude[flights], f_px=self.f_px[flights],
                                   noise=DetectorNoise(**fields))

    def chooser(self, candidates: np.ndarray, what: str) -> np.ndarray | None:
        """The cumulative chance of each of ``candidates`` (dataset episodes): its flight's weight shared among
        that flight's candidates. None when they are all equally likely (`choose` then draws as flightrl always
        has). Raises ConfigError when no candidate's flight may be flown."""
        flights = self.episode_flight[np.asarray(candidates, dtype=np.int64)]
        share = self.weight[flights] / np.bincount(flights, minlength=self.count)[flights]
        if share.sum() <= 0:
            raise ConfigError(f"none of the flights given by the flight weights has {what}", where="--flights",
                              fix="include a flight that has it, or choose another path or wind")
        share = share / share.sum()
        if np.allclose(share, share[0], rtol=0, atol=1e-15):
            return None
        cdf = np.cumsum(share)
        cdf[-1] = 1.0
        return cdf


def _detector_stats(record, records):
    """A flight's detection statistics; for a flight ingested without boxes (``--detector none``: nothing to
    replay) those of the flights that have boxes, pooled. Not the dataset's pooled statistics: they count the
    blind flights' frames as misses (six blind flights of 25 made a 30% miss rate in 11-frame runs of the
    7% in 2.5-frame runs the others saw, and a PID that lost the target)."""
    from flightrl.dataset.metadata import pool_detection_stats

    if record.detector.stats.visible_frames > 0:
        return record.detector.stats
    seen = [r.detector.stats for r in records if r.detector.stats.visible_frames > 0]
    return pool_detection_stats(seen) if seen else record.detector.stats


def choose(u, count: int, cdf: np.ndarray | None):
    """The candidate (0 … count − 1) a uniform ``u`` picks: evenly (``cdf`` None) or by the cumulative ``cdf``."""
    if cdf is None:
        return np.minimum((np.asarray(u) * count).astype(np.int64), count - 1)
    return np.minimum(np.searchsorted(cdf, u, side="right"), count - 1)
