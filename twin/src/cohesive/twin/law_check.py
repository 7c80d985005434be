"""Load a scenario for the twin's commands, refusing unstable gains in it.

The checks themselves are the agent's (``cohesive.agent.gains``), so a robot and the twin refuse
the same gains with the same message; the twin feeds them its sparse spectrum.
"""

from __future__ import annotations

from pathlib import Path

from cohesive.agent.gains import check_gains, file_origins
from cohesive.protocols.scenario import Scenario, load_scenario
from cohesive.twin.network import Network


def load_network(path: str | Path) -> tuple[Scenario, Network]:
    """Load a scenario file, build its object model and refuse unstable gains in it."""
    scenario = load_scenario(path)
    network = Network.from_scenario(scenario)
    check_gains(scenario.law, network.spectrum.modes(), scenario.dt, file_origins(path))
    return scenario, network
