"""The serial link between an agent and its robot's microcontroller: frames in, frames out.

Pure: bytes in, messages out, no port. Each frame is COBS-encoded and ends with a 0x00
delimiter, so a receiver resynchronises at the next zero after any corruption. Inside:

    version u8 | type u8 | seq u16 | payload … | crc u16      (little-endian)

with CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over everything before it. The header's
version is the sender's link version. The normative specification, for firmware authors, is
docs/serial-protocol.md; rules are cited by number (F1, H3, …). ``decode_frame`` raises only
``FrameError``, whatever the bytes (``LinkVersionError`` for an intact frame of another version).
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass
from typing import Any, ClassVar

from cobs import cobs

LINK_VERSION = 2
"""Bumped on any incompatible change; both ends refuse other versions at the handshake (H4)."""
DELIMITER = b"\x00"
MAX_FRAME = 256
"""Longest decoded frame a receiver accepts [bytes] (F3); longer input is a FrameError."""
MAX_ENCODED = MAX_FRAME + 2
"""Longest COBS encoding of a MAX_FRAME frame [bytes]: the splitter drops longer runs."""
ERROR_TEXT = 200
"""Most UTF-8 bytes of an Error's text."""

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
    """Host → MCU, first after opening the port (H1): the link version the host speaks, the
    trial's update period and how often the host sends something when idle."""

    TYPE: ClassVar[int] = 0x01
    FORMAT: ClassVar[str] = "<BIH"
    version: int = LINK_VERSION
    dt_us: int = 30_000
    """The host's update period δt [µs]."""
    heartbeat_ms: int = 30
    """The host sends a frame at least this often [ms], a Heartbeat when it has nothing else."""


class Axes:
    """Bits of ``Capabilities.axes``."""

    X = 1 << 0
    Y = 1 << 1
    Z = 1 << 2
    ALL = X | Y | Z


class ForceUnit:
    """Values of ``Capabilities.force_unit``."""

    NEWTON = 0
    RAW = 1
    """The sensor's own unit: the host applies its configured force_scale [N per unit]."""


@dataclass(frozen=True)
class Capabilities:
    """MCU → host, the answer to Hello: what this robot can do (C1)."""

    TYPE: ClassVar[int] = 0x02
    FORMAT: ClassVar[str] = "<BBHIHfffBbI"
    version: int
    axes: int
    """Axis mask: bit 0 x, bit 1 y, bit 2 z (``Axes``); the axes driven and sensed."""
    watchdog_ms: int
    """The MCU holds when no Velocity or Heartbeat arrives for this long, once armed [ms]."""
    report_period_us: int
    """The longest time between two sensor reports [µs]."""
    loop_rate_hz: int
    """The velocity loop's rate [Hz]."""
    max_speed: float
    """Speed limit on the norm of a commanded velocity [m/s]."""
    encoder_resolution: float
    """Distance per encoder count [m]."""
    force_range: float
    """Largest force magnitude the sensor reads, per axis [force_unit]."""
    force_unit: int
    """``ForceUnit``: newtons, or the sensor's raw unit."""
    force_sign: int
    """+1: forces follow the document's sign convention (S4); −1: the opposite; 0: unknown to
    the firmware (the robot's configured force_sign decides)."""
    boot_id: int
    """Non-zero, fixed from one power-up to the next reset, different after it (R1)."""


@dataclass(frozen=True)
class SensorReport:
    """MCU → host, every report period at most (S1)."""

    TYPE: ClassVar[int] = 0x10
    FORMAT: ClassVar[str] = "<I3f3fH"
    mcu_time_us: int
    """MCU clock when the encoder was read, the end of the force's averaging window [µs],
    wrapping at 2³²."""
    position: Vector3
    """Encoder displacement since power-up [m; robot frame]."""
    force: Vector3
    """Mean load-cell reading over the window [force_unit; sensor frame, before tare]."""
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
    """How long the command lasts before the robot holds [µs], from its receipt (V1)."""

    def pack_fields(self) -> tuple[Any, ...]:
        return (*self.velocity, self.duration_us)

    @classmethod
    def from_fields(cls, fields: tuple[Any, ...]) -> VelocityCommand:
        vx, vy, vz, duration = fields
        return cls((vx, vy, vz), duration)


@dataclass(frozen=True)
class Stop:
    """Host → MCU: ``HOLD`` holds where the robot is, motors powered (P1); any other mode is an
    emergency stop, motors off, latched until a Hello (P2, P3)."""

    TYPE: ClassVar[int] = 0x21
    FORMAT: ClassVar[str] = "<B"
    HOLD: ClassVar[int] = 0
    EMERGENCY: ClassVar[int] = 1
    mode: int = HOLD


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
    """Short UTF-8 explanation, after the code byte (at most ERROR_TEXT bytes)."""


