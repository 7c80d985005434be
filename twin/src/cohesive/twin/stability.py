"""Stability and settling of both laws: spectral radii, Eq. 8 settling times, and the loop
under stale force readings (the delay margin). The Eq. 15 roots live in cohesive.agent.gains.

Pure numerics over eigenvalues λ [N/m] and gains; no I/O.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from cohesive.twin.network import Network

Array = npt.NDArray[np.float64]

DELAY_ANALYSIS_MAX_ROBOTS = 64
"""The stale-force loop is analysed densely (n·(d+2) states), so only for this many robots."""


def settling_time(spectral_radius: float, dt: float) -> float:
    """Eq. 8: T_s ≈ −4 δt / ln ρ [s] (2 % of a step); infinite when ρ ≥ 1."""
    if spectral_radius >= 1.0:
        return math.inf
    if spectral_radius <= 0.0:
        return dt
    return -4.0 * dt / math.log(spectral_radius)


def baseline_spectral_radius(gamma: float, lambdas: Array) -> float:
    """max_j |1 − γ λ_j| for the baseline (Eq. 4): the slowest mode's decay per step."""
    return float(np.max(np.abs(1.0 - gamma * np.asarray(lambdas))))


def _decay(w: Array) -> Array:
    """−ln|1 − w| [1/step], the decay rate of a root z = 1 − w, exact also for tiny w."""
    with np.errstate(divide="ignore"):
        return np.where(w < 0.5, -np.log1p(-np.minimum(w, 0.5)), -np.log(np.abs(1.0 - w)))


def baseline_decay_rate(gamma: float, lambdas: Array) -> float:
    """min_j −ln|1 − γλ_j| [1/step]: the slowest baseline mode's decay; ≤ 0 when unstable."""
    return float(np.min(_decay(gamma * np.asarray(lambdas, dtype=np.float64))))


def dsr_decay_rate(lambdas: Array, alpha: float, beta: float, dt: float) -> float:
    """min over modes and Eq. 15 roots of −ln|z| [1/step]; ≤ 0 when unstable.

    With z = 1 − w, Eq. 15 reads w² − q w + p = 0, q = βλ(1 + αδt), p = αβδtλ, so the root
    nearest 1 is w = 2p/(q + √(q² − 4p)): exact even when αδt is far below the double
    precision of 1 (very long settling times). Complex pairs have |z|² = 1 − βλ.
    """
    lam = np.asarray(lambdas, dtype=np.float64)
    q = beta * lam * (1.0 + alpha * dt)
    p = alpha * beta * dt * lam
    disc = q * q - 4.0 * p
    real = disc >= 0.0
    root = np.sqrt(np.where(real, disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        near = np.where(q + root > 0.0, 2.0 * p / (q + root), 0.0)
        pair = -0.5 * np.log1p(-np.minimum(beta * lam, 1.0))
    far = 0.5 * (q + root)
    rates = np.where(real, np.minimum(_decay(near), _decay(far)), pair)
    return float(np.min(rates))


def settling_time_from_rate(rate: float, dt: float) -> float:
    """Eq. 8 from a decay rate r = −ln ρ [1/step]: T_s = 4 δt / r [s]; infinite when r ≤ 0."""
    return 4.0 * dt / rate if rate > 0.0 else math.inf


def stale_force_spectral_radius(
    network: Network, alpha: float, beta: float, dt: float, stale_steps: int
) -> float:
    """Spectral radius of the DSR loop when the force reading comes from positions d steps old.

    The leader's virtual spring uses its own current position; the object's force is
    f[m] = L y[m − d]. State: (y[m], …, y[m−d−1]); dense, so only for small networks.
    """
    n, d = network.size, stale_steps
    laplacian = network.laplacian.toarray()
    pinning = np.diag(network.leader_stiffness)
    eye = np.eye(n)
    blocks = d + 2
    system = np.zeros((n * blocks, n * blocks))

    def block(i: int, j: int) -> tuple[slice, slice]:
        return slice(i * n, (i + 1) * n), slice(j * n, (j + 1) * n)

    gain = alpha * beta * dt
    system[block(0, 0)] += eye - gain * pinning + (eye - beta * pinning)
    system[block(0, 1)] += -(eye - beta * pinning)
    system[block(0, d)] += -gain * laplacian - beta * laplacian
    system[block(0, d + 1)] += beta * laplacian
    for i in range(1, blocks):
        system[block(i, i - 1)] = eye
    return float(np.max(np.abs(np.linalg.eigvals(system))))


def delay_margin_steps(
    network: Network, alpha: float, beta: float, dt: float, max_steps: int = 30
) -> int | None:
    """Largest d ≤ ``max_steps`` for which the DSR loop with d-step-old forces is stable.

    −1 when even fresh forces are unstable; None when the network is too large to analyse.
    """
    if network.size > DELAY_ANALYSIS_MAX_ROBOTS:
        return None
    margin = -1
    for d in range(max_steps + 1):
        if stale_force_spectral_radius(network, alpha, beta, dt, d) >= 1.0:
            break
        margin = d
    return margin
