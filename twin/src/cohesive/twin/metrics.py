"""Transport metrics on displacements [m] and forces [N]: deformation D (Eq. 9, Euclidean),
and the largest force magnitude (Eq. 17) or speed. Pure numpy/scipy.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

_FLAT = 1e-12
"""Principal variances below this fraction of the largest count as zero (flat point sets).

Eigenvalues of the 3×3 scatter matrix carry errors of about 1e-16 of the largest, so the
threshold sits well above that; dropping a spread of 1e-6 of the extent changes D by ~1e-12.
"""


def deformation(displacement: Array) -> float:
    """D = max_{k,j} ‖y_j − y_k‖ [m] over robots' displacement vectors, shape (n, 3) or (n,).

    Sets that spread along one axis only (the common case) are max − min on that axis; other
    collinear sets (motion along one direction) are max − min along that line; otherwise the
    diameter is found among convex-hull vertices. Non-finite input (a diverging run) gives inf.
    """
    points = np.asarray(displacement, dtype=np.float64)
    if not np.all(np.isfinite(points)):
        return math.inf
    if points.ndim == 1:
        return float(points.max() - points.min())
    extents = points.max(axis=0) - points.min(axis=0)
    moving = np.flatnonzero(extents)
    if len(moving) <= 1:
        return float(extents.max())
    centered = points - points.mean(axis=0)
    extent = float(np.max(np.abs(centered)))
    if extent == 0.0:
        return 0.0
    centered /= extent
    variances, axes = np.linalg.eigh(centered.T @ centered)
    projected = centered @ axes[:, variances > _FLAT * variances[-1]]
    if projected.shape[1] == 1:
        return extent * float(projected.max() - projected.min())
    if len(projected) > projected.shape[1] + 1:
        from scipy.spatial import ConvexHull  # here: importing it costs a process 1–3 s

        projected = projected[ConvexHull(projected).vertices]
    return extent * _brute_force_diameter(projected)


def _brute_force_diameter(points: Array) -> float:
    gaps = points[:, None, :] - points[None, :, :]
    return float(np.sqrt(np.max(np.sum(gaps * gaps, axis=-1))))


def largest_norm(vectors: Array) -> float:
    """max_k ‖v_k‖ over rows of shape (n, 3), or max_k |v_k| for shape (n,).

    With forces [N] this is the largest force magnitude; with a step's displacement [m] over
    δt it gives the largest speed.
    """
    values = np.asarray(vectors, dtype=np.float64)
    if values.ndim == 1:
        return float(np.max(np.abs(values)))
    return float(np.sqrt(np.max(np.einsum("ij,ij->i", values, values))))


def _spreads_along_one_axis(blocks: Array) -> Array:
    """``deformation`` of each (n, 3) block of shape (k, n, 3) that spreads along at most one
    axis; inf for a non-finite block, NaN for the other blocks."""
    with np.errstate(invalid="ignore"):
        extents = blocks.max(axis=1) - blocks.min(axis=1)
    spreads = np.where(np.count_nonzero(extents, axis=1) <= 1, extents.max(axis=1), math.nan)
    spreads[~np.isfinite(blocks).all(axis=(1, 2))] = math.inf
    return spreads


def _largest_norms(vectors: Array) -> Array:
    """``largest_norm`` of each (n, 3) block of shape (k, n, 3)."""
    squares: Array = np.einsum("kij,kij->ki", vectors, vectors)
    norms: Array = np.sqrt(squares.max(axis=1))
    return norms


def _running_max(current: float, value: float) -> float:
    """max(current, value), where NaN (a diverged run) wins and stays, as in ndarray.max."""
    if math.isnan(current) or math.isnan(value):
        return math.nan
    return max(current, value)


SAMPLE_PHASE = 0.5
"""Real time: the twin samples the network this fraction of δt after each reading of its first
leader with an agent (scenario order), and a report from the robots' own logs samples them at
the same instants, so that both see the same positions (a hardware robot's position jumps by up
to about 1.4 mm where each command restates its measurement; sampled at another phase, D̄ moved
by −2.7 to +4.1 %). Half a period keeps the twin's tick off the leader's update."""


SETTLING_BAND = 0.02
"""Settled means within 2 % of the step's size of the final position, and staying there."""


REALTIME_SPEED_SPAN = 10
"""Real-time trials measure speed over this many samples. Each snapshot restates a hardware
robot's measured position, which differs from where the robot's previous state put it by up to
about 1.2 mm (emulated paper trial, 4 robots, 20 s; 0.35 mm on average), so a difference over
one 30 ms period errs by up to ±0.04 m/s and reported 0.055-0.062 m/s for robots capped at
0.05 m/s; over 10 samples (0.3 s) the error stays under 0.008 m/s."""


