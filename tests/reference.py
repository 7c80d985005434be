"""Independent reference computations for the tests: dense numpy, written from the paper's
equations directly and sharing no code with the library under test."""

from __future__ import annotations

import itertools

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


def dense_matrices(
    n: int, springs: list[tuple[int, int, float]], leaders: dict[int, float]
) -> tuple[Array, Array, Array]:
    """(K, B, L): the pinned Laplacian of Eq. 5, the leader vector B and the spring Laplacian."""
    stiff = np.zeros((n, n))
    for a, b, k in springs:
        stiff[a, b] += k
        stiff[b, a] += k
    laplacian = np.diag(stiff.sum(axis=1)) - stiff
    b_vec = np.zeros(n)
    for k, value in leaders.items():
        b_vec[k] = value
    return laplacian + np.diag(b_vec), b_vec, laplacian


def eq4_run(k_mat: Array, b_vec: Array, gamma: float, y_d: Array) -> Array:
    """Eq. 4: Y[m+1] = (I − γK) Y[m] + γ B y_d[m]; returns Y[0…M], shape (M+1, n, axes)."""
    n = len(b_vec)
    out = np.zeros((len(y_d) + 1, n, y_d.shape[1]))
    step = np.eye(n) - gamma * k_mat
    for m in range(len(y_d)):
        out[m + 1] = step @ out[m] + gamma * np.outer(b_vec, y_d[m])
    return out


def eq13_run(
    k_mat: Array,
    b_vec: Array,
    alpha: float,
    beta: float,
    dt: float,
    y_d: Array,
    delay: int = 1,
) -> Array:
    """Eq. 13 with τ = N δt: Y[m+1] = Y − αβδt K Y + αβδt B y_d + (I − βK)(Y − Y[m−N]) / N."""
    n = len(b_vec)
    out = np.zeros((len(y_d) + 1, n, y_d.shape[1]))
    eye = np.eye(n)
    for m in range(len(y_d)):
        past = out[m - delay] if m - delay >= 0 else np.zeros_like(out[m])
        out[m + 1] = (
            out[m]
            - alpha * beta * dt * (k_mat @ out[m])
            + alpha * beta * dt * np.outer(b_vec, y_d[m])
            + (eye - beta * k_mat) @ (out[m] - past) / delay
        )
    return out


def pairwise_deformation(points: Array) -> float:
    """max_{k,j} ‖y_j − y_k‖ by brute force over every pair."""
    return max(
        (float(np.linalg.norm(a - b)) for a, b in itertools.combinations(points, 2)), default=0.0
    )


def filtered_step_closed_form(step: Array, cutoff: float, dt: float, steps: int) -> Array:
    """Eq. 16 solved: y_d[0] = 0 and y_d[m] = s (1 − (1 − b) a^{m−1}) for m ≥ 1."""
    a = (2 - cutoff * dt) / (2 + cutoff * dt)
    b = cutoff * dt / (2 + cutoff * dt)
    m = np.arange(steps)
    scale = np.where(m >= 1, 1.0 - (1.0 - b) * a ** np.maximum(m - 1, 0), 0.0)
    return scale[:, None] * np.asarray(step)[None, :]
