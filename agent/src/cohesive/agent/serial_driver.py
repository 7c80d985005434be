"""The serial driver: a robot's microcontroller over the serial link (pyserial).

A reader thread owns the port: it opens it with ``serial.serial_for_url`` (``/dev/tty…``,
``socket://host:port``, ``loop://``), discards the partial frame the port may hold (F4), says
Hello with δt and its heartbeat period (H1), waits for Capabilities, checks that they fit the
trial (C3, ``cohesive.agent.fit``), and then keeps the latest sensor report. When the port
fails or vanishes, or the thread meets any other error (counted), it closes the port and
reopens it with exponential backoff; frames that fail their CRC or framing are counted and
skipped. The loop's thread calls ``read`` and ``command``; only a
read that finds the latest report too old waits, at most ``FRESH_WAIT``, for the next.

The force is tared and the home taken at ``connect`` (the object is then undeformed), and again
at ``rehome`` (a new trial); the force is converted with the robot's ``force_sign`` and
``force_scale``. A reading carries a fault, so the loop stops the robot at once, when the link
is down, the latest report is older than ``report_timeout``, the force sensor saturates, or the
firmware speaks another link version or does not fit the trial. A report that says no Hello came
since power-up, a handshake with a new boot id, or the MCU's clock going back means the MCU
restarted (R2) and its encoder counts from a new zero: every reading then carries
``RESTART_FAULT`` and every command is a hold, until ``rehome``. A reconnect to the same boot id
(a glitch of the link) keeps the home.

Heartbeats come from the caller's threads, never the reader's: ``read`` (every update of the
loop) and the waits of ``connect`` and ``rehome`` feed the MCU's watchdog when nothing went out
for the heartbeat period, δt (W3). A robot at rest under a live loop keeps its watchdog fed; a
dead or hung loop sends nothing, and the MCU stops the robot.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import serial

from cohesive.agent.clock import Clock
from cohesive.agent.drivers import Array, ConnectedOnEnter, Reading
from cohesive.agent.motion import Motion
from cohesive.protocols.clock_map import ClockMap
from cohesive.protocols.errors import UserError
from cohesive.protocols.serial_link import (
    DELIMITER,
    LINK_VERSION,
    Capabilities,
    ErrorCode,
    ErrorReport,
    Frame,
    FrameError,
    FrameSplitter,
    Heartbeat,
    Hello,
    LinkVersionError,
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
CLOCK_WRAP = 1 << 32
"""The MCU clock's modulus [µs]."""
RESTART_SLACK = 0.5
"""Seconds a report may seem to be sampled after its own receipt before the MCU's clock is
taken to have restarted: the same clock cannot do that, a restarted one (time since its new
power-up) lands far off unless it restarted within this of its previous 2³² µs wrap."""
WAIT_SLICE = 0.01
"""Seconds between two checks of ``connect``'s and ``rehome``'s waits (each may feed the
watchdog)."""
RESTART_FAULT = (
    "the microcontroller restarted: its position reference is lost; start the trial again"
)
"""Every reading's fault after an MCU restart, until ``rehome``."""
SATURATED_FAULT = "the robot's force sensor is saturated (beyond its force_range)"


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
    dt: float = 0.03
    """The trial's update period δt [s], told to the MCU in Hello; also the heartbeat period."""


