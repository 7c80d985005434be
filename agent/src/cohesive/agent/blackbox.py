"""The black-box log: a robot's own record of its loop, on its own disk, as MCAP.

It holds every update's RobotState (the reading's position, the force the law used, the velocity
commanded, when the command went out and how long it lasts: its deadline, and any fault), every
real-time update's timing (its deadline and start: the jitter), every health report (faults,
overruns, drops) and every command received with the reply it got. The files use the recorder's
format (``cohesive.protocols.recording_format``: msgpack payloads on channels named by the
robot's keys, with the JSON Schema of their structs), so ``cohesive report`` reads both. It
never touches the network: what a robot did while its network was gone is on its disk.

Threading: ``log`` (any thread, the control loop's too) appends to a bounded buffer and never
waits or touches the disk. One writer thread takes the buffer every ``FLUSH_PERIOD``, writes it
as one zstd chunk, flushes the chunk and fsyncs the file, so a file cut by SIGKILL or power loss
is readable (``cohesive.viewer.salvage``) up to its last flush. A message that finds the buffer
full is dropped and counted, and the count goes into the file's "black box drops" metadata at
every flush that changed it and at the end ("black box end"). A disk that fails stops the log
with one line on stderr; the robot runs on, and what follows is counted as dropped.

Files: ``<robot>-<UTC start>-<index>.mcap`` in the log folder. One past ``file_size`` bytes is
finished and the next index begun; the robot's oldest files are deleted while together they
exceed ``total_size``. Each file starts with the "black box" metadata (robot, fleet, host,
monotonic clock, clock) and the scenario's, so each reads alone. Log time is the Unix time [ns]
when the message was logged; publish time is the agent's own clock [ns] (real time:
CLOCK_MONOTONIC; lockstep: the twin's step times m·δt).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import os
import re
import socket
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mcap.writer import CompressionType, Writer

from cohesive.agent.blackbox_flags import FILE_SIZE_MIB, TOTAL_SIZE_MIB, MiB, default_log_dir
from cohesive.agent.clock import Clock
from cohesive.agent.presence import agent_version
from cohesive.agent.transport import Inbound, TickHandler, Transport
from cohesive.protocols import keys
from cohesive.protocols.errors import UserError
from cohesive.protocols.messages import (
    Command,
    CommandReply,
    Health,
    Message,
    RobotState,
    UpdateTiming,
    encode,
)
from cohesive.protocols.recording_format import (
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    schema_name,
    schema_of,
)

FLUSH_PERIOD = 0.5
"""Seconds between flushes: a cut file loses at most this much of the log."""
CAPACITY = 10_000
"""Messages the buffer holds (about 100 s of a 33 Hz loop); more are dropped and counted."""
CHUNK_SIZE = 64 * MiB
"""Largest chunk [bytes]: above what a flush period holds, so every flush closes one chunk."""
LOG_INFO = "black box"
"""Name of each file's first metadata record."""
DROPS = "black box drops"
END = "black box end"
BOOT_ID = Path("/proc/sys/kernel/random/boot_id")
"""Linux's id of this boot."""
TIME_NAMESPACE = Path("/proc/self/ns/time")
"""This process's time namespace, which may offset CLOCK_MONOTONIC from the boot's."""
_STAMP = "%Y%m%dT%H%M%SZ"

Entry = tuple[str, Message | bytes, int, int]
"""(topic, message or raw payload, log time [ns], agent time [ns])."""


@dataclass(frozen=True)
class _Metadata:
    """A metadata record for the writer thread to add."""

    name: str
    pairs: dict[str, str]


def log_folder(args: argparse.Namespace) -> Path | None:
    """The black-box log's folder the flags ask for, made if need be (None with --log-dir
    none). UserError when it cannot be made or written, or the sizes do not fit."""
    if args.log_dir is not None and args.log_dir.lower() == "none":
        return None
    folder = Path(args.log_dir) if args.log_dir is not None else default_log_dir()
    if args.log_total_size < args.log_file_size:
        raise UserError(
            f"--log-total-size: {args.log_total_size:g} MiB is below --log-file-size "
            f"({args.log_file_size:g} MiB); allowed is at least that"
        )
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--log-dir: cannot create {folder}: {exc.strerror}") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UserError(f"--log-dir: {folder} is not writable; give another folder or 'none'")
    return folder


def open_black_box(
    args: argparse.Namespace, robot_id: str, fleet: str, clock: str
) -> BlackBox | None:
    """The black-box log the flags ask for (None with --log-dir none), its first file open,
    with the scenario file ``args.scenario`` in its metadata when there is one. UserError when
    the folder cannot be made or written, or the sizes do not fit."""
    folder = log_folder(args)
    if folder is None:
        return None
    box = BlackBox(
        folder,
        robot_id,
        fleet,
        clock,
        round(args.log_file_size * MiB),
        round(args.log_total_size * MiB),
    )
    scenario = getattr(args, "scenario", None)
    if scenario is not None:
        box.scenario(scenario, Path(scenario).read_text(encoding="utf-8"))
    return box


