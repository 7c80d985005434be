"""The position envelope: the scenario's ``[workspace]`` bounds every robot's position, not only
its goals, with no network needed.

Each update the law names a target, the position the robot is commanded to reach by the next
update (the position-target rule of ``cohesive.agent.motion``). A target outside the workspace
stops that robot for the rest of the trial, with a fault naming the bound it would cross. The
box is convex and the robot starts inside it, so a motion that ends inside stays inside; the
driver's speed limit only shortens a motion along its direction, so checking the law's target
is the safe side. The agent loop checks its robot, whatever the driver; the twin checks its
virtual robots with the same ``Envelope``. Pure; any thread.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from cohesive.protocols.scenario import Workspace

Array = npt.NDArray[np.float64]

AXES = "xyz"


class Envelope:
    """The workspace's bounds as arrays, made once: the loop checks them every update."""

    def __init__(self, workspace: Workspace) -> None:
        self.lower = np.asarray(workspace.lower, dtype=np.float64)
        """Lower bounds [m; displacement from home]."""
        self.upper = np.asarray(workspace.upper, dtype=np.float64)
        """Upper bounds [m; displacement from home]."""

    def faults(self, ids: Sequence[str], targets: Array) -> dict[str, str]:
        """Robot id → why it stops, for each robot of ``ids`` whose target [m; displacement
        from home, shape (n, 3), rows in ``ids`` order] lies outside the workspace; empty when
        all stay inside (bounds included)."""
        above, below = targets > self.upper, targets < self.lower
        outside = above | below
        if not outside.any():
            return {}
        faults: dict[str, str] = {}
        for row in np.flatnonzero(outside.any(axis=1)).tolist():
            axis = int(np.flatnonzero(outside[row])[0])
            bound = (
                f"{AXES[axis]} ≤ {self.upper[axis]:g} m"
                if above[row, axis]
                else f"{AXES[axis]} ≥ {self.lower[axis]:g} m"
            )
            robot = ids[row]
            faults[robot] = (
                f"{robot} stopped: position {targets[row, axis]:.4g} m would leave the "
                f"workspace {bound}"
            )
        return faults
