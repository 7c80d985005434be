"""The offline simulator: the centralised matrix form (Eq. 4 / Eq. 13), vectorised and sparse.

Each step computes the object's force f = L Y (one sparse product for all robots and axes) and
applies the same law functions the agents run, on arrays; with K = L + diag(k̂_d) this is exactly
Y[m+1] = Y − αβδt K Y + αβδt B y_d + (I − βK)(Y − Y[m−1]) (and Eq. 4 for the baseline).
Metrics are accumulated per step, so memory stays O(n) unless positions are recorded.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from cohesive.agent.laws import baseline_update, dsr_update
from cohesive.protocols.scenario import Law
from cohesive.twin.metrics import TrialMetrics
from cohesive.twin.network import Network

Array = npt.NDArray[np.float64]
Progress = Callable[[int, int], None]
"""Called as progress(step, steps) from the simulating thread."""


@dataclass(frozen=True)
class SimResult:
    """What one run produced. Times are sample instants m·δt [s], m = 0…steps."""

    law: str
    steps: int
    dt: float
    deformation: Array
    """D[m] [m] for m = 0…steps."""
    largest_force: Array
    """max_k ‖f_k[m]‖ [N] for m = 0…steps."""
    source: Array
    """y_d[m] [m], shape (steps, 3)."""
    max_speed_m_s: float
    settling_time_s: float | None
    """None when some robot is still outside the 2 % band at the end."""
    positions: Array | None
    """Displacements [m], shape (steps + 1, n, 3), when recording was asked for."""

    @property
    def max_deformation_m(self) -> float:
        """D̄ = max_m D[m] [m] (Eq. 9)."""
        return float(self.deformation.max())

    @property
    def max_force_n(self) -> float:
        """f̄ = max_{k,m} ‖f_k[m]‖ [N] (Eq. 17)."""
        return float(self.largest_force.max())

    def summary(self) -> dict[str, Any]:
        """The JSON object of ``cohesive sim --json``."""
        return {
            "law": self.law,
            "max_deformation_m": self.max_deformation_m,
            "max_force_n": self.max_force_n,
            "settling_time_s": self.settling_time_s,
            "max_speed_m_s": self.max_speed_m_s,
            "steps": self.steps,
        }


def simulate(
    network: Network,
    law: Law,
    dt: float,
    source: Array,
    *,
    stale_steps: int = 0,
    target: Array | None = None,
    record: bool = False,
    progress: Progress | None = None,
) -> SimResult:
    """Run ``law`` on ``network`` for len(source) updates, starting undeformed and at rest.

    ``source`` is y_d [m] per step, shape (steps, 3). Settling is measured against ``target``
    [m] (the step the source heads for; default: the source's last value).
    ``stale_steps`` = d makes each force reading come from positions d steps old (leaders' own
    virtual spring stays fresh). Gains must already be checked (``cohesive.twin.law_check``).
    """
    steps = len(source)
    n = network.size
    pinning = network.leader_stiffness[:, None]
    past = law.delay_steps if law.kind == "dsr" else 1
    positions: deque[Array] = deque([np.zeros((n, 3))] * (past + 1), maxlen=past + 1)
    forces: deque[Array] = deque([np.zeros((n, 3))] * (stale_steps + past + 1))
    metrics = TrialMetrics(source[-1] if target is None else target, dt, steps + 1)
    recorded = np.empty((steps + 1, n, 3)) if record else None
    report_every = max(1, steps // 100)
    for m in range(steps + 1):
        y = positions[-1]
        forces.append(network.forces(y))
        forces.popleft()
        metrics.observe(y, forces[-1])
        if recorded is not None:
            recorded[m] = y
        if m == steps:
            break
        sensed = forces[-1 - stale_steps]
        if law.kind == "dsr":
            y_next = dsr_update(
                y,
                positions[0],
                sensed,
                forces[-1 - stale_steps - past],
                pinning,
                source[m],
                _gain(law.alpha, "alpha"),
                _gain(law.beta, "beta"),
                dt,
                past,
            )
        else:
            y_next = baseline_update(y, sensed, pinning, source[m], _gain(law.gamma, "gamma"))
        positions.append(y_next)
        if progress is not None and m % report_every == 0:
            progress(m, steps)
    return SimResult(
        law=law.kind,
        steps=steps,
        dt=dt,
        deformation=metrics.deformation,
        largest_force=metrics.largest_force,
        source=source,
        max_speed_m_s=metrics.max_speed,
        settling_time_s=metrics.settling_time,
        positions=recorded,
    )


def _gain(value: float | None, name: str) -> float:
    if value is None:
        raise ValueError(f"law.{name} is needed to simulate this law")
    return value
