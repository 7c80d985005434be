"""The offline simulator: the paper's Table I, and exactly the matrix forms Eq. 4 / Eq. 13 on
any valid network (uneven stiffness, several leaders, grids, rings, steps on two axes)."""

from __future__ import annotations

from collections.abc import Callable

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cohesive.agent.trajectory import filtered_step
from cohesive.protocols.scenario import Law, Robot, Scenario, Spring, Trajectory
from cohesive.twin.network import Network
from cohesive.twin.simulate import simulate
from cohesive.twin.topologies import Options, chain, grid, ring
from tests.conftest import PAPER, Outcome
from tests.networks import RandomNetwork, networks
from tests.reference import dense_matrices, eq4_run, eq13_run, pairwise_deformation

TABLE_I = {
    "baseline": {"max_deformation_m": 0.05824, "max_force_n": 0.146},
    "dsr": {"max_deformation_m": 0.00563, "max_force_n": 0.014},
}


@pytest.mark.parametrize("law", ["baseline", "dsr"])
def test_reproduces_table_one(law: str, cohesive: Callable[..., Outcome]) -> None:
    result = cohesive("sim", str(PAPER), "--law", law, "--json")
    assert result.code == 0, result.err
    values = result.json()
    assert set(values) == {
        "law",
        "max_deformation_m",
        "max_force_n",
        "settling_time_s",
        "max_speed_m_s",
        "steps",
    }
    assert values["law"] == law
    assert values["steps"] == 4000
    expected = TABLE_I[law]
    assert values["max_deformation_m"] == pytest.approx(expected["max_deformation_m"], rel=1e-3)
    # Table I prints f̄ to three decimals; the model gives 0.14582 N and 0.014004 N.
    assert round(values["max_force_n"], 3) == expected["max_force_n"]
    if law == "dsr":
        assert values["max_force_n"] == pytest.approx(0.014, rel=1e-3)
    # The paper keeps speeds below v_max = 5 cm/s on this trajectory.
    assert values["max_speed_m_s"] < 0.05


def test_compare_shows_ninety_percent_reductions(cohesive: Callable[..., Outcome]) -> None:
    values = cohesive("sim", str(PAPER), "--compare", "--json").json()
    assert round(values["reduction"]["max_deformation"], 2) == 0.90
    assert round(values["reduction"]["max_force"], 2) == 0.90
    table = cohesive("sim", str(PAPER), "--compare")
    assert table.code == 0
    assert "reduction" in table.out
    assert "90.3 %" in table.out
    assert "90.4 %" in table.out


def _reference_run(net: Scenario, y_d: np.ndarray) -> np.ndarray:
    index = {robot.id: k for k, robot in enumerate(net.robots)}
    springs = [(index[s.between[0]], index[s.between[1]], s.stiffness) for s in net.springs]
    leaders = {k: r.leader_stiffness for k, r in enumerate(net.robots) if r.leader_stiffness}
    k_mat, b_vec, _ = dense_matrices(len(net.robots), springs, leaders)
    law = net.law
    if law.kind == "baseline":
        assert law.gamma is not None
        return eq4_run(k_mat, b_vec, law.gamma, y_d)
    assert law.alpha is not None
    assert law.beta is not None
    return eq13_run(k_mat, b_vec, law.alpha, law.beta, net.dt, y_d, law.delay_steps)


def _uneven_two_leaders() -> Scenario:
    robots = [
        Robot(id="a", leader_stiffness=3.0),
        Robot(id="b", home=(0.2, 0.0, 0.0)),
        Robot(id="c", home=(0.4, 0.1, 0.0)),
        Robot(id="d", home=(0.6, 0.0, 0.0), leader_stiffness=8.0),
        Robot(id="e", home=(0.8, 0.0, 0.2)),
    ]
    springs = [
        Spring(between=("a", "b"), stiffness=2.0),
        Spring(between=("b", "c"), stiffness=9.0),
        Spring(between=("c", "d"), stiffness=4.5),
        Spring(between=("d", "e"), stiffness=1.2),
        Spring(between=("a", "c"), stiffness=0.7),
    ]
    return Scenario(
        name="uneven",
        dt=0.02,
        law=Law(kind="dsr", alpha=0.6, beta=0.05, gamma=0.03),
        robots=robots,
        springs=springs,
        trajectory=Trajectory(step=(0.3, -0.4, 0.0), cutoff=0.3, duration=20.0),
    )


CASES = {
    "uneven stiffness, two leaders, two-axis step": _uneven_two_leaders(),
    "grid 4x5": grid(
        4,
        5,
        Options(
            law=Law(alpha=0.4, beta=0.02, gamma=0.01),
            trajectory=Trajectory(step=(0.2, 0.3, 0.0), cutoff=0.2, duration=15.0),
        ),
    ),
    "ring 7, two leaders": ring(
        7,
        Options(
            leaders=(0, 3),
            law=Law(alpha=0.4, beta=0.04, gamma=0.02),
            trajectory=Trajectory(step=(0.0, 0.5, 0.1), cutoff=0.1, duration=15.0),
        ),
    ),
    "chain 6, delay N = 3": chain(
        6,
        Options(
            law=Law(alpha=0.3, beta=0.02, gamma=0.02, delay_steps=3),
            trajectory=Trajectory(step=(0.0, 0.5, 0.0), cutoff=0.1, duration=15.0),
        ),
    ),
}


