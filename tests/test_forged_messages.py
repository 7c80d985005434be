"""Well-formed but forged messages: each decodes, but it is about another robot than its key (or
the request it answers) says. The twin must not take a state published on robot/r1/state that
claims to be r2's, and a soft robot must not take a force reading meant for another robot or of
the other kind. Each is dropped and counted, like a malformed message. One in-process session
on a free loopback port; local delivery inside a session needs no second process."""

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
from cohesive.protocols.messages import RobotState, SensedForce, encode
from cohesive.protocols.session import NetworkOptions, open_session
from cohesive.twin.node import TwinNode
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


def _state(robot: str, step: int) -> RobotState:
    return RobotState(robot=robot, step=step, time=0.0, position=(0.0, 0.01, 0.0),
                      origin=(0.0, 0.01, 0.0), force=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0),
                      command_time=0.0, hold_after=0.0, law="dsr", running=True)  # fmt: skip


def test_a_state_on_another_robots_key_is_dropped_and_counted(session: zenoh.Session) -> None:
    with TwinNode(session, FLEET, [], MonotonicClock(), lockstep=True) as node:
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
