"""An MCAP file of a fleet's messages: one channel per key, payloads verbatim.

Each channel carries msgpack payloads exactly as they crossed the network; its schema is the
JSON Schema of the key's message struct (``keys.message_type``), or none for a key that is not
in the protocol. Chunks are zstd-compressed and hold at most ``CHUNK_SIZE`` bytes before
compression. Nothing here touches the network. Not thread-safe: one thread writes.
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib import metadata
from typing import IO

from mcap.writer import CompressionType, Writer

from cohesive.protocols import keys
from cohesive.protocols.messages import Message
from cohesive.protocols.recording_format import (
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    schema_name,
    schema_of,
)

CHUNK_SIZE = 256 * 1024
"""Largest chunk before compression [bytes]; a killed recorder loses at most one chunk."""
PACKAGES = ("cohesive-viewer", "cohesive-protocols", "mcap")
"""Packages whose installed versions go into a recording's metadata."""


def versions() -> dict[str, str]:
    """Installed version of each of ``PACKAGES`` ("unknown" when not installed)."""
    found = {}
    for name in PACKAGES:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = "unknown"
    return found


def new_writer(stream: IO[bytes], profile: str = "", library: str = "") -> Writer:
    """An MCAP writer with this project's chunking and compression, started on ``stream``."""
    writer = Writer(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
    writer.start(profile=profile, library=library or f"cohesive-viewer {versions()[PACKAGES[0]]}")
    return writer


class Recording:
    """Messages written to ``stream`` as MCAP, with ``info`` as metadata records (name → pairs).

    ``write`` takes the key, the payload and two times [ns since the Unix epoch]: log time (when
    the recorder received it) and publish time (the sender's, when known).
    """

    def __init__(self, stream: IO[bytes], info: Mapping[str, Mapping[str, str]]) -> None:
        self._stream = stream
        self._writer = new_writer(stream)
        for name, pairs in info.items():
            self._writer.add_metadata(name, dict(pairs))
        self.sync()  # a file cut off from here on is still MCAP, salvageable
        self._channels: dict[str, int] = {}
        self._schemas: dict[type[Message], int] = {}
        self.messages = 0

    @property
    def channels(self) -> int:
        """Channels so far (one per key seen)."""
        return len(self._channels)

    def write(self, key: str, payload: bytes, log_time: int, publish_time: int) -> None:
        """Add one message on ``key``'s channel, creating the channel on first sight."""
        channel = self._channels.get(key)
        if channel is None:
            channel = self._add_channel(key)
        self._writer.add_message(channel, log_time, payload, publish_time)
        self.messages += 1

    def add_json_channel(self, topic: str, schema_name: str, schema: bytes) -> int:
        """A channel of JSON messages with a JSON Schema (a derived view, such as Foxglove's
        scene); returns its id for ``write_to``."""
        schema_id = self._writer.register_schema(schema_name, SCHEMA_ENCODING, schema)
        return self._writer.register_channel(topic, "json", schema_id)

    def write_to(self, channel: int, payload: bytes, log_time: int, publish_time: int) -> None:
        """Add one message to a channel made by ``add_json_channel``."""
        self._writer.add_message(channel, log_time, payload, publish_time)
        self.messages += 1

    def _add_channel(self, key: str) -> int:
        kind = keys.message_type(key)
        schema = 0  # MCAP's "no schema"
        if kind is not None:
            schema = self._schemas.get(kind, 0)
            if not schema:
                schema = self._writer.register_schema(
                    schema_name(kind), SCHEMA_ENCODING, schema_of(kind)
                )
                self._schemas[kind] = schema
        channel = self._writer.register_channel(key, MESSAGE_ENCODING, schema)
        self._channels[key] = channel
        return channel

    def add_metadata(self, name: str, pairs: Mapping[str, str]) -> None:
        """Add a metadata record (name → string pairs)."""
        self._writer.add_metadata(name, dict(pairs))

    def sync(self) -> None:
        """Hand every closed chunk to the operating system (not fsync)."""
        self._stream.flush()

    def close_chunk(self) -> None:
        """Close the chunk in progress (if it holds messages) and hand it to the system."""
        self._writer.flush()  # type: ignore[no-untyped-call]

    def finish(self) -> None:
        """Write the last chunk, the summary and the footer; the stream stays open."""
        self._writer.finish()  # type: ignore[no-untyped-call]
