"""The live Foxglove bridge: a fleet's messages as JSON channels of a ``foxglove.Context``, which
the foxglove-sdk's WebSocket server serves to the Foxglove app.

| topic | schema | carries |
| --- | --- | --- |
| /foxglove/scene | foxglove.SceneUpdate (official) | robots, object and source, per snapshot |
| /deformation | cohesive.viewer.foxglove_bridge.Deformation | D per snapshot [m], twin time [s] |
| cohesive/<fleet>/robot/<id>/state, …/health | the message struct's | each RobotState, Health |
| cohesive/<fleet>/twin/status | cohesive.protocols.messages.TwinStatus | the trial's phase |

With a scenario, every robot's state and health channel and the twin's status are advertised
from the start; other keys' channels appear with their first message. Nothing is decoded for a
channel no client watches. Malformed messages are counted and dropped. ``Subscription`` only
subscribes (``cohesive/<fleet>/**``, a ring channel and no callback, so a slow bridge never
holds up the trial). Threading: one thread calls ``pump`` and ``receive``; the SDK sends from
its own threads.
"""

from __future__ import annotations

import time
from typing import Any

import foxglove
import msgspec
import numpy as np
import zenoh

from cohesive.protocols import keys
from cohesive.protocols.messages import (
    Health,
    Message,
    MessageError,
    RobotState,
    Snapshot,
    TwinStatus,
    decode,
)
from cohesive.protocols.recording_format import SCHEMA_ENCODING, schema_name
from cohesive.protocols.snapshots import snapshot_arrays
from cohesive.viewer import foxglove_scene
from cohesive.viewer.scene import Layout, row_layout

DEFORMATION_TOPIC = "/deformation"
FORWARDED: tuple[type[Message], ...] = (RobotState, Health, TwinStatus)
"""Message types passed on as JSON, one channel per key."""
CAPACITY = 1 << 17
"""Samples held between two drains (about 4 s of 1000 robots' states at 33 Hz)."""


class Deformation(msgspec.Struct, frozen=True, kw_only=True):
    """D(t): the object's deformation at one twin step."""

    step: int
    time: float
    """Twin clock [s]."""
    deformation: float
    """D[m] [m]."""


def object_schema(kind: type[msgspec.Struct]) -> bytes:
    """The JSON Schema (draft 2020-12) of a struct with the struct itself at the top level (an
    object, as Foxglove reads it; msgspec puts a ``$ref`` there), as UTF-8 JSON."""
    schema = msgspec.json.schema(kind)
    definitions = schema["$defs"]
    top = definitions[schema["$ref"].rsplit("/", 1)[1]]
    return msgspec.json.encode(
        {"$schema": "https://json-schema.org/draft/2020-12/schema", **top, "$defs": definitions}
    )


def json_channel(
    context: foxglove.Context, topic: str, name: str, schema: bytes
) -> foxglove.Channel:
    """A channel of JSON messages with a JSON Schema, on ``context``."""
    described = foxglove.Schema(name=name, encoding=SCHEMA_ENCODING, data=schema)
    return foxglove.Channel(topic, message_encoding="json", schema=described, context=context)


class Bridge:
    """Turns a fleet's samples into messages on ``context``'s channels.

    Robots stand at the layout's homes plus their displacement; without a layout (no scenario)
    they are laid in a row as long as the snapshots.
    """

    def __init__(self, context: foxglove.Context, fleet: str, layout: Layout | None) -> None:
        self._context = context
        self.layout = layout or row_layout(0)
        self.scene = json_channel(
            context, foxglove_scene.TOPIC, foxglove_scene.SCHEMA_NAME, foxglove_scene.schema()
        )
        self.deformation = json_channel(
            context,
            DEFORMATION_TOPIC,
            f"{Deformation.__module__}.{Deformation.__qualname__}",
            object_schema(Deformation),
        )
        self._channels: dict[str, foxglove.Channel] = {}
        if self.layout.known:
            for robot_id in self.layout.ids:
                self._channel(keys.robot_state(fleet, robot_id), RobotState)
                self._channel(keys.robot_health(fleet, robot_id), Health)
            self._channel(keys.twin(fleet, "status"), TwinStatus)
        self.received = 0
        self.dropped = 0
        """Malformed messages, or snapshots that do not fit the layout."""
        self.scenes = 0
        """Scenes sent to a client."""

    def receive(self, key: str, payload: bytes, log_time: int, publish_time: int) -> None:
        """Take one sample; times [ns since the Unix epoch]: receipt, and the sender's stamp
        (the scene's timestamp)."""
        self.received += 1
        kind = keys.message_type(key)
        try:
            if kind is Snapshot:
                self._snapshot(decode(payload, Snapshot), log_time, publish_time)
            elif kind is not None and kind in FORWARDED:
                self._forward(key, kind, payload, log_time)
        except MessageError:
            self.dropped += 1

    def _channel(self, key: str, kind: type[Message]) -> foxglove.Channel:
        """The channel of ``key``, made on first use."""
        channel = self._channels.get(key)
        if channel is None:
            channel = self._channels[key] = json_channel(
                self._context, key, schema_name(kind), object_schema(kind)
            )
        return channel

    def _forward(self, key: str, kind: type[Message], payload: bytes, log_time: int) -> None:
        channel = self._channel(key, kind)
        if not channel.has_sinks():
            return
        message = decode(payload, kind)
        if isinstance(message, RobotState | Health) and message.robot != keys.robot_of(key):
            raise MessageError(f"{key} carries robot {message.robot}")
        channel.log(msgspec.json.encode(message), log_time=log_time)

    def _snapshot(self, snapshot: Snapshot, log_time: int, publish_time: int) -> None:
        arrays = snapshot_arrays(snapshot, self.layout.size if self.layout.known else None)
        if arrays.robots != self.layout.size:
            self.layout = row_layout(arrays.robots)
        if self.scene.has_sinks():
            scene = foxglove_scene.layout_scene(
                self.layout, arrays.positions, np.array(snapshot.source), publish_time
            )
            self.scene.log(scene, log_time=log_time)
            self.scenes += 1
        if self.deformation.has_sinks():
            point = Deformation(
                step=snapshot.step, time=snapshot.time, deformation=snapshot.deformation
            )
            self.deformation.log(msgspec.json.encode(point), log_time=log_time)


class Subscription:
    """The fleet's samples on ``session``, held in a ring channel until ``pump``; ``close`` on
    every exit path."""

    def __init__(self, session: zenoh.Session, fleet: str) -> None:
        self.key = keys.whole_fleet(fleet)
        self._samples: Any = session.declare_subscriber(
            self.key, zenoh.handlers.RingChannel(CAPACITY)
        )

    def pump(self, bridge: Bridge, limit: int = CAPACITY) -> int:
        """Hand what arrived since the last call (at most ``limit`` samples) to ``bridge``;
        returns the samples taken."""
        taken = 0
        while taken < limit and (sample := self._samples.try_recv()) is not None:
            taken += 1
            log_time = time.time_ns()
            stamp = sample.timestamp
            publish_time = log_time if stamp is None else stamp.get_time_as_ntp64().as_nanos()
            bridge.receive(str(sample.key_expr), sample.payload.to_bytes(), log_time, publish_time)
        return taken

    def close(self) -> None:
        """Undeclare the subscription."""
        self._samples.undeclare()
