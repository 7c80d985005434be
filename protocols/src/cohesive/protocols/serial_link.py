"""The serial link between an agent and its robot's microcontroller: frames in, frames out.

Pure: bytes in, messages out, no port. Each frame is COBS-encoded and ends with a 0x00
delimiter, so a receiver resynchronises at the next zero after any corruption. Inside:

    version u8 | type u8 | seq u16 | payload … | crc u16      (little-endian)

with CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over everything before it. The full
specification, for firmware authors, is docs/serial-protocol.md. ``decode_frame`` raises only
``FrameError``, whatever the bytes (``LinkVersionError`` for an intact frame of another version).
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass
from typing import Any, ClassVar

from cobs import cobs

LINK_VERSION = 1
"""Bumped on any incompatible change; both ends refuse other versions at the handshake."""
DELIMITER = b"\x00"
MAX_FRAME = 256
"""Longest decoded frame [bytes]; longer input is a FrameError."""

Vector3 = tuple[float, float, float]


class FrameError(ValueError):
    """Bytes that are not a valid frame: bad COBS, CRC, version, type or length."""


class LinkVersionError(FrameError):
    """An intact frame of another link version: the other end speaks ``version``."""

    def __init__(self, version: int) -> None:
        super().__init__(f"link version {version}, expected {LINK_VERSION}")
        self.version = version


@dataclass(frozen=True)
class Hello:
    """Host → MCU, first after opening the port: the link version the host speaks."""

    TYPE: ClassVar[int] = 0x01
    FORMAT: ClassVar[str] = "<B"
    version: int = LINK_VERSION


@dataclass(frozen=True)
class Capabilities:
    """MCU → host, the answer to Hello: what this robot can do."""

    TYPE: ClassVar[int] = 0x02
    FORMAT: ClassVar[str] = "<BBHff"
    version: int
    axes: int
    """Axes driven and sensed (1–3), from x."""
    watchdog_ms: int
    """The MCU stops the motors when no Velocity or Heartbeat arrives for this long [ms]."""
    max_speed: float
    """Speed limit the velocity loop enforces [m/s]."""
    force_range: float
    """Largest force the sensor reads [N]."""


@dataclass(frozen=True)
class SensorReport:
    """MCU → host, once per sensor sample (at least every δt)."""

    TYPE: ClassVar[int] = 0x10
    FORMAT: ClassVar[str] = "<I3f3fH"
    mcu_time_us: int
    """MCU clock at the sample [µs], wrapping at 2³²."""
    position: Vector3
    """Encoder displacement since power-up [m; robot frame]."""
    force: Vector3
    """Raw force-sensor reading [N; sensor frame, before tare, sign and scale]."""
    status: int
    """Status bits, see ``Status``."""

    def pack_fields(self) -> tuple[Any, ...]:
        return (self.mcu_time_us, *self.position, *self.force, self.status)

    @classmethod
    def from_fields(cls, fields: tuple[Any, ...]) -> SensorReport:
        time_us, px, py, pz, fx, fy, fz, status = fields
        return cls(time_us, (px, py, pz), (fx, fy, fz), status)


@dataclass(frozen=True)
class VelocityCommand:
    """Host → MCU: move at ``velocity`` for ``duration_us``, then hold (position target)."""

    TYPE: ClassVar[int] = 0x20
    FORMAT: ClassVar[str] = "<3fI"
    velocity: Vector3
    """[m/s; robot frame]"""
    duration_us: int
    """How long the command lasts before the robot holds [µs], from its receipt."""

    def pack_fields(self) -> tuple[Any, ...]:
        return (*self.velocity, self.duration_us)

    @classmethod
    def from_fields(cls, fields: tuple[Any, ...]) -> VelocityCommand:
        vx, vy, vz, duration = fields
        return cls((vx, vy, vz), duration)


@dataclass(frozen=True)
class Stop:
    """Host → MCU: stop now; ``emergency`` latches until a Hello re-arms the robot."""

    TYPE: ClassVar[int] = 0x21
    FORMAT: ClassVar[str] = "<?"
    emergency: bool = False


@dataclass(frozen=True)
class Heartbeat:
    """Either way: the link is alive (feeds the MCU's watchdog when there is nothing to send)."""

    TYPE: ClassVar[int] = 0x30
    FORMAT: ClassVar[str] = "<I"
    time_us: int
    """Sender's clock [µs], wrapping at 2³²."""


@dataclass(frozen=True)
class ErrorReport:
    """MCU → host: something went wrong on the robot; ``code`` from ``ErrorCode``."""

    TYPE: ClassVar[int] = 0x7F
    FORMAT: ClassVar[str] = "<B"
    code: int
    text: str = ""
    """Short UTF-8 explanation, after the code byte (at most 200 bytes)."""


class Status:
    """Bits of ``SensorReport.status``."""

    MOTORS_ENABLED = 1 << 0
    ESTOP_LATCHED = 1 << 1
    WATCHDOG_TRIPPED = 1 << 2
    SPEED_LIMITED = 1 << 3
    SENSOR_FAULT = 1 << 4


class ErrorCode:
    """Codes of ``ErrorReport``."""

    BAD_FRAME = 1
    UNSUPPORTED_VERSION = 2
    MOTOR_FAULT = 3
    SENSOR_FAULT = 4


Frame = Hello | Capabilities | SensorReport | VelocityCommand | Stop | Heartbeat | ErrorReport
_TYPES: dict[int, type[Frame]] = {
    kind.TYPE: kind
    for kind in (Hello, Capabilities, SensorReport, VelocityCommand, Stop, Heartbeat, ErrorReport)
}
_HEADER = struct.Struct("<BBH")
_CRC = struct.Struct("<H")


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data``."""
    return binascii.crc_hqx(data, 0xFFFF)


def _payload(message: Frame) -> bytes:
    if isinstance(message, ErrorReport):
        return struct.pack(message.FORMAT, message.code) + message.text.encode()[:200]
    if isinstance(message, SensorReport | VelocityCommand):
        return struct.pack(message.FORMAT, *message.pack_fields())
    if isinstance(message, Capabilities):
        m = message
        return struct.pack(m.FORMAT, m.version, m.axes, m.watchdog_ms, m.max_speed, m.force_range)
    if isinstance(message, Hello):
        return struct.pack(message.FORMAT, message.version)
    if isinstance(message, Stop):
        return struct.pack(message.FORMAT, message.emergency)
    return struct.pack(message.FORMAT, message.time_us)


def encode_frame(message: Frame, seq: int, version: int = LINK_VERSION) -> bytes:
    """The message as one COBS frame with its trailing delimiter, ready to write; ``version``
    is for emulating firmware of another link version."""
    body = _HEADER.pack(version, message.TYPE, seq & 0xFFFF) + _payload(message)
    encoded: bytes = cobs.encode(body + _CRC.pack(crc16(body)))
    return encoded + DELIMITER


def decode_frame(frame: bytes) -> tuple[int, Frame]:
    """(seq, message) from one frame without its delimiter; FrameError for anything else."""
    try:
        raw: bytes = cobs.decode(frame)
    except cobs.DecodeError as exc:
        raise FrameError(f"bad COBS: {exc}") from None
    if len(raw) < _HEADER.size + _CRC.size or len(raw) > MAX_FRAME:
        raise FrameError(f"frame of {len(raw)} bytes")
    body, (crc,) = raw[:-2], _CRC.unpack(raw[-2:])
    if crc16(body) != crc:
        raise FrameError("CRC mismatch")
    version, kind, seq = _HEADER.unpack(body[: _HEADER.size])
    if version != LINK_VERSION:
        raise LinkVersionError(version)
    message_type = _TYPES.get(kind)
    if message_type is None:
        raise FrameError(f"unknown frame type 0x{kind:02x}")
    return seq, _unpack(message_type, body[_HEADER.size :])


def _unpack(kind: type[Frame], payload: bytes) -> Frame:
    size = struct.calcsize(kind.FORMAT)
    if kind is ErrorReport:
        if len(payload) < size:
            raise FrameError("ErrorReport without a code")
        text = payload[size:].decode("utf-8", errors="replace")
        return ErrorReport(payload[0], text)
    if len(payload) != size:
        raise FrameError(f"{kind.__name__} payload of {len(payload)} bytes, expected {size}")
    fields = struct.unpack(kind.FORMAT, payload)
    if kind is SensorReport:
        return SensorReport.from_fields(fields)
    if kind is VelocityCommand:
        return VelocityCommand.from_fields(fields)
    return kind(*fields)


class FrameSplitter:
    """Cuts a byte stream into frames at each delimiter; feed it whatever the port returned.

    Stateful but pure (no I/O). Over-long garbage between delimiters is discarded and counted.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()
        self.overflows = 0

    def feed(self, data: bytes) -> list[bytes]:
        """The complete frames ``data`` finishes (without delimiters), in order."""
        self._buffer += data
        *frames, rest = bytes(self._buffer).split(DELIMITER)
        self._buffer = bytearray(rest)
        if len(self._buffer) > 2 * MAX_FRAME:
            self._buffer.clear()
            self.overflows += 1
        return [frame for frame in frames if frame]
