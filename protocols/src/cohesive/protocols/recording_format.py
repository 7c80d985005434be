"""How a message is stored in an MCAP file: msgpack payloads, verbatim, on channels whose schema
is the JSON Schema of the message's struct. The recorder (``cohesive.viewer.recording``) and a
robot's black-box log (``cohesive.agent.blackbox``) both store messages so, and one reader reads
both. Pure: no MCAP library here, so the robot side may use it without the viewer.
"""

from __future__ import annotations

import msgspec

from cohesive.protocols.messages import Message

MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"


def schema_of(kind: type[Message]) -> bytes:
    """The JSON Schema (draft 2020-12) of a message struct, as UTF-8 JSON."""
    return msgspec.json.encode(msgspec.json.schema(kind))


def schema_name(kind: type[Message]) -> str:
    """The name a recording gives the schema of ``kind``, e.g. cohesive.protocols.messages.Tick."""
    return f"{kind.__module__}.{kind.__qualname__}"
