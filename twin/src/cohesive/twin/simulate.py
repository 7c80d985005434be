"""The offline simulator: the centralised matrix form (Eq. 4 / Eq. 13), vectorised and sparse.

Each step computes the object's force f = L Y (one sparse product for all robots and axes) and
applies the same law functions the agents run, on arrays; with K = L + diag(k̂_d) this is exactly
Y[m+1] = Y − αβδt K Y + αβδt B y_d + (I − βK)(Y − Y[m−1]) (and Eq. 4 for the baseline).
Metrics are accumulated per step: ``simulate`` keeps the per-step series (figures, reports),
``simulate_summary`` only the running maxima, so its memory stays O(n) for any length and the
only limit on a run is its computing time (``planned_steps``).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from cohesive.agent.laws import baseline_update, dsr_update
from cohesive.protocols.errors import UserError
from cohesive.protocols.scenario import Law
from cohesive.twin.metrics import TrialMetrics
from cohesive.twin.network import Network

Array = npt.NDArray[np.float64]
Progress = Callable[[int, int], None]
"""Called as progress(step, steps) from the simulating thread."""
ProgressFactory = Callable[[str], Progress]
"""Makes the progress callback of one run from its label (e.g. a line on a terminal)."""

PROGRESS_AFTER_S = 2.0
"""Runs expected to take longer than this [s] of computing report their progress."""


SIMULATION_LIMIT_S = 86_400.0
"""The most computing time [s] an offline run may need: a day. Longer runs are refused before
they start; the metrics are running quantities, so memory is never the limit."""

CALIBRATION_STEPS = 32
"""Steps timed to measure the cost of one step before a run is planned."""


@dataclass(frozen=True)
class SimSummary:
    """The metrics of one run [SI], without per-step series (``cohesive sim``, and ``cohesive
    report`` of a recorded trial)."""

    law: str | None
    """The law that ran; None for a recording that does not say which (``cohesive report``)."""
    steps: int
    max_deformation_m: float
    """D̄ = max_m D[m] [m] (Eq. 9)."""
    max_force_n: float
    """f̄ = max_{k,m} ‖f_k[m]‖ [N] (Eq. 17)."""
    max_speed_m_s: float
    settling_time_s: float | None
    """None when some robot is still outside the 2 % band at the end."""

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

    @classmethod
    def of(cls, law: str | None, steps: int, metrics: TrialMetrics) -> SimSummary:
        """The summary of ``steps`` updates of ``law`` from the running maxima of ``metrics``."""
        return cls(
            law=law,
            steps=steps,
            max_deformation_m=metrics.max_deformation,
            max_force_n=metrics.max_force,
            max_speed_m_s=metrics.max_speed,
            settling_time_s=metrics.settling_time,
        )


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
        return SimSummary(
            self.law,
            self.steps,
            self.max_deformation_m,
            self.max_force_n,
            self.max_speed_m_s,
            self.settling_time_s,
        ).summary()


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
    Keeps D[m] and the largest force per step (and positions if ``record``); for runs too long
    to keep series use ``simulate_summary``.
    """
    steps = len(source)
    metrics = TrialMetrics(source[-1] if target is None else target, dt, steps + 1)
    recorded = np.empty((steps + 1, network.size, 3)) if record else None
    _run(network, law, dt, iter(source), steps, metrics, stale_steps, recorded, progress)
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


def simulate_summary(
    network: Network,
    law: Law,
    dt: float,
    source: Iterator[Array],
    steps: int,
    target: Array,
    *,
    stale_steps: int = 0,
    progress: Progress | None = None,
) -> SimSummary:
    """As ``simulate`` for ``steps`` updates with y_d [m] taken one step at a time from
    ``source``, keeping only running metrics: memory O(n) whatever ``steps``."""
    metrics = TrialMetrics(target, dt, None)
    _run(network, law, dt, source, steps, metrics, stale_steps, None, progress)
    return SimSummary.of(law.kind, steps, metrics)


