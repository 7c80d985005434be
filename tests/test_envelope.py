"""The position envelope: a target outside the scenario's workspace stops the robot with a fault
that names the bound, checked by hand here; in the agent loop (real time, the soft robot's
driver), against Eq. 14 worked by hand for one leader."""

from __future__ import annotations

import numpy as np

from cohesive.agent.clock import FakeClock
from cohesive.agent.drivers import SimDriver
from cohesive.agent.envelope import Envelope
from cohesive.agent.gains import pinned_eigenvalues
from cohesive.agent.loop import AgentLoop
from cohesive.agent.transport import Inbound, MemoryTransport
from cohesive.protocols.messages import Command, Health, encode
from cohesive.protocols.scenario import Workspace, parse_scenario


def test_a_target_past_a_bound_is_named_and_the_bounds_are_inside() -> None:
    workspace = Workspace(lower=(-1.0, -2.0, -3.0), upper=(1.0, 2.0, 3.0))
    targets = np.array([[1.0, -2.0, 3.0], [0.0, 2.5, 0.0], [0.0, 0.0, -3.25], [-1.5, 9.0, 0.0]])
    assert Envelope(workspace).faults(["a", "b", "c", "d"], targets) == {
        "b": "b stopped: position 2.5 m would leave the workspace y ≤ 2 m",
        "c": "c stopped: position -3.25 m would leave the workspace z ≥ -3 m",
        "d": "d stopped: position -1.5 m would leave the workspace x ≥ -1 m",
    }


ALPHA, BETA, K_D = 20.0, 0.001, 5.0
"""DSR gains [1/s, m/N] and leader stiffness [N/m] of the one leader below: the
self-reinforcement is damped so little that the robot passes its 0.01 m goal by a third."""
LEADER = f"""
name = "one leader"
dt = 0.03
[law]
alpha = {ALPHA}
beta = {BETA}
[[robots]]
id = "r1"
leader_stiffness = {K_D}
[trajectory]
step = [0.0, 0.01, 0.0]
cutoff = 1.0
duration = 1.0
[workspace]
upper = [1.0, 0.0105, 1.0]
"""


class NoSprings:
    """The force of an object with no springs (none) for ``readings`` readings; then the loop
    stops."""

    def __init__(self, readings: int) -> None:
        self.left = readings
        self.loop: AgentLoop | None = None

    def sense(self, position: np.ndarray) -> tuple[np.ndarray, float]:
        self.left -= 1
        if self.left == 0 and self.loop is not None:
            self.loop.stop()  # after this reading's update
        return np.zeros(3), 0.0


def test_the_loop_stops_a_robot_whose_target_would_leave_and_it_stays_stopped() -> None:
    scenario = parse_scenario(LEADER)
    updates = 80
    clock = FakeClock(0.0)
    transport = MemoryTransport()
    forces = NoSprings(updates)
    driver = SimDriver(clock, forces)
    loop = forces.loop = AgentLoop(
        scenario, "r1", scenario.law, pinned_eigenvalues(scenario), driver, clock, transport
    )
    reported: list[tuple[int, str]] = []  # (states published by then, the health's fault)

    def publish_health(health: Health) -> None:
        reported.append((len(transport.states), health.fault))

    transport.publish_health = publish_health  # type: ignore[method-assign]
    transport.inbox.put(Inbound(encode(Command(kind="goal", goal=(0.0, 0.01, 0.0), opening=True))))
    transport.inbox.put(Inbound(encode(Command(kind="start"))))
    loop.run_realtime()
    # Eq. 14 by hand with no springs (f = 0), y_d the Tustin low-pass (Eq. 16) of the step.
    b = 1.0 * 0.03 / (2.0 + 1.0 * 0.03)
    y = y_past = y_d = goal_before = 0.0
    expected = []
    for _ in range(updates):
        expected.append(y)
        target = y + ALPHA * BETA * 0.03 * K_D * (y_d - y) + (1.0 - BETA * K_D) * (y - y_past)
        if target > 0.0105:
            break
        y_past, y = y, target
        y_d, goal_before = (1.0 - 2.0 * b) * y_d + b * (0.01 + goal_before), 0.01
    stop = len(expected) - 1
    assert 0 < stop < updates - 5, "the hand computation must leave the workspace mid-run"
    states = transport.states
    ys = [state.position[1] for state in states]
    np.testing.assert_allclose(ys[: stop + 1], expected, rtol=1e-12, atol=1e-15)
    fault = f"r1 stopped: position {target:.4g} m would leave the workspace y ≤ 0.0105 m"
    assert [s.fault for s in states[stop:]] == [fault] * (updates - stop)
    assert not any(s.running for s in states[stop:])
    assert ys[stop:] == [ys[stop]] * (updates - stop)  # it holds where it stopped
    assert max(ys) <= 0.0105
    assert (stop + 1, fault) in reported  # at once, with the state of the update that stopped
    assert all(not s.fault for s in states[:stop])
