"""Distributed lockstep trials reproduce the offline simulator: every robot as its own agent
process, and mixes of agent processes and virtual robots, for both laws."""

from __future__ import annotations

import pytest

from tests.runtime import launch

PAPER = "scenarios/paper.toml"
GRID = "scenarios/grid9.toml"
KEYS = ("max_deformation_m", "max_force_n", "max_speed_m_s")


def _sim(path: str, law: str, duration: float) -> dict[str, float]:
    import contextlib
    import io
    import json

    from cohesive.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["sim", path, "--law", law, "--duration", str(duration), "--json"]) == 0
    return json.loads(out.getvalue())


def _assert_equal(path: str, agents: list[str], law: str, duration: float) -> None:
    metrics, _ = launch(path, agents, "lockstep", law, duration)
    reference = _sim(path, law, duration)
    observed = {
        "max_deformation_m": float(metrics.deformation.max()),
        "max_force_n": float(metrics.largest_force.max()),
        "max_speed_m_s": metrics.max_speed,
    }
    for key in KEYS:
        assert observed[key] == pytest.approx(reference[key], rel=1e-9), key
    assert metrics.settling_time == reference["settling_time_s"]
    assert metrics.count - 1 == reference["steps"]


@pytest.mark.slow
@pytest.mark.parametrize("law", ["dsr", "baseline"])
def test_paper_with_four_agent_processes_equals_the_simulator(law: str) -> None:
    _assert_equal(PAPER, ["r1", "r2", "r3", "r4"], law, 120.0)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("agents", "law"),
    [
        (["r1", "r5", "r9"], "dsr"),  # both leaders and the centre as processes
        (["r2", "r4", "r6", "r8"], "baseline"),  # followers only; the twin runs both leaders
        ([], "dsr"),  # every robot virtual
        ([f"r{k}" for k in range(1, 10)], "dsr"),  # every robot a process
    ],
    ids=["leaders+centre", "followers", "all-virtual", "all-agents"],
)
def test_grid_mixes_equal_the_simulator(agents: list[str], law: str) -> None:
    _assert_equal(GRID, agents, law, 20.0)


@pytest.mark.slow
def test_paper_mix_of_two_agents_and_two_virtual_robots() -> None:
    _assert_equal(PAPER, ["r1", "r3"], "dsr", 60.0)
