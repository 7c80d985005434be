"""The agent loop with its shipped doubles (FakeClock, MemoryTransport, SimDriver): command
validation, safe stop on a stale sensor, resuming or restarting the law after a fault, absolute
deadlines, overrun skipping, and position-target commands."""

from __future__ import annotations

import json
import subprocess
import sys

import msgspec
import numpy as np
import pytest

from cohesive.agent.clock import FakeClock
from cohesive.agent.drivers import Reading, SimDriver
from cohesive.agent.gains import pinned_eigenvalues
from cohesive.agent.loop import PAUSE_UPDATES, STALE_READINGS, AgentLoop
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
    # Readings 3–5 are missing: the first miss is bridged by the last sample, which the law
    # uses as if it were fresh; the second is a safe stop.
    assert faults == ["", "", "", "stale force reading", "stale force reading", "", ""]
    bridged = transport.states[2]
    assert bridged.running
    assert bridged.force == tuple(push)
    assert bridged.velocity != (0.0, 0.0, 0.0)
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


ALPHA_BETA_DT = SCENARIO.law.alpha * SCENARIO.law.beta * SCENARIO.dt  # type: ignore[operator]


def _follower_dsr(
    y: np.ndarray, y_past: np.ndarray, f: np.ndarray, f_past: np.ndarray
) -> np.ndarray:
    """Paper Eq. 14 for a follower (k̂_d = 0) with a one-step delay, written out here."""
    beta = SCENARIO.law.beta
    assert beta is not None
    result: np.ndarray = y - ALPHA_BETA_DT * f + (y - y_past) - beta * (f - f_past)
    return result


class FaultingDriver(SimDriver):
    """A soft robot whose link fails for the readings numbered in ``faults`` (from 0)."""

    def __init__(self, clock: FakeClock, forces: ScriptedForce, faults: set[int]) -> None:
        super().__init__(clock, forces)
        self.faults = faults
        self.reads = 0

    def read(self) -> Reading:
        reading = super().read()
        self.reads += 1
        if self.reads - 1 in self.faults:
            return Reading(reading.time, reading.position, None, fault="serial link lost")
        return reading


@pytest.mark.parametrize("kind", ["stale", "link"])
@pytest.mark.parametrize(
    ("fault_updates", "resumes"),
    [(PAUSE_UPDATES, True), (PAUSE_UPDATES + 1, False)],
    ids=["pause", "longer"],
)
def test_after_a_short_fault_the_law_resumes_its_history_and_after_a_long_one_restarts(
    kind: str, fault_updates: int, resumes: bool
) -> None:
    before = [np.array([0.0, 0.02, 0.0]), np.array([0.0, 0.035, 0.0]), np.array([0.0, 0.01, 0.0])]
    after = [np.array([0.0, -0.025, 0.0]), np.array([0.0, -0.01, 0.0])]
    # A stale fault begins with the miss that is bridged; a link fault with its first reading.
    gap = fault_updates + (STALE_READINGS - 1 if kind == "stale" else 0)
    forces = ScriptedForce([*before, *[None] * gap, *after])
    clock = FakeClock(100.0)
    transport = MemoryTransport()
    faults = set(range(len(before), len(before) + gap)) if kind == "link" else set()
    driver = FaultingDriver(clock, forces, faults)
    loop = AgentLoop(
        SCENARIO, "r2", SCENARIO.law, pinned_eigenvalues(SCENARIO), driver, clock, transport
    )
    forces.loop = loop
    _command(transport, encode(Command(kind="start")))
    loop.run_realtime()
    states = transport.states
    assert sum(1 for s in states if s.fault) == fault_updates
    back = len(before) + gap  # the first reading after the fault
    assert not states[back].fault
    assert states[back].running
    last_law = max(i for i in range(back) if not states[i].fault)  # the law's last update
    y, f = np.array(states[back].position), after[0]
    if resumes:
        past_y, past_f = np.array(states[last_law].position), before[-1]  # bridged, if stale
    else:
        past_y, past_f = y, f  # from rest: the reinforcement starts from this reading
    expected = _follower_dsr(y, past_y, f, past_f)
    np.testing.assert_allclose(states[back + 1].position, expected, rtol=0, atol=1e-12)


class LateClock(FakeClock):
    """A FakeClock whose ``late`` sleeps (numbered from 0) wake up ``by`` seconds late."""

    def __init__(self, start: float, late: set[int], by: float) -> None:
        super().__init__(start)
        self.late = late
        self.by = by
        self.sleeps = 0

    def sleep_until(self, deadline: float) -> None:
        super().sleep_until(deadline)
        if self.sleeps in self.late:
            self.advance(self.by)
        self.sleeps += 1


def test_an_update_a_whole_period_late_skips_to_the_next_deadline_and_counts_an_overrun() -> None:
    dt = SCENARIO.dt
    clock = LateClock(100.0, late={10}, by=1.5 * dt)
    forces = ScriptedForce([np.array([0.0, 0.01, 0.0])] * 45)  # over a second: one health
    transport = MemoryTransport()
    driver = SimDriver(clock, forces)
    loop = AgentLoop(
        SCENARIO, "r2", SCENARIO.law, pinned_eigenvalues(SCENARIO), driver, clock, transport
    )
    forces.loop = loop
    _command(transport, encode(Command(kind="start")))
    loop.run_realtime()
    times = [(s.time - 100.0) / dt for s in transport.states]
    # Update 10 starts 1.5 periods late; deadline 11 has passed, so the next one is 12.
    expected = [*range(10), 11.5, *range(12, 12 + len(times) - 11)]
    assert times == pytest.approx(expected, abs=1e-9)
    assert [h.overruns for h in transport.healths] == [1]
    # The late update's command still lands on its target, in the half period left.
    late, following = transport.states[10], transport.states[11]
    assert late.hold_after == pytest.approx(0.5 * dt)
    target = np.add(late.origin, np.multiply(late.velocity, late.hold_after))
    np.testing.assert_allclose(following.position, target, atol=1e-12)


def test_health_percentiles_are_numpys_and_import_nothing_on_the_loop() -> None:
    """The loop's first health report must not import numpy.ma (np.percentile does, 0.1–0.2 s
    on the loop's thread at the trial's start); its figures are still np.percentile's."""
    rng = np.random.default_rng(7)
    samples = [rng.exponential(size=n).tolist() for n in (1, 2, 37, 1000)]
    script = (
        "import json, sys\n"
        "from cohesive.agent.loop import _percentile\n"
        f"values = [[_percentile(s, q) for q in (50, 99)] for s in {samples!r}]\n"
        "print(json.dumps({'ma': 'numpy.ma' in sys.modules, 'values': values}))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=60
    )
    result = json.loads(done.stdout)
    assert result["ma"] is False
    expected = [[float(np.percentile(s, q)) for q in (50, 99)] for s in samples]
    np.testing.assert_allclose(result["values"], expected, rtol=1e-12)
