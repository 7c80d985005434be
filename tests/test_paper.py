"""``cohesive paper``: every simulation figure of the paper as a PNG file, and Table I with the
numbers of ``cohesive sim --compare``, from the shipped scenario in one command."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from cohesive.twin.commands.shipped import SHIPPED, scenario_path
from tests.conftest import PAPER, Outcome

PNG = b"\x89PNG\r\n\x1a\n"
FIGURES = {
    "fig2_gains.png",
    "ts_vs_gamma.png",
    "max_speed.png",
    "step_response.png",
    "wc_vs_dbar.png",
    "trajectory.png",
    "fig5a_force_baseline.png",
    "fig5b_force_dsr.png",
    "fig5c_deformation.png",
}


@pytest.mark.slow
def test_paper_writes_every_figure_and_table_one(
    tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    out = tmp_path / "figures" / "paper"
    outcome = cohesive("paper", "--out", str(out), "--json")
    assert outcome.code == 0, outcome.err
    values = outcome.json()
    assert set(values["files"]) == FIGURES | {"table.md", "table.json"}
    assert {p.name for p in out.iterdir()} == set(values["files"])
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data.startswith(PNG), name
        assert len(data) > 10_000, name
    progress = outcome.err.strip().splitlines()
    assert len(progress) >= 4
    assert all(line.startswith("cohesive paper: ") for line in progress)

    table = json.loads((out / "table.json").read_text(encoding="utf-8"))
    assert values["table"] == table
    assert table == cohesive("sim", str(PAPER), "--compare", "--json").json()
    assert table["baseline"]["max_deformation_m"] == pytest.approx(0.058242, rel=1e-3)
    assert table["dsr"]["max_deformation_m"] == pytest.approx(0.0056349, rel=1e-3)
    markdown = (out / "table.md").read_text(encoding="utf-8")
    assert "| max deformation D̄ [m] | 0.058242 | 0.005635 | 90.3 % | 0.05824 / 0.00563 |" in (
        markdown
    )
    assert "| max force f̄ [N] | 0.145822 | 0.014004 | 90.4 % | 0.146 / 0.014 |" in markdown


def test_the_shipped_scenario_is_found_from_anywhere(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert scenario_path(None) == PAPER
    (tmp_path / "scenarios").mkdir()
    (tmp_path / SHIPPED).write_text("name = 'here'\n", encoding="utf-8")
    assert scenario_path(None) == Path(SHIPPED)
    assert scenario_path("mine.toml") == Path("mine.toml")


def test_a_bad_scenario_or_folder_is_one_line_exit_2(
    tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    missing = cohesive("paper", "--out", str(tmp_path), "--scenario", str(tmp_path / "no.toml"))
    blocked = tmp_path / "file"
    blocked.write_text("", encoding="utf-8")
    taken = cohesive("paper", "--out", str(blocked / "sub"))
    for outcome, text in ((missing, "no.toml"), (taken, "--out")):
        assert outcome.code == 2
        lines = outcome.err.strip().splitlines()
        assert len(lines) == 1, outcome.err
        assert lines[0].startswith("cohesive paper: error: ")
        assert text in lines[0]
