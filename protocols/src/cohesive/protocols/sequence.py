"""Publisher sequence numbers, so that observers can tell loss from silence.

Every publisher counts what it sends: each sample carries its number in the Zenoh attachment
(u64, little-endian), starting at 0, and the payload stays the message alone. An observer keeps
one ``GapCounter`` for all keys; numbers that skip ahead are lost messages, and a number that
goes back means the publisher restarted. Call each object from one thread.
"""

from __future__ import annotations

import struct
from typing import Any

import zenoh

_NUMBER = struct.Struct("<Q")


class CountingPublisher:
    """A Zenoh publisher that numbers what it puts."""

    def __init__(self, publisher: zenoh.Publisher) -> None:
        self._publisher = publisher
        self.sent = 0
        """Samples put so far."""

    def put(self, payload: bytes) -> None:
        """Put ``payload`` with the next number attached."""
        self._publisher.put(payload, attachment=_NUMBER.pack(self.sent))
        self.sent += 1

    def undeclare(self) -> None:
        """Undeclare the publisher."""
        self._publisher.undeclare()  # type: ignore[no-untyped-call]


def declare_counting_publisher(
    session: zenoh.Session, key: str, **options: Any
) -> CountingPublisher:
    """``session.declare_publisher(key, **options)``, numbering its samples."""
    return CountingPublisher(session.declare_publisher(key, **options))


def sequence_number(sample: zenoh.Sample) -> int | None:
    """The publisher's number of this sample, or None when it carries none."""
    attachment = sample.attachment
    if attachment is None:
        return None
    raw = attachment.to_bytes()
    return _NUMBER.unpack(raw)[0] if len(raw) == _NUMBER.size else None


class GapCounter:
    """Lost messages per key, from the numbers seen (the first number seen on a key is where
    the observer came in, not a loss)."""

    def __init__(self) -> None:
        self._next: dict[str, int] = {}
        self.lost: dict[str, int] = {}
        """Key → messages missing between numbers seen."""

    def observe(self, key: str, number: int | None) -> None:
        """Note that ``number`` arrived on ``key`` (None: an unnumbered sample)."""
        if number is None:
            return
        expected = self._next.get(key)
        if expected is not None and number > expected:
            self.lost[key] = self.lost.get(key, 0) + number - expected
        self._next[key] = number + 1

    @property
    def total(self) -> int:
        """Messages missing on every key."""
        return sum(self.lost.values())
