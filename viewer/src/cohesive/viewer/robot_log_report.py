"""A trial's report from the robots' own black-box logs: the metrics of ``cohesive sim`` (D̄, f̄,
the largest speed, the 2 % settling time) and each robot's timing, faults and commands.

Clocks. Each robot logs its own clock. Robots whose logs name one monotonic clock (a Linux boot
id and time namespace) ran on one machine and share its CLOCK_MONOTONIC, and a lockstep trial's
clocks are all the twin's step times m·δt: their times are compared as they are. Robots on
several machines have unrelated monotonic clocks: each robot's is mapped onto its machine's
Unix clock by the median difference between the two over its trial's messages (both are read
when a message is logged), and the machines' Unix clocks are trusted to agree (NTP keeps a LAN
within about a millisecond). The report names the alignment it used. Not each robot's opening
goal: a robot takes it at its next update, up to δt late, which would shift the robots by up to
δt against each other.

Metrics. On a grid every δt from the first leader's last update before its virtual source moves
(as a recording's window begins; in real time SAMPLE_PHASE·δt later, where the twin samples) to
where the last command every robot logged ends (or for a given duration), each robot is where
its last command had taken it (``Motion``, as the twin extrapolates every robot), and the forces
are the scenario's springs' at those positions, as the twin computes them (a recording's f̄ too;
a hardware robot's own readings add sensor noise, and are reported per robot). Without every
robot's log, the forces are the robots' last readings. ``observed_metrics`` then computes the
metrics as for a recording, so a lockstep trial's logs give the simulator's numbers. Robots of
the scenario without a log are left out, and named. Pure apart from reading the folder.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from cohesive.agent.motion import Motion
from cohesive.protocols.errors import UserError
from cohesive.protocols.messages import RobotState
from cohesive.protocols.scenario import Scenario, parse_scenario
from cohesive.twin.metrics import SAMPLE_PHASE, observed_metrics
from cohesive.twin.network import Network
from cohesive.twin.simulate import SimSummary
from cohesive.viewer.robot_logs import LoggedTrial, RobotTrial, pick, read_logs, trials

Array = npt.NDArray[np.float64]
TIME_TOLERANCE = 1e-9
"""A command or reading this close after a grid instant [s] counts as at it (lockstep times are
m·δt computed two ways)."""


@dataclass(frozen=True)
class LoggedRobot:
    """One robot's part of the trial, from its own log."""

    id: str
    host: str
    files: list[str]
    states: int
    """RobotState messages in the window."""
    max_force_reading_n: float | None
    """Largest ‖f_k‖ its law used in the window [N]."""
    loop_jitter_p99_ms: float | None
    """99th percentile of |start − deadline| of its running updates [ms] (real time)."""
    overruns: int | None
    """Updates that started a whole period late, over its run (its last health report)."""
    dropped: dict[str, int]
    """Malformed messages it dropped, per key kind (its last health report)."""
    log_dropped: int
    """Messages its log could not keep (buffer full or disk failed)."""
    faults: list[str]
    """Every fault its states reported in the trial."""
    commands: int
    refused: list[str]
    """Why each refused command was refused."""
    cut: list[str]
    """Files of its log that were cut off, and where."""

    def to_json(self) -> dict[str, Any]:
        """Its entry in ``cohesive report --robot-logs --json``: every field but the id."""
        return {name: value for name, value in asdict(self).items() if name != "id"}


@dataclass(frozen=True)
class RobotLogReport:
    """What ``cohesive report --robot-logs`` says about one trial."""

    folder: str
    trial: str
    """The trial's name: the UTC time of its first opening goal."""
    trials: list[str]
    """Every trial the folder's logs hold, oldest first."""
    scenario: str
    measured: SimSummary
    law_from: str
    dt: float
    alignment: str
    robots: list[LoggedRobot]
    missing: list[str]
    """Robots of the scenario with no log of this trial."""
    forces_from: str
    """What f̄ was computed from."""

    def summary(self) -> dict[str, Any]:
        """The JSON object of ``cohesive report --robot-logs --json``: that of ``cohesive sim
        --json`` and what the logs add."""
        return {
            "robot_logs": self.folder,
            "trial": self.trial,
            "trials": self.trials,
            "scenario": self.scenario,
            **self.measured.summary(),
            "law_from": self.law_from,
            "dt_s": self.dt,
            "alignment": self.alignment,
            "robots": {robot.id: robot.to_json() for robot in self.robots},
            "missing": self.missing,
            "forces_from": self.forces_from,
        }


