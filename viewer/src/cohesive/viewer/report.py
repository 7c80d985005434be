"""A recorded trial's report: the metrics of ``cohesive sim`` from its snapshots, each robot's
timing from its health reports, and what was lost on the way.

Pure: it works on a ``Recorded`` (decoded messages) and touches no file or network. The window
runs from the last snapshot before the virtual source first moves (the goal's step; step 0 in
lockstep) to the last snapshot, as ``cohesive up`` measures. D (Eq. 9), the largest force
(Eq. 17), the largest speed and the 2 % settling time are computed by the code that computes
them for ``cohesive up`` (``metrics.observed_metrics``, for the trial's clock: lockstep when
every snapshot is stamped m·δt, else real time) and ``cohesive sim`` (``TrialMetrics``), so a
lockstep recording reports what ``cohesive sim`` does over the same steps. Settling is
measured against the scenario's step (the recorded source's last value without a scenario).
Snapshots are read with ``snapshot_arrays``; those it rejects are counted as dropped.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from cohesive.protocols.errors import UserError
from cohesive.protocols.messages import Health, MessageError, RobotState, Snapshot, TwinStatus
from cohesive.protocols.scenario import Scenario, parse_scenario
from cohesive.protocols.snapshots import SnapshotArrays, snapshot_arrays
from cohesive.twin.figures import Series, direction_of
from cohesive.twin.launcher import VERDICT_WAIT, WARMUP
from cohesive.twin.metrics import observed_metrics
from cohesive.twin.simulate import SimSummary
from cohesive.viewer.recorded import Logged, Recorded

Array = npt.NDArray[np.float64]
RUNS_ON = WARMUP + VERDICT_WAIT
"""How long the twin of a real-time `cohesive up` is planned to run past the trial it
measures, which the launcher then stops [s]; a lockstep twin runs to its last step."""
LOCKSTEP_TIME_S = 1e-9
"""A lockstep twin stamps step m with m·δt, computed; a real-time twin with its clock, which
reads late of m·δt by the scheduling delay (microseconds at least). Snapshots all within this
[s] of m·δt are taken to be of a lockstep trial."""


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
        """This robot's entry in ``cohesive report --json``: every field but the id."""
        return {name: value for name, value in asdict(self).items() if name != "id"}


