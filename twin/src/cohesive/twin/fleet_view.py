"""What ``cohesive fleet`` shows: one row per robot present on a fleet, from the robots' own
info (``RobotInfo``), as a text table or JSON. Pure: the command gathers the infos."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from cohesive.protocols.messages import RobotInfo


@dataclass(frozen=True)
class Sighting:
    """A robot as last seen: its info (None when its agent does not answer for itself), and
    when [s, this machine's monotonic clock]."""

    robot: str
    info: RobotInfo | None
    seen_at: float
    present: bool = True
    """False once its liveliness token is gone (``--watch`` keeps the row)."""


def row(sighting: Sighting, now: float) -> dict[str, Any]:
    """A robot's row as JSON: ids, state, timing [ms] and when it was last seen [s ago]."""
    info = sighting.info
    seen = round(now - sighting.seen_at, 1)
    if info is None:
        return {
            "id": sighting.robot,
            "state": "unknown" if sighting.present else "gone",
            "last_seen_s": seen,
        }
    health = info.health
    return {
        "id": info.robot,
        "host": info.host,
        "pid": info.pid,
        "version": info.version,
        "protocol": info.protocol,
        "driver": info.driver,
        "port": info.port,
        "axes": info.axes,
        "resident": info.resident,
        "state": info.state if sighting.present else "gone",
        "trial": info.trial,
        "jitter_p99_ms": None if health is None else health.jitter_p99_ms,
        "sensing_age_ms": round(1e3 * (info.now - info.sensed_at), 3) if info.sensed_at else None,
        "fault": info.fault,
        "last_seen_s": seen,
    }


COLUMNS = (
    ("ROBOT", "id"),
    ("HOST", "host"),
    ("VERSION", "version"),
    ("DRIVER", "driver"),
    ("STATE", "state"),
    ("TRIAL", "trial"),
    ("JITTER p99", "jitter_p99_ms"),
    ("SENSING AGE", "sensing_age_ms"),
    ("LAST SEEN", "last_seen_s"),
    ("FAULT", "fault"),
)


def _cell(key: str, value: Any) -> str:
    if value is None or value == "":
        return "-"
    if key in ("jitter_p99_ms", "sensing_age_ms"):
        return f"{value:.1f} ms"
    if key == "last_seen_s":
        return "now" if value < 1.0 else f"{value:g} s ago"
    return str(value)


def table(fleet: str, rows: list[dict[str, Any]]) -> str:
    """The rows as an aligned text table under a line naming the fleet."""
    if not rows:
        return f"fleet {fleet!r}: no robot present\n"
    cells = [[title for title, _ in COLUMNS]]
    cells += [[_cell(key, r.get(key)) for _, key in COLUMNS] for r in rows]
    widths = [max(len(line[i]) for line in cells) for i in range(len(COLUMNS))]
    lines = [
        "  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip() for line in cells
    ]
    return f"fleet {fleet!r}: {len(rows)} robot(s)\n" + "\n".join(lines) + "\n"
