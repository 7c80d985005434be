"""The serial driver: a robot's microcontroller over the serial link (pyserial).

A reader thread owns the port: it opens it with ``serial.serial_for_url`` (``/dev/tty…``,
``socket://host:port``, ``loop://``), says Hello, waits for Capabilities, and then keeps the
latest sensor report. When the port fails or vanishes it closes it and reopens it with
exponential backoff; frames that fail their CRC or framing are counted and skipped. The loop's
thread calls ``read`` and ``command``; only a read that finds the latest report too old waits,
at most ``FRESH_WAIT``, for the next.

The force is tared at the first connection (the object is then undeformed) and converted with
the robot's ``force_sign`` and ``force_scale``. A reading carries a fault, so the loop stops the
robot at once, when the link is down or the latest report is older than ``report_timeout``.
"""

from __future__ import annotations

import contextlib
import threading
from collections import Counter
from dataclasses import dataclass

import numpy as np
import serial

from cohesive.agent.clock import Clock
from cohesive.agent.drivers import Array, ConnectedOnEnter, ForceSource, Reading
from cohesive.agent.motion import Motion
from cohesive.protocols.errors import UserError
from cohesive.protocols.serial_link import (
    Capabilities,
    ErrorReport,
    Frame,
    FrameError,
    FrameSplitter,
    Hello,
    SensorReport,
    Status,
    Stop,
    VelocityCommand,
    decode_frame,
    encode_frame,
)

CONNECT_TIMEOUT = 5.0
"""Seconds ``connect`` waits for the first handshake and tare."""
HANDSHAKE_TIMEOUT = 0.5
"""Seconds to wait for Capabilities after each Hello."""
TARE_SAMPLES = 20
"""Sensor reports averaged for the tare."""
BACKOFF_FIRST = 0.05
BACKOFF_MAX = 1.0
"""Reconnection waits [s]: doubling from the first to the largest."""
MAX_DURATION_US = 0xFFFFFFFF
"""The longest duration a velocity command carries [µs]."""
FRESH_WAIT = 0.003
"""Seconds ``read`` waits for a fresh report when the latest is too old: when this process was
the one that stalled, the next report is already on its way."""
CLOCK_DRIFT = 1e-4
"""How fast the MCU-to-host clock offset estimate may rise [s/s] (crystals drift ~50 ppm)."""


class SerialLinkError(UserError):
    """The port cannot be opened or the microcontroller does not answer at start."""


@dataclass(frozen=True)
class LinkConfig:
    """How to reach one robot and read its sensor."""

    url: str
    """A pyserial URL or device path."""
    baud: int = 115200
    force_gain: float = 1.0
    """Newtons per raw sensor unit, with the sensor's sign (the robot's force_sign × scale)."""
    report_timeout: float = 0.0225
    """A reading whose latest report is older than this [s] is a fault; the agent uses
    0.75 δt, so that a silent robot is stopped within 2 δt."""


class _SampleClock:
    """Maps the MCU's µs clock (wrapping at 2³²) onto the host clock: the offset is the
    smallest (receipt − sample) seen, allowed to rise by ``CLOCK_DRIFT``. A new one is made at
    each handshake; within a session, time going back by less than half the wrap is a restart
    and resets it."""

    def __init__(self) -> None:
        self._last_raw: int | None = None
        self._wraps = 0
        self._offset = 0.0
        self._last_receipt = 0.0

    def sample_time(self, raw_us: int, receipt: float) -> float:
        if self._last_raw is not None and raw_us < self._last_raw:
            if self._last_raw - raw_us > 1 << 31:
                self._wraps += 1
            else:
                self._last_raw = None  # the MCU restarted
                self._wraps = 0
        mcu = (raw_us + (self._wraps << 32)) * 1e-6
        if self._last_raw is None:
            self._offset = receipt - mcu
        else:
            drifted = self._offset + CLOCK_DRIFT * (receipt - self._last_receipt)
            self._offset = min(drifted, receipt - mcu)
        self._last_raw = raw_us
        self._last_receipt = receipt
        return mcu + self._offset


