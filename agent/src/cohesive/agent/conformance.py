"""The conformance checks of docs/serial-protocol.md: a raw host that drives whatever is on a
port through every numbered rule that binds the MCU, and says for each what it saw.

``CHECKS`` run in order on one probe (cohesive.agent.conformance_probe), each a function
returning its ``Outcome``s; a check that finds the MCU silent ends the run. The robot moves by at
most ``TRAVEL`` per check at ``TEST_SPEED`` (the speed clamp's check moves 1 mm at the robot's
own limit) and is driven back after each move. SI units.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import struct
from collections.abc import Callable, Iterator

import numpy as np
import serial

from cohesive.agent.conformance_probe import (
    SETTLE,
    TRAVEL,
    Check,
    Outcome,
    Probe,
    Received,
    Run,
    SilentError,
)
from cohesive.protocols.serial_link import (
    DELIMITER,
    LINK_VERSION,
    Axes,
    Capabilities,
    ErrorCode,
    ErrorReport,
    ForceUnit,
    Heartbeat,
    Hello,
    SensorReport,
    Status,
    Stop,
    VelocityCommand,
    encode_body,
    encode_frame,
)

TEST_SPEED = 0.005
"""Speed of the checks' moves [m/s] (lower when the robot's limit is)."""
ANSWER = 0.1
"""Seconds an answer may take (H2)."""
ERROR_QUIET = 1.05
"""Seconds to wait for an Error code's once-a-second limit to pass (E1)."""


def _mm(metres: float) -> str:
    return f"{1e3 * metres:.3f} mm"


def _codes(received: list[Received]) -> list[int]:
    """The codes of the Errors among ``received``."""
    return [r.message.code for r in received if isinstance(r.message, ErrorReport)]


def _bits(status: int) -> str:
    return f"0b{status:07b}"


def check_capabilities(run: Run) -> Iterator[Outcome]:
    c = run.capabilities
    numbers = {
        "watchdog": c.watchdog_ms,
        "report_period": c.report_period_us,
        "loop_rate": c.loop_rate_hz,
        "max_speed": c.max_speed,
        "encoder_resolution": c.encoder_resolution,
        "force_range": c.force_range,
    }
    wrong = [k for k, v in numbers.items() if not (math.isfinite(v) and v > 0)]
    wrong += ["axes"] if not 0 < c.axes <= Axes.ALL else []
    wrong += ["force_unit"] if c.force_unit not in (ForceUnit.NEWTON, ForceUnit.RAW) else []
    wrong += ["force_sign"] if c.force_sign not in (-1, 0, 1) else []
    wrong += ["boot_id"] if c.boot_id == 0 else []
    yield Outcome("C1", "Capabilities are complete and valid", not wrong, f"{c}; wrong: {wrong}")
    again = run.probe.hello()
    same = again is not None and again.boot_id == c.boot_id
    seen = "no answer" if again is None else f"{c.boot_id:#x} then {again.boot_id:#x}"
    yield Outcome("C2", "the boot id is non-zero and holds within a power-up", same, seen)


def check_versions(run: Run) -> Iterator[Outcome]:
    probe = run.probe
    cases = (
        ("a version-1 Hello", bytes([1, Hello.TYPE, 0, 0, 1])),
        ("a version-9 Hello of 9 bytes", bytes([9, Hello.TYPE, 0, 0, 9, 1, 2, 3, 4])),
    )
    for what, body in cases:
        got = probe.fenced(encode_body(body))
        errors = [r.message for r in got if isinstance(r.message, ErrorReport)]
        capabilities = [r for r in got if isinstance(r.message, Capabilities)]
        right = [e for e in errors if e.code == ErrorCode.UNSUPPORTED_VERSION]
        passed = bool(right) and right[0].text == f"speaks {LINK_VERSION}"
        passed = passed and len(capabilities) == 1  # the fence's only
        seen = f"answers {[(e.code, e.text) for e in errors]}, Capabilities {len(capabilities)}"
        yield Outcome("H3", f"{what} is answered with Error 2 in a version-2 frame", passed, seen)


def check_sequence(run: Run) -> Iterator[Outcome]:
    probe = run.probe
    answered = []
    for seq in (probe.seq + 1000, probe.seq + 1000, 7):  # a gap, a repeat, a jump back
        probe.seq = seq
        answered.append(probe.hello() is not None)
    yield Outcome(
        "Q2",
        "a Hello after a gap, a repeat or a jump of sequence numbers is answered",
        all(answered),
        f"answered {answered}",
    )


