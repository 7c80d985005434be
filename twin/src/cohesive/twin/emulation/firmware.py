"""The microcontroller firmware of one emulated robot, speaking serial link version 2.

Pure: bytes and times in, bytes out; the emulator does the I/O. It is the reference model of
docs/serial-protocol.md, and each behaviour cites its rule there: it answers Hello with
Capabilities (H2) and another version's Hello with an Error (H3); turns velocity commands into
exact ramps of the rig's velocity loop (V1–V6), clamping their speed (V5); holds on Stop (P1),
latches an emergency stop until the next Hello (P2, P3); arms its watchdog at the first command
after a Hello and holds when it expires (W1, W2); and reports its sensors every
``report_period`` (S1–S5): the encoder since power-up, and the mean of the load cell's samples
since the previous report. Bad frames are counted and answered with an Error at most once a
second (E1). A ``FirmwareVariant`` makes it depart from one rule, as the emulator's rig asks. A
new ``Firmware`` for the same robot is its MCU restarted (R1). One thread calls it.
"""

from __future__ import annotations

import math

import numpy as np

from cohesive.protocols.hardware import FirmwareVariant, Hardware
from cohesive.protocols.serial_link import (
    Axes,
    Capabilities,
    ErrorCode,
    ErrorReport,
    ForceUnit,
    Frame,
    FrameError,
    FrameSplitter,
    Heartbeat,
    Hello,
    SensorReport,
    Status,
    Stop,
    VelocityCommand,
    asked_version,
    decode_frame,
    encode_frame,
)
from cohesive.twin.emulation.physics import RigPhysics

ERROR_INTERVAL = 1.0
"""Seconds between two Error reports of one rate-limited code (E1)."""
SPEED_TOLERANCE = 2.0**-20
"""A speed within this fraction above the limit is not clamped: f32 rounding of a command
sent exactly at the limit (V5)."""
_AXIS_BITS = {"x": Axes.X, "y": Axes.Y, "z": Axes.Z}


def _vector(values: np.ndarray) -> tuple[float, float, float]:
    return (float(values[0]), float(values[1]), float(values[2]))


def axis_mask(axes: str) -> int:
    """The Capabilities axis mask of axes named "x", "xy", …"""
    return sum(_AXIS_BITS[axis] for axis in axes)


