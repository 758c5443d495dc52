"""`flightrl inspect SOURCE`: topics, types, counts, rates, and what ingest would pick."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from flightrl.ingest.sources import TopicOverrides

HELP = "list a recording's topics, types, counts and rates, and what ingest would use"
DESCRIPTION = (
    "List every topic of a recording (ROS1 .bag, ROS2 bag folder, .mcap, a video with telemetry or its "
    "own GoPro GPMF track, or a flight log: PX4 .ulg, ArduPilot .bin, MAVLink .tlog, with or without "
    "--video) with its message type, count and mean rate (messages over their span), and the stream "
    "role ingest would give it (image, gimbal, detections, command, aircraft, altitude) with the reason. The "
    "override flags are the ones `flightrl ingest` takes, so you can try them here first."
)


def add_arguments(p):
    from flightrl.ingest.sources import add_override_arguments

    p.add_argument("source", help="a ROS1 .bag, a ROS2 bag folder or .mcap, a video file, or a flight log "
                                  "(.ulg, .bin, .tlog)")
    add_override_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def inspect_source(path, overrides: TopicOverrides | None = None) -> dict:
    """What ``flightrl inspect`` reports, as a JSON-ready dict."""
    from flightrl.ingest.sources import open_source

    with open_source(path, overrides) as source:
        topics = source.topics()
        return {
            "source": str(path),
            "format": source.format,
            "selection": source.selection(),
            "topics": [{"name": t.name, "type": t.msgtype, "count": t.count, "rate_hz": round(t.rate_hz, 3),
                        "role": t.role, "why": t.why} for t in topics],
            "notes": list(getattr(source, "notes", None) or []),
            "warnings": list(getattr(source, "warnings", None) or []),
        }


def format_report(report: dict) -> str:
    rows = [("topic", "type", "count", "rate Hz", "role", "why")]
    for t in report["topics"]:
        rows.append((t["name"], t["type"], str(t["count"]), f"{t['rate_hz']:.2f}", t["role"] or "-", t["why"]))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    lines = [f"{report['source']} ({report['format']})", ""]
    for r in rows:
        lines.append("  ".join(cell.ljust(w) for cell, w in zip(r[:5], widths, strict=True)) + "  " + r[5])
    lines.append("")
    for role, topic in report["selection"].items():
        lines.append(f"{role:>10}: {topic or '(none)'}")
    if report["selection"].get("image") is None:
        lines.append("no camera frames: a flight log is ingested with its video "
                     "(`flightrl ingest LOG --video VIDEO --video-offset SECONDS|auto`)")
    if report["selection"].get("gimbal") is None:
        lines.append("no gimbal angles: ingest records fixed angles "
                     "(set them with `flightrl ingest --fixed-angles YAW PITCH`)")
    lines.append(altitude_line(report["selection"].get("altitude")))
    lines += [f"note: {n}" for n in report.get("notes", [])]
    lines += [f"warning: {w}" for w in report.get("warnings", [])]
    return "\n".join(lines)


def altitude_line(topic: str | None) -> str:
    """What ingest will record as the flight's altitude (`flightrl.ingest.altitude`)."""
    from flightrl.ingest.altitude import DEFAULT_ALTITUDE_M

    if topic is None:
        return (f"no altitude telemetry: ingest records --altitude M, else the default {DEFAULT_ALTITUDE_M:g} m "
                "(name a relative altitude topic with --altitude-topic T)")
    return f"altitude: the median of {topic} over the frames is the hover height (--altitude M beats it)"


def run(args) -> int:
    from flightrl.ingest.sources import TopicOverrides

    report = inspect_source(args.source, TopicOverrides.from_args(args))
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0