@dataclass(frozen=True)
class AlignedTrial:
    """One trial's logged robots (in scenario order) on one time line [s]."""

    name: str
    scenario: Scenario
    parts: list[RobotTrial]
    states: list[list[tuple[float, RobotState]]]
    """Per robot, its states in the trial with their reading times on the time line [s]."""
    offsets: list[float]
    """Per robot, what its clock adds to reach the time line [s]."""
    alignment: str
    """How the clocks were put on one time line."""

    @property
    def ids(self) -> list[str]:
        """The logged robots' ids."""
        return [part.run.robot for part in self.parts]

    @property
    def lockstep(self) -> bool:
        """Whether every robot ran on the twin's lockstep clock."""
        return all(part.run.clock == "lockstep" for part in self.parts)

    def positions(self, times: Array) -> Array:
        """Each robot where its last command had taken it at each of ``times`` [s, on the time
        line], in metres, shape (len(times), robots, 3)."""
        return np.stack(
            [
                _positions(own, off, times)
                for own, off in zip(self.states, self.offsets, strict=True)
            ],
            axis=1,
        )

    def readings(self, times: Array) -> Array:
        """Each robot's last force reading at each of ``times`` [N], shape as ``positions``."""
        return np.stack([_forces(own, times) for own in self.states], axis=1)


def aligned_trial(folder: Path, trial: str | None = None) -> tuple[AlignedTrial, list[LoggedTrial]]:
    """The trial named ``trial`` (default: the latest) of the logs under ``folder`` on one time
    line, and every trial there; UserError when there is none, or it has no states."""
    found = trials(read_logs(folder))
    chosen = pick(found, trial, folder)
    scenario = _scenario(chosen, folder)
    ids = [rid for rid in scenario.robot_ids if rid in chosen.robots]
    if not ids:
        raise UserError(
            f"--robot-logs: trial {chosen.name} has no robot of scenario {scenario.name}"
        )
    parts = [chosen.robots[rid] for rid in ids]
    alignment, offsets = _alignment(parts)
    states = [
        [(s.time + off, s) for stamp, s in part.run.states if part.covers(stamp)]
        for part, off in zip(parts, offsets, strict=True)
    ]
    for rid, own in zip(ids, states, strict=True):
        if not own:
            raise UserError(f"--robot-logs: {rid} logged no state in trial {chosen.name}")
    return AlignedTrial(chosen.name, scenario, parts, states, offsets, alignment), found


def analyse_logs(
    folder: Path, trial: str | None = None, duration: float | None = None
) -> RobotLogReport:
    """The report of the trial named ``trial`` (default: the latest) in the logs under
    ``folder``, over ``duration`` [s] from the goal (default: to the trial's end); UserError
    when there is none, or it cannot be measured."""
    aligned, found = aligned_trial(folder, trial)
    scenario = aligned.scenario
    dt = scenario.dt
    times = _grid(aligned.states, aligned.offsets, dt, duration, aligned.lockstep)
    positions = aligned.positions(times)
    missing = [rid for rid in scenario.robot_ids if rid not in aligned.ids]
    if missing:
        forces = aligned.readings(times)
        forces_from = "the robots' own readings (the springs need every robot's position)"
    else:
        network = Network.from_scenario(scenario)
        forces = np.stack([network.forces(p) for p in positions])
        forces_from = "the scenario's springs at the logged positions, as the twin computes them"
    samples = [(m, float(times[m]), positions[m], forces[m]) for m in range(len(times))]
    target = np.array(scenario.trajectory.step, dtype=np.float64)
    metrics = observed_metrics(target, dt, samples, not aligned.lockstep)
    window = [[s for t, s in own if t >= times[0] - TIME_TOLERANCE] for own in aligned.states]
    laws = sorted({s.law for own in window for s in own})
    law = laws[0] if len(laws) == 1 else None
    law_from = "robot logs" if law else f"the robot logs hold several laws: {', '.join(laws)}"
    return RobotLogReport(
        folder=str(folder),
        trial=aligned.name,
        trials=[t.name for t in found],
        scenario=scenario.name,
        measured=SimSummary.of(law, len(times) - 1, metrics),
        law_from=law_from,
        dt=dt,
        alignment=aligned.alignment,
        robots=[
            _robot(rid, part, own, times[0] - off)
            for rid, part, own, off in zip(
                aligned.ids, aligned.parts, window, aligned.offsets, strict=True
            )
        ],
        missing=missing,
        forces_from=forces_from,
    )


def _scenario(trial: LoggedTrial, folder: Path) -> Scenario:
    texts = {part.opening.scenario for part in trial.robots.values()} - {None}
    if len(texts) != 1:
        what = "no scenario" if not texts else f"{len(texts)} different scenarios"
        raise UserError(
            f"--robot-logs: the logs of trial {trial.name} in {folder} hold {what}; a report "
            "needs the one scenario the robots ran"
        )
    text = texts.pop()
    assert text is not None  # None was taken out above
    return parse_scenario(text, f"{folder} (trial {trial.name}: its logs' scenario metadata)")


