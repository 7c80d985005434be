"""Well-formed but forged messages: each decodes, but it is about another robot than its key (or
the request it answers) says, or it lies about when it was sent. The twin must not take a state
published on robot/r1/state that claims to be r2's, a sense request on twin/sense/r1 that asks
for r2, or a state sent "in the future", which would skew r1's clock offset; a soft robot must
not take a force reading meant for another robot or of the other kind. Each is dropped and
counted, like a malformed message. One in-process session on a free loopback port; local
delivery inside a session needs no second process."""

from __future__ import annotations

import queue
import time
from collections import Counter
from collections.abc import Iterator

import msgspec
import numpy as np
import pytest
import zenoh

from cohesive.agent.clock import MonotonicClock
from cohesive.agent.sensing import QueriedForce
from cohesive.protocols import keys
from cohesive.protocols.messages import RobotState, SensedForce, SenseRequest, decode, encode
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions, open_session
from cohesive.twin.network import Network
from cohesive.twin.node import TwinNode, offset_bound
from cohesive.twin.runtime import Twin
from tests.runtime import free_endpoint

FLEET = "forged"
WAIT = 5.0
"""Seconds to wait for a message that is on its way (it takes milliseconds)."""


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    opened = open_session(NetworkOptions(listen=(free_endpoint(),), fleet=FLEET), "router")
    try:
        yield opened
    finally:
        opened.close()  # type: ignore[no-untyped-call]


def _state(robot: str, step: int, command_time: float = 0.0) -> RobotState:
    return RobotState(robot=robot, step=step, time=0.0, position=(0.0, 0.01, 0.0),
                      origin=(0.0, 0.01, 0.0), force=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0),
                      command_time=command_time, hold_after=0.0, law="dsr",
                      running=True)  # fmt: skip


def _wait_for_step(node: TwinNode, robot: str, step: int) -> None:
    deadline = time.monotonic() + WAIT
    while True:
        with node.lock:
            received = node.latest.get(robot)
            if received is not None and received.state.step == step:
                return
        assert time.monotonic() < deadline, f"{robot}'s state of step {step} never arrived"
        time.sleep(0.01)  # polling, bounded by WAIT


def test_a_state_on_another_robots_key_is_dropped_and_counted(session: zenoh.Session) -> None:
    with TwinNode(session, FLEET, [], MonotonicClock(), lockstep=True, dt=0.03) as node:
        node.await_step(1, ["r1", "r2"])
        key = keys.robot_state(FLEET, "r1")
        session.put(key, encode(_state("r2", 1)))  # forged: r2's state on r1's key
        session.put(key, encode(_state("r1", 1)))  # genuine, and after it on the same key
        deadline = time.monotonic() + WAIT
        while node.missing() == ["r1", "r2"]:  # until the genuine state is in
            assert time.monotonic() < deadline, "the genuine state never arrived"
            time.sleep(0.01)  # polling, bounded by WAIT
        assert node.missing() == ["r2"]  # the forgery did not stand in for r2
        with pytest.raises(queue.Empty):
            node.step_states.get_nowait()
        with node.lock:
            assert {rid: r.state.step for rid, r in node.latest.items()} == {"r1": 1}
            assert node.dropped["state"] == 1


@pytest.mark.parametrize(
    "forgery",
    [{"robot": "r2"}, {"kind": "coupling"}],
    ids=["another robot's force", "the other kind"],
)
def test_a_force_reading_for_another_request_is_dropped_and_counted(
    session: zenoh.Session, forgery: dict[str, str]
) -> None:
    genuine = SensedForce(robot="r1", kind="sensor", force=(0.0, 0.25, 0.0), neighbour_age=0.0)
    reply = encode(msgspec.structs.replace(genuine, **forgery))

    def answer(query: zenoh.Query) -> None:
        query.reply(keys.twin_sense(FLEET, "r1"), reply)
        query.drop()  # type: ignore[no-untyped-call]

    queryable = session.declare_queryable(keys.twin_sense(FLEET, "r1"), answer)
    try:
        dropped: Counter[str] = Counter()
        sensor = QueriedForce(session, FLEET, "r1", timeout=WAIT, dropped=dropped)
        sensed = sensor.sense(np.zeros(3))
    finally:
        queryable.undeclare()  # type: ignore[no-untyped-call]
    assert sensed is None, f"the law would use {sensed[0]} N meant for {forgery}"
    assert dropped["sense"] == 1


def test_a_state_sent_in_the_future_is_dropped_and_leaves_the_clock_offset(
    session: zenoh.Session,
) -> None:
    clock = MonotonicClock()
    dt = 0.03
    with TwinNode(session, FLEET, [], clock, lockstep=False, dt=dt) as node:
        key = keys.robot_state(FLEET, "r1")
        session.put(key, encode(_state("r1", 1, command_time=clock.now())))
        _wait_for_step(node, "r1", 1)
        future = clock.now() + 2 * offset_bound(dt)  # beyond the bound, not by much
        session.put(key, encode(_state("r1", 2, command_time=future)))
        sent = clock.now()
        session.put(key, encode(_state("r1", 3, command_time=sent)))
        _wait_for_step(node, "r1", 3)
        with node.lock:
            assert node.dropped["state_clock"] == 1
            commanded = node.latest["r1"].commanded
        # Mapped with the genuine offset (same clock: the fastest delivery, milliseconds), not
        # two bounds early as the forged state would have it.
        assert sent <= commanded <= sent + offset_bound(dt), commanded - sent


def test_a_sense_request_for_another_robot_is_refused_and_counted(session: zenoh.Session) -> None:
    scenario = load_scenario("scenarios/paper.toml")
    network = Network.from_scenario(scenario)
    clock = MonotonicClock()
    agents = ["r1", "r2"]
    with TwinNode(session, FLEET, ["r3", "r4"], clock, lockstep=False, dt=scenario.dt) as node:
        twin = Twin(scenario, network, scenario.law, agents, node, clock, steps=1)
        node.serve_sensing(twin.answer_sensing)
        answers = []
        for asked in ("r2", "r1"):  # forged (r2's request on r1's key), then genuine
            request = SenseRequest(robot=asked, position=(0.0, 0.01, 0.0))
            replies = session.get(keys.twin_sense(FLEET, "r1"), payload=encode(request),
                                  timeout=WAIT)  # fmt: skip
            answers.append([reply.ok for reply in replies])
        forged, genuine = answers
        assert forged == [None], "the forged request was answered"
        assert len(genuine) == 1
        assert genuine[0] is not None
        sensed = decode(genuine[0].payload.to_bytes(), SensedForce)
        # r1 at 0.01 m, r2 unheard (at home): the spring k̂₁₂ = 5 N/m pulls r1 back by 0.05 N.
        assert sensed.robot == "r1"
        assert sensed.force == pytest.approx((0.0, 0.05, 0.0))
        with node.lock:
            assert node.dropped["sense"] == 1
