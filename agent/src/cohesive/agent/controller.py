"""A control law with its own history: readings in, a velocity command out.

Pure: no clock, no network. An agent holds one for its robot (scalars per axis, arrays of shape
(3,)); the twin holds one for all its virtual robots at once (arrays of shape (n, 3), with
per-robot leader stiffness of shape (n, 1)). Both call the same law functions.
"""

from __future__ import annotations

from collections import deque

import msgspec
import numpy as np
import numpy.typing as npt

from cohesive.agent.laws import baseline_update, dsr_update
from cohesive.agent.trajectory import TustinLowPass
from cohesive.protocols.scenario import Law, LawKind

Array = npt.NDArray[np.float64]


class SourceFilter:
    """The virtual source y_d (Eq. 16), stepped once per update toward the goal."""

    def __init__(self, cutoff: float, dt: float) -> None:
        self._filter = TustinLowPass.design(cutoff, dt)
        self.value = np.zeros(3)
        """y_d for the current update [m]."""
        self.goal = np.zeros(3)
        """The step target y_ds [m]."""
        self._previous_goal = np.zeros(3)

    def advance(self) -> None:
        """Move y_d one update toward the goal."""
        self.value = self._filter.update(self.value, self.goal, self._previous_goal)
        self._previous_goal = self.goal.copy()


class Controller:
    """The law for one robot or a block of robots; ``update`` once per δt, from one thread.

    ``law`` must hold the gains its kind needs (``cohesive.agent.gains.check_law``).
    """

    def __init__(self, dt: float, leader_stiffness: float | Array, law: Law) -> None:
        self.dt = dt
        self.leader_stiffness = leader_stiffness
        """k̂_d [N/m]: a float for one robot, shape (n, 1) for a block; 0 for followers."""
        self.law = law
        self._positions: deque[Array] = deque()
        self._forces: deque[Array] = deque()
        self._fresh = True

    def reset(self) -> None:
        """Forget the past (at start, and after a safe stop): the next update starts the
        self-reinforcement from its own reading, as from rest."""
        self._fresh = True

    def set_law(self, kind: LawKind) -> None:
        """Switch between the baseline and DSR laws (gains already checked)."""
        self.law = msgspec.structs.replace(self.law, kind=kind)
        self.reset()

    def update(self, position: Array, force: Array, source: Array | float) -> Array:
        """The velocity [m/s] to command for this period from y [m], f [N] and y_d [m]."""
        depth = self.law.delay_steps
        if self._fresh:
            self._positions = deque([position] * depth, maxlen=depth)
            self._forces = deque([force] * depth, maxlen=depth)
            self._fresh = False
        law = self.law
        k_d = self.leader_stiffness
        if law.kind == "dsr" and law.alpha is not None and law.beta is not None:
            target = dsr_update(
                position, self._positions[0], force, self._forces[0], k_d, source,
                law.alpha, law.beta, self.dt, depth,
            )  # fmt: skip
        elif law.kind == "baseline" and law.gamma is not None:
            target = baseline_update(position, force, k_d, source, law.gamma)
        else:
            raise ValueError(f"the {law.kind} law lacks its gains; check the law first")
        self._positions.append(position)
        self._forces.append(force)
        return (target - position) / self.dt