def check_reports(run: Run) -> Iterator[Outcome]:
    c = run.capabilities
    got = [r for r in run.probe.collect(1.0) if isinstance(r.message, SensorReport)]
    if len(got) < 3:
        raise SilentError(f"{len(got)} sensor reports in 1 s")
    reports = [r.message for r in got if isinstance(r.message, SensorReport)]
    times = np.array([r.mcu_time_us for r in reports], dtype=np.int64)
    steps = np.diff(times) % (1 << 32)
    period = c.report_period_us
    allowed = 1.1 * period + 2e6 / c.loop_rate_hz
    yield Outcome(
        "S1",
        "reports come at least every report period",
        bool(steps.max() <= allowed),
        f"{len(got)} reports in 1 s; longest MCU-time gap {steps.max()} µs, allowed {allowed:.0f}",
    )
    mcu = np.cumsum(np.concatenate([[0], steps])) * 1e-6
    host = np.array([r.time for r in got])
    late = host - host[0] - mcu  # each report's delay beyond the earliest: its lower envelope
    quarter = max(1, len(got) // 4)
    span = float(mcu[-quarter:].mean() - mcu[:quarter].mean())
    rate = 1.0 - float(late[-quarter:].min() - late[:quarter].min()) / span
    yield Outcome(
        "S2",
        "the MCU time rises and runs at real time within 1 %",
        bool(np.all(steps > 0) and abs(rate - 1.0) <= 0.01),
        f"MCU seconds per host second {rate:.4f}",
    )
    positions = np.array([r.position for r in reports])
    forces = np.array([r.force for r in reports])
    counts = positions / c.encoder_resolution
    off = float(np.abs(counts - np.round(counts)).max())
    absent = np.array([not c.axes & (1 << k) for k in range(3)])
    nonzero = bool(np.any(positions[:, absent]) or np.any(forces[:, absent]))
    yield Outcome(
        "S3",
        "positions are whole encoder counts; absent axes read 0",
        off <= 0.01 and not nonzero,
        f"largest fraction of a count {off:.4f}; absent axes non-zero: {nonzero}",
    )
    statuses = {r.status for r in reports}
    reserved = [s for s in statuses if s & ~Status.DEFINED]
    saturated = [
        r
        for r in reports
        if bool((np.abs(r.force) >= c.force_range).any()) != bool(r.status & Status.FORCE_SATURATED)
    ]
    yield Outcome(
        "S4",
        "bit 6 is set exactly when a force reads ±force_range",
        not saturated,
        f"{len(saturated)} reports disagree",
    )
    bits = Status.MOTORS_ENABLED | Status.WATCHDOG_TRIPPED
    expected = all(s & bits == bits and not s & Status.NO_HELLO for s in statuses)
    yield Outcome(
        "S5",
        "after Hello: motors enabled, watchdog not armed, no bit 5, reserved bits 0",
        expected and not reserved,
        f"statuses {sorted(_bits(s) for s in statuses)}",
    )
    seqs = [r.seq for r in got]
    gaps = [(b - a) % (1 << 16) for a, b in itertools.pairwise(seqs)]
    yield Outcome(
        "Q1",
        "the MCU's sequence numbers rise by 1 per frame",
        all(g == 1 for g in gaps),
        f"steps {sorted(set(gaps))}",
    )


def check_watchdog(run: Run) -> Iterator[Outcome]:
    c, probe = run.capabilities, run.probe
    watchdog = c.watchdog_ms * 1e-3
    probe.feeding = 0.0
    statuses = [r.status for r in probe.reports(1.5 * watchdog)]
    unarmed = all(s & Status.WATCHDOG_TRIPPED for s in statuses)
    yield Outcome(
        "W1",
        "the handshake does not arm the watchdog",
        bool(statuses) and unarmed,
        f"bit 2 through {1.5 * watchdog * 1e3:.0f} ms after Hello: {unarmed}",
    )
    start = run.position()
    run.command(0.0, 0.0)
    probe.feeding = watchdog / 3
    armed = [r.status for r in probe.reports(3 * watchdog, probe.sent_at + ANSWER / 10)]
    fed = bool(armed) and not any(s & Status.WATCHDOG_TRIPPED for s in armed)
    yield Outcome(
        "W1",
        "a command (of duration 0) arms the watchdog, and the robot holds",
        fed and abs(run.position() - start) <= 2 * run.count,
        f"armed {fed}, moved {_mm(run.position() - start)}",
    )
    yield Outcome(
        "W4",
        "heartbeats every third of the watchdog keep it armed",
        fed,
        f"{len(armed)} reports over {3 * watchdog * 1e3:.0f} ms, bit 2 clear in all: {fed}",
    )
    probe.feeding = 0.0
    quiet = probe.sent_at
    got = probe.until(
        watchdog + 1.0,
        lambda r: (
            isinstance(r.message, SensorReport) and bool(r.message.status & Status.WATCHDOG_TRIPPED)
        ),
    )
    late = (probe.sampled(got) - quiet) if got else math.inf
    allowed = watchdog + 2 * c.report_period_us * 1e-6 + 0.02
    probe.send(Heartbeat(0))
    beat = probe.sent_at + ANSWER / 10
    after = [probe.report(beat), probe.report(beat + c.report_period_us * 1e-6)]
    cleared = any(not r.status & Status.WATCHDOG_TRIPPED for r in after)
    yield Outcome(
        "W2",
        "silence trips the watchdog within its period; a Heartbeat does not clear it",
        late <= allowed and not cleared and bool(after),
        f"bit 2 after {late * 1e3:.0f} ms (allowed {allowed * 1e3:.0f}); cleared by Heartbeat: "
        f"{cleared}",
    )
    run.command(0.0, 0.0)
    probe.feeding = watchdog / 3
    probe.collect(0.05)


def check_moves(run: Run) -> Iterator[Outcome]:
    v, length = run.speed, TRAVEL / run.speed
    start = run.position()
    run.command(v, length)
    passed, moved = run.landed(start, v * length, length)
    yield Outcome(
        "V1",
        f"a command lands at velocity × duration ({_mm(v * length)})",
        passed,
        f"moved {_mm(moved)}",
    )
    run.back_to(start)
    start = run.position()
    ran = run.interrupted(v, length, VelocityCommand(run.velocity(v), round(length / 4 * 1e6)))
    expected = v * (ran + length / 4)
    passed, moved = run.landed(start, expected, length / 4)
    yield Outcome(
        "V2",
        "a command replaces the one under way, from where its reference is",
        passed,
        f"moved {_mm(moved)}, expected {_mm(expected)} (ignored: {_mm(v * length)}, "
        f"queued: {_mm(v * (length + length / 4))})",
    )
    run.back_to(start)
    start = run.position()
    ran = run.interrupted(v, length, VelocityCommand(run.velocity(v), 0))
    passed, moved = run.landed(start, v * ran)
    yield Outcome(
        "V3",
        "a command of duration 0 stops a move where its reference is",
        passed,
        f"moved {_mm(moved)}, expected {_mm(v * ran)}",
    )
    run.back_to(start)


def check_refusals(run: Run) -> Iterator[Outcome]:
    probe, start = run.probe, run.position()
    probe.collect(ERROR_QUIET)
    for what, value in (("NaN", math.nan), ("infinity", math.inf)):
        velocity = [0.0, 0.0, 0.0]
        velocity[run.axis] = value
        first = len(probe.frames)
        probe.send(VelocityCommand((velocity[0], velocity[1], velocity[2]), 200_000))
        probe.collect(SETTLE)
        moved = run.position() - start
        errors = _codes(probe.since(first))
        refused = abs(moved) <= 2 * run.count
        if value != value:  # the first: its Error is due (E1)
            refused = refused and ErrorCode.COMMAND_REFUSED in errors
        yield Outcome(
            "V4",
            f"a command with {what} is refused and does not move the robot",
            refused,
            f"errors {errors}, moved {_mm(moved)}",
        )
    run.command(0.0, 0.0)


def check_clamp(run: Run) -> Iterator[Outcome]:
    c, probe = run.capabilities, run.probe
    limit = float(c.max_speed)
    length = 0.001 / limit
    start = run.position()
    run.command(2 * limit, length)
    began = probe.sent_at
    passed, moved = run.landed(start, limit * length, length)
    statuses = [r.status for r in probe.sampled_between(began, began + length)]
    limited = any(s & Status.SPEED_LIMITED for s in statuses)
    yield Outcome(
        "V5",
        "a command above the limit runs at the limit, its duration kept, bit 3 set",
        passed and limited,
        f"moved {_mm(moved)}, expected {_mm(limit * length)}; bit 3 seen: {limited}",
    )
    run.back_to(start)
    start = run.position()
    exact = struct.unpack("<f", struct.pack("<f", limit))[0]
    run.command(-exact, length)
    began = probe.sent_at
    passed, moved = run.landed(start, -limit * length, length)
    statuses = [r.status for r in probe.sampled_between(began, began + length)]
    limited = any(s & Status.SPEED_LIMITED for s in statuses)
    yield Outcome(
        "V5",
        "a command exactly at the limit runs unchanged, bit 3 clear",
        passed and not limited,
        f"moved {_mm(moved)}; bit 3 seen: {limited}",
    )
    run.back_to(start)
    absent = [k for k in range(3) if not c.axes & (1 << k)]
    if not absent:
        yield Outcome("V6", "components on absent axes are ignored", True, "no absent axis")
        velocity = [0.0, 0.0, 0.0]
        for k in absent:
            velocity[k] = run.speed
        start = run.position()
        probe.send(VelocityCommand((velocity[0], velocity[1], velocity[2]), 200_000))
        passed, moved = run.landed(start, 0.0, 0.2)
        yield Outcome("V6", "components on absent axes are ignored", passed, f"moved {_mm(moved)}")


def check_stops(run: Run) -> Iterator[Outcome]:
    probe, v, length = run.probe, run.speed, TRAVEL / run.speed
    start = run.position()
    ran = run.interrupted(v, length, Stop(Stop.HOLD))
    passed, moved = run.landed(start, v * ran)
    status = probe.report().status
    powered = bool(status & Status.MOTORS_ENABLED) and not status & Status.ESTOP_LATCHED
    yield Outcome(
        "P1",
        "Stop 0 holds where the reference is, motors powered",
        passed and powered,
        f"moved {_mm(moved)}, expected {_mm(v * ran)}; status {_bits(status)}",
    )
    run.back_to(start)
    for mode, rule in ((Stop.EMERGENCY, "P2"), (7, "P3")):
        start = run.position()
        probe.send(Stop(mode))
        latched = probe.report(probe.sent_at + ANSWER / 10).status
        first = len(probe.frames)
        run.command(v, length)
        passed, moved = run.landed(start, 0.0, length)
        errors = _codes(probe.since(first))
        off = latched & Status.ESTOP_LATCHED and not latched & Status.MOTORS_ENABLED
        again = probe.hello()
        status = probe.report().status
        yield Outcome(
            rule,
            f"Stop {mode} switches the motors off and latches",
            bool(off),
            f"status {_bits(latched)}",
        )
        yield Outcome(
            "V7",
            "a command during the latch is refused and does not move the robot",
            passed and (mode != Stop.EMERGENCY or ErrorCode.COMMAND_REFUSED in errors),
            f"errors {errors}, moved {_mm(moved)}",
        )
        held = run.settled() - start
        rearmed = again is not None and not status & Status.ESTOP_LATCHED
        yield Outcome(
            "H5",
            "a Hello clears the latch, powers the motors and holds",
            rearmed and bool(status & Status.MOTORS_ENABLED) and abs(held) <= 2 * run.count,
            f"after Hello {_bits(status)}, moved {_mm(held)}",
        )
    run.command(0.0, 0.0)


def check_framing(run: Run) -> Iterator[Outcome]:
    probe = run.probe
    probe.collect(ERROR_QUIET)
    garbage = os.urandom(12).replace(DELIMITER, b"\x01") + DELIMITER
    errors = _codes(probe.fenced(garbage * 5))
    yield Outcome(
        "F2",
        "garbage is dropped and answered with Error 1",
        ErrorCode.BAD_FRAME in errors,
        f"errors {errors}",
    )
    yield Outcome(
        "E1",
        "five bad frames within a second get one Error 1",
        errors.count(ErrorCode.BAD_FRAME) == 1,
        f"Error 1 × {errors.count(ErrorCode.BAD_FRAME)}",
    )
    hello = encode_frame(Hello(), probe.seq)
    header = struct.pack("<BBH", LINK_VERSION, Hello.TYPE, probe.seq)
    cases = {
        "F2 a Hello with a bad CRC": hello[:-2] + bytes([hello[-2] ^ 0x01 or 0x02]) + DELIMITER,
        "F2 a truncated Hello": hello[:5] + DELIMITER,
        "F2 a Hello one byte short": encode_body(header + struct.pack("<BI", LINK_VERSION, 30000)),
        "F2 a frame of unknown type 0x55": encode_body(struct.pack("<BBH", LINK_VERSION, 0x55, 0)),
        "F3 an overlong frame": bytes(range(1, 256)) * 2 + DELIMITER,
        "F1 a partial frame then a lone delimiter": hello[:6] + DELIMITER + DELIMITER,
    }
    for what, data in cases.items():
        rule, title = what.split(" ", 1)
        answers = sum(isinstance(r.message, Capabilities) for r in probe.fenced(data))
        yield Outcome(
            rule,
            f"{title} is dropped, and the next Hello answered",
            answers == 1,
            f"Capabilities {answers} (1: the next Hello's only)",
        )


def check_reset(run: Run) -> Iterator[Outcome]:
    first = [r.message for r in run.probe.frames if isinstance(r.message, SensorReport)][:1]
    if not first or not first[0].status & Status.NO_HELLO:
        yield Outcome(
            "R1",
            "reports say no Hello since power-up until the first Hello",
            None,
            "not exercised: the MCU had a Hello since its power-up; reset it and run again",
        )
        return
    yield Outcome(
        "R1",
        "reports say no Hello since power-up until the first Hello",
        True,
        f"first report {_bits(first[0].status)}, after Hello bit 5 clear",
    )


CHECKS: tuple[Check, ...] = (
    check_capabilities,
    check_versions,
    check_sequence,
    check_reports,
    check_reset,
    check_watchdog,
    check_moves,
    check_refusals,
    check_clamp,
    check_stops,
    check_framing,
)


def handshake(probe: Probe) -> tuple[Capabilities, Callable[[], Outcome]]:
    """The opening: the Capabilities, and the H2 outcome to judge once the MCU clock's offset
    is known best (at the end). SilentError, with an H4 outcome for the caller when the MCU
    speaks another version, or when it does not answer."""
    probe.collect(0.1)
    probe.write(DELIMITER)
    first = len(probe.frames)
    capabilities = probe.hello()
    for _ in range(2):
        if capabilities is not None:
            break
        first = len(probe.frames)
        capabilities = probe.hello()
    asked = probe.sent_at
    if probe.foreign:
        raise SilentError(f"its frames carry link version {sorted(set(probe.foreign))}")
    if capabilities is None:
        raise SilentError("no Capabilities")

    def judge() -> Outcome:
        """H2 from the order of frames: no report sampled more than ANSWER after the Hello
        may come before the Capabilities."""
        before = [0.0]
        for received in probe.since(first):
            if isinstance(received.message, Capabilities):
                break
            if isinstance(received.message, SensorReport):
                before.append(probe.sampled(received) - asked)
        took = max(before)
        return Outcome(
            "H2",
            "Hello is answered with Capabilities within 100 ms",
            took <= ANSWER,
            f"after reports sampled up to {took * 1e3:.0f} ms after the Hello",
        )

    return capabilities, judge


def run_checks(port: serial.Serial) -> list[Outcome]:
    """Every check on the MCU behind ``port``, in order; the robot is left holding."""
    probe = Probe(port)
    outcomes: list[Outcome] = []
    judge: Callable[[], Outcome] | None = None
    try:
        capabilities, judge = handshake(probe)
        axis = next(k for k in range(3) if capabilities.axes & (1 << k))
        speed = min(TEST_SPEED, 0.5 * capabilities.max_speed)
        run = Run(probe, capabilities, axis, speed)
        for check in CHECKS:
            outcomes += check(run)
        outcomes.append(
            Outcome(
                "F1",
                "every frame from the MCU is intact",
                probe.bad == 0,
                f"{len(probe.frames)} frames, {probe.bad} bad",
            )
        )
    except SilentError as exc:
        if judge is None and probe.foreign:
            versions = sorted(set(probe.foreign))
            outcomes.append(
                Outcome(
                    "H4", "the MCU speaks link version 2", False, f"its frames carry {versions}"
                )
            )
        outcomes.append(Outcome("-", "the remaining checks", False, f"stopped: {exc}"))
    finally:
        probe.feeding = 0.0
        with contextlib.suppress(serial.SerialException):
            probe.send(Stop(Stop.HOLD))
    return [judge(), *outcomes] if judge else outcomes
