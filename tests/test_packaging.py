"""The robot side installs alone: protocols + agent pull no viser, matplotlib or scipy (mcap,
pure Python, writes the robot's black-box log)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
HEAVY = {"viser", "matplotlib", "scipy"}


@pytest.mark.slow
def test_agent_installs_into_an_empty_venv_without_heavy_libraries(tmp_path: Path) -> None:
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    subprocess.run(
        [
            str(python),
            "-m",
            "pip",
            "install",
            "--quiet",
            str(ROOT / "protocols"),
            str(ROOT / "agent"),
        ],
        check=True,
        timeout=600,
    )
    listed = subprocess.run(
        [str(python), "-m", "pip", "list", "--format=json"],
        check=True,
        capture_output=True,
        text=True,
    )
    installed = {entry["name"].lower() for entry in json.loads(listed.stdout)}
    assert {"cohesive-agent", "cohesive-protocols"} <= installed
    assert not HEAVY & installed
    imported = subprocess.run(
        [
            str(python),
            "-c",
            "import cohesive.agent.laws, cohesive.agent.trajectory, sys; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "{'scipy', 'matplotlib', 'viser'}))",
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    assert imported.stdout.strip() == "[]"
