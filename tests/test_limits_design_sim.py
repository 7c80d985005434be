"""Limits of ``cohesive sim`` and ``cohesive design``: inputs that used to crash (memory, index
errors, minutes of silent work) either succeed or are refused in one line with exit 2; the
early-stopped unit-step check equals the full simulation; long settling times are exact."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Iterator
from decimal import Decimal, getcontext
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cohesive.agent.trajectory import filtered_step
from cohesive.protocols.scenario import Law, load_scenario
from cohesive.twin.commands import design as design_command
from cohesive.twin.commands import sim as sim_command
from cohesive.twin.design import select_gains, unit_step_speeds
from cohesive.twin.network import Network
from cohesive.twin.scenario_toml import scenario_toml
from cohesive.twin.topologies import chain
from tests.conftest import PAPER, Outcome
from tests.networks import RandomNetwork, networks
from tests.reference import dense_matrices, eq4_run, eq13_run

PAPER_TEXT = PAPER.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def chain_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1000-robot chain of 5 N/m springs led by its first robot, as a scenario file."""
    path = tmp_path_factory.mktemp("chain") / "chain1000.toml"
    path.write_text(scenario_toml(chain(1000)), "utf-8")
    return path


def _paper_with(old: str, new: str, tmp: Path) -> str:
    assert old in PAPER_TEXT
    path = tmp / "edited.toml"
    path.write_text(PAPER_TEXT.replace(old, new), encoding="utf-8")
    return str(path)


# (argv with {paper}, {chain}, {tmp} placeholders, edit of paper.toml or None, expected code)
CRASH_INPUTS: dict[str, tuple[list[str], tuple[str, str] | None, int]] = {
    "sim --duration 1e9": (["sim", "{paper}", "--duration", "1e9"], None, 2),
    "sim, duration = 1e9 in the file": (
        ["sim", "{edited}"],
        ("duration = 120.0", "duration = 1e9"),
        2,
    ),
    "sim, dt = 1e-9 in the file": (["sim", "{edited}"], ("dt = 0.03 ", "dt = 1e-9 "), 2),
    "sim, duration/dt overflows": (
        ["sim", "{edited}", "--duration", "1e300"],
        ("dt = 0.03 ", "dt = 1e-300 "),
        2,
    ),
    "design, duration = 1e9 in the file": (
        ["design", "{edited}", "--settling-time", "10.25"],
        ("duration = 120.0", "duration = 1e9"),
        2,
    ),
    "design T = 1e6 on the paper succeeds": (
        ["design", "{paper}", "--settling-time", "1e6", "--json"],
        None,
        0,
    ),
    "design T = 1e300 on the paper": (["design", "{paper}", "--settling-time", "1e300"], None, 2),
    "design T = 5.2e5 on the 1000-robot chain": (
        ["design", "{chain}", "--settling-time", "5.2e5"],
        None,
        2,
    ),
    "design T = 6e5 on the 1000-robot chain": (
        ["design", "{chain}", "--settling-time", "6e5"],
        None,
        2,
    ),
    "design T = 1e6 on the 1000-robot chain": (
        ["design", "{chain}", "--settling-time", "1e6"],
        None,
        2,
    ),
    "design --plot into a missing folder": (
        ["design", "{missing}", "--settling-time", "10.25", "--plot", "/nonexistent/f.png"],
        None,
        2,
    ),
    "design --plot f.txt": (
        ["design", "{missing}", "--settling-time", "10.25", "--plot", "{tmp}/f.txt"],
        None,
        2,
    ),
    "design --plot onto a folder": (
        ["design", "{missing}", "--settling-time", "10.25", "--plot", "{tmp}/folder.png"],
        None,
        2,
    ),
    "view --replay of an 8-byte MCAP prefix": (["view", "--replay", "{prefix}"], None, 2),
}
MCAP_MAGIC = b"\x89MCAP0\r\n"
"""The 8 bytes that open every MCAP file: what `head -c 8 good.mcap` leaves."""


