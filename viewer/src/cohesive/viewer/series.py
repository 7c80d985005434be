"""Time series of the network for the plots: deformation and forces per twin step.

Not thread-safe: the viewer's loop thread owns it.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Floats = npt.NDArray[np.float64]
COLUMNS = ("time", "deformation", "max_force", "mean_force")
"""Twin time [s], D [m], largest and mean robot force norm [N]."""


class Series:
    """Rows of (time, D, max ‖f‖, mean ‖f‖), in the order they were added, in growing storage."""

    def __init__(self) -> None:
        self._rows = np.zeros((1024, len(COLUMNS)))
        self.count = 0

    def add(self, time: float, deformation: float, forces: Floats) -> None:
        """One snapshot: twin time [s], D [m], and its n × 3 forces [N]."""
        if self.count == len(self._rows):
            self._rows = np.concatenate([self._rows, np.zeros_like(self._rows)])
        norms = np.linalg.norm(forces, axis=1)
        largest = float(norms.max(initial=0.0))
        mean = float(norms.mean()) if norms.size else 0.0
        self._rows[self.count] = (time, deformation, largest, mean)
        self.count += 1

    def clear(self) -> None:
        """Forget every row (a new trial began)."""
        self.count = 0

    def until(self, time: float, points: int) -> Floats:
        """The rows with time ≤ ``time``, thinned to at most ``points`` evenly strided ones
        (the last always kept); k × 4."""
        rows = self._rows[: self.count]
        end = int(np.searchsorted(rows[:, 0], time, side="right")) if self.count else 0
        stride = max(1, -(-end // max(points, 1)))
        picked = rows[end - 1 :: -stride][::-1] if end else rows[:0]
        return np.ascontiguousarray(picked)
