"""Faults on the serial link, each against a real emulator process on a pty: garbage and
truncated frames, the emulator going silent (SIGSTOP), and its port disappearing (kill -9).
Each time the agent stops the robot within 2 δt and reports the fault; nothing crashes. When
the same MCU's link comes back it resumes; a new MCU (a new handshake) keeps the robot stopped
until it is re-homed, and then it reports where the robot is from its new home. Each runs
against the emulator's Python firmware model and against the reference firmware in C."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import serial

from cohesive.agent.clock import MonotonicClock
from cohesive.agent.gains import pinned_eigenvalues
from cohesive.agent.loop import AgentLoop
from cohesive.agent.serial_driver import LinkConfig, SerialDriver
from cohesive.agent.transport import Inbound, MemoryTransport
from cohesive.protocols.messages import Command, RobotState, encode
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.serial_link import (
    FrameSplitter,
    Hello,
    SensorReport,
    Stop,
    VelocityCommand,
    decode_frame,
    encode_frame,
)
from tests.serial_line import FaultyLine
from tests.stalls import stall_retried

SCENARIO_PATH = "scenarios/paper.toml"
SCENARIO = load_scenario(SCENARIO_PATH)
DT = SCENARIO.dt
ROBOT = "r1"
RESOLUTION = SCENARIO.hardware.encoder_resolution
"""One encoder count [m]."""


class SpyDriver(SerialDriver):
    """The serial driver, noting when the loop commands a stop."""

    stops: list[float]

    def stop(self) -> None:
        self.stops.append(time.monotonic())
        super().stop()


def _emulator(links: Path, firmware: str) -> subprocess.Popen[str]:
    process = subprocess.Popen(
        [sys.executable, "-m", "cohesive.cli", "emulate", SCENARIO_PATH, "--robots", ROBOT,
         "--links", str(links), "--seed", "1", "--firmware", firmware],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert process.stdout is not None
    for line in process.stdout:
        if line.strip() == "ready":
            return process
    raise AssertionError(f"the emulator exited (code {process.wait()}) before it was ready")


@contextmanager
def _agent(port: Path) -> Iterator[tuple[AgentLoop, MemoryTransport, SpyDriver]]:
    """The agent loop on ``port``, running (started) on its own thread."""
    clock = MonotonicClock()
    dropped: Counter[str] = Counter()
    driver = SpyDriver(LinkConfig(str(port), report_timeout=0.75 * DT), clock, dropped)
    driver.stops = []
    transport = MemoryTransport()
    lambdas = pinned_eigenvalues(SCENARIO)
    with driver:
        loop = AgentLoop(SCENARIO, ROBOT, SCENARIO.law, lambdas, driver, clock, transport,
                         dropped=dropped)  # fmt: skip
        transport.inbox.put(Inbound(encode(Command(kind="start"))))
        thread = threading.Thread(target=loop.run_realtime, daemon=True)
        thread.start()
        try:
            yield loop, transport, driver
        finally:
            loop.stop()
            thread.join(5)
            assert not thread.is_alive()


def _wait_for(condition: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out after {timeout} s waiting for {what}"
        time.sleep(0.005)


def _states_after(transport: MemoryTransport, since: float) -> list[RobotState]:
    return [s for s in list(transport.states) if s.time > since]


def _faulted(transport: MemoryTransport, since: float) -> RobotState | None:
    return next((s for s in _states_after(transport, since) if s.fault), None)


def _resumed(transport: MemoryTransport, since: float) -> bool:
    return any(s.running and not s.fault for s in _states_after(transport, since))


@stall_retried
def test_garbage_is_counted_and_truncated_frames_stop_the_robot_until_they_end(
    tmp_path: Path, firmware_kind: str
) -> None:
    emulator = _emulator(tmp_path / "robot", firmware_kind)
    line = FaultyLine(tmp_path / "robot" / ROBOT, tmp_path / "agent-port")
    try:
        with _agent(tmp_path / "agent-port") as (loop, transport, driver):
            _wait_for(lambda: _resumed(transport, 0.0), 5, "the loop to run")
            line.mode = "garbage"
            began = time.monotonic()
            time.sleep(0.5)
            assert _faulted(transport, began) is None  # garbage alone leaves reports flowing
            assert loop.dropped["serial"] >= 10
            line.mode = "truncate"
            broke = time.monotonic()
            _wait_for(lambda: _faulted(transport, broke) is not None, 2, "the fault")
            fault = _faulted(transport, broke)
            assert fault is not None
            assert "no sensor report" in fault.fault
            assert fault.velocity == (0.0, 0.0, 0.0)
            _wait_for(lambda: any(t > broke for t in driver.stops), 1, "a stop")
            assert min(t for t in driver.stops if t > broke) - line.last_valid <= 2 * DT
            _wait_for(
                lambda: any(isinstance(f, Stop) and t > broke for t, f in line.sent), 1, "Stop"
            )
            stops = [t for t, frame in line.sent if isinstance(frame, Stop) and t > broke]
            assert stops[0] - line.last_valid <= 2 * DT  # on the wire, too
            line.mode = "pass"
            healed = time.monotonic()
            _wait_for(lambda: _resumed(transport, healed), 2, "the loop to resume")
            _wait_for(
                lambda: any(isinstance(f, VelocityCommand) and t > healed for t, f in line.sent),
                1,
                "velocity commands again",
            )
    finally:
        line.close()
        emulator.terminate()
        emulator.wait(10)


@stall_retried
def test_a_silent_emulator_stops_the_robot_and_it_resumes(
    tmp_path: Path, firmware_kind: str
) -> None:
    emulator = _emulator(tmp_path, firmware_kind)
    try:
        with _agent(tmp_path / ROBOT) as (_loop, transport, driver):
            _wait_for(lambda: _resumed(transport, 0.0), 5, "the loop to run")
            emulator.send_signal(signal.SIGSTOP)
            silenced = time.monotonic()
            _wait_for(lambda: _faulted(transport, silenced) is not None, 2, "the fault")
            assert min(t for t in driver.stops if t > silenced) - silenced <= 2 * DT
            time.sleep(0.3)
            emulator.send_signal(signal.SIGCONT)
            woken = time.monotonic()
            _wait_for(lambda: _resumed(transport, woken), 2, "the loop to resume")
    finally:
        emulator.send_signal(signal.SIGCONT)
        emulator.terminate()
        emulator.wait(10)


def _move_and_settle(
    port: Path, velocity: tuple[float, float, float], seconds: float
) -> np.ndarray:
    """Drive the robot on ``port`` ourselves (as another host would), feeding its watchdog with a
    command every 20 ms, then wait until it holds (0.1 s within a count); returns its encoder
    position [m]."""
    with serial.serial_for_url(str(port), timeout=0.02) as link:
        splitter = FrameSplitter()
        link.write(encode_frame(Hello(), 0))
        deadline = time.monotonic() + 5.0
        next_command, last_command = time.monotonic(), time.monotonic() + seconds
        positions: list[tuple[float, float, float]] = []
        while len(positions) < 20 or np.ptp(positions[-20:], axis=0).max() > 1.5 * RESOLUTION:
            assert time.monotonic() < deadline, "the successor never settled"
            if time.monotonic() >= next_command and next_command <= last_command:
                link.write(encode_frame(VelocityCommand(velocity, 30_000), 1))
                next_command += 0.02
            for raw in splitter.feed(link.read(max(1, link.in_waiting))):
                report = decode_frame(raw)[1]
                if isinstance(report, SensorReport) and time.monotonic() > last_command:
                    positions.append(report.position)
    return np.array(positions[-1])


@stall_retried
def test_a_killed_emulator_is_a_fault_and_its_successor_waits_for_a_rehome(
    tmp_path: Path, firmware_kind: str
) -> None:
    agent_port = tmp_path / "port"  # what the agent opens: a link we point at each emulator
    emulator = _emulator(tmp_path / "first", firmware_kind)
    agent_port.symlink_to(tmp_path / "first" / ROBOT)
    successor: subprocess.Popen[str] | None = None
    try:
        with _agent(agent_port) as (_loop, transport, driver):
            _wait_for(lambda: _resumed(transport, 0.0), 5, "the loop to run")
            killed = time.monotonic()  # before the kill: the agent may notice it at once
            emulator.kill()
            emulator.wait()
            agent_port.unlink()  # nothing to reconnect to until the successor is ready
            _wait_for(lambda: _faulted(transport, killed) is not None, 2, "the fault")
            fault = _faulted(transport, killed)
            assert fault is not None
            assert fault.fault
            assert min(t for t in driver.stops if t > killed) - killed <= 2 * DT
            time.sleep(0.5)
            assert _faulted(transport, time.monotonic() - 0.1) is not None  # still stopped
            successor = _emulator(tmp_path / "second", firmware_kind)
            # The successor's robot is not where the first one left it: pushed 1.5 cm along y
            # while the agent was away. Its encoder counts from its own power-up, so the home
            # the agent took on the first robot means nothing here.
            where = _move_and_settle(tmp_path / "second" / ROBOT, (0.0, 0.05, 0.0), 0.3)
            assert where[1] > 0.01
            agent_port.symlink_to(tmp_path / "second" / ROBOT)
            back = time.monotonic()
            _wait_for(
                lambda: any("restarted" in s.fault for s in _states_after(transport, back)),
                10,
                "the new handshake",
            )
            time.sleep(0.5)
            after = _states_after(transport, back)
            assert all(s.fault and not s.running for s in after)  # it never resumed
            assert all(s.velocity == (0.0, 0.0, 0.0) for s in after)
            assert "restarted" in after[-1].fault
            driver.rehome()  # what the agent does when the operator starts a trial again
            homed = time.monotonic()
            _wait_for(lambda: _resumed(transport, homed), 2, "the loop to resume")
            first = next(s for s in _states_after(transport, homed) if s.running)
            # From the new home, where the robot is: at rest there.
            np.testing.assert_allclose(first.position, (0, 0, 0), rtol=0, atol=2 * RESOLUTION)
    finally:
        for process in (emulator, successor):
            if process is not None and process.poll() is None:
                process.terminate()
                process.wait(10)
