"""The agent's network edge: what it publishes and what reaches the loop.

``ZenohTransport`` declares the robot's keys on a session. Command queries go on the inbox
untouched (never decoded or acted on in a Zenoh callback, so no callback blocks another); the
loop drains the inbox on its own thread. Lockstep ticks are the exception: each is handed to
the loop's handler on the tick subscriber's own thread, which then runs the whole update, so a
step costs no hand-off between threads. ``MemoryTransport`` is the in-memory double for tests.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import zenoh

from cohesive.protocols import keys
from cohesive.protocols.messages import CommandReply, Health, RobotState, encode
from cohesive.protocols.sequence import declare_sequenced_publisher

TickHandler = Callable[[bytes], None]
"""Takes one lockstep Tick's payload."""


@dataclass(frozen=True)
class Inbound:
    """One command for the loop: the query's payload and the Zenoh query to reply to."""

    payload: bytes
    query: Any = None


class Transport(Protocol):
    """What the agent loop needs from the network."""

    inbox: queue.SimpleQueue[Inbound]

    def serve_ticks(self, handler: TickHandler) -> None:
        """From now on, call ``handler`` with every lockstep Tick's payload, on a thread of the
        transport's own."""
        ...

    def publish_state(self, state: RobotState) -> None:
        """Send this update's state; in real time it never blocks the loop."""
        ...

    def publish_health(self, health: Health) -> None:
        """Send the once-a-second health report."""
        ...

    def reply(self, item: Inbound, reply: CommandReply) -> None:
        """Answer a command query."""
        ...


class ZenohTransport:
    """The robot's keys on a Zenoh session. Close it (or use ``with``) on every exit path."""

    def __init__(self, session: zenoh.Session, fleet: str, robot_id: str, lockstep: bool) -> None:
        self.inbox: queue.SimpleQueue[Inbound] = queue.SimpleQueue()
        self._session = session
        self._tick_key = keys.twin(fleet, "tick")
        drop = zenoh.CongestionControl.DROP
        # A lockstep twin waits for every state, so one dropped under congestion would stall
        # the trial until its step timeout; the tick it answers is sent with BLOCK too.
        self._state = declare_sequenced_publisher(
            session,
            keys.robot_state(fleet, robot_id),
            zenoh.CongestionControl.BLOCK if lockstep else drop,
        )
        self._health = declare_sequenced_publisher(
            session, keys.robot_health(fleet, robot_id), drop
        )
        self._command_key = keys.robot_command(fleet, robot_id)
        self._commands = session.declare_queryable(self._command_key, self._on_query)
        self._ticks: zenoh.Subscriber[None] | None = None

    def _on_query(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        self.inbox.put(Inbound(payload, query))

    def serve_ticks(self, handler: TickHandler) -> None:
        """Subscribe to the twin's ticks; ``handler`` runs on the subscriber's thread."""
        self._ticks = self._session.declare_subscriber(
            self._tick_key, lambda sample: handler(sample.payload.to_bytes())
        )

    def publish_state(self, state: RobotState) -> None:
        """Send the state: in real time DROP under congestion, so the loop never waits; in
        lockstep BLOCK, since the twin waits for every state."""
        self._state.put(encode(state))

    def publish_health(self, health: Health) -> None:
        """Send the health report."""
        self._health.put(encode(health))

    def reply(self, item: Inbound, reply: CommandReply) -> None:
        """Answer on this robot's own key (a wildcard query gets one reply per robot) and finish
        the query (a query left open holds its caller until its timeout)."""
        item.query.reply(self._command_key, encode(reply))
        item.query.drop()

    def close(self) -> None:
        """Undeclare everything (the robot's presence is ``cohesive.agent.presence``'s)."""
        for entity in (self._ticks, self._commands, self._state, self._health):
            if entity is not None:
                entity.undeclare()

    def __enter__(self) -> ZenohTransport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class MemoryTransport:
    """An in-memory transport: records what the loop sends; tests put commands in the inbox
    and call ``tick_handler`` with ticks once ``serving`` is set."""

    inbox: queue.SimpleQueue[Inbound] = field(default_factory=queue.SimpleQueue)
    tick_handler: TickHandler | None = None
    serving: threading.Event = field(default_factory=threading.Event)
    states: list[RobotState] = field(default_factory=list)
    healths: list[Health] = field(default_factory=list)
    replies: list[CommandReply] = field(default_factory=list)

    def serve_ticks(self, handler: TickHandler) -> None:
        """Keep the handler for the test to call."""
        self.tick_handler = handler
        self.serving.set()

    def publish_state(self, state: RobotState) -> None:
        """Record the state."""
        self.states.append(state)

    def publish_health(self, health: Health) -> None:
        """Record the health report."""
        self.healths.append(health)

    def reply(self, item: Inbound, reply: CommandReply) -> None:
        """Record the reply."""
        self.replies.append(reply)
