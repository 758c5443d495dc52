"""The default viewer layout: camera and ground views per episode, time series below.

One episode (a dataset episode, ``prefixes=[""]``) gets its camera image and ground map side
by side over the gimbal, command and error plots, and the aircraft's attitude beside the
gimbal's angles where the dataset has it. Several evaluation episodes
(``prefixes=["eval/pid", "eval/ddpg"]``) get a column each for images and maps, and shared
plots that overlay the controllers, so they compare at a glance.
"""

from __future__ import annotations

import numpy as np
import rerun.blueprint as rrb

from flightrl.viz.log import entity, ground_view
from flightrl.viz.trace import EpisodeTrace


def _title(prefix: str, view: str) -> str:
    """``"pid: camera"`` for an evaluation prefix, just ``"camera"`` for a dataset episode."""
    return f"{prefix.rsplit('/', 1)[-1]}: {view}" if prefix else view


def ground_bounds(traces: list[EpisodeTrace], margin_m: float = 1.5) -> rrb.VisualBounds2D | None:
    """A ground view framing the target's path and the drone, in the view's north-up coordinates.

    The aim point is left out on purpose: a gimbal pitched near the horizon sends it hundreds of
    metres away, and the view would lose the target.
    """
    points = [ground_view(t.target_xy) for t in traces]
    points += [ground_view(t.drone_pos[:, :2]) for t in traces if t.drone_pos is not None]
    points = np.concatenate(points) if points else np.empty((0, 2))
    points = points[np.isfinite(points).all(-1)]
    if not len(points):
        return None
    lo, hi = points.min(0), points.max(0)
    margin = max(margin_m, 0.25 * float((hi - lo).max()))
    return rrb.VisualBounds2D(x_range=(float(lo[0] - margin), float(hi[0] + margin)),
                              y_range=(float(lo[1] - margin), float(hi[1] + margin)))


def episode_blueprint(prefixes: list[str], traces: list[EpisodeTrace] | None = None) -> rrb.Blueprint:
    """Camera and ground views per prefix; gimbal, command, error and reward plots across them.

    ``traces`` (one per prefix, optional) frame the ground views on what the episodes visit.
    """
    cameras = [rrb.Spatial2DView(origin=entity(p, "camera/image"), name=_title(p, "camera")) for p in prefixes]
    bounds = ground_bounds(traces) if traces else None
    grounds = [rrb.Spatial2DView(origin=entity(p, "ground"), name=_title(p, "ground (north up, m)"),
                                 visual_bounds=bounds) for p in prefixes]

    def plot(name: str, *paths: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=name, origin="/", contents=[entity(p, q) for p in prefixes for q in paths])

    plots = [plot("gimbal angles (deg)", "gimbal/yaw", "gimbal/pitch")]
    if traces and any(t.aircraft_deg is not None for t in traces):
        plots.append(plot("aircraft attitude (deg)", "aircraft/**"))
    plots += [
        plot("commanded rates (deg/s)", "gimbal/command/**"),
        plot("pixel error (px)", "error/pixel"),
        plot("aim error (m)", "error/aim_x", "error/aim_y"),
    ]
    # Rewards and engage/out-of-frame events exist for env episodes only, not for dataset episodes.
    from_env = traces is None or any(t.reward is not None or t.engaged is not None for t in traces)
    if from_env:
        plots.append(plot("reward", "reward"))
    if len(prefixes) == 1:
        top = rrb.Horizontal(cameras[0], grounds[0], column_shares=[2, 1])
    else:
        top = rrb.Vertical(rrb.Horizontal(*cameras), rrb.Horizontal(*grounds), row_shares=[3, 2])
    side = [rrb.TextLogView(origin="/", contents=[entity(p, "events") for p in prefixes], name="events")] \
        if from_env else []
    return rrb.Blueprint(
        rrb.Vertical(top, rrb.Grid(*plots, *side), row_shares=[3, 2]),
        collapse_panels=True,
    )
