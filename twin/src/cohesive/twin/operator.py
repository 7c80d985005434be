"""Operator commands over the network: send a Command to every robot (and the twin), collect
each one's validated reply. Commands are queries, so the operator learns who refused and why."""

from __future__ import annotations

import zenoh

from cohesive.protocols import keys
from cohesive.protocols.messages import Command, CommandReply, MessageError, decode, encode

REPLY_TIMEOUT = 2.0
"""Seconds to wait for every robot's reply [s]."""


def send(
    session: zenoh.Session, fleet: str, command: Command, *, twin: bool = True
) -> list[CommandReply]:
    """Send ``command`` to every robot of ``fleet`` (and the twin); the replies received."""
    targets = [keys.every_robot(fleet, "command")]
    if twin:
        targets.append(keys.twin(fleet, "command"))
    replies: list[CommandReply] = []
    for target in targets:
        for reply in session.get(
            target,
            payload=encode(command),
            timeout=REPLY_TIMEOUT,
            consolidation=zenoh.ConsolidationMode.NONE,
            handler=zenoh.handlers.FifoChannel(100_000),
        ):
            if reply.ok is None:
                continue
            try:
                replies.append(decode(reply.ok.payload.to_bytes(), CommandReply))
            except MessageError:
                continue
    return replies
