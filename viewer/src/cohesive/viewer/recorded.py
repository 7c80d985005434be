"""A recording read back: the protocol messages a report needs, decoded, with their log times.

The file is read front to back (``salvage.intact_records``), so a finished recording and one cut
off by a crash read alike; a cut-off one gives what is whole on disk. Nothing here analyses.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Generic, TypeVar

from mcap.records import Channel, Message, Metadata

from cohesive.protocols import keys
from cohesive.protocols.messages import Health, MessageError, RobotState, Snapshot, TwinStatus
from cohesive.protocols.messages import Message as ProtocolMessage
from cohesive.protocols.messages import decode as decode_message
from cohesive.viewer.salvage import intact_records

M = TypeVar("M", bound=ProtocolMessage)

WANTED: tuple[type[ProtocolMessage], ...] = (Snapshot, RobotState, Health, TwinStatus)
"""The message types a report reads; the others (ticks) are skipped undecoded."""


@dataclass(frozen=True)
class Logged(Generic[M]):
    """A message and when the recorder received it."""

    log_time: int
    """[ns since the Unix epoch]"""
    message: M


@dataclass
class Recorded:
    """What a recording holds, in file order."""

    path: Path
    snapshots: list[Logged[Snapshot]] = field(default_factory=list)
    states: list[Logged[RobotState]] = field(default_factory=list)
    health: list[Logged[Health]] = field(default_factory=list)
    statuses: list[Logged[TwinStatus]] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    undecodable: Counter[str] = field(default_factory=Counter)
    """Payloads that are not their channel's message, per key leaf (e.g. "snapshot")."""
    complete: bool = True
    """The file reached its end of data; else ``stopped`` says why reading ended early."""
    stopped: str = ""

    @property
    def scenario_text(self) -> str | None:
        """The scenario file's text that ``cohesive record --scenario`` stored, if any."""
        return self.metadata.get("scenario", {}).get("text")


def read_recording(path: Path, flag: str = "FILE") -> Recorded:
    """Every snapshot, robot state, health report and twin status of the recording at ``path``.

    UserError, naming ``flag``, when the file cannot be read or is not MCAP.
    """
    recorded = Recorded(path)
    channels: dict[int, tuple[type[ProtocolMessage], str]] = {}
    with intact_records(path, flag) as reading:
        for record in reading:
            if isinstance(record, Channel):
                kind = keys.message_type(record.topic)
                if kind is not None and kind in WANTED:
                    channels[record.id] = (kind, record.topic.rsplit("/", 1)[-1])
            elif isinstance(record, Message) and record.channel_id in channels:
                kind, leaf = channels[record.channel_id]
                try:
                    message = decode_message(record.data, kind)
                except MessageError:
                    recorded.undecodable[leaf] += 1
                    continue
                _keep(recorded, record.log_time, message)
            elif isinstance(record, Metadata):
                recorded.metadata[record.name] = dict(record.metadata)
        recorded.complete, recorded.stopped = reading.complete, reading.stopped
    return recorded


def _keep(recorded: Recorded, log_time: int, message: ProtocolMessage) -> None:
    if isinstance(message, Snapshot):
        recorded.snapshots.append(Logged(log_time, message))
    elif isinstance(message, RobotState):
        recorded.states.append(Logged(log_time, message))
    elif isinstance(message, Health):
        recorded.health.append(Logged(log_time, message))
    elif isinstance(message, TwinStatus):
        recorded.statuses.append(Logged(log_time, message))
