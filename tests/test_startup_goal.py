"""A goal an operator sends while a trial starts up is refused with the reason, by every robot
and the twin, instead of being accepted and then silently replaced by the trial's own goal."""

from __future__ import annotations

import numpy as np
import pytest
import zenoh

from cohesive.agent.trajectory import filtered_step
from cohesive.protocols.messages import Command, CommandReply
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions
from cohesive.twin import operator
from cohesive.twin.launcher import Launcher, Plan
from cohesive.twin.law_check import load_network
from cohesive.twin.simulate import simulate
from tests.conftest import PAPER
from tests.runtime import free_endpoint

STEPS = 60


class OperatorFirst(Launcher):
    """A trial in which an operator's goal goes out just before the trial's opening goal."""

    early: list[CommandReply]

    def _command(self, session: zenoh.Session, command: Command) -> None:
        if command.opening:
            self.early = operator.send(
                session, self.fleet, Command(kind="goal", goal=(0.0, 0.2, 0.0))
            )
        super()._command(session, command)


@pytest.mark.slow
def test_a_goal_during_start_up_is_refused_and_the_trial_runs_its_own() -> None:
    scenario = load_scenario(PAPER)
    plan = Plan(str(PAPER), scenario, ["r1", "r2"], "lockstep", "dsr", STEPS * scenario.dt)
    launcher = OperatorFirst(plan, NetworkOptions(listen=(free_endpoint(),)), lambda _: None)
    try:
        metrics = launcher.run()
    finally:
        launcher.close()

    assert sorted(r.robot for r in launcher.early) == ["r1", "r2", "r3", "r4", "twin"]
    for reply in launcher.early:
        assert not reply.accepted
        assert reply.reason.startswith("goal: trial not started yet"), reply.reason

    # The trial ran the scenario's goal, untouched: the offline simulator's numbers.
    _, network = load_network(PAPER)
    source = filtered_step(scenario.trajectory.step, scenario.trajectory.cutoff, scenario.dt, STEPS)
    sim = simulate(network, scenario.law, scenario.dt, source)
    np.testing.assert_allclose(metrics.deformation, sim.deformation, rtol=1e-9, atol=1e-15)