class _SampleClock:
    """Maps the MCU's µs clock (wrapping at 2³²) onto the host clock with a ``ClockMap`` of
    bound ``RESTART_SLACK``, which follows the crystals' drift. A new one is made at each
    handshake. A report the map would place more than ``RESTART_SLACK`` after its own receipt
    cannot come from the same clock: the MCU restarted (its clock went back, or it jumped). The
    map then starts afresh and ``restarts`` counts it. Reports more than ``RESTART_SLACK`` late
    three in a row (a host that stalled that long, then read them at once) are no restart: they
    lift the map's level, and the burst's later reports bring it back down. One thread (the
    driver's lock)."""

    def __init__(self) -> None:
        self._last_raw: int | None = None
        self._mcu = 0.0
        """The last report's MCU time, unwrapped [s]."""
        self._map = ClockMap(RESTART_SLACK)
        self.restarts = 0

    def sample_time(self, raw_us: int, receipt: float) -> float:
        """When [s, host clock] the report stamped ``raw_us`` [µs, MCU clock] received at
        ``receipt`` [s, host clock] was sampled."""
        mcu = raw_us * 1e-6
        if self._last_raw is not None:
            mcu = self._mcu + ((raw_us - self._last_raw) % CLOCK_WRAP) * 1e-6
        offset = self._map.update(receipt, mcu)
        if offset is None:
            self.restarts += 1
            mcu = raw_us * 1e-6
            offset = self._map.restart(receipt, mcu)
        self._last_raw, self._mcu = raw_us, mcu
        return mcu + offset


