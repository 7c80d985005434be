"""The microcontroller firmware of one emulated robot, speaking the serial link protocol.

Pure: bytes and times in, bytes out; the emulator does the I/O. It answers Hello with
Capabilities, turns velocity commands into ramps of the rig's velocity loop, holds on Stop,
latches an emergency stop until the next Hello, stops the robot when the watchdog expires (and
holds it from power-up until the first command), and reports its sensors every
``report_period``: the encoder since power-up, and the mean of the load cell's samples since the
previous report (oversampling, as firmware does to beat the ADC's noise). Bad frames are counted
and answered with an Error at most once a second. A new ``Firmware`` for the same robot is its
MCU restarted. One thread calls it.
"""

from __future__ import annotations

import numpy as np

from cohesive.protocols.hardware import Hardware
from cohesive.protocols.serial_link import (
    LINK_VERSION,
    Capabilities,
    ErrorCode,
    ErrorReport,
    Frame,
    FrameError,
    FrameSplitter,
    Heartbeat,
    Hello,
    SensorReport,
    Status,
    Stop,
    VelocityCommand,
    decode_frame,
    encode_frame,
)
from cohesive.twin.emulation.physics import RigPhysics

ERROR_INTERVAL = 1.0
"""Seconds between two Error reports about bad frames."""


def _vector(values: np.ndarray) -> tuple[float, float, float]:
    return (float(values[0]), float(values[1]), float(values[2]))


class Firmware:
    """Robot ``index`` of ``physics``, powered up where the robot is now; ``sensor_gain`` is
    the configured sign × scale, so that the host's conversion of the raw reading gives back
    newtons. ``version`` is the link version it speaks (another one emulates incompatible
    firmware: it understands no frame of ours, and its own frames carry its version)."""

    def __init__(
        self, index: int, physics: RigPhysics, sensor_gain: float, version: int = LINK_VERSION
    ) -> None:
        self.index = index
        self.physics = physics
        self.hardware: Hardware = physics.hardware
        self.sensor_gain = sensor_gain
        self.version = version
        self._origin = physics.encoder()[index].copy()
        """The encoder at power-up [m]: positions are reported from it."""
        self.bad_frames = 0
        """Frames dropped for bad COBS, CRC, version, type or length."""
        self.commands = 0
        """Velocity commands executed."""
        self.stops = 0
        """Stop frames received (emergency or not)."""
        self._splitter = FrameSplitter()
        self._seq = 0
        self.fed_at = physics.time
        """When a command or heartbeat last fed the watchdog [s; physics time]."""
        self.watchdog_tripped = True
        """Whether the motors hold for want of a command (from power-up to the first one)."""
        self._estop = False
        self._next_report = 0.0
        self._last_error = -ERROR_INTERVAL
        self._force_sum = np.zeros(3)
        self._force_samples = 0

    def _frame(self, message: Frame) -> bytes:
        data = encode_frame(message, self._seq, self.version)
        self._seq = (self._seq + 1) & 0xFFFF
        return data

    def receive(self, data: bytes, time: float) -> bytes:
        """Handle bytes from the host that arrived at physics ``time`` [s]; returns replies."""
        out = b""
        for raw in self._splitter.feed(data):
            try:
                _, message = decode_frame(raw)
            except FrameError:
                self.bad_frames += 1
                if time - self._last_error >= ERROR_INTERVAL:
                    self._last_error = time
                    out += self._frame(ErrorReport(ErrorCode.BAD_FRAME, "bad frame dropped"))
                continue
            out += self._handle(message, time)
        return out

    def _handle(self, message: Frame, time: float) -> bytes:
        hw = self.hardware
        if isinstance(message, Hello):
            if message.version != self.version:
                return self._frame(
                    ErrorReport(ErrorCode.UNSUPPORTED_VERSION, f"speaks {self.version}")
                )
            self._estop = False
            self.physics.enabled[self.index] = True
            self.fed_at = time
            return self._frame(
                Capabilities(
                    self.version, 3, round(hw.watchdog * 1e3), hw.max_speed, hw.force_range
                )
            )
        if isinstance(message, VelocityCommand):
            self.fed_at = time
            self.watchdog_tripped = False
            if not self._estop:
                velocity = np.array(message.velocity, dtype=np.float64)
                self.physics.command(self.index, velocity, message.duration_us * 1e-6, time)
                self.commands += 1
        elif isinstance(message, Stop):
            self.stops += 1
            self.physics.hold(self.index, time)
            if message.emergency:
                self._estop = True
                self.physics.enabled[self.index] = False
        elif isinstance(message, Heartbeat):
            self.fed_at = time
        return b""

    def tick(self, time: float, clock_us: int, encoder: np.ndarray, load_cell: np.ndarray) -> bytes:
        """Once per loop step, after the physics at ``time`` [s]: the watchdog, and a sensor
        report stamped ``clock_us`` (the MCU's own clock, µs) when one is due. ``encoder`` and
        ``load_cell`` are this robot's readings [m, N]."""
        if not self.watchdog_tripped and time - self.fed_at > self.hardware.watchdog:
            self.watchdog_tripped = True
            self.physics.hold(self.index, time)
        self._force_sum += load_cell
        self._force_samples += 1
        if time + 1e-9 < self._next_report:
            return b""
        force = self._force_sum / self._force_samples
        self._force_sum = np.zeros(3)
        self._force_samples = 0
        self._next_report = max(self._next_report + self.hardware.report_period, time)
        status = Status.MOTORS_ENABLED if self.physics.enabled[self.index] else 0
        if self._estop:
            status |= Status.ESTOP_LATCHED
        if self.watchdog_tripped:
            status |= Status.WATCHDOG_TRIPPED
        if self.physics.limited[self.index]:
            status |= Status.SPEED_LIMITED
        position = _vector(encoder - self._origin)
        report = SensorReport(
            clock_us & 0xFFFFFFFF, position, _vector(force / self.sensor_gain), status
        )
        return self._frame(report)
