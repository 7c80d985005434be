"""The largest speed after a 1 m step of y_d, found without simulating the whole 2T it covers.

Along the step's axis both laws move the robots by V[m] = Y[m+1] − Y[m] [m per step] with
  baseline (Eq. 4):  V[0] = γB,     V[m+1] = (I − γK) V[m],
  DSR (Eq. 13):      V[0] = αβδtB,  V[m+1] = (2I − (1 + αδt)βK) V[m] − (I − βK) V[m−1],
K the pinned Laplacian and B = k̂_d, the leaders' stiffnesses (V[−1] = 0). Both are
V[m+1] = a(K) V[m] − b(K) V[m−1] (``Recurrence``).

Baseline: when γ max_i K_ii ≤ 1, I − γK is elementwise non-negative with row sums 1 − γk̂_d ≤ 1,
so ‖V[m+1]‖∞ ≤ ‖V[m]‖∞ (discrete maximum principle): the first step is the fastest.

Otherwise, and always for DSR, the response is stepped from rest and stopped as soon as a bound on
every later speed is below the fastest step seen (``TailBound``). In K's eigenbasis (K = QΛQᵀ)
mode j's velocity from step m on is u_j[m+k] = s_j z1_j^k + f_j z2_j^k, the z the roots of
z² − a_j z + b_j. Modes with real roots and z1_j > 0 carry a slow part; with ρ = max z1_j,
  Σ_j q_ij s_j z1_j^k = ρ^k Σ_j q_ij s_j − Σ_j q_ij s_j (ρ^k − z1_j^k),
so robot i is bounded for all k ≥ 0 by
  |Σ_j q_ij s_j| + Σ_j |q_ij s_j| g_j + Σ_j |q_ij f_j|  (+ |q_ij| (|s_j| + |f_j|) for other modes),
with g_j = sup_k (ρ^k − z1_j^k). For the DSR the slow roots are all ≈ 1 − αδt, so g_j = O(αδt/βλ_j)
vanishes for long T and the bound meets the actual speed once the β-dynamics (roots ≈ 1 − βλ,
independent of T) have died out: the work depends on the network, hardly on T. A double root
(z1 = z2, measure zero) gives no bound, and the run goes on to the end.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cohesive.protocols.errors import UserError
from cohesive.twin.network import DENSE_SPECTRUM_MAX_ROBOTS, Network
from cohesive.twin.simulate import PROGRESS_AFTER_S, Progress, ProgressFactory

Array = npt.NDArray[np.float64]

CHECK_GROWTH = 1.1
"""A bound costs O(n²); checking at steps growing by 10 % costs O(n² log m) in all and runs at
most 10 % past the first step where the bound holds."""

STOP_MARGIN = 1e-12
"""The bound must be below the peak by this fraction: above the rounding of the eigenbasis (about
n·1e-16 for the n ≤ 1000 robots it is built for), so the result equals the full run's to that
precision. The slow part falls by this fraction within 1e-12/(4δt/T) steps: 100 at the longest
T that ``cohesive design`` accepts (4δt/T = 1e-14)."""

STEP_CHECK_LIMIT_S = 20.0
"""The most computing time [s] one unit-step check may take; longer ones are refused, when the
estimate exceeds it before the work, or when the clock does during it."""

CLOCK_EVERY = 4096
"""Steps between two looks at the clock."""

CALIBRATION_STEPS = 64
"""Steps timed before the expected work is judged; the early stop is tried only after them."""


@dataclass(frozen=True)
class Recurrence:
    """V[m+1] = (2 − q(K)) V[m] − (1 − q(K) + p(K)) V[m−1] from V[−1] = 0, V[0] = ``first`` · B.

    p(λ) = p1 λ and q(λ) = q0 + q1 λ (λ [N/m]) make each mode's roots z = 1 − w with
    w² − q w + p = 0, so the root nearest 1 is computed without cancellation.
    """

    first: float
    p1: float
    q0: float
    q1: float


def baseline_recurrence(gamma: float) -> Recurrence:
    """Eq. 4's velocities for γ [m/N]: roots z = 1 − γλ and 0."""
    return Recurrence(gamma, gamma, 1.0, gamma)


