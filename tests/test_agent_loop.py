"""The agent loop with its shipped doubles (FakeClock, MemoryTransport, SimDriver): command
validation, safe stop on a stale sensor, absolute deadlines, and position-target commands."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from cohesive.agent.clock import FakeClock
from cohesive.agent.drivers import SimDriver
from cohesive.agent.gains import pinned_eigenvalues
from cohesive.agent.loop import STALE_READINGS, AgentLoop
from cohesive.agent.transport import Inbound, MemoryTransport
from cohesive.protocols.messages import Command, encode
from cohesive.protocols.scenario import load_scenario

SCENARIO = load_scenario("scenarios/paper.toml")


class ScriptedForce:
    """A force source that answers from a list (None = no reading) and stops the loop at the end."""

    def __init__(self, values: list[np.ndarray | None]) -> None:
        self.values = list(values)
        self.loop: AgentLoop | None = None
        self.positions: list[np.ndarray] = []

    def sense(self, position: np.ndarray) -> tuple[np.ndarray, float] | None:
        self.positions.append(position.copy())
        if not self.values:
            assert self.loop is not None
            self.loop.stop()
            return None
        value = self.values.pop(0)
        return None if value is None else (value, 0.001)


def _loop(robot: str, forces: ScriptedForce) -> tuple[AgentLoop, MemoryTransport, FakeClock]:
    clock = FakeClock(100.0)
    transport = MemoryTransport()
    driver = SimDriver(clock, forces)
    loop = AgentLoop(
        SCENARIO, robot, SCENARIO.law, pinned_eigenvalues(SCENARIO), driver, clock, transport
    )
    forces.loop = loop
    return loop, transport, clock


def _command(transport: MemoryTransport, payload: bytes) -> None:
    transport.inbox.put(Inbound(payload))


def test_commands_are_validated_and_answered() -> None:
    loop, transport, _ = _loop("r1", ScriptedForce([]))
    _command(transport, encode(Command(kind="goal", goal=(0.0, 0.3, 0.0))))
    _command(transport, encode(Command(kind="goal", goal=(0.0, 0.5, 0.0), opening=True)))
    _command(transport, encode(Command(kind="goal", goal=(0.0, 50.0, 0.0))))
    _command(transport, b"\x93garbage")
    _command(transport, encode(Command(kind="set_law", law="baseline")))
    _command(transport, encode(Command(kind="goal")))
    _command(transport, encode(Command(kind="start")))
    loop.run_realtime()
    accepted = [reply.accepted for reply in transport.replies]
    assert accepted == [False, True, False, False, True, False, True]
    assert "trial not started yet" in transport.replies[0].reason
    assert "outside the workspace" in transport.replies[2].reason
    assert "not a Command" in transport.replies[3].reason
    assert loop.dropped["command"] == 1
    assert loop.controller.law.kind == "baseline"
    assert loop.source is not None
    np.testing.assert_array_equal(loop.source.goal, [0.0, 0.5, 0.0])


def test_unstable_law_change_is_refused_with_its_bound() -> None:
    scenario = load_scenario("scenarios/paper.toml")
    unstable = msgspec.structs.replace(scenario.law, gamma=None)
    clock = FakeClock()
    transport = MemoryTransport()
    forces = ScriptedForce([])
    driver = SimDriver(clock, forces)
    loop = AgentLoop(
        scenario, "r2", unstable, pinned_eigenvalues(scenario), driver, clock, transport
    )
    forces.loop = loop
    _command(transport, encode(Command(kind="set_law", law="baseline")))
    loop.run_realtime()
    assert not transport.replies[0].accepted
    assert "needs gamma" in transport.replies[0].reason


def test_stale_sensor_stops_safely_and_resumes() -> None:
    push = np.array([0.0, 0.02, 0.0])
    script: list[np.ndarray | None] = [push, push, None, None, None, push, push]
    forces = ScriptedForce(script)
    loop, transport, _ = _loop("r2", forces)
    _command(transport, encode(Command(kind="start")))
    loop.run_realtime()
    faults = [s.fault for s in transport.states[:7]]
    # Readings 3–5 are missing: the first miss holds the command; the second is a safe stop.
    assert STALE_READINGS == 2
    assert faults == ["", "", "", "stale force reading", "stale force reading", "", ""]
    stopped = transport.states[3]
    assert stopped.velocity == (0.0, 0.0, 0.0)
    assert not stopped.running
    assert transport.states[5].running
    assert transport.states[6].velocity != (0.0, 0.0, 0.0)


def test_realtime_deadlines_are_absolute_and_commands_land_on_target() -> None:
    push = np.array([0.0, 0.01, 0.0])
    forces = ScriptedForce([push] * 6)
    loop, transport, _ = _loop("r2", forces)
    _command(transport, encode(Command(kind="start")))
    loop.run_realtime()
    times = [s.time for s in transport.states]
    assert times == pytest.approx([100.0 + m * SCENARIO.dt for m in range(len(times))], abs=1e-9)
    # Each reading finds the robot where the previous command was to take it.
    for before, after in zip(transport.states, transport.states[1:], strict=False):
        if before.running:
            target = np.add(before.origin, np.multiply(before.velocity, before.hold_after))
            np.testing.assert_allclose(after.position, target, atol=1e-12)


def test_lockstep_loop_refuses_a_real_clock() -> None:
    from cohesive.agent.clock import MonotonicClock

    clock = MonotonicClock()
    driver = SimDriver(clock, ScriptedForce([]))
    lambdas = pinned_eigenvalues(SCENARIO)
    loop = AgentLoop(SCENARIO, "r1", SCENARIO.law, lambdas, driver, clock, MemoryTransport())
    with pytest.raises(ValueError, match="FakeClock"):
        loop.run_lockstep()
