"""The default viewer layout: camera and ground views per episode, time series below.

One episode (a dataset episode, ``prefixes=[""]``) gets its camera image and ground map side
by side over the gimbal, command and error plots. Several evaluation episodes
(``prefixes=["eval/pid", "eval/ddpg"]``) get a column each for images and maps, and shared
plots that overlay the controllers, so they compare at a glance.
"""

from __future__ import annotations

import rerun.blueprint as rrb

from flightrl.viz.log import entity


def _title(prefix: str) -> str:
    return prefix.rsplit("/", 1)[-1] if prefix else "camera"


def episode_blueprint(prefixes: list[str]) -> rrb.Blueprint:
    """Camera and ground views per prefix; gimbal, command, error and reward plots across them."""
    cameras = [rrb.Spatial2DView(origin=entity(p, "camera/image"), name=f"{_title(p)}: camera") for p in prefixes]
    grounds = [rrb.Spatial2DView(origin=entity(p, "ground"), name=f"{_title(p)}: ground (north up, m)")
               for p in prefixes]

    def plot(name: str, *paths: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=name, origin="/", contents=[entity(p, q) for p in prefixes for q in paths])

    plots = [
        plot("gimbal angles (deg)", "gimbal/yaw", "gimbal/pitch"),
        plot("commanded rates (deg/s)", "gimbal/command/**"),
        plot("pixel error (px)", "error/pixel"),
        plot("aim error (m)", "error/aim_x", "error/aim_y"),
    ]
    plots.append(plot("reward", "reward"))
    if len(prefixes) == 1:
        top = rrb.Horizontal(cameras[0], grounds[0], column_shares=[2, 1])
    else:
        top = rrb.Vertical(rrb.Horizontal(*cameras), rrb.Horizontal(*grounds), row_shares=[3, 2])
    side = [rrb.TextLogView(origin="/", contents=[entity(p, "events") for p in prefixes], name="events")]
    return rrb.Blueprint(
        rrb.Vertical(top, rrb.Grid(*plots, *side), row_shares=[3, 2]),
        collapse_panels=True,
    )