@dataclass(frozen=True)
class TrialReport:
    """Everything ``cohesive report`` says about one recording."""

    file: str
    scenario: str | None
    """The recorded scenario's name, None when the recording has no scenario."""
    measured: SimSummary
    """The metrics of ``cohesive sim`` over the window: its law is the one the robots ran
    (None when not known or not one law), its steps the updates in the window (samples − 1)."""
    law_from: str
    """Where the law comes from, or why it is None."""
    dt: float
    """Update period δt [s]."""
    first_step: int
    robots: list[RobotReport]
    snapshots_missing: int
    """Twin steps between the first and last recorded snapshot that are not in the file."""
    first_missing_step: int | None
    dropped: dict[str, dict[str, int]]
    """Messages dropped as malformed or refused (a state the twin's clock map refuses): by the
    report ("recording"), the twin and each robot."""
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

    @property
    def law(self) -> str | None:
        """The law the robots ran, None when not known or not one law."""
        return self.measured.law

    @property
    def steps(self) -> int:
        """Updates in the window (samples − 1)."""
        return self.measured.steps

    def summary(self) -> dict[str, Any]:
        """The JSON object of ``cohesive report --json`` for one recording: that of ``cohesive
        sim --json`` and what the recording adds."""
        return {
            "file": self.file,
            "scenario": self.scenario,
            **self.measured.summary(),
            "law_from": self.law_from,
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
    steps = np.array([s.message.step for s, _ in snapshots])
    positions = np.stack([arrays.positions for _, arrays in snapshots])
    forces = np.stack([arrays.forces for _, arrays in snapshots])
    sources = np.array([s.message.source for s, _ in snapshots], dtype=np.float64)
    times = np.array([s.message.time for s, _ in snapshots])
    start = _window_start(sources)
    window = slice(start, None)
    dt = scenario.dt if scenario else float((times[-1] - times[0]) / (steps[-1] - steps[0]))
    target = np.array(scenario.trajectory.step) if scenario else sources[-1]
    samples = [
        (int(steps[k]), float(times[k]), positions[k], forces[k]) for k in range(start, len(steps))
    ]
    in_real_time = realtime(steps, times, dt)
    metrics = observed_metrics(target, dt, samples, in_real_time)
    since = snapshots[start][0].log_time
    lockstep_from = None if in_real_time else int(steps[start])
    expected = np.arange(steps[0], steps[-1] + 1)
    missing = np.setdiff1d(expected, steps)
    law, law_from = _law(recorded.states, scenario)
    status = recorded.statuses[-1].message if recorded.statuses else None
    ids = scenario.robot_ids if scenario else [f"robot {k + 1}" for k in range(positions.shape[1])]
    direction = direction_of(target, positions)
    along = positions[window] @ direction
    return TrialReport(
        file=name,
        scenario=scenario.name if scenario else None,
        measured=SimSummary.of(law, int(steps[-1] - steps[start]), metrics),
        law_from=law_from,
        dt=dt,
        first_step=int(steps[start]),
        robots=_robots(ids, forces[window], recorded, since, lockstep_from),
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
            deformation=metrics.deformation,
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
) -> tuple[list[tuple[Logged[Snapshot], SnapshotArrays]], int]:
    """Valid snapshots by step (the first of any repeated step) with their arrays, and how many
    were not valid (``snapshot_arrays``: of the scenario's robots, or else of the first valid
    snapshot's); UserError unless at least two are usable."""
    logged = recorded.snapshots
    if not logged:
        raise UserError(f"FILE: {recorded.path} holds no twin snapshots ({_why_empty(recorded)})")
    robots = len(scenario.robots) if scenario else None
    by_step: dict[int, tuple[Logged[Snapshot], SnapshotArrays]] = {}
    unusable = 0
    for entry in logged:
        try:
            arrays = snapshot_arrays(entry.message, robots)
        except MessageError:
            unusable += 1
            continue
        robots = arrays.robots
        by_step.setdefault(entry.message.step, (entry, arrays))
    if len(by_step) < 2:
        raise UserError(
            f"FILE: {recorded.path} holds {len(by_step)} usable twin snapshot(s)"
            + (f" of {robots} robots" if robots else "")
            + "; a report needs two or more"
        )
    return [by_step[step] for step in sorted(by_step)], unusable


def _why_empty(recorded: Recorded) -> str:
    if not recorded.complete:
        return f"reading stopped early: {recorded.stopped}"
    if not recorded.metadata:
        return "is it a cohesive recording?"
    return "was a twin running while it recorded?"


def realtime(steps: npt.NDArray[np.int64], times: Array, dt: float) -> bool:
    """Whether snapshots of ``steps`` at twin times ``times`` [s] come from a real-time twin
    (else lockstep), with δt = ``dt`` [s]: some time is more than ``LOCKSTEP_TIME_S`` off m·δt."""
    return bool(np.any(np.abs(times - steps * dt) > LOCKSTEP_TIME_S))


def _window_start(sources: Array) -> int:
    """Index of the last sample before the source first differs from its first value (0 if
    it never moves)."""
    moved = np.flatnonzero(np.any(sources != sources[0], axis=1))
    return max(int(moved[0]) - 1, 0) if len(moved) else 0


def _law(states: list[Logged[RobotState]], scenario: Scenario | None) -> tuple[str | None, str]:
    laws = sorted({entry.message.law for entry in states})
    if len(laws) == 1:
        return laws[0], "robot states"
    if laws:
        return None, f"the robot states hold several laws: {', '.join(laws)}"
    if scenario is not None:
        return scenario.law.kind, "scenario (no robot states recorded)"
    return None, "no robot states and no scenario recorded"


def _robots(
    ids: list[str], forces: Array, recorded: Recorded, since: int, lockstep_from: int | None
) -> list[RobotReport]:
    """Per robot: snapshot forces [N] of the window, its health from ``since`` (log time [ns])
    on, and its states: in real time from ``since`` on; in lockstep those of the steps from
    ``lockstep_from`` on, since a robot's state of a step can come before the twin's snapshot
    of it (the twin sends a step's tick first, then its snapshot)."""
    magnitudes = np.sqrt(np.einsum("snk,snk->sn", forces, forces)).max(axis=0)
    states: dict[str, list[RobotState]] = {}
    for entry in recorded.states:
        if lockstep_from is None:
            belongs = entry.log_time >= since
        else:
            belongs = entry.message.step >= lockstep_from
        if belongs:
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