@pytest.mark.parametrize("kind", ["baseline", "dsr"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_simulator_is_exactly_the_matrix_form(case: str, kind: str) -> None:
    scenario = msgspec.structs.replace(
        CASES[case], law=msgspec.structs.replace(CASES[case].law, kind=kind)
    )
    network = Network.from_scenario(scenario)
    t = scenario.trajectory
    y_d = filtered_step(t.step, t.cutoff, scenario.dt, scenario.steps)
    result = simulate(network, scenario.law, scenario.dt, y_d, record=True)
    expected = _reference_run(scenario, y_d)
    assert result.positions is not None
    np.testing.assert_allclose(result.positions, expected, rtol=0, atol=1e-12)
    deformations = [pairwise_deformation(frame) for frame in expected]
    np.testing.assert_allclose(result.deformation, deformations, rtol=1e-9, atol=1e-14)
    _, _, laplacian = dense_matrices(
        network.size,
        [
            (network.ids.index(s.between[0]), network.ids.index(s.between[1]), s.stiffness)
            for s in scenario.springs
        ],
        {},
    )
    forces = [np.max(np.linalg.norm(laplacian @ frame, axis=1)) for frame in expected]
    np.testing.assert_allclose(result.largest_force, forces, rtol=1e-9, atol=1e-14)
    speeds = np.linalg.norm(np.diff(expected, axis=0), axis=2).max() / scenario.dt
    assert result.max_speed_m_s == pytest.approx(speeds, rel=1e-9)


@settings(max_examples=40, deadline=None)
@given(net=networks(), kind=st.sampled_from(["baseline", "dsr"]), seed=st.integers(0, 2**32 - 1))
def test_random_networks_match_the_matrix_form(net: RandomNetwork, kind: str, seed: int) -> None:
    k_mat, _, _ = dense_matrices(net.n, net.springs, net.leaders)
    lam_max = float(np.linalg.eigvalsh(k_mat)[-1])
    law = Law(kind=kind, alpha=0.5, beta=0.9 * 4 / (lam_max * 2.05), gamma=1.5 / lam_max)  # type: ignore[arg-type]
    scenario = net.scenario(law)
    y_d = np.random.default_rng(seed).normal(size=(40, 3))
    result = simulate(Network.from_scenario(scenario), law, scenario.dt, y_d, record=True)
    assert result.positions is not None
    np.testing.assert_allclose(result.positions, _reference_run(scenario, y_d), rtol=0, atol=1e-12)


def test_settling_time_is_when_the_last_robot_stays_within_two_percent() -> None:
    scenario = CASES["uneven stiffness, two leaders, two-axis step"]
    network = Network.from_scenario(scenario)
    y_d = filtered_step(scenario.trajectory.step, 0.3, scenario.dt, 2000)
    result = simulate(network, scenario.law, scenario.dt, y_d, record=True)
    assert result.positions is not None
    distance = np.linalg.norm(result.positions - np.asarray(scenario.trajectory.step), axis=2)
    outside = np.flatnonzero(distance.max(axis=1) > 0.02 * np.linalg.norm(scenario.trajectory.step))
    assert result.settling_time_s == pytest.approx((outside[-1] + 1) * scenario.dt)
    short = simulate(network, scenario.law, scenario.dt, y_d[:100])
    assert short.settling_time_s is None


@pytest.mark.slow
@pytest.mark.parametrize(
    "build", [lambda: chain(10_000), lambda: grid(100, 100)], ids=["chain", "grid"]
)
def test_ten_thousand_robots_thousand_steps(build: Callable[[], Scenario]) -> None:
    scenario = build()
    network = Network.from_scenario(scenario)
    law = Law(alpha=0.39, beta=0.01)
    y_d = filtered_step((0.0, 0.5, 0.0), 0.1, 0.03, 1000)
    result = simulate(network, law, 0.03, y_d)
    assert result.steps == 1000
    assert np.all(np.isfinite(result.deformation))
    assert 0.0 < result.max_deformation_m < 0.5


def test_large_network_spectrum_matches_the_chain_formula() -> None:
    """Above the dense limit only λ_min and λ_max are computed (sparse): check them against the
    pinned path's closed form k (2 − 2 cos((2j − 1)π/(2n + 1)))."""
    n = 3000
    spectrum = Network.from_scenario(chain(n)).spectrum
    assert spectrum.eigenvalues is None
    angles = (2 * np.array([1, n]) - 1) * np.pi / (2 * n + 1)
    lam_min, lam_max = 5.0 * (2 - 2 * np.cos(angles))
    assert spectrum.lambda_min == pytest.approx(lam_min, rel=1e-8)
    assert spectrum.lambda_max == pytest.approx(lam_max, rel=1e-8)
