"""`cohesive demo` prints the viewer's URL first, runs both laws in real time with the viewer
and the recorder, ends with Table I from the two recordings, and leaves no process behind;
`cohesive up --view` announces its viewer too."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.runtime import RT_FLAGS, free_endpoint, free_port, leftovers

pytestmark = pytest.mark.slow


def test_demo_runs_both_laws_watched_and_recorded(tmp_path: Path) -> None:
    port = free_port()
    out = tmp_path / "demo"
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "demo", "--duration", "4", "--port", str(port),
         "--out", str(out), "--listen", free_endpoint(), "--view-exit", *RT_FLAGS],
        capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    lines = done.stderr.splitlines()
    assert lines[0].startswith(f"viewer: http://127.0.0.1:{port}")
    assert [line for line in lines if line.startswith("trial ")] == [
        "trial 1/2: baseline, 4 s in real time",
        "trial 2/2: dsr, 4 s in real time",
    ]
    table = next(line for line in done.stdout.splitlines() if "max deformation" in line)
    baseline, dsr, reduction = (float(value) for value in table.split()[-4:-1])
    assert table.endswith("%")
    assert reduction == pytest.approx(100.0 * (1.0 - dsr / baseline), abs=0.1)
    assert reduction > 50.0
    assert (out / "baseline.mcap").stat().st_size > 0
    assert (out / "dsr.mcap").stat().st_size > 0
    assert (out / "report" / "deformation.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert leftovers(port) == []


def test_up_announces_its_viewer() -> None:
    port = free_port()
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "up", "scenarios/paper.toml", "--clock",
         "lockstep", "--duration", "1", "--view", str(port), "--view-exit", "--json",
         "--listen", free_endpoint()],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert f"viewer: http://127.0.0.1:{port}" in done.stderr
    assert leftovers(port) == []