def dsr_recurrence(alpha: float, beta: float, dt: float) -> Recurrence:
    """Eq. 13's velocities (N = 1) for α [1/s], β [m/N], δt [s]: the Eq. 15 roots."""
    return Recurrence(alpha * beta * dt, alpha * beta * dt, 0.0, (1.0 + alpha * dt) * beta)


@dataclass(frozen=True)
class Roots:
    """Per mode λ [N/m]: the recurrence's roots z1 (nearest 1), z2 and which modes are slow."""

    a: Array
    b: Array
    z1: npt.NDArray[np.complex128]
    z2: npt.NDArray[np.complex128]
    slow: npt.NDArray[np.bool_]
    """Real roots with 0 < z1 < 1 and z1 ≠ z2."""
    slow_rate: Array
    """−ln z1 [1/step] of slow modes (0 elsewhere), exact for z1 near 1."""

    @classmethod
    def of(cls, law: Recurrence, lam: Array) -> Roots:
        """The roots of z² − a z + b per eigenvalue, from w² − q w + p = 0, z = 1 − w."""
        p, q = law.p1 * lam, law.q0 + law.q1 * lam
        disc = q * q - 4.0 * p
        real = disc >= 0.0
        root = np.sqrt(np.abs(disc))
        far = np.where(real, 0.5 * (q + root), 0.5 * (q + 1j * root))
        with np.errstate(divide="ignore", invalid="ignore"):
            near = np.where(real, np.where(q + root > 0.0, 2.0 * p / (q + root), 0.0), far.conj())
        slow = real & (near.real < 1.0) & (near != far)
        rate = np.zeros(lam.size)
        rate[slow] = -np.log1p(-near.real[slow])
        z1, z2 = (1.0 - near).astype(np.complex128), (1.0 - far).astype(np.complex128)
        return cls(2.0 - q, 1.0 - q + p, z1, z2, slow, rate)

    @property
    def fast_rate(self) -> float:
        """Decay [1/step] of the slowest part other than the slow roots."""
        others = np.maximum(np.abs(self.z1), np.abs(self.z2))
        fast = np.concatenate([np.abs(self.z2[self.slow]), others[~self.slow]])
        largest = float(fast.max()) if fast.size else 0.0
        return -math.log(largest) if largest > 0.0 else math.inf


class TailBound:
    """Bounds on every later speed of each robot from the state (V[m], V[m−1]) [m/step]."""

    def __init__(self, network: Network, law: Recurrence) -> None:
        lam, self._basis = np.linalg.eigh(network.pinned_laplacian.toarray())
        roots = Roots.of(law, lam)
        self._a, self._b, self._z1, self._z2 = roots.a, roots.b, roots.z1, roots.z2
        self._double = roots.z1 == roots.z2
        self._slow = roots.slow
        self._gap = np.zeros(lam.size)
        if np.any(self._slow):
            rate = roots.slow_rate[self._slow]
            self._gap[self._slow] = _largest_gap(float(rate.min()), rate)

    def __call__(self, velocity: Array, previous: Array) -> float:
        """max_i sup_{k≥0} |V_i[m+k]| [m/step] (inf when a mode has a double root)."""
        if np.any(self._double):
            return math.inf
        u = self._basis.T @ velocity
        u_next = self._a * u - self._b * (self._basis.T @ previous)
        spread = self._z1 - self._z2
        s, f = (u_next - self._z2 * u) / spread, (self._z1 * u - u_next) / spread
        q = self._basis[:, self._slow]
        absolute = np.abs(self._basis[:, ~self._slow])
        bound = (
            np.abs(q @ s[self._slow].real)
            + np.abs(q) @ (np.abs(s[self._slow]) * self._gap[self._slow] + np.abs(f[self._slow]))
            + absolute @ (np.abs(s[~self._slow]) + np.abs(f[~self._slow]))
        )
        return float(bound.max())


def _largest_gap(mu_rho: float, mu_z: Array) -> Array:
    """sup over k ≥ 0 of ρ^k − z^k for ρ = e^−μ_ρ ≥ z = e^−μ_z, reached at
    k* = ln(μ_z/μ_ρ)/(μ_z − μ_ρ); decay rates μ [1/step] in, so roots near 1 stay exact."""
    excess = mu_z - mu_rho
    apart = excess > 0.0
    safe = np.where(apart, excess, 1.0)
    k = np.where(apart, np.log(np.where(apart, mu_z / mu_rho, 1.0)) / safe, 0.0)
    return np.where(apart, np.exp(-mu_rho * k) * -np.expm1(-excess * k), 0.0)


