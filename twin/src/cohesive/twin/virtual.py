"""The robots the twin simulates: one vectorised Controller over all of them, the same law
code an agent runs, plus one virtual-source filter shared by the virtual leaders."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from cohesive.agent.controller import Controller, SourceFilter
from cohesive.protocols.scenario import Law, Scenario
from cohesive.twin.network import Network

Array = npt.NDArray[np.float64]


class VirtualRobots:
    """The block of robots at ``indices`` (scenario order). Used from the twin's loop thread."""

    def __init__(self, scenario: Scenario, network: Network, law: Law, indices: list[int]) -> None:
        self.indices = np.array(indices, dtype=np.int64)
        self.ids = [network.ids[k] for k in indices]
        stiffness = network.leader_stiffness[self.indices][:, None]
        self.controller = Controller(scenario.dt, stiffness, law)
        self.running = False

    def velocities(self, positions: Array, forces: Array, source: Array) -> Array:
        """Velocities [m/s] for the block from all robots' positions [m] and forces [N]."""
        if not self.running or len(self.indices) == 0:
            return np.zeros((len(self.indices), 3))
        return self.controller.update(positions[self.indices], forces[self.indices], source)


def new_source(scenario: Scenario) -> SourceFilter:
    """The virtual-source filter for this scenario's cutoff and period."""
    return SourceFilter(scenario.trajectory.cutoff, scenario.dt)
