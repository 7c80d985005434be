"""Stability bounds on the gains, from the largest pinned-Laplacian eigenvalue λ̄ [N/m] alone.

Pure arithmetic, so any process that knows λ̄ (agent, twin, CLI) refuses unstable gains the same
way. ``check_gains`` raises ``GainError`` naming the gain and its bound.
"""

from __future__ import annotations

from cohesive.protocols.errors import UserError


class GainError(UserError):
    """A gain outside its stability bound."""


def baseline_gamma_max(lambda_max: float) -> float:
    """Eq. 6: the baseline law is stable iff 0 < γ < 2/λ̄ [m/N]."""
    return 2.0 / lambda_max


def lemma1_beta_max(lambda_max: float, alpha: float, dt: float) -> float:
    """Lemma 1: with α > 0 the DSR law (N = 1) is stable iff 0 < β < 4/(λ̄ (α δt + 2)) [m/N]."""
    return 4.0 / (lambda_max * (alpha * dt + 2.0))


def check_baseline_gain(gamma: float, lambda_max: float, where: str) -> None:
    """Raise GainError unless 0 < γ < 2/λ̄; ``where`` names the gain's origin (file field, flag)."""
    bound = baseline_gamma_max(lambda_max)
    if not 0.0 < gamma < bound:
        raise GainError(
            f"{where}: gamma = {gamma:g} m/N breaks the stability bound "
            f"0 < gamma < 2/λ_max = {bound:.6g} m/N (Eq. 6, λ_max = {lambda_max:.6g} N/m)"
        )


def check_dsr_gains(alpha: float, beta: float, lambda_max: float, dt: float, where: str) -> None:
    """Raise GainError unless α > 0 and 0 < β < 4/(λ̄(αδt + 2)) (Lemma 1, N = 1)."""
    if not alpha > 0.0:
        raise GainError(f"{where}: alpha = {alpha:g} 1/s must be > 0 (Lemma 1)")
    bound = lemma1_beta_max(lambda_max, alpha, dt)
    if not 0.0 < beta < bound:
        raise GainError(
            f"{where}: beta = {beta:g} m/N breaks the stability bound "
            f"0 < beta < 4/(λ_max (alpha dt + 2)) = {bound:.6g} m/N (Lemma 1)"
        )
