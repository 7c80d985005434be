"""Recover a recording cut off by a crash (kill -9, power loss) into an indexed MCAP file.

A file that was never finished has no summary or footer, and its last record may be cut off.
The file is read front to back: the records that are whole on disk are read as a stream, chunk
by chunk, and reading stops at the first record that is cut off (or does not parse). Their
schemas, channels, messages and metadata are written to a new file with a summary and footer,
so a crash loses at most the chunk that was being written.
"""

from __future__ import annotations

import io
import struct
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING

import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.records import Channel, DataEnd, Footer, Header, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from cohesive.protocols.errors import UserError
from cohesive.viewer.recording import new_writer, versions

if TYPE_CHECKING:
    from _typeshed import WriteableBuffer

MAGIC = b"\x89MCAP0\r\n"
_RECORD_START = struct.Struct("<BQ")
"""Opcode [1 byte] and length [8 bytes, little-endian] before every record's body."""


@dataclass(frozen=True)
class Salvaged:
    """What a salvage kept."""

    messages: int
    channels: int
    complete: bool
    """The input reached its end of data: nothing was lost."""
    stopped: str
    """Why reading stopped before the end, empty when complete."""


def default_target(source: Path) -> Path:
    """run.mcap → run.salvaged.mcap (FILE.salvaged.mcap for any other name)."""
    stem = source.name.removesuffix(".mcap")
    return source.with_name(f"{stem}.salvaged.mcap")


def salvage(source: Path, target: Path) -> Salvaged:
    """Write the intact part of ``source`` to ``target`` as an indexed file.

    UserError when ``source`` cannot be read, is not MCAP or holds no whole record after its
    magic, or ``target`` cannot be created (an existing file is never overwritten).
    """
    if target.resolve() == source.resolve():
        raise UserError(f"--out: {target} is the file being salvaged; choose another file")
    with intact_records(source) as reading:
        if not reading.whole:
            raise UserError(
                f"--salvage: {source} holds no whole record after its MCAP magic, nothing to "
                f"recover; {reading.stopped}"
            )
        try:
            with target.open("xb") as output:
                messages, channels = _copy(reading, output)
        except FileExistsError:
            raise UserError(f"--out: {target} exists; choose another file") from None
        except OSError as exc:
            raise UserError(f"--out: cannot write {target}: {exc.strerror}") from None
    return Salvaged(messages, channels, reading.complete, reading.stopped)


@contextmanager
def intact_records(source: Path, flag: str = "--salvage") -> Iterator[Reading]:
    """The whole records of ``source`` (a file that may still be growing), to iterate once.

    UserError, naming ``flag`` (the argument that gave the file), when it cannot be read or does
    not start as an MCAP file.
    """
    try:
        handle = source.open("rb")
    except OSError as exc:
        raise UserError(f"{flag}: cannot read {source}: {exc.strerror}") from None
    with handle:
        if handle.read(len(MAGIC)) != MAGIC:
            raise UserError(f"{flag}: {source} is not an MCAP file (no MCAP magic at its start)")
        length, size = _whole_records(handle)
        handle.seek(0)
        stream = StreamReader(_Prefix(handle, length), validate_crcs=True)
        reading = Reading(stream, whole=length > len(MAGIC))
        if size:
            reading.stopped = (
                f"the last record is cut off: whole records end at byte {length} of {size}"
            )
        yield reading


def _whole_records(handle: IO[bytes]) -> tuple[int, int]:
    """Bytes from the start that hold only whole records, and the file's size if a record is
    cut off after them (else 0). Reads each record's length and skips its body."""
    size = handle.seek(0, io.SEEK_END)
    offset = len(MAGIC)
    while offset + _RECORD_START.size <= size:
        handle.seek(offset)
        opcode, length = _RECORD_START.unpack(handle.read(_RECORD_START.size))
        end = offset + _RECORD_START.size + length
        if end > size:
            break
        offset = end
        if opcode == Opcode.FOOTER:
            return offset, 0
    return offset, size if offset < size else 0


class _Prefix(io.RawIOBase):
    """The first ``length`` bytes of an open file, read-only."""

    def __init__(self, handle: io.BufferedReader, length: int) -> None:
        super().__init__()
        self._handle = handle
        self._left = length

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: WriteableBuffer) -> int:
        view = memoryview(buffer)[: self._left]
        got = self._handle.readinto(view) if len(view) else 0
        self._left -= got
        return got


class Reading:
    """The records of a stream up to its end of data, or up to the first that does not parse.

    After iterating: ``complete`` if the end of data was reached (nothing lost), else
    ``stopped`` says why reading ended early.
    """

    def __init__(self, reader: StreamReader, whole: bool) -> None:
        self._reader = reader
        self.whole = whole
        """Some whole record follows the magic."""
        self.complete = False
        self.stopped = "the file ends before its end of data: it was never finished"

    def __iter__(self) -> Iterator[McapRecord]:
        records = self._reader.records
        while True:
            try:
                record = next(records)
            except (StopIteration, EndOfFile):
                return
            except (McapError, ValueError, struct.error, zstandard.ZstdError) as exc:
                self.stopped = f"a damaged record: {exc}"
                return
            if isinstance(record, DataEnd | Footer):
                self.complete, self.stopped = True, ""
                return
            yield record


def _copy(records: Reading, output: IO[bytes]) -> tuple[int, int]:
    """Write schemas, channels, messages and metadata to ``output``; returns (messages,
    channels). Ids are renumbered; a record naming an unknown schema or channel ends the copy."""
    writer = None
    schemas: dict[int, int] = {0: 0}
    channels: dict[int, int] = {}
    messages = 0
    for record in records:
        if isinstance(record, Header):
            salvager = f"cohesive-viewer {versions()['cohesive-viewer']}"
            writer = new_writer(output, record.profile, f"{record.library}; salvaged by {salvager}")
            continue
        if writer is None:
            records.stopped = "no header record"
            break
        if isinstance(record, Schema) and record.id not in schemas:
            schemas[record.id] = writer.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel) and record.id not in channels:
            if record.schema_id not in schemas:
                records.stopped = f"channel {record.topic} has an unknown schema"
                break
            channels[record.id] = writer.register_channel(
                record.topic, record.message_encoding, schemas[record.schema_id], record.metadata
            )
        elif isinstance(record, Message):
            if record.channel_id not in channels:
                records.stopped = f"a message on unknown channel {record.channel_id}"
                break
            writer.add_message(
                channels[record.channel_id],
                record.log_time,
                record.data,
                record.publish_time,
                record.sequence,
            )
            messages += 1
        elif isinstance(record, Metadata):
            writer.add_metadata(record.name, record.metadata)
    if writer is None:
        writer = new_writer(output)
    writer.finish()  # type: ignore[no-untyped-call]
    return messages, len(channels)
