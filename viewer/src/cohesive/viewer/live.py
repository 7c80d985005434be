"""The live feed: a fleet's messages from Zenoh into a FleetState. It only subscribes.

Two subscriptions, both with ring channels and no Python callback: every key of the fleet
(``cohesive/<fleet>/**``) and the robots' liveliness tokens. A ring channel drops its oldest
samples when the viewer falls behind, so a slow viewer never holds up the trial (a FIFO would
push back on the router). The loop thread drains both once a frame; of each robot's states only
the newest is decoded, since a frame shows one.

The session is a Zenoh peer that listens nowhere (unless --listen) and connects to its
endpoints in the background, retrying every ``RETRY_MAX_MS`` at most, for as long as it lives:
it opens with no router there (a client's open fails at once without one), joins a router when
one appears, and joins the next after that one goes away. Its subscriptions carry over.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import zenoh

from cohesive.protocols import keys
from cohesive.protocols.session import NetworkOptions, open_session
from cohesive.viewer.fleet import FleetState

CAPACITY = 1 << 17
"""Samples held between two drains (about 4 s of 1000 robots' states at 33 Hz)."""
LIVELINESS_CAPACITY = 100_000
"""Above any fleet size: token history beyond a channel's size would block (see the notes)."""
RETRY_MAX_MS = 250
"""Longest wait between two tries of the endpoints [ms] (the first comes after 100 ms): a viewer
that follows trial after trial joins the next router before its twin is ready (a lockstep trial
of virtual robots starts about 0.5 s after its router and can be over in a fraction of a
second); four tries a second cost a router nothing."""


def open_watching(options: NetworkOptions) -> zenoh.Session:
    """The viewer's session: a peer that connects to ``options``' endpoints in the background
    and keeps trying; it never waits for a router. UserError when Zenoh refuses to open it
    (a --listen endpoint taken, say)."""
    settings: dict[str, object] = {
        "connect/timeout_ms": -1,  # with exit_on_failure false: keep trying, in the background
        "connect/exit_on_failure": False,
        "connect/retry": {
            "period_init_ms": 100,
            "period_max_ms": RETRY_MAX_MS,
            "period_increase_factor": 2.0,
        },
    }
    if not options.listen and not options.config_file:
        settings["listen/endpoints"] = []
    return open_session(options, "peer", settings)


class Watch:
    """What the live view is doing, said in lines (for stderr): that it waits for the fleet,
    at the first update and whenever the link goes down, and each trial as it begins. The
    loop thread calls ``update`` after each pump."""

    def __init__(self, fleet: str, where: str, say: Callable[[str], None]) -> None:
        self._waiting = f"waiting for fleet {fleet!r} on {where} …"
        self._fleet = fleet
        self._say = say
        self._linked: bool | None = None
        """None before the first update."""
        self._trial = 0

    def update(self, fleet: FleetState, linked: bool) -> None:
        """Say what changed since the last call; ``linked``: a router or peer is connected."""
        if self._linked is None or (self._linked and not linked):
            self._say(f"cohesive view: {self._waiting}")
        self._linked = linked
        fleet.waiting = "" if linked else self._waiting
        if fleet.trial != self._trial:
            self._trial = fleet.trial
            phase = f"twin {fleet.status.phase}" if fleet.status else "twin not heard yet"
            self._say(
                f"cohesive view: trial {fleet.trial} of fleet {self._fleet!r}: "
                f"{fleet.layout.size} robots, {phase}"
            )


class LiveFeed:
    """Subscribes to one fleet on ``session``; ``pump`` moves what arrived into a FleetState.
    ``close`` on every exit path. Call ``pump`` from one thread."""

    def __init__(self, session: zenoh.Session, fleet: str) -> None:
        self.key = keys.whole_fleet(fleet)
        self._session = session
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

    def linked(self) -> bool:
        """Whether the session is connected to a router or a peer now."""
        info = self._session.info
        return bool(info.routers_zid() or info.peers_zid())

    def close(self) -> None:
        """Undeclare both subscriptions."""
        self._samples.undeclare()
        self._tokens.undeclare()