class Status:
    """Bits of ``SensorReport.status`` (S5); the others are reserved, sent as 0."""

    MOTORS_ENABLED = 1 << 0
    """The velocity loop drives the motors (moving or holding); clear after an e-stop."""
    ESTOP_LATCHED = 1 << 1
    WATCHDOG_TRIPPED = 1 << 2
    """Not armed: from power-up and each Hello until a command, and after an expiry."""
    SPEED_LIMITED = 1 << 3
    """The command under way was clamped to the speed limit."""
    SENSOR_FAULT = 1 << 4
    NO_HELLO = 1 << 5
    """No Hello since power-up: set in every report after a reset until the host's Hello."""
    FORCE_SATURATED = 1 << 6
    """An axis of the force reading is at ±force_range."""
    DEFINED = (1 << 7) - 1


class ErrorCode:
    """Codes of ``ErrorReport``."""

    BAD_FRAME = 1
    UNSUPPORTED_VERSION = 2
    MOTOR_FAULT = 3
    SENSOR_FAULT = 4
    COMMAND_REFUSED = 5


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
        return struct.pack(message.FORMAT, message.code) + message.text.encode()[:ERROR_TEXT]
    if isinstance(message, SensorReport | VelocityCommand):
        return struct.pack(message.FORMAT, *message.pack_fields())
    if isinstance(message, Capabilities):
        m = message
        return struct.pack(
            m.FORMAT, m.version, m.axes, m.watchdog_ms, m.report_period_us, m.loop_rate_hz,
            m.max_speed, m.encoder_resolution, m.force_range, m.force_unit, m.force_sign,
            m.boot_id,
        )  # fmt: skip
    if isinstance(message, Hello):
        return struct.pack(message.FORMAT, message.version, message.dt_us, message.heartbeat_ms)
    if isinstance(message, Stop):
        return struct.pack(message.FORMAT, message.mode)
    return struct.pack(message.FORMAT, message.time_us)


def encode_body(body: bytes) -> bytes:
    """Any header and payload bytes as one COBS frame with CRC and delimiter (for tests and the
    conformance tool, which send frames no encoder would make)."""
    encoded: bytes = cobs.encode(body + _CRC.pack(crc16(body)))
    return encoded + DELIMITER


def encode_frame(message: Frame, seq: int, version: int = LINK_VERSION) -> bytes:
    """The message as one COBS frame with its trailing delimiter, ready to write; ``version``
    is for emulating an end of another link version."""
    return encode_body(_HEADER.pack(version, message.TYPE, seq & 0xFFFF) + _payload(message))


def asked_version(frame: bytes) -> int | None:
    """The version a Hello asks for, from any intact frame of type 0x01 with a payload
    (without delimiter), whatever its header version and length (H3); None for anything else."""
    try:
        raw: bytes = cobs.decode(frame)
    except cobs.DecodeError:
        return None
    if len(raw) <= _HEADER.size + _CRC.size or crc16(raw[:-2]) != _CRC.unpack(raw[-2:])[0]:
        return None
    return raw[_HEADER.size] if raw[1] == Hello.TYPE else None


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
        if len(payload) < size or len(payload) > size + ERROR_TEXT:
            raise FrameError(f"ErrorReport payload of {len(payload)} bytes")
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

    Stateful but pure (no I/O). ``leading_partial``: the bytes before the first delimiter are
    the tail of a frame sent before the port was opened, and are discarded uncounted (F4). A
    run of more than MAX_ENCODED bytes without a delimiter is discarded up to the next one and
    counted in ``overflows`` (F3).
    """

    def __init__(self, leading_partial: bool = False) -> None:
        self._buffer = bytearray()
        self._skipping = leading_partial
        self._overflowed = False
        self.overflows = 0
        self.partial = 0
        """Bytes discarded as a leading partial frame."""

    def feed(self, data: bytes) -> list[bytes]:
        """The complete frames ``data`` finishes (without delimiters), in order."""
        self._buffer += data
        *frames, rest = bytes(self._buffer).split(DELIMITER)
        self._buffer = bytearray(rest)
        if frames and self._skipping:
            self._skipping = False
            self.partial += len(frames.pop(0))
        if frames and self._overflowed:
            self._overflowed = False
            frames.pop(0)
        if len(self._buffer) > MAX_ENCODED:
            self._buffer.clear()
            if not self._overflowed and not self._skipping:
                self.overflows += 1
            self._overflowed = not self._skipping
        kept = [frame for frame in frames if len(frame) <= MAX_ENCODED]
        self.overflows += len(frames) - len(kept)
        return [frame for frame in kept if frame]