@pytest.mark.parametrize("case", list(CRASH_INPUTS))
def test_crash_inputs_succeed_or_are_refused_in_one_line(
    case: str,
    cohesive: Callable[..., Outcome],
    chain_file: Path,
    tmp_path: Path,
) -> None:
    """Refusals come before any work: the --plot cases name a scenario that does not even
    exist, so the plot check must have come first."""
    argv, edit, code = CRASH_INPUTS[case]
    (tmp_path / "folder.png").mkdir()
    (tmp_path / "prefix.mcap").write_bytes(MCAP_MAGIC)
    edited = _paper_with(*edit, tmp_path) if edit else ""
    places = {
        "paper": str(PAPER),
        "chain": str(chain_file),
        "tmp": str(tmp_path),
        "edited": edited,
        "missing": str(tmp_path / "missing.toml"),
        "prefix": str(tmp_path / "prefix.mcap"),
    }
    result = cohesive(*(part.format(**places) for part in argv))
    assert result.code == code, result.err
    assert "Traceback" not in result.err
    if code == 2:
        assert len(result.err.strip().splitlines()) == 1, result.err
        assert result.err.startswith(f"cohesive {argv[0]}: error: ")
        if "--plot" in argv:
            assert "--plot" in result.err
    else:
        assert result.json()["settling_time_dsr"] == pytest.approx(1e6, rel=1e-9)


def test_refusals_name_what_to_change(
    cohesive: Callable[..., Outcome], tmp_path: Path, chain_file: Path
) -> None:
    flag = cohesive("sim", str(PAPER), "--duration", "1e9").err
    assert "--duration 1e+09 s at dt = 0.03 s is 3.33e+10 steps" in flag
    assert "allowed: at most one day" in flag
    edited = _paper_with("dt = 0.03 ", "dt = 1e-9 ", tmp_path)
    field = cohesive("sim", edited).err
    assert f"{edited}: trajectory.duration = 120 s at dt = 1e-09 s is 1.2e+11 steps" in field
    slow = cohesive("design", str(PAPER), "--settling-time", "1e300").err
    assert "allowed: T ≤ 1.2e+13 s at dt = 0.03 s" in slow
    # The chain's fastest DSR settling with Remark 2's β: the slowest mode's roots meet at
    # √(1 − βλ_min), λ_j = 5 (2 − 2 cos((2j − 1)π/2001)), so T = −8δt / ln(1 − βλ_min).
    lam_min, lam_max = 5 * (2 - 2 * np.cos(np.array([1, 1999]) * np.pi / 2001))
    beta = 2 / (lam_min + lam_max)
    fastest = -8 * 0.03 / math.log1p(-beta * lam_min)
    chain_refusal = cohesive("design", str(chain_file), "--settling-time", "1e5").err
    assert f"allowed: T ≥ {fastest:.4g} s" in chain_refusal


class _Counted:
    """Counts every step the design simulates: object forces (trajectory runs) and products
    with K (unit-step responses). Raises past ``limit`` so that unbounded work fails fast."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, limit: int) -> None:
        self.forces = self.products = 0
        self.limit = limit
        forces, pinned = Network.forces, Network.pinned_laplacian.fget
        counter = self

        class CountingMatrix:
            def __init__(self, matrix: Any) -> None:
                self.matrix = matrix

            def __matmul__(self, vector: Any) -> Any:
                counter.products += 1
                counter.check()
                return self.matrix @ vector

            def __getattr__(self, name: str) -> Any:
                return getattr(self.matrix, name)

        def counted_forces(network: Network, displacement: Any) -> Any:
            counter.forces += 1
            counter.check()
            return forces(network, displacement)

        monkeypatch.setattr(Network, "forces", counted_forces)
        monkeypatch.setattr(
            Network, "pinned_laplacian", property(lambda net: CountingMatrix(pinned(net)))
        )

    def check(self) -> None:
        if self.forces + self.products > self.limit:
            raise AssertionError(f"more than {self.limit} simulated steps")


TRAJECTORY_WORK = 2 * ((4000 + 1) + (32 + 1))
"""Baseline and DSR on the paper's 4000-step trajectory (4001 samples), each timed on 32 steps
(33 samples) first."""


@pytest.mark.parametrize("settling", [1e4, 1e5])
def test_long_settling_times_cost_about_the_same_work(
    settling: float, cohesive: Callable[..., Outcome], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The unit-step check covers 2T/δt = 6.7e5 and 6.7e6 steps; it may simulate 1000."""
    counted = _Counted(monkeypatch, TRAJECTORY_WORK + 2 * 1000)
    result = cohesive("design", str(PAPER), "--settling-time", f"{settling:g}", "--json")
    assert result.code == 0, result.err
    assert counted.forces == TRAJECTORY_WORK
    assert 0 < counted.products < 1000
    assert result.json()["alpha"] == pytest.approx(4.0 / settling, rel=1e-3)


