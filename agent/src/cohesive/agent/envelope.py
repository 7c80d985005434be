"""The position envelope: the scenario's ``[workspace]`` bounds every robot's position, not only
its goals, with no network needed.

Each update the law names a target, the position the robot is commanded to reach by the next
update (the position-target rule of ``cohesive.agent.motion``). A target outside the workspace
stops that robot for the rest of the trial, with a fault naming the bound it would cross. The
box is convex and the robot starts inside it, so a motion that ends inside stays inside; the
driver's speed limit only shortens a motion along its direction, so checking the law's target
is the safe side. The agent loop checks its robot, whatever the driver; the twin checks its
virtual robots with the same function. Pure; any thread.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from cohesive.protocols.scenario import Workspace

Array = npt.NDArray[np.float64]

AXES = "xyz"


def envelope_faults(ids: Sequence[str], workspace: Workspace, targets: Array) -> dict[str, str]:
    """Robot id → why it stops, for each robot of ``ids`` whose target [m; displacement from
    home, shape (n, 3), rows in ``ids`` order] lies outside ``workspace``; empty when all stay
    inside (bounds included)."""
    lower = np.asarray(workspace.lower, dtype=np.float64)
    upper = np.asarray(workspace.upper, dtype=np.float64)
    above, below = targets > upper, targets < lower
    faults: dict[str, str] = {}
    for row in np.flatnonzero((above | below).any(axis=1)).tolist():
        axis = int(np.flatnonzero(above[row] | below[row])[0])
        bound = (
            f"{AXES[axis]} ≤ {upper[axis]:g} m"
            if above[row, axis]
            else f"{AXES[axis]} ≥ {lower[axis]:g} m"
        )
        robot = ids[row]
        faults[robot] = (
            f"{robot} stopped: position {targets[row, axis]:.4g} m would leave the workspace "
            f"{bound}"
        )
    return faults