class TrialMetrics:
    """Per-sample D[m] and largest force, the largest speed and the 2 % settling time, from
    positions [m] and forces [N] observed once per δt, in order (simulator, launcher, report).

    The speed is the largest ‖Y_k[m] − Y_k[m − s]‖ over the time between the two samples, with
    s = ``speed_span`` samples: 1 gives the simulator's |Y[m+1] − Y[m]|/δt, and real-time trials
    use ``REALTIME_SPEED_SPAN``. ``samples`` = None keeps only the running maxima (O(1) memory
    for any run length).
    """

    def __init__(self, target: Array, dt: float, samples: int | None, speed_span: int = 1) -> None:
        self.dt = dt
        self._target = np.asarray(target, dtype=np.float64)
        self._band = SETTLING_BAND * float(np.linalg.norm(self._target))
        self.deformation = np.empty(samples or 0)
        self.largest_force = np.empty(samples or 0)
        self._series = samples is not None
        self.max_deformation = 0.0
        self.max_force = 0.0
        self.max_speed = 0.0
        self.count = 0
        self._step = -1
        """Step of the last sample, counted from the first."""
        self._last_outside = -1
        self._span = speed_span
        self._previous: deque[tuple[Array, float | None, int]] = deque(maxlen=speed_span)

    def observe(
        self, positions: Array, forces: Array, time: float | None = None, step: int | None = None
    ) -> None:
        """Add a sample (shape (n, 3) each). ``time`` [s] is when it was taken (real time: the
        twin's clock); without it samples are δt per step apart. ``step`` counts from the first
        sample; without it this is the step after the last (a recording may skip some)."""
        m = self.count
        step = self._step + 1 if step is None else step
        spread, force = deformation(positions), largest_norm(forces)
        self.max_deformation = _running_max(self.max_deformation, spread)
        self.max_force = _running_max(self.max_force, force)
        if self._series:
            self.deformation[m] = spread
            self.largest_force[m] = force
        if largest_norm(positions - self._target) > self._band:
            self._last_outside = step
        if len(self._previous) == self._span:
            earlier, then, then_step = self._previous[0]
            if time is not None and then is not None:
                elapsed = time - then
            else:
                elapsed = (step - then_step) * self.dt
            if elapsed > 0.0:
                self.max_speed = max(self.max_speed, largest_norm(positions - earlier) / elapsed)
        self._previous.append((positions, time, step))
        self._step = step
        self.count += 1

    def observe_steps(self, positions: Array, forces: Array) -> None:
        """Add consecutive samples δt apart, the steps after the last (shape (k, n, 3) each):
        what ``observe`` gives for each in turn, computed a block at a time."""
        k = len(positions)
        if k == 0:
            return
        spreads = _spreads_along_one_axis(positions)
        irregular = np.isnan(spreads)  # sets that need the general diameter
        for index in np.flatnonzero(irregular):
            spreads[index] = deformation(positions[index])
        norms = _largest_norms(forces)
        self.max_deformation = _running_max(self.max_deformation, float(np.max(spreads)))
        self.max_force = _running_max(self.max_force, float(np.max(norms)))
        m = self.count
        if self._series:
            self.deformation[m : m + k] = spreads
            self.largest_force[m : m + k] = norms
        outside = np.flatnonzero(_largest_norms(positions - self._target) > self._band)
        if len(outside):
            self._last_outside = self._step + 1 + int(outside[-1])
        history = [p for p, _, _ in self._previous]
        span = self._span
        chain = np.concatenate([np.array(history).reshape(-1, *positions.shape[1:]), positions])
        if len(chain) > span:
            moved = _largest_norms(chain[span:] - chain[:-span]) / (span * self.dt)
            valid = moved[~np.isnan(moved)]  # as ``max`` in ``observe`` passes over NaN
            if len(valid):
                self.max_speed = max(self.max_speed, float(valid.max()))
        first = self._step + 1
        for i in range(max(0, k - span), k):
            self._previous.append((positions[i].copy(), None, first + i))
        self._step += k
        self.count += k

    @property
    def settling_time(self) -> float | None:
        """Time [s] from which every robot stays within the band; None if the last one isn't."""
        if self._last_outside == self._step:
            return None
        return (self._last_outside + 1) * self.dt


Observed = tuple[int, float, Array, Array]
"""One twin snapshot as the metrics read it: step, twin time [s], positions (n, 3) [m] and
forces (n, 3) [N]."""


def observed_metrics(
    target: Array, dt: float, samples: Sequence[Observed], realtime: bool
) -> TrialMetrics:
    """The metrics of a trial from its twin's snapshots, in step order, as ``cohesive up`` and
    ``cohesive report`` compute them; settling is measured against ``target`` [m].

    Lockstep (the twin is the clock) measures speed as the simulator does, over one step of δt
    [s]; real time over ``REALTIME_SPEED_SPAN`` samples and the twin's time between them. Steps
    missing from ``samples`` (lost on the way) still count in the settling time and in the
    time a lockstep speed is measured over.
    """
    span = REALTIME_SPEED_SPAN if realtime else 1
    metrics = TrialMetrics(target, dt, len(samples), span)
    first = samples[0][0] if samples else 0
    for step, time, positions, forces in samples:
        metrics.observe(positions, forces, time if realtime else None, step - first)
    return metrics
