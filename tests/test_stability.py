"""Stability analysis against independent computations: Lemma 1 against numeric roots, Eq. 15
roots against the full system's eigenvalues, and the stale-force loop against simulation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from cohesive.agent.gains import baseline_gamma_max, dsr_spectral_radius, lemma1_beta_max
from cohesive.protocols.scenario import Law, load_scenario
from cohesive.twin.network import Network
from cohesive.twin.simulate import simulate
from cohesive.twin.stability import (
    baseline_spectral_radius,
    delay_margin_steps,
    stale_force_spectral_radius,
)
from tests.networks import RandomNetwork, networks
from tests.reference import dense_matrices

DT = 0.03


def _eq15_root_radius(lambdas: np.ndarray, alpha: float, beta: float, dt: float) -> float:
    """max |z| over np.roots of D(z) = z² − (1 − αβδtλ + 1 − βλ) z + (1 − βλ), per eigenvalue."""
    radius = 0.0
    for lam in lambdas:
        poly = [1.0, -(1 - alpha * beta * dt * lam + 1 - beta * lam), 1 - beta * lam]
        radius = max(radius, float(np.max(np.abs(np.roots(poly)))))
    return radius


@settings(max_examples=200, deadline=None)
@given(
    net=networks(),
    alpha=st.floats(1e-3, 50.0),
    beta_ratio=st.floats(0.01, 3.0),
    dt=st.floats(1e-3, 0.5),
)
def test_lemma1_agrees_with_numeric_roots(
    net: RandomNetwork, alpha: float, beta_ratio: float, dt: float
) -> None:
    k_mat, _, _ = dense_matrices(net.n, net.springs, net.leaders)
    lambdas = np.linalg.eigvalsh(k_mat)
    bound = lemma1_beta_max(float(lambdas[-1]), alpha, dt)
    beta = beta_ratio * bound
    radius = _eq15_root_radius(lambdas, alpha, beta, dt)
    assume(abs(radius - 1.0) > 1e-9)
    assert (beta < bound) == (radius < 1.0)


@settings(max_examples=50, deadline=None)
@given(net=networks(max_robots=5), data=st.data())
def test_dsr_roots_are_the_eigenvalues_of_the_whole_eq13_system(
    net: RandomNetwork, data: st.DataObject
) -> None:
    """Eq. 15 (and its N-step form) per mode gives the spectral radius of the full system."""
    k_mat, _, _ = dense_matrices(net.n, net.springs, net.leaders)
    lambdas = np.linalg.eigvalsh(k_mat)
    alpha = data.draw(st.floats(0.05, 5.0))
    beta = data.draw(st.floats(0.05, 1.2)) * lemma1_beta_max(float(lambdas[-1]), alpha, DT)
    delay = data.draw(st.integers(1, 4))
    n = net.n
    # State (Y[m], Y[m−1], …, Y[m−N]) of Eq. 13 with τ = N δt.
    system = np.zeros((n * (delay + 1), n * (delay + 1)))
    eye = np.eye(n)
    system[:n, :n] = eye - alpha * beta * DT * k_mat + (eye - beta * k_mat) / delay
    system[:n, n * delay :] -= (eye - beta * k_mat) / delay
    for i in range(1, delay + 1):
        system[i * n : (i + 1) * n, (i - 1) * n : i * n] = eye
    expected = float(np.max(np.abs(np.linalg.eigvals(system))))
    assert dsr_spectral_radius(lambdas, alpha, beta, DT, delay) == pytest.approx(expected, rel=1e-7)


@settings(max_examples=100, deadline=None)
@given(net=networks(), ratio=st.floats(0.01, 1.5))
def test_baseline_radius_and_bound(net: RandomNetwork, ratio: float) -> None:
    k_mat, _, _ = dense_matrices(net.n, net.springs, net.leaders)
    lambdas = np.linalg.eigvalsh(k_mat)
    gamma = ratio * baseline_gamma_max(float(lambdas[-1]))
    expected = float(np.max(np.abs(np.linalg.eigvals(np.eye(net.n) - gamma * k_mat))))
    radius = baseline_spectral_radius(gamma, lambdas)
    assert radius == pytest.approx(expected, rel=1e-9)
    assume(abs(radius - 1.0) > 1e-9)
    assert (ratio < 1.0) == (radius < 1.0)


@pytest.fixture(scope="module")
def paper() -> Network:
    return Network.from_scenario(load_scenario("scenarios/paper.toml"))


def test_paper_gains_tolerate_no_stale_step(paper: Network) -> None:
    """The issue's figures: ρ = 1.36 with forces one step old; β = 0.04 m/N tolerates it."""
    assert stale_force_spectral_radius(paper, 0.39, 0.1092, DT, 1) == pytest.approx(1.36, abs=0.005)
    assert stale_force_spectral_radius(paper, 0.39, 0.04, DT, 1) < 1.0
    assert delay_margin_steps(paper, 0.39, 0.1092, DT) == 0
    assert delay_margin_steps(paper, 0.39, 0.04, DT) >= 1


