"""Lockstep hand-offs between threads: an agent updates on the thread that delivers the tick
and publishes its state reliably; the twin gets each step's states in one piece."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import pytest
import zenoh

from cohesive.agent import transport
from cohesive.agent.clock import FakeClock, MonotonicClock
from cohesive.agent.drivers import HeldForce, Reading, SimDriver
from cohesive.agent.gains import pinned_eigenvalues
from cohesive.agent.loop import AgentLoop
from cohesive.agent.transport import Inbound, MemoryTransport, ZenohTransport
from cohesive.protocols import keys
from cohesive.protocols.messages import Command, CommandReply, RobotState, Tick, encode
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions, open_session
from cohesive.twin.node import TwinNode
from tests.runtime import free_endpoint

SCENARIO = load_scenario("scenarios/paper.toml")
WAIT = 10.0
"""Seconds any wait in these tests may take before it fails."""


class ThreadedTransport(MemoryTransport):
    """A MemoryTransport that notes which thread published each state and signals replies."""

    def __init__(self) -> None:
        super().__init__()
        self.publishers: list[int] = []
        self.replied = threading.Semaphore(0)

    def publish_state(self, state: RobotState) -> None:
        self.publishers.append(threading.get_ident())
        super().publish_state(state)

    def reply(self, item: Inbound, reply: CommandReply) -> None:
        super().reply(item, reply)
        self.replied.release()


class FailingDriver(SimDriver):
    """A soft robot whose sensor read fails."""

    def read(self) -> Reading:
        raise RuntimeError("encoder lost")


@contextmanager
def _lockstep(
    robot: str, driver_type: type[SimDriver] = SimDriver
) -> Iterator[tuple[AgentLoop, ThreadedTransport, threading.Thread, list[BaseException]]]:
    """A lockstep loop running on its own thread, once it serves ticks, and the errors it
    raised; stopped and joined on the way out."""
    clock, held, transport = FakeClock(), HeldForce(), ThreadedTransport()
    driver = driver_type(clock, held, SCENARIO.hardware.max_speed)
    lambdas = pinned_eigenvalues(SCENARIO)
    loop = AgentLoop(SCENARIO, robot, SCENARIO.law, lambdas, driver, clock, transport, held)
    errors: list[BaseException] = []

    def run() -> None:
        try:
            loop.run_lockstep(poll=0.01)
        except Exception as exc:
            errors.append(exc)

    runner = threading.Thread(target=run)
    runner.start()
    try:
        assert transport.serving.wait(WAIT)
        yield loop, transport, runner, errors
    finally:
        loop.stop()
        runner.join(WAIT)


def _tick(step: int, force: tuple[float, float, float]) -> bytes:
    return encode(Tick(step=step, forces={"r1": (0.0, 0.0, 0.0), "r2": force}))


def _handler(transport: MemoryTransport) -> Callable[[bytes], None]:
    assert transport.tick_handler is not None
    return transport.tick_handler


def test_a_tick_updates_the_agent_on_the_thread_that_delivers_it() -> None:
    with _lockstep("r2") as (_, transport, runner, errors):
        transport.inbox.put(Inbound(encode(Command(kind="start"))))
        assert transport.replied.acquire(timeout=WAIT)
        handler = _handler(transport)
        handler(_tick(5, (0.0, 0.02, 0.0)))
        # The state is out when the handler returns, published from this (the tick's) thread.
        assert [s.step for s in transport.states] == [5]
        assert transport.publishers == [threading.get_ident()]
        state = transport.states[0]
        assert state.running
        assert state.force == (0.0, 0.02, 0.0)
        assert state.time == 5 * SCENARIO.dt
        # The first DSR update of a follower from rest (Eq. 14, no history yet): v = −αβ f.
        alpha, beta = SCENARIO.law.alpha, SCENARIO.law.beta
        assert alpha is not None
        assert beta is not None
        assert state.velocity == pytest.approx((0.0, -alpha * beta * 0.02, 0.0), rel=1e-12)
        transport.inbox.put(Inbound(encode(Command(kind="stop"))))
        assert transport.replied.acquire(timeout=WAIT)
        handler(_tick(6, (0.0, 0.02, 0.0)))
        assert not transport.states[1].running
        assert transport.states[1].velocity == (0.0, 0.0, 0.0)
    assert not runner.is_alive()
    assert errors == []
    handler(_tick(7, (0.0, 0.02, 0.0)))  # after the loop ended: ignored
    assert len(transport.states) == 2


def test_an_update_that_fails_on_the_tick_thread_ends_the_loop_with_its_error() -> None:
    with _lockstep("r2", FailingDriver) as (_, transport, runner, errors):
        _handler(transport)(_tick(0, (0.0, 0.02, 0.0)))
        runner.join(WAIT)
        assert not runner.is_alive()  # ended by the error, not by the stop on the way out
    assert [str(e) for e in errors] == ["encoder lost"]
    assert transport.states == []


class RecordingSession:
    """Stands in for a Zenoh session (and its advanced publishers): records the congestion
    control each sequenced publisher is declared with."""

    def __init__(self) -> None:
        self.publishers: dict[str, zenoh.CongestionControl] = {}

    def declare_sequenced_publisher(
        self, session: Any, key: str, congestion_control: zenoh.CongestionControl
    ) -> Any:
        self.publishers[key] = congestion_control
        return self

    def declare_queryable(self, key: str, handler: Any) -> Any:
        return self

    def declare_subscriber(self, key: str, handler: Any) -> Any:
        return self

    def liveliness(self) -> Any:
        return self

    def declare_token(self, key: str) -> Any:
        return self

    def undeclare(self) -> None:
        pass


@pytest.mark.parametrize(
    ("lockstep", "expected"),
    [(True, zenoh.CongestionControl.BLOCK), (False, zenoh.CongestionControl.DROP)],
)
def test_a_lockstep_state_is_never_dropped_under_congestion(
    lockstep: bool, expected: zenoh.CongestionControl, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The lockstep twin waits for every state (a dropped one stalls the trial until its step
    timeout); a real-time loop must never wait on the network, so there states may drop."""
    session = RecordingSession()
    monkeypatch.setattr(
        transport, "declare_sequenced_publisher", session.declare_sequenced_publisher
    )
    with ZenohTransport(session, "f", "r2", lockstep):  # type: ignore[arg-type]
        pass
    assert session.publishers[keys.robot_state("f", "r2")] == expected


