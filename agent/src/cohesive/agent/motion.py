"""Position-target motion, the one rule every robot's command follows.

A command sent at ``since`` [s] moves the robot from ``origin`` [m] at ``velocity`` [m/s] for
``hold`` [s], then holds where it arrived:

    position(at) = origin + velocity · clamp(at − since, 0, hold)

The soft robot, the serial driver's carry-forward, the loop's origin of a late command and the
twin's extrapolation of every robot all evaluate this. Pure; any thread.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Motion:
    """One command under way, or a block of them: ``origin`` [m] and ``velocity`` [m/s] are
    3-vectors, or arrays of shape (n, 3) for n robots; ``since`` [s] and ``hold`` [s] are
    scalars, or arrays of shape (n,) giving each robot its own. A negative ``hold`` counts as
    zero: the command ended before ``since``."""

    origin: Array
    velocity: Array
    since: float | Array
    hold: float | Array

    def at(self, time: float) -> Array:
        """Where the robot is (the robots are) at ``time`` [s], in metres, of ``origin``'s
        shape."""
        moving = np.maximum(np.minimum(np.subtract(time, self.since), self.hold), 0.0)
        position: Array = np.add(self.origin, np.multiply(self.velocity, moving[..., np.newaxis]))
        return position