def _alignment(parts: list[RobotTrial]) -> tuple[str, list[float]]:
    """How the robots' clocks are put on one time line, and each robot's offset [s]."""
    if all(part.run.clock == "lockstep" for part in parts):
        return "lockstep: every robot on the twin's step times", [0.0] * len(parts)
    clocks = {part.run.info.get("monotonic clock", "") for part in parts}
    if len(clocks) == 1 and "" not in clocks:
        return "one machine: every robot on its CLOCK_MONOTONIC", [0.0] * len(parts)
    offsets = []
    for part in parts:
        stamps = [stamp for stamp, _ in part.run.timings if part.covers(stamp)] or [
            stamp for stamp, _ in part.run.states if part.covers(stamp)
        ]
        offsets.append(float(np.median([(s.log_time - s.agent_time) / 1e9 for s in stamps])))
    return "several machines: each robot's clock mapped onto its machine's Unix clock", offsets


def _grid(
    states: list[list[tuple[float, RobotState]]],
    offsets: list[float],
    dt: float,
    duration: float | None,
    lockstep: bool,
) -> Array:
    """Instants every δt [s, aligned] from the first leader's (scenario order) last update
    before its source moved, in real time SAMPLE_PHASE·δt later as the twin samples (or the
    first instant every robot has a command), to the end of the last command every robot
    logged, or ``duration`` [s] after the start if that is sooner."""
    commanded = max(own[0][1].command_time + off for own, off in zip(states, offsets, strict=True))
    moves = []
    for own in states:
        sources = [(t, s.source) for t, s in own if s.source is not None]
        moved = next((k for k, (_, y) in enumerate(sources) if y != sources[0][1]), None)
        if moved is not None:
            moves.append(sources[moved - 1][0])
    if not moves:
        start = commanded
    else:  # the first leader's reading, then SAMPLE_PHASE later in real time, as the twin
        start = moves[0] + (0.0 if lockstep else SAMPLE_PHASE * dt)
        start += dt * max(0, math.ceil((commanded - start) / dt - TIME_TOLERANCE))
    end = min(
        own[-1][1].command_time + own[-1][1].hold_after + off
        for own, off in zip(states, offsets, strict=True)
    )
    if duration is not None:
        end = min(end, start + duration)
    count = int(np.floor((end - start) / dt + TIME_TOLERANCE)) + 1
    if count < 2:
        raise UserError("--robot-logs: the trial's logs overlap for less than two updates")
    grid: Array = float(start) + dt * np.arange(count, dtype=np.float64)
    return grid


def _positions(own: list[tuple[float, RobotState]], offset: float, times: Array) -> Array:
    """Where the robot's last command had taken it at each of ``times`` [m], shape (n, 3)."""
    since = np.array([s.command_time + offset for _, s in own])
    picked = np.maximum(np.searchsorted(since, times + TIME_TOLERANCE, side="right") - 1, 0)
    origin = np.array([s.origin for _, s in own])[picked]
    velocity = np.array([s.velocity for _, s in own])[picked]
    hold = np.array([s.hold_after for _, s in own])[picked]
    motion = Motion(origin, velocity, since[picked], hold)
    return motion.at(times)  # type: ignore[arg-type]  # elementwise: one instant per row


def _forces(own: list[tuple[float, RobotState]], times: Array) -> Array:
    """The robot's last force reading at each of ``times`` [N], shape (n, 3)."""
    read = np.array([t for t, _ in own])
    picked = np.maximum(np.searchsorted(read, times + TIME_TOLERANCE, side="right") - 1, 0)
    forces: Array = np.array([s.force for _, s in own])[picked]
    return forces


def _robot(rid: str, part: RobotTrial, window: list[RobotState], since: float) -> LoggedRobot:
    """One robot's entry: its states in the window, and its timing from ``since`` [s, its own
    clock] on."""
    run = part.run
    jitter = [
        abs(t.began - t.deadline)
        for stamp, t in run.timings
        if part.covers(stamp) and t.running and t.began >= since
    ]
    health = [h for stamp, h in run.health if part.covers(stamp)]
    last = health[-1] if health else None
    commands = [(c, r) for stamp, c, r in run.commands if part.covers(stamp)]
    return LoggedRobot(
        id=rid,
        host=run.info.get("host", ""),
        files=[path.name for path in run.files],
        states=len(window),
        max_force_reading_n=max((float(np.linalg.norm(s.force)) for s in window), default=None),
        loop_jitter_p99_ms=1e3 * float(np.percentile(jitter, 99)) if jitter else None,
        overruns=last.overruns if last else None,
        dropped=dict(last.dropped) if last else {},
        log_dropped=run.dropped,
        faults=sorted({s.fault for s in window if s.fault}),
        commands=len(commands),
        refused=[r.reason for _, r in commands if r is not None and not r.accepted],
        cut=list(run.cut),
    )