def baseline_peak_speed(
    network: Network,
    gamma: float,
    dt: float,
    steps: int,
    *,
    what: str,
    progress: ProgressFactory | None = None,
) -> float:
    """``peak_speed`` of the baseline; γ max k̂_d / δt [m/s] when the maximum principle holds."""
    if gamma * float(network.pinned_laplacian.diagonal().max()) <= 1.0:
        return gamma * float(network.leader_stiffness.max()) / dt
    law = baseline_recurrence(gamma)
    return peak_speed(network, law, dt, steps, what=what, label="baseline", progress=progress)


def peak_speed(
    network: Network,
    law: Recurrence,
    dt: float,
    steps: int,
    *,
    what: str,
    label: str,
    progress: ProgressFactory | None = None,
) -> float:
    """max over m < ``steps`` of max_i |V_i[m]| / δt [m/s] for a 1 m step of y_d.

    Stops early once ``TailBound`` proves no later step is faster; the bound is built and
    checked from step ``CALIBRATION_STEPS`` on, after the first steps were timed and the whole
    check judged affordable, else refused (UserError naming ``what``). A check expected to
    take longer than ``PROGRESS_AFTER_S`` reports to ``progress`` under ``label``.
    """
    pinned = network.pinned_laplacian
    dense = network.size <= DENSE_SPECTRUM_MAX_ROBOTS
    expected = steps
    if dense:
        expected = _expected_steps(Roots.of(law, network.spectrum.modes()).fast_rate, steps)
    previous, velocity = np.zeros(network.size), law.first * network.leader_stiffness
    k_previous = np.zeros(network.size)
    peak, check, start = 0.0, CALIBRATION_STEPS, time.perf_counter()
    bound: TailBound | None = None
    report: Progress | None = None
    report_every = max(1, expected // 100)
    for m in range(steps):
        peak = max(peak, float(np.max(np.abs(velocity))))
        if m == CALIBRATION_STEPS:
            per_step = (time.perf_counter() - start) / m
            _refuse_if_too_long(what, expected, expected * per_step)
            if progress is not None and expected * per_step > PROGRESS_AFTER_S:
                report = progress(f"unit-step response, {label}")
            bound = TailBound(network, law) if dense else None
        if bound is not None and m >= check:
            check = max(m + 1, math.ceil(CHECK_GROWTH * m))
            if bound(velocity, previous) <= peak * (1.0 - STOP_MARGIN):
                break
        if report is not None and m % report_every == 0:
            report(min(m, expected), expected)
        if m % CLOCK_EVERY == CLOCK_EVERY - 1:
            _refuse_if_too_long(what, m, time.perf_counter() - start, ran=True)
        k_velocity = pinned @ velocity
        following = (2.0 - law.q0) * velocity - law.q1 * k_velocity - (1.0 - law.q0) * previous
        previous, velocity = velocity, following - (law.p1 - law.q1) * k_previous
        k_previous = k_velocity
    return peak / dt


def _expected_steps(fast_rate: float, steps: int) -> int:
    """Steps until the early stop, estimated to judge the work before it is done.

    The bound meets the speed once the fast parts have fallen below the margin and below the slow
    part's fall over the run: (ln(1/STOP_MARGIN) + ln(steps)) time constants 1/r of the fast
    parts. An overestimate: the paper's network stops after 71 of 641 estimated steps at
    T = 10.25 s and 556 of 907 at T = 1.2e13 s.
    """
    constants = math.log(1.0 / STOP_MARGIN) + math.log(steps)
    return max(1, min(steps, math.ceil(constants / fast_rate)))


def _refuse_if_too_long(what: str, steps: int, seconds: float, ran: bool = False) -> None:
    """UserError when ``steps`` steps take ``seconds`` [s], more than STEP_CHECK_LIMIT_S."""
    if seconds > STEP_CHECK_LIMIT_S:
        done = "did not end after" if ran else "needs about"
        raise UserError(
            f"{what} {done} {steps:.3g} steps of this network's unit-step response (its "
            f"slowest reinforcement mode decays too slowly), about {seconds:.3g} s of "
            f"computing; allowed: at most {STEP_CHECK_LIMIT_S:g} s"
        )
