"""A real-time twin that waits for the trial's opening goal (``--opening-goal``, as ``cohesive
up`` starts it) counts its steps from that goal, however late the launcher sends it: a trial is
never cut short by a slow start. One in-process session on a free loopback port."""

from __future__ import annotations

import threading
import time

import zenoh

from cohesive.agent.clock import MonotonicClock
from cohesive.protocols import keys
from cohesive.protocols.messages import Command, CommandReply, Snapshot, decode, encode
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions, open_session
from cohesive.twin.network import Network
from cohesive.twin.node import TwinNode
from cohesive.twin.runtime import Twin
from tests.runtime import free_endpoint

FLEET = "opening"
STEPS = 10
LATE = 20
"""Steps the twin has run, waiting, before the opening goal goes out."""


def test_a_real_time_twin_counts_its_steps_from_the_opening_goal() -> None:
    scenario = load_scenario("scenarios/paper.toml")
    network = Network.from_scenario(scenario)
    clock = MonotonicClock()
    options = NetworkOptions(listen=(free_endpoint(),), fleet=FLEET)
    with (
        open_session(options, "router") as session,
        TwinNode(session, FLEET, scenario.robot_ids, clock, lockstep=False, dt=scenario.dt) as node,
    ):
        snapshots = session.declare_subscriber(
            keys.twin(FLEET, "snapshot"), zenoh.handlers.FifoChannel(10_000)
        )
        twin = Twin(scenario, network, scenario.law, [], node, clock, steps=STEPS)
        runner = threading.Thread(target=twin.run_realtime)
        runner.start()
        time.sleep(LATE * scenario.dt)
        goal = Command(kind="goal", goal=scenario.trajectory.step, opening=True)
        replies = list(session.get(keys.twin(FLEET, "command"), payload=encode(goal), timeout=5))
        runner.join(timeout=30)
        assert not runner.is_alive()
        steps = []
        while (sample := snapshots.try_recv()) is not None:
            steps.append(decode(sample.payload.to_bytes(), Snapshot).step)
        snapshots.undeclare()  # type: ignore[no-untyped-call]
    assert [decode(r.ok.payload.to_bytes(), CommandReply).accepted for r in replies if r.ok] == [
        True
    ]
    assert steps == list(range(len(steps)))
    assert len(steps) >= LATE + STEPS + 1, f"the twin ended {len(steps) - 1} steps in"
    assert len(steps) <= 2 * LATE + STEPS + 1
