"""`cohesive demo` prints the viewer's URL first, runs both laws in real time with the viewer
and the recorder, ends with Table I from the two recordings, and leaves no process behind;
`cohesive demo --secure` does all of it over mTLS with a throwaway key folder that is gone at
exit, Ctrl-C included; `cohesive up --view` announces its viewer too."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cohesive.protocols.scenario import load_scenario
from cohesive.viewer.recorded import read_recording
from tests.conftest import PAPER
from tests.runtime import RT_FLAGS, free_endpoint, free_port, leftovers
from tests.security import tls_endpoint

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


THROWAWAY = re.compile(r"^keys: a throwaway key folder (?P<folder>\S+) \(removed at exit\)$")
STARTUP = 60.0
"""Seconds for the secured demo to announce its first trial."""


def _demo(tmp_path: Path, *argv: str) -> tuple[list[str], dict[str, str]]:
    """``cohesive demo --secure`` argv on a free TLS endpoint and viewer port, and an
    environment whose temporary files go to ``tmp_path/tmp`` (where the key folder must be
    made and removed)."""
    (tmp_path / "tmp").mkdir()
    command = [sys.executable, "-m", "cohesive.cli", "demo", "--secure", "--out",
               str(tmp_path / "demo"), "--listen", tls_endpoint(), *argv, *RT_FLAGS]  # fmt: skip
    return command, {**os.environ, "TMPDIR": str(tmp_path / "tmp")}


def _throwaway(lines: list[str], tmp_path: Path) -> Path:
    """The key folder the demo announced; it was made among the test's temporary files."""
    found = [match["folder"] for line in lines if (match := THROWAWAY.match(line))]
    assert len(found) == 1, lines
    folder = Path(found[0])
    assert folder.parent == tmp_path / "tmp"
    return folder


def test_a_secure_demo_runs_both_trials_over_mtls_and_removes_its_keys(tmp_path: Path) -> None:
    port = free_port()
    command, env = _demo(tmp_path, "--duration", "1", "--port", str(port), "--view-exit")
    done = subprocess.run(command, capture_output=True, text=True, timeout=240, env=env)
    assert done.returncode == 0, done.stderr
    assert not _throwaway(done.stderr.splitlines(), tmp_path).exists()
    assert list((tmp_path / "tmp").iterdir()) == []
    assert "max deformation" in done.stdout
    robots = set(load_scenario(PAPER).robot_ids)
    for law in ("baseline", "dsr"):
        recorded = read_recording(tmp_path / "demo" / f"{law}.mcap")
        assert recorded.metadata["cohesive"]["link"] == "mTLS as observer", law
        assert {logged.message.robot for logged in recorded.states} == robots, law
    assert leftovers(port) == []


def test_a_secure_demo_interrupted_removes_its_keys(tmp_path: Path) -> None:
    port = free_port()
    command, env = _demo(tmp_path, "--duration", "30", "--port", str(port))
    log = tmp_path / "demo.err"
    with log.open("w") as stderr:
        demo = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=stderr, env=env)
    try:
        deadline = time.monotonic() + STARTUP
        while "trial 1/2" not in log.read_text():
            assert demo.poll() is None, log.read_text()
            assert time.monotonic() < deadline, log.read_text()
            time.sleep(0.05)  # polling the log, bounded by the deadline
        demo.send_signal(signal.SIGINT)
        assert demo.wait(timeout=60) == 130, log.read_text()
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
    assert not _throwaway(log.read_text().splitlines(), tmp_path).exists()
    assert list((tmp_path / "tmp").iterdir()) == []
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
