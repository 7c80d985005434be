"""The instrument of ``cohesive conformance``: a raw host on a port. ``Probe`` owns the port on
the caller's thread (no threads of its own): it sends frames, and collects what comes back with
each frame's receipt time on the monotonic clock, and each report's sample time mapped onto that
clock (the smallest receipt − MCU time seen), so that a check judges the reports sampled after
what it did, even when this process stalled and read older ones late. ``Run`` moves the robot
along one axis for the checks (cohesive.agent.conformance). SI units.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import serial

from cohesive.protocols.serial_link import (
    LINK_VERSION,
    Capabilities,
    Frame,
    FrameError,
    FrameSplitter,
    Heartbeat,
    Hello,
    LinkVersionError,
    SensorReport,
    VelocityCommand,
    decode_frame,
    encode_body,
    encode_frame,
)

TRAVEL = 0.002
"""Longest move of one check [m]; each check drives the robot back."""
SETTLE = 0.3
"""Seconds a move is given to land after its command ends."""
PATIENCE = 1.0
"""Seconds to wait for an answer the timing of which is not the point (this process may stall:
timing is judged from the order of frames and the reports' own sample times)."""


class SilentError(Exception):
    """The MCU sent nothing usable: the remaining checks cannot run."""


@dataclass(frozen=True)
class Outcome:
    """One rule's verdict: ``passed`` True, False, or None when it could not be exercised."""

    rule: str
    title: str
    passed: bool | None
    seen: str


@dataclass(frozen=True)
class Received:
    """One frame from the MCU."""

    time: float
    """Receipt [s; host monotonic clock]."""
    seq: int
    message: Frame
    mcu: float | None
    """A report's MCU time, unwrapped [s]; None for other frames."""


@dataclass
class Probe:
    """A host for the checks on ``port``: frames out, frames in with their receipt times."""

    port: serial.Serial
    splitter: FrameSplitter = field(default_factory=lambda: FrameSplitter(leading_partial=True))
    seq: int = 0
    sent_at: float = -math.inf
    feeding: float = 0.0
    """While > 0, ``collect`` sends a Heartbeat whenever nothing went out for this long [s]."""
    bad: int = 0
    """Frames from the MCU that failed to decode."""
    foreign: list[int] = field(default_factory=list)
    """Header versions of intact frames of another version."""
    frames: list[Received] = field(default_factory=list)
    """Every frame received, in order."""
    offset: float = math.inf
    """Smallest receipt − MCU time of a report [s]: the MCU clock's place on the host's."""
    _raw: int | None = None
    _mcu: float = 0.0
    """The last report's MCU time, unwrapped [s]."""

    def _unwrapped(self, report: SensorReport, receipt: float) -> float:
        step = 0 if self._raw is None else (report.mcu_time_us - self._raw) % (1 << 32)
        self._raw, self._mcu = report.mcu_time_us, self._mcu + step * 1e-6
        self.offset = min(self.offset, receipt - self._mcu)
        return self._mcu

    def sampled(self, received: Received) -> float:
        """When a report was sampled, by the best offset so far (another frame: its receipt)
        [s; host monotonic clock]."""
        return received.time if received.mcu is None else received.mcu + self.offset

    def write(self, data: bytes) -> None:
        self.port.write(data)
        self.port.flush()
        self.sent_at = time.monotonic()

    def send(self, message: Frame, version: int = LINK_VERSION) -> None:
        self.write(encode_frame(message, self.seq, version))
        self.seq = (self.seq + 1) & 0xFFFF

    def send_body(self, body: bytes) -> None:
        """Header and payload as given, framed with a correct CRC."""
        self.write(encode_body(body))
        self.seq = (self.seq + 1) & 0xFFFF

    def collect(self, seconds: float) -> list[Received]:
        """What arrives within ``seconds``, feeding the watchdog when ``feeding``."""
        deadline = time.monotonic() + seconds
        got: list[Received] = []
        while (now := time.monotonic()) < deadline:
            if self.feeding and now - self.sent_at >= self.feeding:
                self.send(Heartbeat(round(now * 1e6) % (1 << 32)))
            data = self.port.read(max(1, self.port.in_waiting))
            receipt = time.monotonic()
            for raw in self.splitter.feed(data):
                try:
                    seq, message = decode_frame(raw)
                except LinkVersionError as exc:
                    self.foreign.append(exc.version)
                    continue
                except FrameError:
                    self.bad += 1
                    continue
                mcu = (
                    self._unwrapped(message, receipt) if isinstance(message, SensorReport) else None
                )
                got.append(Received(receipt, seq, message, mcu))
        self.frames += got
        return got

    def until(self, seconds: float, done: Callable[[Received], bool]) -> Received | None:
        """The first frame within ``seconds`` for which ``done`` holds."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            for item in self.collect(min(left, 0.01)):
                if done(item):
                    return item
        return None

    def reports(self, seconds: float, since: float | None = None) -> list[SensorReport]:
        """The reports sampled from ``since`` (default: now) to ``seconds`` from now."""
        start = time.monotonic() if since is None else since
        self.collect(seconds)
        return self.sampled_between(start, time.monotonic())

    def sampled_between(self, start: float, end: float) -> list[SensorReport]:
        """The reports received so far that were sampled from ``start`` to ``end``."""
        return [
            r.message
            for r in self.frames
            if isinstance(r.message, SensorReport) and start <= self.sampled(r) <= end
        ]

    def report(self, after: float | None = None) -> SensorReport:
        """The first report sampled after ``after`` (default: now); SilentError when none
        comes within a second."""
        start = time.monotonic() if after is None else after
        got = self.until(
            PATIENCE, lambda r: isinstance(r.message, SensorReport) and self.sampled(r) >= start
        )
        if got is None or not isinstance(got.message, SensorReport):
            raise SilentError("no sensor report within 1 s")
        return got.message

    def hello(self) -> Capabilities | None:
        self.send(Hello())
        got = self.until(PATIENCE, lambda r: isinstance(r.message, Capabilities))
        return got.message if got is not None and isinstance(got.message, Capabilities) else None

    def fenced(self, data: bytes) -> list[Received]:
        """Write ``data``, then a Hello; what came back up to the Hello's Capabilities (the
        fence: everything ``data`` caused came before it)."""
        first = len(self.frames)
        self.write(data)
        self.hello()
        return self.since(first)

    def since(self, first: int) -> list[Received]:
        """The frames received after the first ``first``."""
        return self.frames[first:]


@dataclass
class Run:
    """The state the checks share: the probe, the Capabilities and the axis moved along."""

    probe: Probe
    capabilities: Capabilities
    axis: int
    """Index of the axis the checks move along (the mask's first)."""
    speed: float
    """The checks' speed [m/s]."""

    @property
    def count(self) -> float:
        """One encoder count [m]."""
        return float(self.capabilities.encoder_resolution)

    def position(self) -> float:
        """Where the robot is along the axis now [m], from the next report."""
        return float(self.probe.report().position[self.axis])

    def velocity(self, speed: float) -> tuple[float, float, float]:
        vector = [0.0, 0.0, 0.0]
        vector[self.axis] = speed
        return (vector[0], vector[1], vector[2])

    def command(self, speed: float, seconds: float) -> None:
        self.probe.send(VelocityCommand(self.velocity(speed), round(seconds * 1e6)))

    def interrupted(self, speed: float, seconds: float, then: Frame) -> float:
        """Start a move, and send ``then`` a quarter of the way; how long the move ran before
        [s], from the two frames' sending."""
        self.command(speed, seconds)
        began = self.probe.sent_at
        self.probe.collect(seconds / 4)
        self.probe.send(then)
        return self.probe.sent_at - began

    def settled(self, seconds: float = SETTLE) -> float:
        """Where the robot is once ``seconds`` have passed (watchdog fed) [m]."""
        self.probe.collect(seconds)
        return self.position()

    def back_to(self, where: float) -> None:
        """Drive the robot back to ``where`` along the axis at the checks' speed, unless it is
        within 2 counts, or further than a check can have taken it (then the positions are not
        to be trusted, and it stays)."""
        off = where - self.position()
        if 2 * self.count < abs(off) <= 2 * TRAVEL:
            self.command(math.copysign(self.speed, off), abs(off) / self.speed)
            self.settled(abs(off) / self.speed + SETTLE)

    def landed(self, start: float, expected: float, left: float = 0.0) -> tuple[bool, float]:
        """Whether the move from ``start``, whose command has ``left`` seconds to run, came to
        ``expected`` [m] within 3 counts or 15 %."""
        moved = self.settled(left + SETTLE) - start
        return abs(moved - expected) <= max(3 * self.count, 0.15 * abs(expected)), moved


Check = Callable[[Run], Iterator[Outcome]]
