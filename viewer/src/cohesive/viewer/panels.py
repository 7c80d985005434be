"""The text of the viewer's panels (Markdown), from the network state: the trial's status and
a health table. Pure: no GUI, no network. Tables stay short for thousands of robots: counts per
mode, then the robots most in need of attention.
"""

from __future__ import annotations

import math

import numpy as np

from cohesive.protocols.messages import Health
from cohesive.viewer.fleet import FleetState, RobotStatus
from cohesive.viewer.scene import Mode

HEALTH_ROWS = 12
"""Robots listed in the health table; the rest are counted."""


def mode_counts(modes: np.ndarray) -> dict[Mode, int]:
    """How many robots are in each mode."""
    counts = np.bincount(modes.astype(np.intp), minlength=len(Mode))
    return {mode: int(counts[mode]) for mode in Mode}


def status_markdown(fleet: FleetState, modes: np.ndarray, title: str) -> str:
    """The trial at a glance: what the live feed waits for, the trial's number (live), phase,
    step and time, robots per mode, D and the largest force."""
    layout = fleet.layout
    status = fleet.status
    phase = status.phase if status is not None else "not heard yet"
    lines = [f"**{title}**", ""]
    if fleet.waiting:
        lines.append(f"_{fleet.waiting}_")
    trial = f"trial {fleet.trial} · " if fleet.trial else ""
    reason = f" ({status.reason})" if status is not None and status.reason else ""
    snapshot = fleet.snapshot
    where = f" · step {snapshot.step} · t = {snapshot.time:.2f} s" if snapshot else ""
    lines.append(f"{trial}phase **{phase}**{reason}{where}")
    counts = mode_counts(modes)
    per_mode = ", ".join(f"{counts[mode]} {mode.name.lower()}" for mode in Mode)
    lines.append(f"**{layout.size} robots**: {per_mode}")
    if status is not None:
        lines.append(f"agents {len(status.agents)}, virtual {len(status.virtual)}")
    leaders = [rid for rid, lead in zip(layout.ids, layout.leaders, strict=True) if lead]
    if leaders:
        shown = ", ".join(leaders[:8]) + (" …" if len(leaders) > 8 else "")
        lines.append(f"leaders: {shown}")
    if not layout.known:
        why = fleet.mismatch or "no scenario"
        lines.append(f"{why}: robots in a row by snapshot order, object not drawn")
    if snapshot is not None and fleet.forces is not None:
        largest = float(np.linalg.norm(fleet.forces, axis=1).max(initial=0.0))
        lines.append(f"D = {snapshot.deformation:.5f} m · max ‖f‖ = {largest:.5f} N")
    if fleet.dropped:
        lines.append(f"dropped {fleet.dropped} malformed messages")
    return "  \n".join(lines)


def _number(value: float, digits: int = 2) -> str:
    return "–" if math.isnan(value) else f"{value:.{digits}f}"


def health_markdown(fleet: FleetState, modes: np.ndarray, now: float) -> str:
    """A table of the robots that report (agents): mode, seconds since last heard, loop jitter
    p99 [ms], sensing age p99 [ms], overruns and fault; worst first, at most HEALTH_ROWS."""
    index = fleet.layout.index if fleet.layout.known else {}
    robots = sorted(set(fleet.states) | set(fleet.health))
    if not robots:
        return "no robot has reported yet (virtual robots report through the twin)"
    rows = []
    for robot_id in robots:
        state = fleet.states.get(robot_id)
        health = fleet.health.get(robot_id)
        k = index.get(robot_id)
        mode = Mode(int(modes[k])) if k is not None else Mode.STOPPED
        seen = min(now - heard.at for heard in (state, health) if heard is not None)
        report = health.message if health is not None else None
        assert report is None or isinstance(report, Health)
        own = state.message if state is not None else None
        assert own is None or isinstance(own, RobotStatus)
        fault = (own.fault if own else "") or (report.fault if report else "")
        jitter = report.jitter_p99_ms if report else math.nan
        age = report.sensing_age_p99_ms if report else math.nan
        overruns = report.overruns if report else 0
        worst_first = (-int(mode), -jitter if report else 1.0, robot_id)
        rows.append((worst_first, robot_id, mode, seen, jitter, age, overruns, fault))
    rows.sort(key=lambda row: row[0])
    lines = [
        "| robot | mode | seen [s ago] | jitter p99 [ms] | sensing p99 [ms] | overruns | fault |",
        "| --- | --- | ---: | ---: | ---: | ---: | --- |",
    ]
    for _, robot_id, mode, seen, jitter, age, overruns, fault in rows[:HEALTH_ROWS]:
        lines.append(
            f"| {robot_id} | {mode.name.lower()} | {max(seen, 0.0):.1f} | {_number(jitter)} | "
            f"{_number(age)} | {overruns} | {fault or '–'} |"
        )
    if len(rows) > HEALTH_ROWS:
        lines.append(f"\n… and {len(rows) - HEALTH_ROWS} more reporting robots")
    return "\n".join(lines)
