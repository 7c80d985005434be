"""The robots' black-box logs (``cohesive.agent.blackbox``) read back, cut into trials.

The user gathers the robots' log files into one folder (subfolders too). Every ``*.mcap`` file
there whose "black box" metadata names a robot is read; the files of one agent run (robot and
start time) in index order, each front to back as ``salvage`` reads a cut-off file, so a log
cut by SIGKILL or power loss gives what it flushed. Other MCAP files (recordings) are skipped.

A robot's trial begins when it accepts an opening goal (``cohesive up`` sends one to every
robot) and lasts until it accepts a stop, or its next opening goal, or its log ends. The robots'
trials are one trial when their opening goals were logged within ``TRIAL_GAP`` of each other on
the Unix clock, each robot once; a trial is named by the UTC time of its first opening goal.
Nothing here analyses.
"""

from __future__ import annotations

import datetime
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

from mcap.records import Channel, Message, Metadata, Schema

from cohesive.protocols.errors import UserError
from cohesive.protocols.messages import (
    Command,
    CommandReply,
    Health,
    MessageError,
    RobotState,
    UpdateTiming,
    decode,
)
from cohesive.protocols.messages import Message as ProtocolMessage
from cohesive.protocols.recording_format import schema_name
from cohesive.viewer.salvage import intact_records

M = TypeVar("M", bound=ProtocolMessage)

LOG_INFO = "black box"
"""Each log file's first metadata record (``cohesive.agent.blackbox.LOG_INFO``)."""
DROP_RECORDS = ("black box drops", "black box end")
"""Metadata records that carry the log's count of messages it dropped."""
TRIAL_GAP = 5.0
"""Opening goals logged this close on the Unix clock [s] open one trial."""
KINDS: dict[str, type[ProtocolMessage]] = {
    schema_name(kind): kind for kind in (RobotState, Health, Command, CommandReply, UpdateTiming)
}
"""The message structs a log holds, by their schema's name."""


@dataclass(frozen=True)
class Stamped:
    """A logged message: when it was logged [ns, Unix clock] and the agent's clock then [ns]."""

    log_time: int
    agent_time: int


@dataclass
class Opening:
    """An accepted opening goal: where a robot's trial begins."""

    at: Stamped
    scenario: str | None
    """The scenario text the log held at that point, if any."""


@dataclass
class AgentRun:
    """One agent process's log: its files, decoded, in order."""

    robot: str
    info: dict[str, str]
    """The first file's "black box" metadata."""
    files: list[Path] = field(default_factory=list)
    states: list[tuple[Stamped, RobotState]] = field(default_factory=list)
    health: list[tuple[Stamped, Health]] = field(default_factory=list)
    timings: list[tuple[Stamped, UpdateTiming]] = field(default_factory=list)
    commands: list[tuple[Stamped, Command | None, CommandReply | None]] = field(
        default_factory=list
    )
    """Each command received (None: malformed) and the reply it got (None: none logged)."""
    openings: list[Opening] = field(default_factory=list)
    stops: list[int] = field(default_factory=list)
    """Agent times [ns] of the stop commands it accepted."""
    dropped: int = 0
    """Messages the log itself dropped (its buffer was full, or the disk failed)."""
    undecodable: Counter[str] = field(default_factory=Counter)
    """Logged payloads that are not their channel's message, per channel topic."""
    cut: list[str] = field(default_factory=list)
    """Per file that was never finished: why reading stopped."""

    @property
    def clock(self) -> str:
        """The agent's clock: realtime or lockstep."""
        return self.info.get("clock", "")


@dataclass(frozen=True)
class RobotTrial:
    """One robot's part of a trial: its run and the span of its agent clock [ns] it covers."""

    run: AgentRun
    opening: Opening
    until: int | None
    """Agent time [ns] of the first stop it accepted after the opening, or of its next opening
    goal; None: to the end of its log."""

    def covers(self, stamp: Stamped) -> bool:
        """Whether a message logged at ``stamp`` belongs to this trial."""
        after = stamp.agent_time >= self.opening.at.agent_time
        return after and (self.until is None or stamp.agent_time <= self.until)


@dataclass(frozen=True)
class LoggedTrial:
    """The robots' parts of one trial, by robot id, and its name."""

    name: str
    """UTC time of its first opening goal, e.g. 2026-12-21T14:54:16.123Z."""
    robots: dict[str, RobotTrial]


def read_logs(folder: Path) -> list[AgentRun]:
    """Every agent run logged under ``folder``; UserError when it is no folder or holds no
    black-box log."""
    if not folder.is_dir():
        raise UserError(f"--robot-logs: {folder} is not a folder")
    runs: dict[tuple[str, str], AgentRun] = {}
    for path in sorted(folder.rglob("*.mcap")):
        _read_file(path, runs)
    if not runs:
        raise UserError(
            f"--robot-logs: {folder} holds no black-box log (cohesive agent --log-dir writes "
            "them: ROBOT-TIME-INDEX.mcap)"
        )
    return sorted(runs.values(), key=lambda run: (run.robot, run.info.get("started", "")))