def _paper_matrices() -> tuple[np.ndarray, np.ndarray]:
    k_mat, b_vec, _ = dense_matrices(4, [(0, 1, 5.0), (1, 2, 5.0), (2, 3, 5.0)], {0: 5.0})
    return k_mat, b_vec


def _largest_step(run: np.ndarray, dt: float) -> float:
    return float(np.abs(np.diff(run, axis=0)).max()) / dt


@pytest.mark.parametrize("settling", [10.25, 100.0, 1000.0])
def test_unit_step_speeds_equal_the_full_simulation(
    settling: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Against Eq. 4 and Eq. 13 run densely over all 2T/δt steps, with at most 1000 steps done."""
    network = Network.from_scenario(load_scenario(PAPER))
    gains = select_gains(network, 0.03, settling)
    counted = _Counted(monkeypatch, 1000)
    baseline, dsr = unit_step_speeds(network, gains, 0.03, settling)
    assert counted.forces == 0
    k_mat, b_vec = _paper_matrices()
    y_d = np.ones((math.ceil(2 * settling / 0.03), 1))
    expected_b = _largest_step(eq4_run(k_mat, b_vec, gains.gamma, y_d), 0.03)
    expected_d = _largest_step(eq13_run(k_mat, b_vec, gains.alpha, gains.beta, 0.03, y_d), 0.03)
    assert baseline == pytest.approx(expected_b, rel=1e-12)
    assert dsr == pytest.approx(expected_d, rel=1e-12)


@settings(max_examples=25, deadline=None)
@given(
    net=networks(max_robots=6),
    gamma_ratio=st.floats(0.05, 0.999),
    beta_ratio=st.floats(0.2, 1.0),
    alpha_ratio=st.floats(0.005, 0.95),
    settling=st.floats(0.5, 30.0),
)
def test_early_stopped_peak_equals_the_full_run_on_random_networks(
    net: RandomNetwork,
    gamma_ratio: float,
    beta_ratio: float,
    alpha_ratio: float,
    settling: float,
) -> None:
    """Any stable gains (with or without the maximum principle) on random networks."""
    from cohesive.twin.step_speed import baseline_peak_speed, dsr_recurrence, peak_speed

    k_mat, b_vec, _ = dense_matrices(net.n, net.springs, net.leaders)
    lam = np.linalg.eigvalsh(k_mat)
    dt = 0.03
    gamma = gamma_ratio * 2 / (lam[0] + lam[-1])
    beta = beta_ratio * 2 / (lam[0] + lam[-1])
    alpha = alpha_ratio * (4 / (beta * lam[-1]) - 2) / dt
    network = Network.from_scenario(net.scenario(Law()))
    steps = math.ceil(2 * settling / dt)
    y_d = np.ones((steps, 1))
    found_b = baseline_peak_speed(network, gamma, dt, steps, what="test")
    law = dsr_recurrence(alpha, beta, dt)
    found_d = peak_speed(network, law, dt, steps, what="test", label="DSR")
    assert found_b == pytest.approx(_largest_step(eq4_run(k_mat, b_vec, gamma, y_d), dt), rel=1e-9)
    expected_d = _largest_step(eq13_run(k_mat, b_vec, alpha, beta, dt, y_d), dt)
    assert found_d == pytest.approx(expected_d, rel=1e-9)


def _decimal_settling_time(lambdas: np.ndarray, alpha: float, beta: float, dt: float) -> float:
    """Eq. 8 on the largest Eq. 15 root, solved with 60 decimal digits."""
    getcontext().prec = 60
    radius = Decimal(0)
    a, b, d = Decimal(alpha), Decimal(beta), Decimal(dt)
    for value in lambdas:
        lam = Decimal(float(value))
        linear = 2 - b * lam - a * b * d * lam
        constant = 1 - b * lam
        disc = linear * linear - 4 * constant
        if disc >= 0:
            root = disc.sqrt()
            radius = max(radius, abs((linear + root) / 2), abs((linear - root) / 2))
        else:
            radius = max(radius, constant.sqrt())
    return float(-4 * d / radius.ln())


@pytest.mark.parametrize("settling", [10.25, 1e6, 1e12, 1.2e13])
def test_designed_settling_times_are_exact_for_long_targets(settling: float) -> None:
    network = Network.from_scenario(load_scenario(PAPER))
    gains = select_gains(network, 0.03, settling)
    lambdas = network.spectrum.modes()
    assert _decimal_settling_time(lambdas, gains.alpha, gains.beta, 0.03) == pytest.approx(
        settling, rel=1e-9
    )
    baseline = Decimal(1) - Decimal(gains.gamma) * Decimal(float(lambdas[0]))
    assert float(-4 * Decimal("0.03") / baseline.ln()) == pytest.approx(settling, rel=1e-9)


def test_design_ignores_the_files_unstable_gains(
    cohesive: Callable[..., Outcome], tmp_path: Path
) -> None:
    unstable = _paper_with("beta = 0.1092 ", "beta = 5.0 ", tmp_path)
    refused = cohesive("sim", unstable)
    assert refused.code == 2
    assert "breaks the stability bound" in refused.err
    result = cohesive("design", unstable, "--settling-time", "10.25", "--json")
    assert result.code == 0, result.err
    assert result.json()["beta"] == pytest.approx(0.109508, rel=1e-5)
    broken = _paper_with("stiffness = 5.0                # k̂_{1,2}", "stiffness = -5.0 #", tmp_path)
    invalid = cohesive("design", broken, "--settling-time", "10.25")
    assert invalid.code == 2
    assert "stiffness" in invalid.err


@pytest.mark.parametrize("command", [sim_command, design_command])
def test_every_flag_states_its_default_once(command: Any) -> None:
    parser = argparse.ArgumentParser()
    command.add_arguments(parser)
    for action in parser._actions:
        if action.option_strings and action.dest != "help":
            text = action.help or ""
            assert text.count("(default:") + text.count("(required)") == 1, action.dest
            if action.metavar not in (None, "FILE") and action.dest != "law":
                assert "[" in text, f"{action.dest}: no unit"


def test_streamed_summary_equals_the_recorded_run() -> None:
    from cohesive.agent.trajectory import filtered_step_stream
    from cohesive.twin.simulate import simulate, simulate_summary

    scenario = load_scenario(PAPER)
    network = Network.from_scenario(scenario)
    step = np.array(scenario.trajectory.step)
    for law in (scenario.law, msgspec.structs.replace(scenario.law, kind="baseline")):
        whole = simulate(network, law, 0.03, filtered_step(step, 0.1, 0.03, 900), target=step)
        source: Iterator[np.ndarray] = filtered_step_stream(step, 0.1, 0.03)
        streamed = simulate_summary(network, law, 0.03, source, 900, step)
        assert streamed.summary() == whole.summary()
