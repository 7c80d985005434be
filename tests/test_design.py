"""``cohesive design``: the paper's gains from T = 10.25 s, stability figures, the delay margin
and the sensing-delay design, checked against independent computations."""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings

from cohesive.cli import main
from cohesive.protocols.scenario import Law
from cohesive.twin.design import select_gains
from cohesive.twin.network import Network
from tests.conftest import PAPER, Outcome
from tests.networks import RandomNetwork, networks
from tests.reference import dense_matrices, eq4_run, eq13_run

KEYS = {
    "gamma",
    "alpha",
    "beta",
    "eigenvalues",
    "spectral_radius_baseline",
    "spectral_radius_dsr",
    "lemma1_beta_max",
    "stable",
    "settling_time_baseline",
    "settling_time_dsr",
    "delay_margin_steps",
}


@pytest.fixture(scope="module")
def paper_design() -> dict[str, object]:

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["design", str(PAPER), "--settling-time", "10.25", "--json"]) == 0
    return json.loads(out.getvalue())


def test_paper_gains_within_two_percent(paper_design: dict[str, float]) -> None:
    assert set(paper_design) >= KEYS
    assert paper_design["gamma"] == pytest.approx(0.0193, rel=0.02)
    assert paper_design["alpha"] == pytest.approx(0.39, rel=0.02)
    assert paper_design["beta"] == pytest.approx(0.1092, rel=0.02)
    assert paper_design["stable"] is True
    assert paper_design["delay_margin_steps"] == 0


def test_paper_eigenvalues_and_bounds(paper_design: dict[str, float]) -> None:
    """Pinned path of 4 equal 5 N/m springs: λ_j = 5 (2 − 2 cos((2j − 1)π/9))."""
    expected = 5.0 * (2 - 2 * np.cos((2 * np.arange(1, 5) - 1) * np.pi / 9))
    np.testing.assert_allclose(paper_design["eigenvalues"], expected, rtol=1e-12)
    lam_max = expected[-1]
    assert paper_design["lemma1_beta_max"] == pytest.approx(
        4 / (lam_max * (paper_design["alpha"] * 0.03 + 2)), rel=1e-12
    )
    assert paper_design["spectral_radius_baseline"] == pytest.approx(
        max(abs(1 - paper_design["gamma"] * expected)), rel=1e-12
    )
    assert paper_design["settling_time_baseline"] == pytest.approx(10.25, rel=1e-6)
    assert paper_design["settling_time_dsr"] == pytest.approx(10.25, rel=1e-6)


def test_designed_settling_time_shows_in_a_step_response(paper_design: dict[str, float]) -> None:
    """Eq. 8 is an estimate: a simulated unit step settles (2 %) within a few δt of T for the
    baseline and close to it for DSR."""
    k_mat, b_vec, _ = dense_matrices(4, [(0, 1, 5.0), (1, 2, 5.0), (2, 3, 5.0)], {0: 5.0})
    y_d = np.ones((1500, 1))
    for run in (
        eq4_run(k_mat, b_vec, paper_design["gamma"], y_d),
        eq13_run(k_mat, b_vec, paper_design["alpha"], paper_design["beta"], 0.03, y_d),
    ):
        outside = np.flatnonzero(np.abs(run[:, :, 0] - 1.0).max(axis=1) > 0.02)
        assert (outside[-1] + 1) * 0.03 == pytest.approx(10.25, rel=0.25)


def _largest_step(run: np.ndarray) -> float:
    return float(np.abs(np.diff(run, axis=0)).max())


@settings(max_examples=15, deadline=None)
@given(net=networks(max_robots=6))
def test_design_keeps_the_dsr_unit_step_speed_below_the_baseline(net: RandomNetwork) -> None:
    scenario = net.scenario(Law())
    network = Network.from_scenario(scenario)
    k_mat, b_vec, _ = dense_matrices(net.n, net.springs, net.leaders)
    lambdas = np.linalg.eigvalsh(k_mat)
    fastest = -4 * 0.03 / np.log((lambdas[-1] - lambdas[0]) / (lambdas[-1] + lambdas[0]) + 1e-300)
    target = max(3.0, 5.0 * fastest)
    gains = select_gains(network, 0.03, target)
    steps = int(2 * target / 0.03) + 1
    y_d = np.ones((steps, 1))
    base = eq4_run(k_mat, b_vec, gains.gamma, y_d)
    dsr = eq13_run(k_mat, b_vec, gains.alpha, gains.beta, 0.03, y_d)
    assert _largest_step(dsr) <= _largest_step(base) * (1 + 1e-9)
    assert 0 < gains.beta < 4 / (lambdas[-1] * (gains.alpha * 0.03 + 2))


