"""A spy on a fleet for the tests that prove a process only observes: a client session that
subscribes to every key of the fleet, answers (by dropping) every query on it and watches every
liveliness token, so whatever another process puts, asks or declares there shows up here."""

from __future__ import annotations

import threading
from collections import Counter

import zenoh

from cohesive.protocols import keys
from cohesive.protocols.messages import Command, decode
from cohesive.protocols.session import NetworkOptions, open_session


class Spy:
    """Everything others do on ``fleet``'s keys; callbacks run on Zenoh's threads."""

    def __init__(self, endpoint: str, fleet: str) -> None:
        self.session = open_session(NetworkOptions(connect=(endpoint,)), "client")
        self.lock = threading.Lock()
        self.samples: Counter[str] = Counter()
        self.queries: list[tuple[str, str]] = []
        """(key, command kind) of every query seen."""
        self.tokens: set[str] = set()
        everything = keys.whole_fleet(fleet)
        self._entities = [
            self.session.declare_subscriber(everything, self._on_sample),
            self.session.declare_queryable(everything, self._on_query),
            self.session.liveliness().declare_subscriber(everything, self._on_token, history=True),
        ]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self.lock:
            self.samples[key] += 1
            self.seen(key, sample.payload.to_bytes())

    def seen(self, key: str, payload: bytes) -> None:
        """A sample on ``key``, under ``lock``: a subclass keeps what it needs of it."""

    def count(self, key: str) -> int:
        """Samples seen on ``key`` so far."""
        with self.lock:
            return self.samples[key]

    def _on_query(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        kind = decode(payload, Command).kind if payload else "(no payload)"
        with self.lock:
            self.queries.append((str(query.key_expr), kind))
        query.drop()  # answered with nothing: the query ends here

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.tokens.add(str(sample.key_expr))

    def close(self) -> None:
        for entity in self._entities:
            entity.undeclare()
        self.session.close()  # type: ignore[no-untyped-call]