def monotonic_clock_id() -> str:
    """Which CLOCK_MONOTONIC this process reads: its boot's id and its time namespace's inode.
    Logs that share it share one monotonic clock; "" where Linux does not say."""
    try:
        return f"{BOOT_ID.read_text(encoding='ascii').strip()}/{TIME_NAMESPACE.stat().st_ino}"
    except OSError:
        return ""


class BlackBox:
    """One robot's log files in ``folder``; ``close`` it on every exit path (it writes what is
    buffered and finishes the file). ``clock`` names the agent's clock (realtime, lockstep);
    sizes are in bytes, ``capacity`` in messages and ``flush_period`` in seconds."""

    def __init__(
        self,
        folder: Path,
        robot_id: str,
        fleet: str,
        clock: str,
        file_size: int = round(FILE_SIZE_MIB * MiB),
        total_size: int = round(TOTAL_SIZE_MIB * MiB),
        capacity: int = CAPACITY,
        flush_period: float = FLUSH_PERIOD,
    ) -> None:
        self.folder = folder
        self.robot_id = robot_id
        self._file_size = file_size
        self._total_size = total_size
        self._capacity = capacity
        self._flush_period = flush_period
        started = datetime.datetime.now(datetime.UTC)
        self._stem = f"{robot_id}-{started.strftime(_STAMP)}"
        self._names = re.compile(re.escape(robot_id) + r"-\d{8}T\d{6}Z-\d{4,}\.mcap")
        self._info = {
            "robot": robot_id,
            "fleet": fleet,
            "host": socket.gethostname(),
            "monotonic clock": monotonic_clock_id(),
            "clock": clock,
            "started": started.isoformat(timespec="seconds"),
            "log time": "Unix time when logged [ns]",
            "publish time": "the agent's clock [ns]",
            "cohesive-agent version": agent_version(),
        }
        self._scenario: dict[str, str] | None = None
        self._topics: dict[type[Message], str] = {
            RobotState: keys.robot_state(fleet, robot_id),
            Health: keys.robot_health(fleet, robot_id),
            Command: keys.robot_command(fleet, robot_id),
            CommandReply: keys.robot(fleet, robot_id, "reply"),
            UpdateTiming: keys.robot(fleet, robot_id, "timing"),
        }
        self._buffer: deque[Entry | _Metadata] = deque()
        self._drop_lock = threading.Lock()
        self.dropped = 0
        """Messages not logged: the buffer was full, or the disk failed before they were
        synced."""
        self.written = 0
        """Messages written (writer thread)."""
        self.flushed = 0
        """Messages written and synced to the disk (writer thread)."""
        self._reported_drops = 0
        self._failed = False
        self._index = -1
        self.path = Path()
        """The file being written."""
        self._stream: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._schemas: dict[type[Message], int] = {}
        try:
            self._begin_file()
        except OSError as exc:
            raise UserError(f"--log-dir: cannot create {self.path}: {exc.strerror}") from None
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._run, name="black box", daemon=True)
        self._thread.start()

    # --- any thread -------------------------------------------------------------------------

    def log(self, message: Message, agent_time: float) -> None:
        """Buffer ``message`` with the agent's clock reading ``agent_time`` [s]; never waits."""
        self._put((self._topics[type(message)], message, time.time_ns(), _ns(agent_time)))

    def log_command(self, payload: bytes, agent_time: float) -> None:
        """Buffer a command's payload as received (a malformed one too)."""
        self._put((self._topics[Command], payload, time.time_ns(), _ns(agent_time)))

    def timing(self, step: int, deadline: float, began: float, running: bool) -> None:
        """``AgentLoop.timing``: log one real-time update's deadline and start [s]."""
        timing = UpdateTiming(
            robot=self.robot_id, step=step, deadline=deadline, began=began, running=running
        )
        self.log(timing, began)

    def scenario(self, path: str, text: str) -> None:
        """Add the trial's scenario file to the log's metadata (and to every later file's)."""
        self._buffer.append(_Metadata("scenario", {"path": path, "text": text}))

    def tee(self, transport: Transport, clock: Clock) -> LoggedTransport:
        """``transport``, with everything it carries logged here too."""
        return LoggedTransport(transport, self, clock)

    def _put(self, entry: Entry) -> None:
        if self._failed or len(self._buffer) >= self._capacity:
            with self._drop_lock:
                self.dropped += 1
            return
        self._buffer.append(entry)

    def close(self) -> None:
        """Write what is buffered, finish the file and stop the writer thread."""
        self._closing.set()
        self._thread.join()
        if self._failed or self._writer is None:
            return
        try:
            self._end_file()
        except OSError as exc:
            self._fail(exc)

    def __enter__(self) -> BlackBox:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the writer thread ------------------------------------------------------------------

    def _run(self) -> None:
        while not self._failed:
            closing = self._closing.wait(self._flush_period)
            try:
                self._flush()
            except OSError as exc:
                self._fail(exc)
            if closing:
                return

    def _fail(self, exc: OSError) -> None:
        self._failed = True
        with self._drop_lock:  # what was not synced may not be on the disk: counted too
            self.dropped += len(self._buffer) + self.written - self.flushed
        self._buffer.clear()
        if self._stream is not None:
            with contextlib.suppress(OSError):
                self._stream.close()
        print(
            f"cohesive agent: black-box log: writing {self.path} failed: "
            f"{exc.strerror or exc}; the log stops, the robot runs on",
            file=sys.stderr,
            flush=True,
        )

    def _flush(self) -> None:
        """Write the buffer as one chunk, hand it to the disk, rotate when the file is full."""
        writer = self._writer
        assert writer is not None
        assert self._stream is not None
        buffer = self._buffer
        while buffer:
            entry = buffer.popleft()
            if isinstance(entry, _Metadata):
                self._scenario = entry.pairs
                writer.add_metadata(entry.name, entry.pairs)
                continue
            topic, message, log_time, agent_time = entry
            payload = message if isinstance(message, bytes) else encode(message)
            kind = Command if isinstance(message, bytes) else type(message)
            channel = self._channels.get(topic)
            if channel is None:
                channel = self._add_channel(topic, kind)
            writer.add_message(channel, log_time, payload, agent_time)
            self.written += 1
        if self.dropped != self._reported_drops:
            self._reported_drops = self.dropped
            writer.add_metadata(DROPS, {"dropped": str(self.dropped)})
        writer.flush()  # type: ignore[no-untyped-call]
        os.fsync(self._stream.fileno())
        self.flushed = self.written
        if self._stream.tell() >= self._file_size:
            self._end_file()
            self._begin_file()

    def _add_channel(self, topic: str, kind: type[Message]) -> int:
        assert self._writer is not None
        schema = self._schemas.get(kind)
        if schema is None:
            schema = self._writer.register_schema(
                schema_name(kind), SCHEMA_ENCODING, schema_of(kind)
            )
            self._schemas[kind] = schema
        channel = self._writer.register_channel(topic, MESSAGE_ENCODING, schema)
        self._channels[topic] = channel
        return channel

    def _begin_file(self) -> None:
        self._index += 1
        self.path = self.folder / f"{self._stem}-{self._index:04d}.mcap"
        stream = self.path.open("xb")
        writer = Writer(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        writer.start(library=f"cohesive-agent {self._info['cohesive-agent version']}")
        writer.add_metadata(LOG_INFO, {**self._info, "index": str(self._index)})
        if self._scenario is not None:
            writer.add_metadata("scenario", self._scenario)
        writer.flush()  # type: ignore[no-untyped-call]
        self._stream, self._writer = stream, writer
        self._channels, self._schemas = {}, {}
        self._prune()

    def _end_file(self) -> None:
        assert self._writer is not None
        assert self._stream is not None
        self._writer.add_metadata(END, {"dropped": str(self.dropped), "written": str(self.written)})
        self._writer.finish()  # type: ignore[no-untyped-call]
        os.fsync(self._stream.fileno())
        self._stream.close()
        self._writer = self._stream = None

    def _prune(self) -> None:
        """Delete the robot's oldest files (never the current one) while together they pass
        the total size."""
        files = sorted(p for p in self.folder.iterdir() if self._names.fullmatch(p.name))
        sizes = {path: path.stat().st_size for path in files}
        total = sum(sizes.values())
        for path in files:
            if total <= self._total_size or path == self.path:
                break
            path.unlink(missing_ok=True)
            total -= sizes[path]


def _ns(seconds: float) -> int:
    return max(round(seconds * 1e9), 0)


class LoggedTransport:
    """A Transport that logs what it carries into a BlackBox, before the network sees it:
    states, health, and each command with its reply (logged when answered, at most δt after
    it arrived; the loop answers between updates). The loop is unchanged."""

    def __init__(self, inner: Transport, box: BlackBox, clock: Clock) -> None:
        self.inbox = inner.inbox
        self._inner = inner
        self._box = box
        self._clock = clock

    def serve_ticks(self, handler: TickHandler) -> None:
        """As the inner transport (a tick's force is in the state it leads to)."""
        self._inner.serve_ticks(handler)

    def publish_state(self, state: RobotState) -> None:
        """Log the state at its reading's time, then send it."""
        self._box.log(state, state.time)
        self._inner.publish_state(state)

    def publish_health(self, health: Health) -> None:
        """Log the health report, then send it."""
        self._box.log(health, self._clock.now())
        self._inner.publish_health(health)

    def reply(self, item: Inbound, reply: CommandReply) -> None:
        """Log the command as received and the reply, then answer."""
        now = self._clock.now()
        self._box.log_command(item.payload, now)
        self._box.log(reply, now)
        self._inner.reply(item, reply)