class SerialDriver(ConnectedOnEnter):
    """A robot on a serial link (``drivers.Coupled`` adds a mixed trial's emulated forces from
    springs to virtual robots). Malformed frames are counted in ``dropped["serial"]``, failures of
    the port's thread in ``dropped["serial_reader"]``. ``read``, ``command``, ``heartbeat``,
    ``stop`` and ``rehome`` may be called from any thread but the port's. ``fit`` says why
    Capabilities do not fit the trial ("" when they do); ``on_restart`` is called, on the
    port's thread, each time the MCU is seen to restart."""

    def __init__(
        self,
        config: LinkConfig,
        clock: Clock,
        dropped: Counter[str],
        fit: Callable[[Capabilities], str] | None = None,
    ) -> None:
        self.config = config
        self.fit = fit
        self.on_restart: Callable[[str], None] | None = None
        self._clock = clock
        self._dropped = dropped
        self._lock = threading.Lock()
        self._reported = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._port: serial.SerialBase | None = None
        self._seq = 0
        self._sent_at = -math.inf
        """When the last frame went out, on the clock [s]."""
        self._capabilities: Capabilities | None = None
        self._boot_id: int | None = None
        """The boot id of the first handshake since ``connect``: another one is a restart."""
        self._awaiting = False
        """Whether a Hello went out and its Capabilities have not come yet."""
        self._hello_wanted = False
        """Set and cleared by the port's thread only."""
        self._report: SensorReport | None = None
        self._report_time = 0.0
        self._taring = False
        self._tare_samples: list[Array] = []
        self._tare: Array | None = None
        self._home: Array | None = None
        self._home_fault = ""
        """Why the home is not to be trusted (a restart, a re-home under way or failed), or ""."""
        self._incompatible = ""
        """The firmware's link version against ours, while they differ, or ""."""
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
            except Exception as exc:  # anything else: counted and reported, then reconnect
                with self._lock:
                    self._dropped["serial_reader"] += 1
                self._lost(f"serial reader failed ({type(exc).__name__}: {exc})")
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
            self._seq = 0  # Q1: from 0 at each opening
        splitter = FrameSplitter(leading_partial=True)
        hello_at = self._hello()
        while not self._stop.is_set():
            data = port.read(max(1, port.in_waiting))
            receipt = self._clock.now()
            for raw in splitter.feed(data):
                try:
                    _, message = decode_frame(raw)
                except FrameError as exc:
                    with self._lock:
                        self._dropped["serial"] += 1
                        if isinstance(exc, LinkVersionError):
                            self._incompatible = _versions(exc.version)
                    continue
                self._receive(message, receipt)
            if self._hello_wanted or (self._awaiting and receipt - hello_at > HANDSHAKE_TIMEOUT):
                self._hello_wanted = False
                hello_at = self._hello()
        self._lost("closed")

    def _hello(self) -> float:
        """Say Hello, after a lone delimiter that ends any partial frame in the MCU (H1); when."""
        with self._lock:
            self._awaiting = True
            port = self._port
        if port is not None:
            with contextlib.suppress(serial.SerialTimeoutException):
                port.write(DELIMITER)
        dt = self.config.dt
        self._send(Hello(LINK_VERSION, round(dt * 1e6), round(dt * 1e3)))
        return self._clock.now()

    def _receive(self, message: Frame, receipt: float) -> None:
        restart = ""
        with self._lock:
            if isinstance(message, Capabilities):
                restart = self._handshake(message)
            elif isinstance(message, SensorReport) and self._capabilities is not None:
                restarts = self._clocks.restarts
                self._report_time = self._clocks.sample_time(message.mcu_time_us, receipt)
                if self._clocks.restarts != restarts:
                    restart = self._restarted("its clock went back")
                    self._hello_wanted = True  # its capabilities, perhaps new firmware's
                elif message.status & Status.NO_HELLO and not self._awaiting:
                    restart = self._restarted("it reports no Hello since power-up")
                    self._hello_wanted = True
                self._report = message
                self._reported.notify_all()
                if self._taring:
                    self._tare_samples.append(np.array(message.force, dtype=np.float64))
                    if len(self._tare_samples) >= TARE_SAMPLES:
                        self._tare = np.mean(self._tare_samples, axis=0)
                        self._home = np.array(message.position, dtype=np.float64)
                        self._taring = False
                        self._home_fault = ""
                        self._ready.set()
            elif isinstance(message, ErrorReport):
                self.errors.append(message.text)
                if message.code == ErrorCode.UNSUPPORTED_VERSION:
                    self._incompatible = f"{_versions(None)} ({message.text})"
        if restart and self.on_restart is not None:
            self.on_restart(restart)

    def _handshake(self, message: Capabilities) -> str:
        """Take the MCU's Capabilities (with the lock held); why it restarted, or ""."""
        self._awaiting = False
        if message.version != LINK_VERSION:
            self._incompatible = _versions(message.version)
            return ""
        restart = ""
        if self._boot_id is not None and message.boot_id != self._boot_id:
            restart = self._restarted(f"boot id {self._boot_id:#x}, now {message.boot_id:#x}")
        self._boot_id = message.boot_id
        self._incompatible = self.fit(message) if self.fit else ""
        self._capabilities = message
        self._clocks = _SampleClock()  # perhaps another MCU, or the same one restarted
        self._problem = ""
        return restart

    def _restarted(self, why: str) -> str:
        """The MCU restarted: its encoder counts from a new zero (with the lock held). The
        restart, in words."""
        self._home_fault = RESTART_FAULT
        self._tare_samples = []  # a tare under way starts again, from the new power-up
        return f"the microcontroller restarted ({why})"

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
        with self._lock:
            self._sent_at = self._clock.now()
        return True

    # --- the Driver interface (the loop's thread) ----------------------------------------

    def connect(self) -> None:
        """Start the port's thread and wait for the handshake and the tare, at most
        CONNECT_TIMEOUT [s]; idempotent, and after ``close`` a fresh start (tare and home
        again). SerialLinkError, one line, when it times out or the firmware is incompatible."""
        if self._thread is not None and self._thread.is_alive():
            return
        with self._lock:
            self._stop.clear()
            self._ready.clear()
            self._problem = "not connected yet"
            self._report = None
            self._tare = self._home = None
            self._tare_samples = []
            self._taring = True
            self._home_fault = self._incompatible = ""
            self._boot_id = None
        self._thread = threading.Thread(target=self._serve, name="serial", daemon=True)
        self._thread.start()
        try:
            self._await_tare("no sensor reports")
        except SerialLinkError:
            self.close()
            raise

    def rehome(self) -> None:
        """Hold the robot, re-tare the force sensor (TARE_SAMPLES reports) and take where it is
        as home: for a new trial, with the robot at rest and the object undeformed. Clears the
        restart fault. Blocks at most CONNECT_TIMEOUT [s]; SerialLinkError, one line, when it
        times out or the firmware is incompatible, and the readings stay faulted."""
        self.stop()
        with self._lock:
            self._ready.clear()
            self._tare_samples = []
            self._taring = True
            self._home_fault = "the robot is being re-homed"
        try:
            self._await_tare("could not re-home: no sensor reports")
        except SerialLinkError as exc:
            with self._lock:
                self._taring = False
                self._home_fault = f"re-homing failed ({exc}); start the trial again"
            raise

    def _await_tare(self, what: str) -> None:
        """Wait for the tare under way, feeding the MCU's watchdog meanwhile (this thread is
        the one alive: the port's thread never feeds it)."""
        deadline = time.monotonic() + CONNECT_TIMEOUT
        while not self._ready.wait(WAIT_SLICE):
            self.heartbeat()
            with self._lock:
                problem, incompatible = self._problem, self._incompatible
            if incompatible:
                raise SerialLinkError(f"--port {self.config.url}: {incompatible}")
            if time.monotonic() > deadline:
                raise SerialLinkError(
                    f"--port {self.config.url}: {what} within {CONNECT_TIMEOUT:g} s ({problem})"
                )

    @property
    def capabilities(self) -> Capabilities | None:
        """The MCU's latest Capabilities, None while the link is down."""
        with self._lock:
            return self._capabilities

    def heartbeat(self) -> None:
        """Feed the MCU's watchdog when nothing went out for the heartbeat period (δt, or a
        third of the watchdog when that is shorter). ``read`` calls it: the loop's own calls
        keep the robot alive while it holds still, and a hung loop lets the watchdog stop it."""
        now = self._clock.now()
        with self._lock:
            capabilities, quiet = self._capabilities, now - self._sent_at
        if capabilities is None:
            return
        if quiet >= min(self.config.dt, capabilities.watchdog_ms * 1e-3 / 3):
            self._send(Heartbeat(round(now * 1e6) % CLOCK_WRAP))

    def read(self) -> Reading:
        """The latest report, carried forward along the command under way to now."""
        self.heartbeat()
        now = self._clock.now()
        with self._lock:
            if now - self._report_time > self.config.report_timeout and not self._problem:
                self._reported.wait(FRESH_WAIT)  # after a stall of this process, not the MCU's
                now = self._clock.now()
            report, sampled = self._report, self._report_time
            problem = self._incompatible or self._problem or self._home_fault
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
        if not problem and report.status & Status.FORCE_SATURATED:
            problem = SATURATED_FAULT
        if problem:
            return Reading(now, position, None, fault=problem)
        force = self.config.force_gain * (np.array(report.force, dtype=np.float64) - tare)
        return Reading(now, position, force)

    def command(self, velocity: Array, duration: float) -> Array:
        """Send a position-target velocity command; returns the velocity after the robot's
        speed limit (zero when the link is down; a hold while the home is not to be trusted)."""
        with self._lock:
            capabilities, homeless = self._capabilities, bool(self._home_fault)
        if capabilities is None:
            return np.zeros(3)
        sent = np.zeros(3) if homeless else np.asarray(velocity, dtype=np.float64)
        duration = 0.0 if homeless else duration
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
        """Stop the robot and release the port; ``connect`` may follow."""
        self.stop()
        self._stop.set()
        if self._thread is not None and self._thread.is_alive():
            self._thread.join()


def _versions(firmware: int | None) -> str:
    """The one-line fault of an incompatible firmware (H4); ``firmware`` None: the MCU said
    it does not speak this host's version."""
    speaks = (
        "another serial link version" if firmware is None else f"serial link version {firmware}"
    )
    return (
        f"the robot's firmware speaks {speaks}, this host version {LINK_VERSION}: "
        "update one of them"
    )
