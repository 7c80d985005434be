"""The position envelope in lockstep trials of real processes (router, agent, twin), for an
agent process and for a virtual robot of the twin: a goal inside the workspace whose trajectory
overshoots, and a law change that drives the robots out, each stop the robot at the bound with
the fault named. The reference is the offline simulator, which has no envelope: the trial
follows it exactly up to the update whose target would leave, and holds from there."""

from __future__ import annotations

import itertools
import re
import threading
import time
from collections.abc import Callable

import msgspec
import numpy as np
import numpy.typing as npt
import pytest

from cohesive.agent.trajectory import filtered_step_stream
from cohesive.protocols.messages import Command
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions, open_session
from cohesive.protocols.snapshots import snapshot_arrays
from cohesive.twin import operator
from cohesive.twin.launcher import Launcher, Plan
from cohesive.twin.law_check import load_network
from cohesive.twin.simulate import simulate
from tests.runtime import free_endpoint

SCENARIO = "tests/scenarios/overshoot.toml"
UPPER = 0.102
"""The workspace's upper y bound in SCENARIO [m]."""
FAULT = re.compile(r"(r\d) stopped: position (\S+) m would leave the workspace y ≤ 0\.102 m")
WAIT = 30.0
"""Seconds the law change may wait for the trial to be under way (it takes milliseconds)."""
Positions = npt.NDArray[np.float64]
"""Displacements [m], shape (steps + 1, robots, 3)."""


def _sim(law: str) -> Positions:
    """The simulator's displacements, without an envelope."""
    scenario, network = load_network(SCENARIO)
    trajectory = scenario.trajectory
    source = filtered_step_stream(trajectory.step, trajectory.cutoff, scenario.dt)
    values = np.array(list(itertools.islice(source, scenario.steps)))
    chosen = msgspec.structs.replace(scenario.law, kind=law)
    result = simulate(network, chosen, scenario.dt, values, record=True)
    assert result.positions is not None
    return result.positions


def _run(agents: list[str], law: str, command: Command | None = None) -> tuple[Launcher, Positions]:
    """A lockstep trial as ``cohesive up`` runs it; the launcher and the observed displacements
    [m] per step. ``command`` goes to every robot once the twin's snapshots pass step 5."""
    scenario = load_scenario(SCENARIO)
    plan = Plan(SCENARIO, scenario, agents, "lockstep", law, scenario.trajectory.duration)
    launcher = Launcher(plan, NetworkOptions(listen=(free_endpoint(),)), lambda text: None)
    sender = None if command is None else _sender(launcher, command)
    try:
        launcher.run()
    finally:
        launcher.close()
    if sender is not None:
        sender.join()
        assert sender.replies, "the command was never sent"
        assert all(reply.accepted for reply in sender.replies), sender.replies
    snapshots = launcher.observed.snapshots
    n = len(scenario.robots)
    positions = np.array([snapshot_arrays(snapshots[m], n).positions for m in sorted(snapshots)])
    assert sorted(snapshots) == list(range(scenario.steps + 1))
    return launcher, positions


class _Sender(threading.Thread):
    def __init__(self, launcher: Launcher, command: Command) -> None:
        super().__init__(daemon=True)
        self.launcher, self.command = launcher, command
        self.replies: list[object] = []

    def run(self) -> None:
        observed = self.launcher.observed
        deadline = time.monotonic() + WAIT
        while not self._seen(lambda: observed.status is not None):  # the router is up
            assert time.monotonic() < deadline, "the twin never reported"
        options = NetworkOptions(connect=(self.launcher.endpoint,), fleet="default")
        with open_session(options, "client") as session:
            while not self._seen(lambda: max(observed.snapshots, default=-1) >= 5):
                assert time.monotonic() < deadline, "the trial never got under way"
            self.replies = list(operator.send(session, "default", self.command, twin=False))

    def _seen(self, condition: Callable[[], bool]) -> bool:
        with self.launcher.observed.lock:
            if condition():
                return True
        time.sleep(0.001)  # polling, bounded by the caller's deadline
        return False


def _sender(launcher: Launcher, command: Command) -> _Sender:
    sender = _Sender(launcher, command)
    sender.start()
    return sender


def _holds_from(track: Positions) -> int:
    """The first step from which one robot's displacement never changes again."""
    moving = np.flatnonzero(np.any(track[1:] != track[:-1], axis=1))
    return 0 if len(moving) == 0 else int(moving[-1]) + 1


@pytest.mark.parametrize("agents", [["r2"], ["r1"]], ids=["agent-stops", "virtual-stops"])
def test_a_goal_whose_trajectory_overshoots_stops_the_robot_at_the_bound(
    agents: list[str],
) -> None:
    reference = _sim("dsr")
    outside = np.flatnonzero((reference[:, :, 1] > UPPER).any(axis=1))
    assert len(outside) > 0, "the scenario must overshoot its workspace without the envelope"
    first = int(outside[0])  # the first displacement outside: commanded at step first − 1
    assert reference[first, :, 1].tolist()[0] <= UPPER < reference[first, 1, 1]  # r2 first
    launcher, observed = _run(agents, "dsr")
    np.testing.assert_allclose(observed[:first], reference[:first], rtol=1e-9, atol=1e-12)
    r2 = observed[:, 1]
    assert _holds_from(r2) == first - 1  # stopped where its last good command took it
    faults = launcher.faults()
    assert faults["r2"] == (
        f"r2 stopped: position {reference[first, 1, 1]:.4g} m would leave the workspace "
        f"y ≤ {UPPER:g} m"
    )
    assert observed[:, :, 1].max() <= UPPER
    for robot, fault in faults.items():  # r1 may follow r2 out and stop too, never beyond
        match = FAULT.fullmatch(fault)
        assert match is not None, fault
        assert match.group(1) == robot
        assert float(match.group(2)) > UPPER


def test_a_law_change_that_drives_the_robots_out_stops_them_at_the_bound() -> None:
    baseline = _sim("baseline")
    assert baseline[:, :, 1].max() <= UPPER, "without the change the robots must stay inside"
    assert _sim("dsr")[:, :, 1].max() > UPPER
    launcher, observed = _run(["r2"], "baseline", Command(kind="set_law", law="dsr"))
    faults = launcher.faults()
    assert faults, "no robot stopped"
    assert observed[:, :, 1].max() <= UPPER
    assert not np.allclose(observed, baseline, rtol=0.0, atol=1e-9)  # the law did change
    for robot, fault in faults.items():
        match = FAULT.fullmatch(fault)
        assert match is not None, fault
        assert match.group(1) == robot
        assert float(match.group(2)) > UPPER
        track = observed[:, load_scenario(SCENARIO).robot_ids.index(robot)]
        stop = _holds_from(track)
        assert 5 < stop < len(track) - 1  # it moved, then held for the rest of the trial
