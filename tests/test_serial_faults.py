"""Faults on the serial link, each against a real emulator process on a pty: garbage and
truncated frames, the emulator going silent (SIGSTOP), and its port disappearing (kill -9).
Each time the agent stops the robot within 2 δt, reports the fault, and resumes when the link
comes back; nothing crashes."""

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

from cohesive.agent.clock import MonotonicClock
from cohesive.agent.gains import pinned_eigenvalues
from cohesive.agent.loop import AgentLoop
from cohesive.agent.serial_driver import LinkConfig, SerialDriver
from cohesive.agent.transport import Inbound, MemoryTransport
from cohesive.protocols.messages import Command, RobotState, encode
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.serial_link import Stop, VelocityCommand
from tests.serial_line import FaultyLine

SCENARIO_PATH = "scenarios/paper.toml"
SCENARIO = load_scenario(SCENARIO_PATH)
DT = SCENARIO.dt
ROBOT = "r1"


class SpyDriver(SerialDriver):
    """The serial driver, noting when the loop commands a stop."""

    stops: list[float]

    def stop(self) -> None:
        self.stops.append(time.monotonic())
        super().stop()


def _emulator(links: Path) -> subprocess.Popen[str]:
    process = subprocess.Popen(
        [sys.executable, "-m", "cohesive.cli", "emulate", SCENARIO_PATH, "--robots", ROBOT,
         "--links", str(links), "--seed", "1"],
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


def test_garbage_is_counted_and_truncated_frames_stop_the_robot_until_they_end(
    tmp_path: Path,
) -> None:
    emulator = _emulator(tmp_path / "robot")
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


def test_a_silent_emulator_stops_the_robot_and_it_resumes(tmp_path: Path) -> None:
    emulator = _emulator(tmp_path)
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


def test_a_killed_emulator_is_a_fault_and_the_agent_reconnects_to_its_successor(
    tmp_path: Path,
) -> None:
    emulator = _emulator(tmp_path)
    successor: subprocess.Popen[str] | None = None
    try:
        with _agent(tmp_path / ROBOT) as (_loop, transport, driver):
            _wait_for(lambda: _resumed(transport, 0.0), 5, "the loop to run")
            emulator.kill()
            emulator.wait()
            killed = time.monotonic()
            _wait_for(lambda: _faulted(transport, killed) is not None, 2, "the fault")
            fault = _faulted(transport, killed)
            assert fault is not None
            assert fault.fault
            assert min(t for t in driver.stops if t > killed) - killed <= 2 * DT
            time.sleep(0.5)
            assert _faulted(transport, time.monotonic() - 0.1) is not None  # still stopped
            successor = _emulator(tmp_path)
            back = time.monotonic()
            _wait_for(lambda: _resumed(transport, back), 10, "the loop to resume")
            assert driver.reconnects >= 1
            assert np.all(np.isfinite([s.position for s in transport.states]))
    finally:
        for process in (emulator, successor):
            if process is not None and process.poll() is None:
                process.terminate()
                process.wait(10)
