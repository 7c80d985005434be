"""The agent's network edge: what it publishes and what reaches its inbox.

``ZenohTransport`` declares the robot's keys on a session. Zenoh callbacks only put raw items on
the inbox (never decode or act there, so no callback blocks another); the loop drains the inbox
on its own thread. ``MemoryTransport`` is the in-memory double for tests of the loop.
"""

from __future__ import annotations

import queue
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import zenoh

from cohesive.protocols import keys
from cohesive.protocols.messages import CommandReply, Health, RobotState, encode
from cohesive.protocols.sequence import declare_sequenced_publisher

InboxKind = Literal["tick", "command"]


@dataclass(frozen=True)
class Inbound:
    """One item for the loop: a lockstep tick's payload, or a command query to answer."""

    kind: InboxKind
    payload: bytes
    query: Any = None
    """The Zenoh query to reply to (commands only)."""


class Transport(Protocol):
    """What the agent loop needs from the network."""

    inbox: queue.SimpleQueue[Inbound]

    def publish_state(self, state: RobotState) -> None:
        """Send this update's state; never blocks the loop."""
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
        drop = zenoh.CongestionControl.DROP
        self._state = declare_sequenced_publisher(session, keys.robot_state(fleet, robot_id), drop)
        self._health = declare_sequenced_publisher(
            session, keys.robot_health(fleet, robot_id), drop
        )
        self._command_key = keys.robot_command(fleet, robot_id)
        self._commands = session.declare_queryable(self._command_key, self._on_query)
        self._ticks = (
            session.declare_subscriber(keys.twin(fleet, "tick"), self._on_tick)
            if lockstep
            else None
        )
        self._token = session.liveliness().declare_token(keys.robot_alive(fleet, robot_id))

    def _on_query(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        self.inbox.put(Inbound("command", payload, query))

    def _on_tick(self, sample: zenoh.Sample) -> None:
        self.inbox.put(Inbound("tick", sample.payload.to_bytes()))

    def publish_state(self, state: RobotState) -> None:
        """Send the state (DROP under congestion: the loop never waits)."""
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
        """Undeclare everything, token last, so the twin sees the robot go."""
        for entity in (self._ticks, self._commands, self._state, self._health, self._token):
            if entity is not None:
                entity.undeclare()

    def __enter__(self) -> ZenohTransport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class MemoryTransport:
    """An in-memory transport: records what the loop sends; tests put items in the inbox."""

    inbox: queue.SimpleQueue[Inbound] = field(default_factory=queue.SimpleQueue)
    states: list[RobotState] = field(default_factory=list)
    healths: list[Health] = field(default_factory=list)
    replies: list[CommandReply] = field(default_factory=list)

    def publish_state(self, state: RobotState) -> None:
        """Record the state."""
        self.states.append(state)

    def publish_health(self, health: Health) -> None:
        """Record the health report."""
        self.healths.append(health)

    def reply(self, item: Inbound, reply: CommandReply) -> None:
        """Record the reply."""
        self.replies.append(reply)
