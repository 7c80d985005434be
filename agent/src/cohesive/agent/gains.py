"""Stability of the gains: bounds from the largest pinned-Laplacian eigenvalue λ̄ [N/m], the
characteristic roots per eigenvalue, and ``check_law``, which every way a gain enters (scenario
file, flag, set-law command) passes through. Numpy only, so a robot refuses unstable gains the
same way the twin does.
"""

from __future__ import annotations

import msgspec
import numpy as np
import numpy.typing as npt

from cohesive.protocols.errors import UserError
from cohesive.protocols.scenario import Law, Scenario

Array = npt.NDArray[np.float64]

NEEDS = {"dsr": ("alpha", "beta"), "baseline": ("gamma",)}
"""The gains each law kind needs."""

DENSE_EIGEN_MAX_ROBOTS = 2000
"""Beyond this many robots ``pinned_eigenvalues`` gives Gershgorin's bound instead."""


class GainError(UserError):
    """A gain outside its stability bound, or missing."""


def baseline_gamma_max(lambda_max: float) -> float:
    """Eq. 6: the baseline law is stable iff 0 < γ < 2/λ̄ [m/N]."""
    return 2.0 / lambda_max


def lemma1_beta_max(lambda_max: float, alpha: float, dt: float) -> float:
    """Lemma 1: with α > 0 the DSR law (N = 1) is stable iff 0 < β < 4/(λ̄ (α δt + 2)) [m/N]."""
    return 4.0 / (lambda_max * (alpha * dt + 2.0))


def dsr_roots(
    lambdas: Array, alpha: float, beta: float, dt: float, delay_steps: int = 1
) -> npt.NDArray[np.complex128]:
    """Characteristic roots of the DSR law per eigenvalue; shape (len(λ), N + 1).

    For N = 1 this is Eq. 15: z² − (1 − αβδtλ + 1 − βλ) z + (1 − βλ) = 0. For the N-step delay
    of Remark 3: z^{N+1} − (1 − αβδtλ + (1 − βλ)/N) z^N + (1 − βλ)/N = 0.
    """
    lam = np.asarray(lambdas, dtype=np.float64)
    damping = (1.0 - beta * lam) / delay_steps
    linear = 1.0 - alpha * beta * dt * lam + damping
    if delay_steps == 1:
        disc = np.sqrt((linear * linear - 4.0 * damping).astype(np.complex128))
        return np.stack([(linear + disc) / 2.0, (linear - disc) / 2.0], axis=1)
    roots = np.empty((lam.size, delay_steps + 1), dtype=np.complex128)
    for j in range(lam.size):
        poly = np.zeros(delay_steps + 2)
        poly[0] = 1.0
        poly[1] = -linear[j]
        poly[-1] = damping[j]
        roots[j] = np.roots(poly)
    return roots


def dsr_spectral_radius(
    lambdas: Array, alpha: float, beta: float, dt: float, delay_steps: int = 1
) -> float:
    """Largest root magnitude of the DSR law over all modes; < 1 iff stable."""
    return float(np.max(np.abs(dsr_roots(lambdas, alpha, beta, dt, delay_steps))))


def pinned_eigenvalues(scenario: Scenario) -> Array:
    """Eigenvalues of the pinned Laplacian K [N/m] (dense), or for very large networks the
    Gershgorin upper bound alone, which keeps every verdict conservative."""
    index = {robot.id: k for k, robot in enumerate(scenario.robots)}
    n = len(index)
    if n > DENSE_EIGEN_MAX_ROBOTS:
        row = np.array([robot.leader_stiffness or 0.0 for robot in scenario.robots])
        for spring in scenario.springs:
            for end in spring.between:
                row[index[end]] += 2.0 * spring.stiffness
        return np.array([float(row.max())])
    pinned = np.diag([robot.leader_stiffness or 0.0 for robot in scenario.robots])
    for spring in scenario.springs:
        a, b = (index[end] for end in spring.between)
        pinned[a, a] += spring.stiffness
        pinned[b, b] += spring.stiffness
        pinned[a, b] -= spring.stiffness
        pinned[b, a] -= spring.stiffness
    return np.linalg.eigvalsh(pinned)


def check_gains(law: Law, lambdas: Array, dt: float, origin: dict[str, str]) -> None:
    """Raise GainError for any gain ``law`` holds that breaks its stability bound.

    ``lambdas`` are the eigenvalues (or a sample covering [λ_min, λ_max]); ``origin`` maps a gain
    name to where it came from, e.g. {"gamma": "paper.toml: law.gamma"}.
    """
    lambda_max = float(np.max(lambdas))
    if law.gamma is not None:
        bound = baseline_gamma_max(lambda_max)
        if not 0.0 < law.gamma < bound:
            raise GainError(
                f"{origin['gamma']}: gamma = {law.gamma:g} m/N breaks the stability bound "
                f"0 < gamma < 2/λ_max = {bound:.6g} m/N (Eq. 6, λ_max = {lambda_max:.6g} N/m)"
            )
    if law.alpha is None or law.beta is None:
        return
    if law.delay_steps == 1:
        bound = lemma1_beta_max(lambda_max, law.alpha, dt)
        if not 0.0 < law.beta < bound:
            raise GainError(
                f"{origin['beta']}: beta = {law.beta:g} m/N breaks the stability bound "
                f"0 < beta < 4/(λ_max (alpha dt + 2)) = {bound:.6g} m/N (Lemma 1)"
            )
        return
    radius = dsr_spectral_radius(lambdas, law.alpha, law.beta, dt, law.delay_steps)
    if radius >= 1.0:
        raise GainError(
            f"{origin['beta']}: alpha = {law.alpha:g} 1/s, beta = {law.beta:g} m/N with "
            f"delay_steps = {law.delay_steps} are unstable (spectral radius {radius:.4f} ≥ 1); "
            "lower beta"
        )


def check_law(
    law: Law, lambdas: Array, dt: float, origin: dict[str, str], kind: str | None = None
) -> Law:
    """``law`` with its kind set to ``kind`` (if given), holding every gain that kind needs,
    each within its bound. Raises GainError otherwise."""
    chosen = law if kind is None else msgspec.structs.replace(law, kind=kind)
    for name in NEEDS[chosen.kind]:
        if getattr(chosen, name) is None:
            raise GainError(
                f"{origin[name]}: the {chosen.kind} law needs {name}; add it, or run "
                "`cohesive design SCENARIO --settling-time T` to choose it"
            )
    check_gains(chosen, lambdas, dt, origin)
    return chosen


def file_origins(path: object) -> dict[str, str]:
    """Where each gain of a scenario file comes from, for error messages."""
    return {name: f"{path}: law.{name}" for name in ("alpha", "beta", "gamma")}