@pytest.mark.parametrize(("stiffness", "settling"), [(5.0, 1.0), (0.7, 10.25), (12.0, 3.0)])
def test_one_robot_keeps_remark_2s_beta(stiffness: float, settling: float) -> None:
    """A leader alone: Remark 2's β = 1/k̂ makes the DSR's fast root 0 and its slow one that of
    the baseline, so both laws move alike (dense Eq. 4 and Eq. 13 runs agree) and nothing calls
    for a lower β; a rounding difference between the two speeds once lowered it by 10 %."""
    net = RandomNetwork(1, [], {0: stiffness})
    gains = select_gains(Network.from_scenario(net.scenario(Law())), 0.03, settling)
    assert gains.beta == pytest.approx(1.0 / stiffness, rel=1e-12)
    k_mat, b_vec, _ = dense_matrices(1, [], {0: stiffness})
    y_d = np.ones((int(2 * settling / 0.03) + 1, 1))
    base = eq4_run(k_mat, b_vec, gains.gamma, y_d)
    dsr = eq13_run(k_mat, b_vec, gains.alpha, gains.beta, 0.03, y_d)
    assert _largest_step(dsr) == pytest.approx(_largest_step(base), rel=1e-9)


def test_sensing_delay_design_tolerates_one_stale_step(cohesive: Callable[..., Outcome]) -> None:
    result = cohesive(
        "design", str(PAPER), "--settling-time", "10.25", "--sensing-delay", "1", "--json"
    )
    assert result.code == 0, result.err
    values = result.json()
    assert values["delay_margin_steps"] >= 1
    assert values["beta"] < 0.1092
    assert values["deformation_price"] > 1.0
    assert values["max_deformation_m"] > values["max_deformation_nominal_m"]
    # Independent check: one-step-old forces, simulated densely, still settle near T.
    k_mat, b_vec, laplacian = dense_matrices(4, [(0, 1, 5.0), (1, 2, 5.0), (2, 3, 5.0)], {0: 5.0})
    alpha, beta, dt = values["alpha"], values["beta"], 0.03
    pins = k_mat - laplacian
    y = [np.zeros(4)] * 3
    for _ in range(2000):
        now, prev, older = y[-1], y[-2], y[-3]
        sensed, sensed_prev = laplacian @ prev, laplacian @ older
        nxt = (
            now
            - alpha * beta * dt * (sensed + pins @ now)
            + alpha * beta * dt * b_vec
            + (np.eye(4) - beta * pins) @ (now - prev)
            - beta * (sensed - sensed_prev)
        )
        y.append(nxt)
    trace = np.array(y)
    outside = np.flatnonzero(np.abs(trace - 1.0).max(axis=1) > 0.02)
    assert (outside[-1] + 1 - 2) * dt < 1.3 * 10.25


def test_unreachable_settling_time_is_refused(cohesive: Callable[..., Outcome]) -> None:
    result = cohesive("design", str(PAPER), "--settling-time", "1")
    assert result.code == 2
    assert result.err.strip() == (
        "cohesive design: error: --settling-time: 1 s is faster than the baseline law can settle "
        "on this network; allowed: T ≥ 1.756 s"
    )


def test_speed_limit_is_enforced(cohesive: Callable[..., Outcome]) -> None:
    ok = cohesive("design", str(PAPER), "--settling-time", "10.25", "--v-max", "0.05")
    assert ok.code == 0, ok.err
    refused = cohesive("design", str(PAPER), "--settling-time", "10.25", "--v-max", "0.01")
    assert refused.code == 2
    assert "--v-max: the baseline law reaches 0.03431 m/s" in refused.err


def test_plot_draws_figure_two(cohesive: Callable[..., Outcome], tmp_path: Path) -> None:
    target = tmp_path / "fig2.png"
    result = cohesive("design", str(PAPER), "--settling-time", "10.25", "--plot", str(target))
    assert result.code == 0, result.err
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert target.stat().st_size > 20_000
    assert "plot written to" in result.out


def test_text_report_is_readable(cohesive: Callable[..., Outcome]) -> None:
    result = cohesive("design", str(PAPER), "--settling-time", "10.25")
    assert result.code == 0
    assert "gamma = 0.0192996 m/N" in result.out
    assert "delay margin: 0 steps" in result.out
