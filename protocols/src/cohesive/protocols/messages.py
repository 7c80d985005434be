"""Message types on the network: typed, versioned msgpack structs, validated on receipt.

Every physical field states its unit and frame. ``decode`` is the only way in: a payload that is
not the expected struct, has a non-finite number or another version raises ``MessageError``,
which receivers count and drop, so that nothing malformed reaches the control law.
"""

from __future__ import annotations

import math
from typing import Any, Literal, TypeVar

import msgspec

from cohesive.protocols.names import RobotId, TrialId
from cohesive.protocols.scenario import LawKind

VERSION = 1
"""Bumped on any incompatible change; receivers drop other versions."""

Vector3 = tuple[float, float, float]


class Message(msgspec.Struct, frozen=True, kw_only=True):
    """Base of every message: carries the protocol version."""

    v: int = VERSION


class RobotState(Message, frozen=True, kw_only=True):
    """One robot's update m, published by its agent right after commanding it."""

    robot: RobotId
    step: int
    """Update index m (counts from 0 at the agent's first update)."""
    time: float
    """Agent's monotonic clock at the reading [s]."""
    position: Vector3
    """Measured displacement y_k[m] from home at the reading [m; world frame]."""
    origin: Vector3
    """Displacement when the velocity command went out; the robot moves on from here at
    ``velocity`` [m; world frame]. Equals ``position`` when no time passed (lockstep)."""
    force: Vector3
    """Force reading f_k[m] the law used, coupling included [N; world frame]."""
    velocity: Vector3
    """Velocity commanded from ``origin`` [m/s; world frame]."""
    command_time: float
    """Agent's monotonic clock when the command went out [s]."""
    hold_after: float
    """The command lasts this long after it went out; then the robot holds [s]."""
    source: Vector3 | None = None
    """Virtual-source displacement y_d[m] for a leader, None for a follower [m; world frame]."""
    law: LawKind
    running: bool
    """False while stopped or faulted (velocity is then zero)."""
    fault: str = ""
    """Why the robot is in a safe stop, empty when healthy."""


class Tick(Message, frozen=True, kw_only=True):
    """Lockstep: the twin's step m, with the sensed force for every soft robot."""

    step: int
    forces: dict[str, Vector3]
    """Robot id → spring force f_k[m] at the positions of step m [N; world frame]."""


class SenseRequest(Message, frozen=True, kw_only=True):
    """Real time: a robot's force, asked at the instant of its reading.

    A soft robot asks for its whole simulated sensor ("sensor"). A hardware robot measures its
    physical springs itself and asks only for the emulated ones ("coupling"): springs whose other
    end is a robot without hardware. That is emulated physics, not robot-to-robot communication.
    """

    robot: RobotId
    kind: Literal["sensor", "coupling"] = "sensor"
    position: Vector3
    """The robot's own measured displacement at this instant [m; world frame]."""


class SensedForce(Message, frozen=True, kw_only=True):
    """A force for one robot: its simulated sensor, or emulated coupling to virtual robots.

    ``kind = "coupling"`` is emulated physics (springs whose other end is a virtual robot),
    added to a hardware robot's measured force; it is not robot-to-robot communication.
    """

    robot: RobotId
    kind: Literal["sensor", "coupling"]
    force: Vector3
    """[N; world frame]"""
    neighbour_age: float
    """Oldest neighbour state used, relative to this reading [s]."""


class Command(Message, frozen=True, kw_only=True):
    """An operator command; the receiving robot validates it and answers a CommandReply."""

    kind: Literal["goal", "start", "stop", "set_law"]
    goal: Vector3 | None = None
    """For "goal": the virtual source's displacement to move to [m; world frame]."""
    law: LawKind | None = None
    """For "set_law"."""
    opening: bool = False
    """For "goal": the trial's own first goal, which the launcher sends. Until a robot has it,
    it refuses every other goal ("trial not started yet"), so an operator's goal is never
    silently replaced by the trial's."""


class CommandReply(Message, frozen=True, kw_only=True):
    """Whether a robot (or the twin) accepted a command, and why not."""

    robot: str
    accepted: bool
    reason: str = ""


class Health(Message, frozen=True, kw_only=True):
    """An agent's loop timing and counters over the last second."""

    robot: RobotId
    steps: int
    """Updates done so far."""
    period_mean_ms: float
    jitter_p50_ms: float
    """|actual − scheduled| start of an update, median [ms]."""
    jitter_p99_ms: float
    overruns: int
    """Updates that started a whole period or more late (then skipped to the next deadline)."""
    sensing_age_p99_ms: float
    """Time from asking for a reading to having it, 99th percentile [ms]."""
    dropped: dict[str, int]
    """Malformed messages dropped so far, per key kind."""
    fault: str = ""


class UpdateTiming(Message, frozen=True, kw_only=True):
    """When one real-time update began against its deadline. Only a robot's black-box log holds
    it (``cohesive.agent.blackbox``); it is never sent."""

    robot: RobotId
    step: int
    """The update's index m, as in the RobotState it produced."""
    deadline: float
    """When the update was due, after any skip past overruns [s; agent's monotonic clock]."""
    began: float
    """When it began [s; agent's monotonic clock]; began − deadline is its jitter."""
    running: bool
    """Whether the robot was running (only then does health count the jitter)."""


