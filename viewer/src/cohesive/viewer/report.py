"""A recorded trial's report: the metrics of ``cohesive sim`` from its snapshots, each robot's
timing from its health reports, and what was lost on the way.

Pure: it works on a ``Recorded`` (decoded messages) and touches no file or network. The window
runs from the last snapshot before the virtual source first moves (the goal's step; step 0 in
lockstep) to the last snapshot, as ``cohesive up`` measures. D (Eq. 9), the largest force
(Eq. 17), the largest speed and the 2 % settling time are those of ``cohesive.twin.metrics``,
so a lockstep recording reports what ``cohesive sim`` does over the same steps. Settling is
measured against the scenario's step (the recorded source's last value without a scenario).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from cohesive.protocols.errors import UserError
from cohesive.protocols.messages import Health, RobotState, Snapshot, TwinStatus
from cohesive.protocols.scenario import Scenario, parse_scenario
from cohesive.twin.figures import Series, direction_of
from cohesive.twin.launcher import VERDICT_WAIT, WARMUP
from cohesive.twin.metrics import SETTLING_BAND, deformation, largest_norm
from cohesive.viewer.recorded import Logged, Recorded

Array = npt.NDArray[np.float64]
RUNS_ON = WARMUP + VERDICT_WAIT
"""How long the twin of a real-time `cohesive up` is planned to run past the trial it
measures, which the launcher then stops [s]; a lockstep twin runs to its last step."""
VECTOR_BYTES = 24
"""One little-endian float64 3-vector in a snapshot array."""


@dataclass(frozen=True)
class RobotReport:
    """One robot over the window. None where the recording holds nothing for it."""

    id: str
    max_force_n: float | None
    """Largest ‖f_k‖ in the snapshots (the twin's model of the object) [N]."""
    max_force_reading_n: float | None
    """Largest ‖f_k‖ the robot's own law used (RobotState.force, coupling included) [N]."""
    states: int
    """RobotState messages recorded in the window."""
    loop_jitter_p99_ms: float | None
    """Worst 99th-percentile loop jitter of its health reports in the window [ms]."""
    sensing_age_p99_ms: float | None
    """Worst 99th-percentile time to get a force reading, same reports [ms]."""
    overruns: int | None
    """Updates started a whole period late, over the whole trial (last health report)."""
    dropped: dict[str, int]
    """Malformed messages it dropped, per key kind (last health report)."""

    def to_json(self) -> dict[str, Any]:
        """This robot's entry in ``cohesive report --json``."""
        return {
            "max_force_n": self.max_force_n,
            "max_force_reading_n": self.max_force_reading_n,
            "states": self.states,
            "loop_jitter_p99_ms": self.loop_jitter_p99_ms,
            "sensing_age_p99_ms": self.sensing_age_p99_ms,
            "overruns": self.overruns,
            "dropped": self.dropped,
        }


@dataclass(frozen=True)
class TrialReport:
    """Everything ``cohesive report`` says about one recording."""

    file: str
    scenario: str | None
    """The recorded scenario's name, None when the recording has no scenario."""
    law: str | None
    """The law the robots ran, None when not known or not one law."""
    law_from: str
    """Where ``law`` comes from, or why it is None."""
    dt: float
    """Update period δt [s]."""
    first_step: int
    steps: int
    """Updates in the window (samples − 1)."""
    max_deformation_m: float
    max_force_n: float
    settling_time_s: float | None
    max_speed_m_s: float
    robots: list[RobotReport]
    snapshots_missing: int
    """Twin steps between the first and last recorded snapshot that are not in the file."""
    first_missing_step: int | None
    dropped: dict[str, dict[str, int]]
    """Messages dropped as malformed: by the report ("recording"), the twin and each robot."""
    twin_phase: str | None
    """The twin's last reported phase (ready, running, done, failed), None if none recorded."""
    twin_reason: str
    """Why the twin failed, when it did."""
    twin_steps: int | None
    """Steps the twin was to run (its status), None if no status was recorded."""
    cut_short: bool
    """The twin ended (done or stopped) well before its planned steps: the trial was stopped
    early (Ctrl-C, cohesive stop), and its phase at the cut was running."""
    complete: bool
    """The file was finished; else it was cut off and ``stopped`` says where."""
    stopped: str
    series: Series

    def summary(self) -> dict[str, Any]:
        """The JSON object of ``cohesive report --json`` for one recording."""
        return {
            "file": self.file,
            "scenario": self.scenario,
            "law": self.law,
            "law_from": self.law_from,
            "max_deformation_m": self.max_deformation_m,
            "max_force_n": self.max_force_n,
            "settling_time_s": self.settling_time_s,
            "max_speed_m_s": self.max_speed_m_s,
            "steps": self.steps,
            "first_step": self.first_step,
            "dt_s": self.dt,
            "robots": {robot.id: robot.to_json() for robot in self.robots},
            "lost": {
                "snapshots_missing": self.snapshots_missing,
                "first_missing_step": self.first_missing_step,
                "dropped": self.dropped,
            },
            "twin_phase": self.twin_phase,
            "twin_reason": self.twin_reason,
            "twin_steps": self.twin_steps,
            "cut_short": self.cut_short,
            "complete": self.complete,
            "stopped": self.stopped,
        }


def analyse(recorded: Recorded) -> TrialReport:
    """The report of one recording; UserError when it holds too few usable snapshots."""
    name = str(recorded.path)
    scenario = _scenario(recorded)
    snapshots, unusable = _usable_snapshots(recorded, scenario)
    steps = np.array([s.message.step for s in snapshots])
    positions = np.stack([_array(s.message.positions) for s in snapshots])
    forces = np.stack([_array(s.message.forces) for s in snapshots])
    sources = np.array([s.message.source for s in snapshots], dtype=np.float64)
    times = np.array([s.message.time for s in snapshots])
    start = _window_start(sources)
    window = slice(start, None)
    dt = scenario.dt if scenario else float((times[-1] - times[0]) / (steps[-1] - steps[0]))
    target = np.array(scenario.trajectory.step) if scenario else sources[-1]
    since = snapshots[start].log_time
    expected = np.arange(steps[0], steps[-1] + 1)
    missing = np.setdiff1d(expected, steps)
    law, law_from = _law(recorded.states, scenario)
    status = recorded.statuses[-1].message if recorded.statuses else None
    ids = scenario.robot_ids if scenario else [f"robot {k + 1}" for k in range(positions.shape[1])]
    direction = direction_of(target, positions)
    along = positions[window] @ direction
    deformations = np.array([deformation(p) for p in positions[window]])
    return TrialReport(
        file=name,
        scenario=scenario.name if scenario else None,
        law=law,
        law_from=law_from,
        dt=dt,
        first_step=int(steps[start]),
        steps=int(steps[-1] - steps[start]),
        max_deformation_m=float(deformations.max()),
        max_force_n=max(largest_norm(f) for f in forces[window]),
        settling_time_s=_settling_time(steps[window], positions[window], target, dt),
        max_speed_m_s=_max_speed(steps[window], positions[window], dt),
        robots=_robots(ids, forces[window], recorded, since),
        snapshots_missing=len(missing),
        first_missing_step=int(missing[0]) if len(missing) else None,
        dropped=_dropped(recorded, unusable),
        twin_phase=status.phase if status else None,
        twin_reason=status.reason if status else "",
        twin_steps=status.steps if status else None,
        cut_short=status is not None and cut_short(status, int(steps[-1]), dt),
        complete=recorded.complete,
        stopped=recorded.stopped,
        series=Series(
            law=law or "law unknown",
            robots=ids,
            time=times[window] - times[start],
            positions=along,
            forces=forces[window] @ direction,
            deformation=deformations,
            source=sources[window] @ direction,
        ),
    )


def cut_short(status: TwinStatus, last_step: int, dt: float) -> bool:
    """Whether a twin that reported ``status`` last, with ``last_step`` the last snapshot
    recorded, was stopped early: done or stopped more than ``RUNS_ON`` before its planned end
    (a real-time `cohesive up` stops its twin within that margin once the trial is in)."""
    ended = status.phase in ("done", "stopped")
    return ended and status.steps - last_step > round(RUNS_ON / dt)


def baseline_and_dsr(reports: Sequence[TrialReport]) -> tuple[TrialReport, TrialReport]:
    """Two reports as (baseline, DSR); UserError unless one ran each law."""
    first, second = reports
    for report in reports:
        if report.law is None:
            raise UserError(
                f"FILE: {report.file}: its law is unknown ({report.law_from}); "
                "a comparison needs one baseline and one dsr recording"
            )
    if first.law == second.law:
        raise UserError(
            f"FILE: {first.file} and {second.file} both ran the {first.law} law; "
            "a comparison needs one baseline and one dsr recording"
        )
    by_law = {report.law: report for report in reports if report.law is not None}
    return by_law["baseline"], by_law["dsr"]


def _scenario(recorded: Recorded) -> Scenario | None:
    text = recorded.scenario_text
    if text is None:
        return None
    return parse_scenario(text, f"{recorded.path} (its scenario metadata)")


def _usable_snapshots(
    recorded: Recorded, scenario: Scenario | None
) -> tuple[list[Logged[Snapshot]], int]:
    """Snapshots by step (the first of any repeated step), and how many had arrays of the wrong
    size or non-finite numbers; UserError unless at least two are usable."""
    logged = recorded.snapshots
    if not logged:
        raise UserError(f"FILE: {recorded.path} holds no twin snapshots ({_why_empty(recorded)})")
    robots = len(scenario.robots) if scenario else len(logged[0].message.positions) // VECTOR_BYTES
    size = VECTOR_BYTES * robots
    by_step: dict[int, Logged[Snapshot]] = {}
    unusable = 0
    for entry in logged:
        snapshot = entry.message
        raw = snapshot.positions + snapshot.forces
        if not robots or len(raw) != 2 * size or not np.all(np.isfinite(_array(raw))):
            unusable += 1
            continue
        by_step.setdefault(snapshot.step, entry)
    if len(by_step) < 2:
        raise UserError(
            f"FILE: {recorded.path} holds {len(by_step)} usable twin snapshot(s) of "
            f"{robots} robots; a report needs two or more"
        )
    return [by_step[step] for step in sorted(by_step)], unusable


def _why_empty(recorded: Recorded) -> str:
    if not recorded.complete:
        return f"reading stopped early: {recorded.stopped}"
    if not recorded.metadata:
        return "is it a cohesive recording?"
    return "was a twin running while it recorded?"


def _array(raw: bytes) -> Array:
    return np.frombuffer(raw, dtype="<f8").reshape(-1, 3)


def _window_start(sources: Array) -> int:
    """Index of the last sample before the source first differs from its first value (0 if
    it never moves)."""
    moved = np.flatnonzero(np.any(sources != sources[0], axis=1))
    return max(int(moved[0]) - 1, 0) if len(moved) else 0


def _settling_time(steps: Array, positions: Array, target: Array, dt: float) -> float | None:
    """As TrialMetrics: time [s] from which every robot stays within 2 % of the step of
    ``target``; None when the last sample is outside."""
    band = SETTLING_BAND * float(np.linalg.norm(target))
    outside = [k for k, p in enumerate(positions) if largest_norm(p - target) > band]
    if not outside:
        return 0.0
    if outside[-1] == len(positions) - 1:
        return None
    return float(steps[outside[-1]] - steps[0] + 1) * dt


def _max_speed(steps: Array, positions: Array, dt: float) -> float:
    """Largest ‖Δy_k‖/δt [m/s] over consecutive recorded steps (a gap is skipped)."""
    consecutive = np.flatnonzero(np.diff(steps) == 1)
    return max(
        (largest_norm(positions[k + 1] - positions[k]) / dt for k in consecutive), default=0.0
    )


def _law(states: list[Logged[RobotState]], scenario: Scenario | None) -> tuple[str | None, str]:
    laws = sorted({entry.message.law for entry in states})
    if len(laws) == 1:
        return laws[0], "robot states"
    if laws:
        return None, f"the robot states hold several laws: {', '.join(laws)}"
    if scenario is not None:
        return scenario.law.kind, "scenario (no robot states recorded)"
    return None, "no robot states and no scenario recorded"


def _robots(ids: list[str], forces: Array, recorded: Recorded, since: int) -> list[RobotReport]:
    """Per robot: snapshot forces [N] of the window, and its states and health from ``since``
    (log time [ns]) on."""
    magnitudes = np.sqrt(np.einsum("snk,snk->sn", forces, forces)).max(axis=0)
    states: dict[str, list[RobotState]] = {}
    for entry in recorded.states:
        if entry.log_time >= since:
            states.setdefault(entry.message.robot, []).append(entry.message)
    health: dict[str, list[Health]] = {}
    last_health: dict[str, Health] = {}
    for logged in recorded.health:
        last_health[logged.message.robot] = logged.message
        if logged.log_time >= since:
            health.setdefault(logged.message.robot, []).append(logged.message)
    every = list(ids) + sorted((set(states) | set(last_health)) - set(ids))
    reports = []
    for k, rid in enumerate(every):
        own = states.get(rid, [])
        reports_in = health.get(rid, [])
        last = last_health.get(rid)
        reports.append(
            RobotReport(
                id=rid,
                max_force_n=float(magnitudes[k]) if k < len(ids) else None,
                max_force_reading_n=max(
                    (float(np.linalg.norm(s.force)) for s in own), default=None
                ),
                states=len(own),
                loop_jitter_p99_ms=max((h.jitter_p99_ms for h in reports_in), default=None),
                sensing_age_p99_ms=max((h.sensing_age_p99_ms for h in reports_in), default=None),
                overruns=last.overruns if last else None,
                dropped=dict(last.dropped) if last else {},
            )
        )
    return reports


def _dropped(recorded: Recorded, unusable: int) -> dict[str, dict[str, int]]:
    counts = {"recording": dict(recorded.undecodable)}
    if unusable:
        counts["recording"]["snapshot"] = counts["recording"].get("snapshot", 0) + unusable
    if recorded.statuses:
        counts["twin"] = dict(recorded.statuses[-1].message.dropped)
    for logged in recorded.health:
        counts[logged.message.robot] = dict(logged.message.dropped)
    return counts
