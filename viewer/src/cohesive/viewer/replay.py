"""Replay of a recording (``cohesive record``): its messages into a FleetState as a Playback
clock moves over the trial's time.

Opening reads the file once for its snapshots and twin statuses: the plots' whole series, the
map from trial time (``Snapshot.time``) to log time, and the phases. Playing then reads forward
with one indexed iterator, handing on each message whose log time has come; a seek starts a new
iterator ``LOOKBACK`` seconds before the target, so the latest state and health of each robot
are there at once. Not thread-safe: the loop thread calls ``pump``.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import SeekingReader, make_reader
from mcap.records import Channel, Message, Schema

from cohesive.protocols import keys
from cohesive.protocols.errors import UserError
from cohesive.protocols.messages import MessageError, Snapshot, decode
from cohesive.protocols.scenario import Scenario, parse_scenario
from cohesive.protocols.snapshots import snapshot_arrays
from cohesive.viewer.fleet import FleetState
from cohesive.viewer.playback import Playback
from cohesive.viewer.salvage import MAGIC
from cohesive.viewer.scene import Layout, layout_of, row_layout
from cohesive.viewer.series import Series

LOOKBACK = 2.0
"""Log time read before a seek's target [s]: longer than a robot's health period (1 s)."""
Record = tuple[Schema | None, Channel, Message]


class Replay:
    """An open recording, with its scenario from the metadata (or ``scenario``). ``close``
    (or ``with``) releases the file."""

    def __init__(self, path: Path, scenario: Scenario | None = None) -> None:
        self.path = path
        try:
            self._handle: IO[bytes] = path.open("rb")
        except OSError as exc:
            raise UserError(f"--replay: cannot read {path}: {exc.strerror}") from None
        try:
            self._open(scenario)
        except BaseException:
            self._handle.close()
            raise

    def _open(self, scenario: Scenario | None) -> None:
        path = self.path
        _check_finished(self._handle, path)
        try:
            self._reader = make_reader(self._handle)
            summary = self._reader.get_summary()
            info = {record.name: record.metadata for record in self._reader.iter_metadata()}
        except (McapError, ValueError, EOFError) as exc:
            raise UserError(f"--replay: {path} is not a readable MCAP file: {exc}") from None
        if summary is None or not isinstance(self._reader, SeekingReader):
            raise UserError(
                f"--replay: {path} has no index (cut off?); "
                f"`cohesive record --salvage {path}` writes an indexed copy"
            )
        topics = [channel.topic for channel in summary.channels.values()]
        self.fleet_name = info.get("cohesive", {}).get("fleet") or _fleet_of(topics)
        if scenario is None and "scenario" in info:
            text = info["scenario"].get("text", "")
            scenario = parse_scenario(text, f"{path} (its scenario metadata)")
        self.scenario = scenario
        self._prefix = f"{keys.ROOT}/{self.fleet_name}/"
        self.series = Series()
        trial: list[float] = []
        logged: list[int] = []
        self._statuses: list[tuple[int, bytes]] = []
        n: int | None = None  # robots: the first valid snapshot's; others count as malformed
        for _, channel, message in self._reader.iter_messages(
            topics=[keys.twin(self.fleet_name, "snapshot"), keys.twin(self.fleet_name, "status")]
        ):
            if channel.topic.endswith("/status"):
                self._statuses.append((message.log_time, message.data))
                continue
            try:
                snapshot = decode(message.data, Snapshot)
                arrays = snapshot_arrays(snapshot, n)
            except MessageError:
                continue
            n = arrays.robots
            if trial and snapshot.time <= trial[-1]:
                continue  # the series and the time map need a growing trial time
            self.series.add(snapshot.time, snapshot.deformation, arrays.forces)
            trial.append(snapshot.time)
            logged.append(message.log_time)
        if n is None:
            raise UserError(
                f"--replay: {path} holds no valid snapshots of fleet {self.fleet_name!r}"
            )
        self.layout: Layout = layout_of(scenario) if scenario is not None else row_layout(n)
        if self.layout.size != n:
            raise UserError(
                f"--scenario: {self.layout.size} robots, but {path} has snapshots of {n}"
            )
        self._trial = np.array(trial)
        self._first = logged[0]
        self._offsets = np.array([t - self._first for t in logged], dtype=np.float64)
        """Log times after the first snapshot's [ns]: exact in float64, unlike epoch times."""
        stats = summary.statistics
        self._end = stats.message_end_time if stats is not None else logged[-1]
        self.span = (float(trial[0]), float(trial[-1]))
        self._cursor = -1
        """Log time [ns] up to which messages were handed on; -1 before the first pump."""
        self._seeks = -1
        self._iterator: Iterator[Record] | None = None
        self._pending: Record | None = None

    def new_fleet(self) -> FleetState:
        """A FleetState for this recording, its series filled from the whole file."""
        return FleetState(self.layout, record_series=False, follow_trials=False, series=self.series)

    def log_time(self, position: float) -> int:
        """The log time [ns] of trial time ``position`` [s]; the file's end at the span's end."""
        if position >= self.span[1]:
            return int(self._end)
        return self._first + round(float(np.interp(position, self._trial, self._offsets)))

    def pump(self, fleet: FleetState, playback: Playback) -> float:
        """Hand ``fleet`` every message up to the playback position; returns the log time
        reached [s], the clock for "last seen" ages."""
        position, _, _ = playback.state()
        target = self.log_time(position)
        if playback.seeks != self._seeks or target < self._cursor:
            self._seek(fleet, target, playback.seeks)
        while True:
            record = self._pending or next(self._iterator or iter(()), None)
            if record is None:
                self._pending = None
                break
            message = record[2]
            if message.log_time > target:
                self._pending = record
                break
            self._pending = None
            topic = record[1].topic
            if topic.startswith(self._prefix):
                fleet.receive(topic, message.data, message.log_time / 1e9)
        self._cursor = target
        return target / 1e9

    def _seek(self, fleet: FleetState, target: int, seeks: int) -> None:
        fleet.reset()
        start = max(target - int(LOOKBACK * 1e9), 0)
        for log_time, data in self._statuses:
            if log_time < start:
                fleet.receive(keys.twin(self.fleet_name, "status"), data, log_time / 1e9)
        self._iterator = self._reader.iter_messages(starting_at=start, log_time_order=True)
        self._pending = None
        self._seeks = seeks

    def close(self) -> None:
        """Release the file."""
        self._handle.close()

    def __enter__(self) -> Replay:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _check_finished(handle: IO[bytes], path: Path) -> None:
    """UserError unless the file starts and ends with the MCAP magic, as a finished recording
    does (one cut off by a crash, or still being written, has no end: salvage it)."""
    size = handle.seek(0, io.SEEK_END)
    handle.seek(0)
    if handle.read(len(MAGIC)) != MAGIC:
        raise UserError(f"--replay: {path} is not an MCAP file (no MCAP magic at its start)")
    if size <= len(MAGIC):
        raise UserError(f"--replay: {path} holds nothing after the MCAP magic; no trial to show")
    handle.seek(size - len(MAGIC))
    if handle.read(len(MAGIC)) != MAGIC:
        raise UserError(
            f"--replay: {path} is cut off (it does not end as a finished recording); "
            f"`cohesive record --salvage {path}` writes a replayable copy of what is whole"
        )
    handle.seek(0)


def _fleet_of(topics: list[str]) -> str:
    """The fleet in the first ``cohesive/<fleet>/…`` topic of a recording without metadata."""
    for topic in topics:
        parts = topic.split("/")
        if len(parts) > 2 and parts[0] == keys.ROOT:
            return parts[1]
    return keys.DEFAULT_FLEET