class Firmware:
    """Robot ``index`` of ``physics``, powered up where the robot is now; ``sensor_gain`` is
    the configured sign × scale, so that the host's conversion of the raw reading gives back
    newtons; ``boot_id`` is this power-up's (non-zero)."""

    def __init__(
        self,
        index: int,
        physics: RigPhysics,
        sensor_gain: float,
        variant: FirmwareVariant | None = None,
        boot_id: int = 1,
    ) -> None:
        self.index = index
        self.physics = physics
        self.hardware: Hardware = physics.hardware
        self.sensor_gain = sensor_gain
        self.variant = variant or FirmwareVariant()
        self.version = self.variant.link_version
        self.boot_id = boot_id
        mask = axis_mask(self.variant.axes)
        self._mask = mask
        self._axes = np.array([bool(mask & bit) for bit in (Axes.X, Axes.Y, Axes.Z)])
        self._origin = physics.encoder()[index].copy()
        """The encoder at power-up [m]: positions are reported from it."""
        self.bad_frames = 0
        """Frames dropped for bad COBS, CRC, version, type or length."""
        self.refused = 0
        """Velocity commands refused (V4, V7)."""
        self.commands = 0
        """Velocity commands executed."""
        self.first_command_at: float | None = None
        """When the first command was executed [s; physics time]."""
        self.stops = 0
        """Stop frames received (emergency or not)."""
        self._splitter = FrameSplitter()
        self._seq = 0
        self.fed_at = physics.time
        """When a command or heartbeat last fed the watchdog [s; physics time]."""
        self.watchdog_tripped = True
        """Whether the watchdog is unarmed and the robot holds (from power-up, and each Hello,
        to the next command; after an expiry)."""
        self._hello = False
        self._estop = False
        self._limited_until = -math.inf
        """When the clamped command under way ends [s; physics time]."""
        self._next_report = 0.0
        self._last_error: dict[int, float] = {}
        self._force_sum = np.zeros(3)
        self._force_samples = 0

    def _frame(self, message: Frame) -> bytes:
        data = encode_frame(message, self._seq, self.version)
        self._seq = (self._seq + 1) & 0xFFFF
        return data

    def _error(self, code: int, text: str, time: float) -> bytes:
        """An Error of ``code``, unless one went out less than ERROR_INTERVAL ago (E1)."""
        if time - self._last_error.get(code, -math.inf) < ERROR_INTERVAL:
            return b""
        self._last_error[code] = time
        return self._frame(ErrorReport(code, text))

    def receive(self, data: bytes, time: float) -> bytes:
        """Handle bytes from the host that arrived at physics ``time`` [s]; returns replies."""
        out = b""
        overflows = self._splitter.overflows
        frames = self._splitter.feed(data)
        if self._splitter.overflows != overflows:  # F3: an overlong frame
            self.bad_frames += self._splitter.overflows - overflows
            out += self._error(ErrorCode.BAD_FRAME, "overlong frame dropped", time)
        for raw in frames:
            asked = asked_version(raw) if self.version == _CURRENT else None
            if asked is not None and asked != self.version:  # H3: another version's Hello
                text = f"speaks {self.version}"
                out += self._frame(ErrorReport(ErrorCode.UNSUPPORTED_VERSION, text))
                continue
            try:
                _, message = decode_frame(raw) if self.version == _CURRENT else _foreign(raw)
            except FrameError as exc:
                self.bad_frames += 1
                out += self._error(ErrorCode.BAD_FRAME, f"bad frame dropped: {exc}", time)
                continue
            out += self._handle(message, time)
        return out

    def capabilities(self) -> Capabilities:
        """What this firmware says of itself (C1)."""
        hw = self.hardware
        unit = ForceUnit.NEWTON if self.sensor_gain == 1.0 else ForceUnit.RAW
        force_range = hw.force_range / abs(self.sensor_gain)
        return Capabilities(
            version=self.version,
            axes=self._mask,
            watchdog_ms=round(hw.watchdog * 1e3),
            report_period_us=round(hw.report_period * 1e6),
            loop_rate_hz=round(hw.loop_rate),
            max_speed=hw.max_speed,
            encoder_resolution=hw.encoder_resolution,
            force_range=force_range,
            force_unit=unit,
            force_sign=0,
            boot_id=self.boot_id,
        )

    def _handle(self, message: Frame, time: float) -> bytes:
        if isinstance(message, Hello):
            self._hello = True
            self._estop = False  # H5: a Hello re-arms after an emergency stop
            self.physics.enabled[self.index] = True
            self.physics.hold(self.index, time)
            self._limited_until = -math.inf  # S5: no command under way, none clamped
            self.watchdog_tripped = True  # W1: armed again by the next command only
            return self._frame(self.capabilities())
        if isinstance(message, VelocityCommand):
            return self._command(message, time)
        if isinstance(message, Stop):
            self.stops += 1
            self.physics.hold(self.index, time)
            self._limited_until = -math.inf
            if message.mode != Stop.HOLD:  # P2, P3: any other value is an emergency stop
                self._estop = True
                self.physics.enabled[self.index] = False
        elif isinstance(message, Heartbeat) and not self.watchdog_tripped:
            self.fed_at = time
        return b""

    def _command(self, message: VelocityCommand, time: float) -> bytes:
        """V1–V7: a ramp from the current reference, or a refusal."""
        if not self._hello or self._estop:
            self.refused += 1
            why = "emergency stop latched" if self._estop else "no Hello since power-up"
            return self._error(ErrorCode.COMMAND_REFUSED, f"command refused: {why}", time)
        velocity = np.array(message.velocity, dtype=np.float64)
        if not np.all(np.isfinite(velocity)):
            self.refused += 1
            self.physics.hold(self.index, time)
            self._limited_until = -math.inf
            return self._error(ErrorCode.COMMAND_REFUSED, "command refused: not finite", time)
        velocity = np.where(self._axes, velocity, 0.0)
        duration = message.duration_us * 1e-6
        speed = float(np.linalg.norm(velocity))
        limit = self.hardware.max_speed
        if speed > limit * (1.0 + SPEED_TOLERANCE):
            velocity *= limit / speed
            self._limited_until = time + duration
        else:
            self._limited_until = -math.inf
        self.physics.command(self.index, velocity, duration, time)
        self.fed_at = time
        self.watchdog_tripped = False
        self.commands += 1
        if self.first_command_at is None:
            self.first_command_at = time
        return b""

    def tick(self, time: float, clock_us: int, encoder: np.ndarray, load_cell: np.ndarray) -> bytes:
        """Once per loop step, after the physics at ``time`` [s]: the watchdog, and a sensor
        report stamped ``clock_us`` (the MCU's own clock, µs) when one is due. ``encoder`` and
        ``load_cell`` are this robot's readings [m, N]."""
        if not self.watchdog_tripped and time - self.fed_at > self.hardware.watchdog:
            self.watchdog_tripped = True  # W2: hold, motors powered
            self.physics.hold(self.index, time)
            self._limited_until = -math.inf
        self._force_sum += load_cell
        self._force_samples += 1
        if time + 1e-9 < self._next_report:
            return b""
        force = np.where(self._axes, self._force_sum / self._force_samples, 0.0)
        self._force_sum = np.zeros(3)
        self._force_samples = 0
        self._next_report = max(self._next_report + self.hardware.report_period, time)
        return self._frame(self._report(time, clock_us, encoder, force))

    def _report(
        self, time: float, clock_us: int, encoder: np.ndarray, force: np.ndarray
    ) -> SensorReport:
        status = Status.MOTORS_ENABLED if self.physics.enabled[self.index] else 0
        if self._estop:
            status |= Status.ESTOP_LATCHED
        if self.watchdog_tripped:
            status |= Status.WATCHDOG_TRIPPED
        if time < self._limited_until:
            status |= Status.SPEED_LIMITED
        if not self._hello:
            status |= Status.NO_HELLO
        if np.any(np.abs(force) >= self.hardware.force_range):
            status |= Status.FORCE_SATURATED
        position = np.where(self._axes, encoder - self._origin, 0.0)
        raw = force / self.sensor_gain
        return SensorReport(clock_us & 0xFFFFFFFF, _vector(position), _vector(raw), status)


_CURRENT = FirmwareVariant().link_version


def _foreign(raw: bytes) -> tuple[int, Frame]:
    """A firmware of another version decodes no frame of this one's (it drops all of them)."""
    decode_frame(raw)
    raise FrameError("a frame of another link version")
