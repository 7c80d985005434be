"""The robots the twin simulates: one vectorised Controller over all of them, the same law
code an agent runs, plus one virtual-source filter shared by the virtual leaders. Their speed
is limited to the scenario's ``hardware.max_speed``, as a soft robot's driver and an emulated
robot's velocity loop limit theirs, and each keeps the position envelope an agent keeps
(``cohesive.agent.envelope``): a target outside the workspace stops that robot for good."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from cohesive.agent.controller import Controller, SourceFilter
from cohesive.agent.envelope import Envelope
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
        self.max_speed = scenario.hardware.max_speed
        """Speed limit of each robot [m/s]."""
        self.envelope = Envelope(scenario.workspace)
        self.running = False
        self.faults: dict[str, str] = {}
        """Robot id → why it stopped itself (its target would have left the workspace)."""
        self._halted = np.zeros(len(indices), dtype=bool)

    def velocities(self, positions: Array, forces: Array, source: Array) -> Array:
        """Velocities [m/s] for the block from all robots' positions [m] and forces [N], each
        held for δt; a robot's velocity above ``max_speed`` is scaled down to it, keeping its
        direction, and a robot whose target leaves the workspace stops (``faults``)."""
        if not self.running or len(self.indices) == 0:
            return np.zeros((len(self.indices), 3))
        own = positions[self.indices]
        wanted = self.controller.update(own, forces[self.indices], source)
        targets = own + wanted * self.controller.dt
        faults = self.envelope.faults(self.ids, targets)
        for robot, fault in faults.items():
            if robot not in self.faults:
                self.faults[robot] = fault
                self._halted[self.ids.index(robot)] = True
        speed = np.linalg.norm(wanted, axis=1, keepdims=True)
        result: Array = wanted * np.minimum(1.0, self.max_speed / np.maximum(speed, 1e-300))
        result[self._halted] = 0.0
        return result


def new_source(scenario: Scenario) -> SourceFilter:
    """The virtual-source filter for this scenario's cutoff and period."""
    return SourceFilter(scenario.trajectory.cutoff, scenario.dt)