class SerialDriver(ConnectedOnEnter):
    """A robot on a serial link. ``coupling`` adds emulated forces from springs to virtual
    robots (mixed trials). Malformed frames are counted in ``dropped["serial"]``."""

    def __init__(
        self,
        config: LinkConfig,
        clock: Clock,
        dropped: Counter[str],
        coupling: ForceSource | None = None,
    ) -> None:
        self.config = config
        self._clock = clock
        self._dropped = dropped
        self._coupling = coupling
        self._lock = threading.Lock()
        self._reported = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="serial", daemon=True)
        self._port: serial.SerialBase | None = None
        self._seq = 0
        self._capabilities: Capabilities | None = None
        self._report: SensorReport | None = None
        self._report_time = 0.0
        self._tare_samples: list[Array] = []
        self._tare: Array | None = None
        self._home: Array | None = None
        self._clocks = _SampleClock()
        self._problem = "not connected yet"
        self._ready = threading.Event()
        self._velocity = np.zeros(3)
        self._command_start = 0.0
        self._command_end = 0.0
        self.errors: list[str] = []
        """Error reports from the MCU, latest last."""
        self.reconnects = 0

    # --- the port's thread --------------------------------------------------------------

    def _serve(self) -> None:
        backoff = BACKOFF_FIRST
        while not self._stop.is_set():
            try:
                self._session()
                backoff = BACKOFF_FIRST
            except (serial.SerialException, OSError) as exc:
                self._lost(f"serial link lost ({exc})")
            if self._stop.wait(backoff):
                return
            backoff = min(2 * backoff, BACKOFF_MAX)
            self.reconnects += 1

    def _lost(self, problem: str) -> None:
        with self._lock:
            self._problem = problem
            port, self._port = self._port, None
            self._capabilities = None
        if port is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                port.close()

    def _session(self) -> None:
        """Open, handshake, then read until the port fails or the driver closes."""
        port = serial.serial_for_url(
            self.config.url, baudrate=self.config.baud, timeout=0.02, write_timeout=0
        )
        with self._lock:
            self._port = port
        splitter = FrameSplitter()
        self._send(Hello())
        hello_at = self._clock.now()
        while not self._stop.is_set():
            data = port.read(max(1, port.in_waiting))
            receipt = self._clock.now()
            for raw in splitter.feed(data):
                try:
                    _, message = decode_frame(raw)
                except FrameError:
                    with self._lock:
                        self._dropped["serial"] += 1
                    continue
                self._receive(message, receipt)
            if self._capabilities is None and receipt - hello_at > HANDSHAKE_TIMEOUT:
                self._send(Hello())
                hello_at = receipt
        self._lost("closed")

    def _receive(self, message: Frame, receipt: float) -> None:
        with self._lock:
            if isinstance(message, Capabilities):
                self._capabilities = message
                self._clocks = _SampleClock()  # perhaps another MCU, or the same one restarted
                self._problem = ""
            elif isinstance(message, SensorReport) and self._capabilities is not None:
                self._report = message
                self._report_time = self._clocks.sample_time(message.mcu_time_us, receipt)
                self._reported.notify_all()
                if self._tare is None:
                    self._tare_samples.append(np.array(message.force, dtype=np.float64))
                    if len(self._tare_samples) >= TARE_SAMPLES:
                        self._tare = np.mean(self._tare_samples, axis=0)
                        self._home = np.array(message.position, dtype=np.float64)
                        self._ready.set()
            elif isinstance(message, ErrorReport):
                self.errors.append(message.text)

    def _send(self, message: Frame) -> bool:
        """Write one frame without waiting; False when the link is down or full."""
        with self._lock:
            port = self._port
            data = encode_frame(message, self._seq)
            self._seq = (self._seq + 1) & 0xFFFF
        if port is None:
            return False
        try:
            port.write(data)
        except serial.SerialTimeoutException:
            return False
        except (serial.SerialException, OSError) as exc:
            self._lost(f"serial link lost ({exc})")
            return False
        return True

    # --- the Driver interface (the loop's thread) ----------------------------------------

    def connect(self) -> None:
        """Start the port's thread and wait for the handshake and the tare."""
        if not self._thread.is_alive():
            self._thread.start()
        if not self._ready.wait(CONNECT_TIMEOUT):
            with self._lock:
                problem = self._problem
            self.close()
            raise SerialLinkError(
                f"--port {self.config.url}: no sensor reports within {CONNECT_TIMEOUT:g} s "
                f"({problem})"
            )

    def read(self) -> Reading:
        """The latest report, carried forward along the command under way to now."""
        now = self._clock.now()
        with self._lock:
            if now - self._report_time > self.config.report_timeout and not self._problem:
                self._reported.wait(FRESH_WAIT)  # after a stall of this process, not the MCU's
                now = self._clock.now()
            report, sampled, problem = self._report, self._report_time, self._problem
            tare, home = self._tare, self._home
            velocity, start, end = self._velocity, self._command_start, self._command_end
        if report is None or tare is None or home is None:
            return Reading(now, np.zeros(3), None, fault=problem or "no sensor report yet")
        since = max(sampled, start)  # the rest of the command, from the report on
        reported = np.array(report.position, dtype=np.float64) - home
        position = Motion(reported, velocity, since, end - since).at(now)
        if not problem and now - sampled > self.config.report_timeout:
            problem = f"no sensor report for {1e3 * (now - sampled):.0f} ms"
        if not problem and report.status & Status.ESTOP_LATCHED:
            problem = "emergency stop latched on the robot"
        if not problem and report.status & Status.SENSOR_FAULT:
            problem = "the robot reports a force sensor fault"
        if problem:
            return Reading(now, position, None, fault=problem)
        force = self.config.force_gain * (np.array(report.force, dtype=np.float64) - tare)
        if self._coupling is None:
            return Reading(now, position, force)
        sensed = self._coupling.sense(position)
        if sensed is None:
            return Reading(now, position, None)
        coupling, age = sensed
        return Reading(now, position, force + coupling, age)

    def command(self, velocity: Array, duration: float) -> Array:
        """Send a position-target velocity command; returns the velocity after the robot's
        speed limit (zero when the link is down)."""
        with self._lock:
            capabilities = self._capabilities
        if capabilities is None:
            return np.zeros(3)
        sent = np.asarray(velocity, dtype=np.float64)
        speed = float(np.linalg.norm(sent))
        if speed > capabilities.max_speed:
            sent = sent * (capabilities.max_speed / speed)
        now = self._clock.now()
        duration_us = min(max(round(duration * 1e6), 0), MAX_DURATION_US)
        frame = VelocityCommand((float(sent[0]), float(sent[1]), float(sent[2])), duration_us)
        if not self._send(frame):
            return np.zeros(3)
        with self._lock:
            self._velocity, self._command_start, self._command_end = sent, now, now + duration
        return sent

    def stop(self) -> None:
        """Stop the robot where it is."""
        self._send(Stop())
        with self._lock:
            self._velocity = np.zeros(3)
            self._command_end = self._clock.now()

    def close(self) -> None:
        """Stop the robot and release the port."""
        self.stop()
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