def seconds_per_step(network: Network, law: Law, dt: float, source: Iterator[Array]) -> float:
    """Measured computing time [s] of one step of ``law`` on ``network``, timed over the first
    ``CALIBRATION_STEPS`` values of ``source`` (y_d [m]), which sets the axes that move."""
    start = time.perf_counter()
    _run(
        network,
        law,
        dt,
        source,
        CALIBRATION_STEPS,
        TrialMetrics(np.zeros(3), dt, None),
        0,
        None,
        None,
    )
    return (time.perf_counter() - start) / CALIBRATION_STEPS


def planned_steps(duration: float, dt: float, cost: float, origin: str) -> int:
    """round(duration/δt) updates, refused with a UserError naming ``origin`` when they would
    take more than ``SIMULATION_LIMIT_S`` at ``cost`` [s of computing per step]."""
    steps = duration / dt
    estimate = steps * cost
    if not estimate <= SIMULATION_LIMIT_S:
        allowed = SIMULATION_LIMIT_S / cost
        raise UserError(
            f"{origin} is {steps:.3g} steps, about {_human(estimate)} of computing; allowed: at "
            f"most {_human(SIMULATION_LIMIT_S)}, i.e. {allowed:.3g} steps (a duration of at most "
            f"{allowed * dt:.3g} s at dt = {dt:g} s)"
        )
    return max(1, round(steps))


def _human(seconds: float) -> str:
    for unit, size in (("years", 3.156e7), ("days", 86_400.0), ("hours", 3600.0)):
        if seconds >= size:
            return f"{seconds / size:.3g} {unit}" if seconds != size else f"one {unit[:-1]}"
    return f"{seconds:.3g} s"


def _run(
    network: Network,
    law: Law,
    dt: float,
    source: Iterator[Array],
    steps: int,
    metrics: TrialMetrics,
    stale_steps: int,
    recorded: Array | None,
    progress: Progress | None,
) -> None:
    """Step ``law`` ``steps`` times from rest, observing every sample into ``metrics``."""
    n = network.size
    pinning = network.leader_stiffness[:, None]
    past = law.delay_steps if law.kind == "dsr" else 1
    positions: deque[Array] = deque([np.zeros((n, 3))] * (past + 1), maxlen=past + 1)
    forces: deque[Array] = deque([np.zeros((n, 3))] * (stale_steps + past + 1))
    report_every = max(1, steps // 100)
    block = Block(n, min(steps + 1, BLOCK_STEPS))
    for m in range(steps + 1):
        y = positions[-1]
        forces.append(network.forces(y))
        forces.popleft()
        block.add(y, forces[-1])
        if block.full or m == steps:
            metrics.observe_steps(*block.take())
        if recorded is not None:
            recorded[m] = y
        if m == steps:
            break
        sensed = forces[-1 - stale_steps]
        y_d = next(source)
        if law.kind == "dsr":
            y_next = dsr_update(
                y,
                positions[0],
                sensed,
                forces[-1 - stale_steps - past],
                pinning,
                y_d,
                _gain(law.alpha, "alpha"),
                _gain(law.beta, "beta"),
                dt,
                past,
            )
        else:
            y_next = baseline_update(y, sensed, pinning, y_d, _gain(law.gamma, "gamma"))
        positions.append(y_next)
        if progress is not None and m % report_every == 0:
            progress(m, steps)


BLOCK_STEPS = 256
"""Samples the metrics take at a time: large enough that numpy, not Python, does the work, and
small enough to stay in the cache (256 × 1000 robots × 2 × 24 B = 12 MB at most)."""


class Block:
    """Positions and forces of consecutive steps, gathered for ``TrialMetrics.observe_steps``."""

    def __init__(self, robots: int, size: int) -> None:
        self._positions = np.empty((size, robots, 3))
        self._forces = np.empty((size, robots, 3))
        self._count = 0

    @property
    def full(self) -> bool:
        """Whether no more samples fit."""
        return self._count == len(self._positions)

    def add(self, positions: Array, forces: Array) -> None:
        """Copy one step's positions [m] and forces [N] in."""
        self._positions[self._count] = positions
        self._forces[self._count] = forces
        self._count += 1

    def take(self) -> tuple[Array, Array]:
        """The samples gathered (views, valid until the next ``add``), and empty the block."""
        count, self._count = self._count, 0
        return self._positions[:count], self._forces[:count]


def _gain(value: float | None, name: str) -> float:
    if value is None:
        raise ValueError(f"law.{name} is needed to simulate this law")
    return value
