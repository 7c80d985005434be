"""What the commands print reads right: short id lists for big fleets, one error line where
one is due, counts in the singular, tables whose columns line up past D̄."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from cohesive.twin.commands.trials import _table
from cohesive.twin.table import display_width
from tests.conftest import PAPER, Outcome
from tests.runtime import free_endpoint


def chain_text(robots: int) -> str:
    """A scenario: a chain of ``robots`` robots 0.3 m apart, r0 the leader, 5 N/m springs."""
    lines = ['name = "chain"', "dt = 0.03", "", "[law]", 'kind = "baseline"', "gamma = 0.001"]
    for k in range(robots):
        lines += ["", "[[robots]]", f'id = "r{k}"', f"home = [{0.3 * k:.1f}, 0.0, 0.0]"]
        lines += ["leader_stiffness = 5.0"] if k == 0 else []
    for k in range(robots - 1):
        lines += ["", "[[springs]]", f'between = ["r{k}", "r{k + 1}"]', "stiffness = 5.0"]
    lines += ["", "[trajectory]", 'kind = "filtered_step"', "step = [0.0, 0.5, 0.0]"]
    return "\n".join([*lines, "cutoff = 0.1", "duration = 1.0", ""])


@pytest.mark.slow
def test_up_names_a_thousand_robots_in_one_short_line(tmp_path: Path) -> None:
    scenario = tmp_path / "chain.toml"
    scenario.write_text(chain_text(1000), encoding="utf-8")
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "up", str(scenario), "--agents", "none",
         "--clock", "lockstep", "--duration", "0.3", "--listen", free_endpoint()],
        capture_output=True, text=True, check=False, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    heading = done.stdout.splitlines()[0]
    assert "virtual: 1000 robots: r0, r1, … r999" in heading
    assert len(heading) < 120


def test_a_bad_record_path_is_one_line_exit_2(cohesive: Callable[..., Outcome]) -> None:
    outcome = cohesive("up", str(PAPER), "--record", "/nonexistent/trial.mcap")
    assert outcome.code == 2
    assert outcome.err.count("\n") == 1
    assert "--record" in outcome.err
    assert "'/nonexistent' does not exist" in outcome.err


def test_emulate_refuses_a_links_folder_it_would_have_to_invent(
    cohesive: Callable[..., Outcome], tmp_path: Path
) -> None:
    outcome = cohesive("emulate", str(PAPER), "--links", str(tmp_path / "no" / "such"))
    assert outcome.code == 2
    assert outcome.err.count("\n") == 1
    assert "does not exist" in outcome.err
    assert not (tmp_path / "no").exists()


def _summary(repeat: int) -> dict[str, object]:
    def spread(values: list[float]) -> dict[str, object]:
        std = None if len(values) == 1 else 0.001
        return {"mean": sum(values) / len(values), "std": std, "values": values}

    per_law = {"max_force_n": spread([0.1] * repeat), "max_deformation_m": spread([0.05] * repeat)}
    return {"scenario": "paper", "repeat": repeat, "duration_s": 20.0, "emulate": ["r1"],
            "baseline": per_law, "dsr": per_law, "reduction_pct": per_law}  # fmt: skip


def test_trials_of_one_repetition_say_so_without_a_spread() -> None:
    single = _table(_summary(1))
    assert "1 trial per law" in single
    assert "±" not in single
    assert "one trial: no spread" in single
    assert "3 trials per law" in _table(_summary(3))


def test_table_columns_line_up_past_the_bar_of_d(cohesive: Callable[..., Outcome]) -> None:
    lines = cohesive("sim", str(PAPER), "--compare").out.splitlines()
    start = next(k for k, line in enumerate(lines) if line.rstrip().endswith("reduction"))
    header, deformation, force = lines[start : start + 3]
    assert "D̄" in deformation
    assert "f̄" in force
    widths = {display_width(line) for line in (header, deformation, force)}
    assert len(widths) == 1, (header, deformation, force)


@pytest.mark.slow
def test_a_standalone_agent_and_twin_say_what_they_wait_for() -> None:
    from tests.test_operator import _cohesive, _router

    endpoint = free_endpoint()
    net = ["--connect", endpoint, "--fleet", "waiting"]
    with _router(endpoint):
        twin = _cohesive("twin", str(PAPER), "--agents", "r1", "--timeout", "1", *net)
        _, said = twin.communicate(timeout=60)
        assert "cohesive twin: waiting up to 1 s for agents: r1" in said
        agent = _cohesive("agent", str(PAPER), "--robot", "r2", *net)
        try:
            assert agent.stderr is not None
            line = agent.stderr.readline()
        finally:
            agent.terminate()
            agent.communicate(timeout=30)
    assert line.startswith("cohesive agent: r2 (sim, realtime) on fleet 'waiting'")
    assert "waiting for a start command" in line