def _read_file(path: Path, runs: dict[tuple[str, str], AgentRun]) -> None:
    """Add the file's messages to its run (files are read in name order: index order)."""
    run: AgentRun | None = None
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[type[ProtocolMessage], str]] = {}
    pending: tuple[Stamped, Command | None] | None = None
    scenario: str | None = None
    with intact_records(path, "--robot-logs") as reading:
        for record in reading:
            if isinstance(record, Metadata):
                if record.name == LOG_INFO and run is None:
                    info = dict(record.metadata)
                    key = (info.get("robot", ""), info.get("started", ""))
                    run = runs.setdefault(key, AgentRun(key[0], info))
                    run.files.append(path)
                elif run is not None and record.name == "scenario":
                    scenario = record.metadata.get("text")
                elif run is not None and record.name in DROP_RECORDS:
                    run.dropped = max(run.dropped, int(record.metadata.get("dropped", "0")))
            elif run is None:
                if isinstance(record, Message | Channel):
                    return  # not a black-box log (a recording): skipped
            elif isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel) and schemas.get(record.schema_id) in KINDS:
                channels[record.id] = (KINDS[schemas[record.schema_id]], record.topic)
            elif isinstance(record, Message) and record.channel_id in channels:
                kind, topic = channels[record.channel_id]
                stamp = Stamped(record.log_time, record.publish_time)
                if kind is Command:
                    if pending is not None:
                        run.commands.append((*pending, None))
                    pending = (stamp, _decoded(record.data, Command, run, topic))
                    continue
                message = _decoded(record.data, kind, run, topic)
                if isinstance(message, CommandReply) and pending is not None:
                    _command(run, pending[0], pending[1], message, scenario)
                    pending = None
                elif isinstance(message, RobotState):
                    run.states.append((stamp, message))
                elif isinstance(message, Health):
                    run.health.append((stamp, message))
                elif isinstance(message, UpdateTiming):
                    run.timings.append((stamp, message))
        if run is not None and not reading.complete:
            run.cut.append(f"{path.name}: {reading.stopped}")
    if run is not None and pending is not None:
        run.commands.append((*pending, None))


def _decoded(payload: bytes, kind: type[M], run: AgentRun, topic: str) -> M | None:
    try:
        return decode(payload, kind)
    except MessageError:
        run.undecodable[topic] += 1
        return None


def _command(
    run: AgentRun,
    stamp: Stamped,
    command: Command | None,
    reply: CommandReply,
    scenario: str | None,
) -> None:
    run.commands.append((stamp, command, reply))
    if command is None or not reply.accepted:
        return
    if command.kind == "goal" and command.opening:
        run.openings.append(Opening(stamp, scenario))
    elif command.kind == "stop":
        run.stops.append(stamp.agent_time)


def trials(runs: list[AgentRun]) -> list[LoggedTrial]:
    """The trials the runs' opening goals begin, oldest first."""
    parts: list[RobotTrial] = []
    for run in runs:
        for k, opening in enumerate(run.openings):
            begun = opening.at.agent_time
            ends = [t for t in run.stops if t > begun]
            ends += [run.openings[k + 1].at.agent_time] if k + 1 < len(run.openings) else []
            parts.append(RobotTrial(run, opening, min(ends, default=None)))
    parts.sort(key=lambda part: part.opening.at.log_time)
    found: list[LoggedTrial] = []
    first = 0
    for part in parts:
        robot = part.run.robot
        current = found[-1] if found else None
        if (
            current is None
            or part.opening.at.log_time - first > TRIAL_GAP * 1e9
            or robot in current.robots
        ):
            first = part.opening.at.log_time
            current = LoggedTrial(_name(first), {})
            found.append(current)
        current.robots[robot] = part
    return found


def _name(log_time: int) -> str:
    when = datetime.datetime.fromtimestamp(log_time / 1e9, datetime.UTC)
    return when.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def pick(found: list[LoggedTrial], name: str | None, folder: Path) -> LoggedTrial:
    """The trial named ``name``, or the latest; UserError naming the trials there are."""
    if not found:
        raise UserError(
            f"--robot-logs: the logs in {folder} hold no trial (no accepted opening goal)"
        )
    if name is None:
        return found[-1]
    for trial in found:
        if trial.name == name:
            return trial
    raise UserError(
        f"--trial: {name!r} is not a trial of {folder}; allowed: "
        + ", ".join(trial.name for trial in found)
    )