def test_stale_force_verdicts_match_simulation(paper: Network) -> None:
    """Simulated with one-step-old forces, the paper's gains diverge and β = 0.04 settles."""
    source = np.tile([0.0, 0.5, 0.0], (3000, 1))
    with np.errstate(over="ignore", invalid="ignore"):
        unstable = simulate(paper, Law(alpha=0.39, beta=0.1092), DT, source, stale_steps=1)
    assert not np.isfinite(unstable.max_deformation_m) or unstable.max_deformation_m > 1e3
    stable = simulate(paper, Law(alpha=0.39, beta=0.04), DT, source, stale_steps=1)
    assert stable.settling_time_s is not None
    assert stable.deformation[-1] < 1e-6
    fresh = simulate(paper, Law(alpha=0.39, beta=0.1092), DT, source)
    assert fresh.settling_time_s is not None


@settings(max_examples=60, deadline=None)
@given(
    net=networks(),
    alpha=st.floats(1e-9, 50.0),
    beta_ratio=st.floats(0.01, 0.999),
    dt=st.floats(1e-3, 0.5),
)
def test_dsr_decay_rate_is_minus_log_of_the_numeric_root_radius(
    net: RandomNetwork, alpha: float, beta_ratio: float, dt: float
) -> None:
    from cohesive.twin.stability import dsr_decay_rate

    k_mat, _, _ = dense_matrices(net.n, net.springs, net.leaders)
    lambdas = np.linalg.eigvalsh(k_mat)
    beta = beta_ratio * lemma1_beta_max(float(lambdas[-1]), alpha, DT)
    radius = _eq15_root_radius(lambdas, alpha, beta, DT)
    # np.roots resolves 1 − ρ only to ~1e-16, so compare where that is a small error.
    assume(1.0 - radius > 1e-8)
    assert dsr_decay_rate(lambdas, alpha, beta, DT) == pytest.approx(-np.log(radius), rel=1e-6)


@settings(max_examples=20, deadline=None, derandomize=True)
@given(net=networks(), beta_ratio=st.floats(0.05, 0.999))
def test_the_decay_rate_over_alpha_is_unimodal_and_its_peak_is_found(
    net: RandomNetwork, beta_ratio: float
) -> None:
    """The design's assumption, checked with numeric roots on a dense grid of α: the spectral
    radius falls, then rises (so the decay rate rises, then falls); the bounded search finds
    its bottom."""
    from cohesive.twin.design import fastest_alpha
    from cohesive.twin.network import Spectrum

    k_mat, _, _ = dense_matrices(net.n, net.springs, net.leaders)
    lambdas = np.linalg.eigvalsh(k_mat)
    beta = beta_ratio * 4 / (2 * lambdas[-1])
    alphas = np.linspace(0, (4 / (beta * lambdas[-1]) - 2) / DT, 801)[1:-1]
    radii = np.array([_eq15_root_radius(lambdas, a, beta, DT) for a in alphas])
    bottom = int(np.argmin(radii))
    assert np.all(np.diff(radii[: bottom + 1]) <= 1e-12)
    assert np.all(np.diff(radii[bottom:]) >= -1e-12)
    spectrum = Spectrum(float(lambdas[0]), float(lambdas[-1]), lambdas)
    found = fastest_alpha(beta, spectrum, DT)
    # At a deadbeat bottom (βλ = 1) the radius is V-shaped in α, and the bounded search stops
    # within its tolerance of the corner: 1e-6 of radius is far below any settling-time effect.
    assert _eq15_root_radius(lambdas, found, beta, DT) <= radii[bottom] + 1e-6