class Snapshot(Message, frozen=True, kw_only=True):
    """The whole network at one twin step; arrays are little-endian float64, n × 3, row-major,
    read with ``cohesive.protocols.snapshots.snapshot_arrays``."""

    step: int
    time: float
    """Twin clock [s] (lockstep: m·δt)."""
    positions: bytes
    """Displacements of every robot in scenario order [m; world frame]."""
    forces: bytes
    """Spring force on every robot [N; world frame]."""
    deformation: float
    """D[m] [m]."""
    source: Vector3
    """Virtual-source displacement y_d [m; world frame]."""


class TrialOffer(Message, frozen=True, kw_only=True):
    """An operator's invitation to a resident agent (``cohesive agent --config``) to run one
    trial; the agent checks it against its own limits and answers an OfferReply."""

    trial: TrialId
    """The trial's id, unique per run of ``cohesive up``; the operator's liveliness token of the
    trial is under it (``keys.trial_operator``)."""
    scenario: str
    """The scenario file's text (TOML)."""
    sha256: str
    """Hex SHA-256 of ``scenario``'s UTF-8 bytes, so a damaged text is refused."""
    clock: Literal["realtime", "lockstep"]
    law: LawKind
    duration: float
    """How long the trial runs from its opening goal [s]; then the robot stops and is idle."""
    coupling: bool = False
    """A hardware robot adds the twin's force from springs to robots without hardware."""


class OfferReply(Message, frozen=True, kw_only=True):
    """A resident agent's answer to a TrialOffer."""

    robot: RobotId
    accepted: bool
    reason: str = ""
    """Why the offer was refused."""
    differences: dict[str, str] = msgspec.field(default_factory=dict)
    """Field → how the robot's own config differs from the scenario, where its own wins."""
    carries_on: bool = False
    """Whether it finishes the trial by itself when the network goes: a hardware robot with no
    coupling whose config says ``on_network_loss = "finish"``."""


RobotPhase = Literal["idle", "ready", "running", "fault"]
"""A resident agent's state: idle between trials, ready once an offer is accepted, running
once started, fault while its robot cannot be driven."""


class RobotInfo(Message, frozen=True, kw_only=True):
    """What an agent says of itself on its info queryable (``cohesive fleet``)."""

    robot: RobotId
    host: str
    pid: int
    version: str
    """The cohesive-agent package's version."""
    protocol: int
    """The network protocol's version (``VERSION``)."""
    driver: Literal["serial", "sim"]
    port: str
    axes: int
    """Axes the robot drives (1–3)."""
    max_speed: float
    """[m/s]"""
    envelope: tuple[Vector3, Vector3]
    """Lower and upper displacement from home [m]."""
    resident: bool
    """Whether it stays between trials (``--config``) or runs one trial's scenario."""
    state: RobotPhase
    trial: str = ""
    """The trial it is in, "" when idle."""
    fault: str = ""
    health: Health | None = None
    """Its latest health report."""
    sensed_at: float = 0.0
    """Its monotonic clock at its latest sensor reading [s]."""
    now: float = 0.0
    """Its monotonic clock when it answered [s]: ``now − sensed_at`` is the sensing age."""


Phase = Literal["ready", "running", "done", "stopped", "failed"]
"""A trial's course: "stopped" is a trial ended early by a stop command or a signal."""


class TwinStatus(Message, frozen=True, kw_only=True):
    """The twin's phase, so a launcher knows when a trial has begun, ended or failed."""

    phase: Phase
    agents: list[str]
    """Robots run by agent processes."""
    virtual: list[str]
    """Robots the twin simulates."""
    steps: int
    reason: str = ""
    dropped: dict[str, int] = msgspec.field(default_factory=dict)
    faults: dict[str, str] = msgspec.field(default_factory=dict)
    """Robot id → why that robot the twin simulates stopped itself for the rest of the trial
    (its target would have left the workspace); agents report theirs in their own state."""
    lost: list[str] = msgspec.field(default_factory=list)
    """For "failed": the robots whose agents' tokens went (the agent or the network is gone)."""


class MessageError(ValueError):
    """A payload that is not a valid message of the expected type and version."""


T = TypeVar("T", bound=Message)
_decoders: dict[type[Any], msgspec.msgpack.Decoder[Any]] = {}
_encoder = msgspec.msgpack.Encoder()


def encode(message: Message) -> bytes:
    """The message as msgpack bytes."""
    return _encoder.encode(message)


def decode(payload: bytes, kind: type[T]) -> T:
    """Decode and validate ``payload`` as ``kind``; MessageError when it is not one."""
    decoder = _decoders.get(kind)
    if decoder is None:
        decoder = _decoders[kind] = msgspec.msgpack.Decoder(kind)
    try:
        message: T = decoder.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise MessageError(f"not a {kind.__name__}: {exc}") from None
    if message.v != VERSION:
        raise MessageError(f"{kind.__name__} version {message.v}, expected {VERSION}")
    if not _finite(msgspec.structs.astuple(message)):
        raise MessageError(f"{kind.__name__} with a non-finite number")
    return message


def _finite(value: Any) -> bool:
    """Whether every float in ``value`` (tuples, lists, dicts and structs, nested) is finite."""
    kind = type(value)
    if kind is float:
        return math.isfinite(value)
    if kind is tuple or kind is list:
        return all(math.isfinite(item) if type(item) is float else _finite(item) for item in value)
    if kind is dict:
        return _finite(list(value.values()))
    if isinstance(value, msgspec.Struct):
        return _finite(msgspec.structs.astuple(value))
    return True