def _state(robot: str, step: int, vy: float) -> RobotState:
    zero = (0.0, 0.0, 0.0)
    return RobotState(
        robot=robot, step=step, time=step * SCENARIO.dt, position=zero, origin=zero,
        force=zero, velocity=(0.0, vy, 0.0), command_time=0.0, hold_after=SCENARIO.dt,
        law="dsr", running=True,
    )  # fmt: skip


def test_the_twin_receives_a_step_whole_once_its_last_state_arrives() -> None:
    session = open_session(NetworkOptions(listen=(free_endpoint(),)), "router")
    try:
        with TwinNode(session, "f", [], MonotonicClock(), lockstep=True, dt=0.03) as node:
            node.await_step(3, ["r1", "r2"])
            for state in (
                _state("r1", 2, 9.0),  # a late state of an earlier step
                _state("r1", 3, 1.0),
                _state("r1", 3, 7.0),  # a duplicate: the first one counts
                _state("r2", 3, 2.0),
            ):
                session.put(keys.robot_state("f", state.robot), encode(state))
            step = node.step_states.get(timeout=WAIT)
            assert {robot: s.velocity[1] for robot, s in step.items()} == {"r1": 1.0, "r2": 2.0}
            assert {s.step for s in step.values()} == {3}
            assert node.missing() == []
            assert node.step_states.empty()
            node.await_step(4, ["r1", "r2"])
            for state in (_state("r2", 4, 3.0), _state("r1", 4, 4.0)):
                session.put(keys.robot_state("f", state.robot), encode(state))
            step = node.step_states.get(timeout=WAIT)
            assert {robot: s.velocity[1] for robot, s in step.items()} == {"r1": 4.0, "r2": 3.0}
    finally:
        session.close()  # type: ignore[no-untyped-call]
