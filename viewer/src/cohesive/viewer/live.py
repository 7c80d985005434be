"""The live feed: a fleet's messages from Zenoh into a FleetState. It only subscribes.

Two subscriptions, both with ring channels and no Python callback: every key of the fleet
(``cohesive/<fleet>/**``) and the robots' liveliness tokens. A ring channel drops its oldest
samples when the viewer falls behind, so a slow viewer never holds up the trial (a FIFO would
push back on the router). The loop thread drains both once a frame; of each robot's states only
the newest is decoded, since a frame shows one.
"""

from __future__ import annotations

import time
from typing import Any

import zenoh

from cohesive.protocols import keys
from cohesive.viewer.fleet import FleetState

CAPACITY = 1 << 17
"""Samples held between two drains (about 4 s of 1000 robots' states at 33 Hz)."""
LIVELINESS_CAPACITY = 100_000
"""Above any fleet size: token history beyond a channel's size would block (see the notes)."""


class LiveFeed:
    """Subscribes to one fleet on ``session``; ``pump`` moves what arrived into a FleetState.
    ``close`` on every exit path. Call ``pump`` from one thread."""

    def __init__(self, session: zenoh.Session, fleet: str) -> None:
        self.key = keys.whole_fleet(fleet)
        self._samples: Any = session.declare_subscriber(
            self.key, zenoh.handlers.RingChannel(CAPACITY)
        )
        self._tokens: Any = session.liveliness().declare_subscriber(
            keys.every_robot(fleet, "alive"),
            zenoh.handlers.RingChannel(LIVELINESS_CAPACITY),
            history=True,
        )

    def pump(self, fleet: FleetState, limit: int = CAPACITY) -> int:
        """Hand everything received since the last call (at most ``limit`` samples) to
        ``fleet``, stamped with the Unix time now [s]; returns the samples taken."""
        while (token := self._tokens.try_recv()) is not None:
            robot_id = keys.robot_of(str(token.key_expr))
            if robot_id is not None:
                fleet.presence(robot_id, token.kind == zenoh.SampleKind.PUT)
        at = time.time()
        newest: dict[str, bytes] = {}
        taken = 0
        while taken < limit and (sample := self._samples.try_recv()) is not None:
            taken += 1
            key = str(sample.key_expr)
            if key.endswith("/state"):
                newest[key] = sample.payload.to_bytes()  # only the newest is shown
            else:
                fleet.receive(key, sample.payload.to_bytes(), at)
        for key, payload in newest.items():
            fleet.receive(key, payload, at)
        return taken

    def close(self) -> None:
        """Undeclare both subscriptions."""
        self._samples.undeclare()
        self._tokens.undeclare()
