"""The black-box log (``cohesive.agent.blackbox``) on its own: files rotate and stay within
their total (the oldest go), a full buffer drops and counts, SIGKILL leaves a file readable up to
its last flush, a disk that fails stops the log with one line and the rest is counted, and a
log folder that cannot be written is one line with exit code 2. Each file is read back with the
report's reader (``cohesive.viewer.robot_logs``), and what it holds is compared with what the
test logged."""

from __future__ import annotations

import errno
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from cohesive.agent import blackbox
from cohesive.agent.blackbox import BlackBox
from cohesive.protocols.messages import RobotState
from cohesive.viewer.robot_logs import read_logs
from tests.conftest import PAPER, Outcome

TIMEOUT = 30.0
"""Seconds any one wait may take."""


def _state(step: int) -> RobotState:
    """A state whose fields say its step (each distinct, so compression cannot fold them)."""
    x = step * 1e-3
    return RobotState(
        robot="r1", step=step, time=step * 0.03, position=(x, 0.5 * x, 0.0),
        origin=(x, 0.0, 1.0 / (step + 1)), force=(0.01 * x, 0.0, 0.0), velocity=(0.01, 0.0, 0.0),
        command_time=step * 0.03 + 1e-4, hold_after=0.0299, law="dsr", running=True,
    )  # fmt: skip


def _until(condition: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + TIMEOUT
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)  # polling, bounded by TIMEOUT


def test_files_rotate_within_the_total_and_the_oldest_are_deleted(tmp_path: Path) -> None:
    file_size, total_size = 8_000, 40_000
    box = BlackBox(tmp_path, "r1", "lab", "realtime", file_size, total_size, flush_period=0.02)
    logged = 0
    for _ in range(40):
        for _ in range(40):
            box.log(_state(logged), logged * 0.03)
            logged += 1
        _until(lambda done=logged: box.flushed == done, "a flush")
    box.close()
    files = sorted(tmp_path.iterdir())
    indices = [int(path.stem.rsplit("-", 1)[1]) for path in files]
    assert len(files) >= 3, files
    assert indices[0] > 0, "the oldest files are deleted"
    assert indices == list(range(indices[0], indices[0] + len(files)))
    assert sum(path.stat().st_size for path in files) <= total_size + file_size
    assert all(path.name.startswith("r1-") for path in files)
    (run,) = read_logs(tmp_path)
    assert run.cut == [], "every file was finished"
    steps = [state.step for _, state in run.states]
    assert steps == list(range(logged - len(steps), logged)), "what is kept is the newest"
    assert run.states[-1][1] == _state(logged - 1)
    assert run.dropped == 0


def test_a_full_buffer_drops_and_the_file_counts_the_drops(tmp_path: Path) -> None:
    box = BlackBox(tmp_path, "r1", "lab", "realtime", capacity=10, flush_period=60.0)
    for step in range(25):
        box.log(_state(step), step * 0.03)  # the writer sleeps: the buffer fills
    box.close()
    assert box.dropped == 15
    (run,) = read_logs(tmp_path)
    assert [state.step for _, state in run.states] == list(range(10))
    assert run.dropped == 15


SCRIPT = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from cohesive.agent.blackbox import BlackBox
    from tests.test_blackbox import _state

    box = BlackBox(Path(sys.argv[1]), "r1", "lab", "realtime", flush_period=0.05)
    for step in range(50):
        box.log(_state(step), step * 0.03)
    while box.flushed < 50:
        time.sleep(0.01)
    print("flushed", flush=True)
    time.sleep(60)
    """
)


def test_sigkill_leaves_the_file_readable_up_to_its_last_flush(tmp_path: Path) -> None:
    child = subprocess.Popen(
        [sys.executable, "-c", SCRIPT, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout is not None
        assert child.stdout.readline() == "flushed\n"
    finally:
        child.kill()
        child.wait(TIMEOUT)
    (run,) = read_logs(tmp_path)
    assert [state.step for _, state in run.states] == list(range(50))
    assert len(run.cut) == 1, "the file was never finished"
    assert run.info["robot"] == "r1"


def test_a_log_folder_that_cannot_be_written_is_one_line_exit_2(
    tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("", encoding="utf-8")
    agent = ("agent", str(PAPER), "--robot", "r1", "--connect", "tcp/127.0.0.1:9")
    result = cohesive(*agent, "--log-dir", str(blocker / "logs"))
    assert result.code == 2
    assert result.err.count("\n") == 1, result.err
    assert f"--log-dir: cannot create {blocker / 'logs'}" in result.err
    result = cohesive(*agent, "--log-dir", str(tmp_path), "--log-total-size", "1")
    assert result.code == 2
    assert "--log-total-size: 1 MiB is below --log-file-size (16 MiB)" in result.err
    assert result.err.count("\n") == 1, result.err


def test_a_failing_disk_stops_the_log_with_one_line_and_counts_the_rest(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    box = BlackBox(tmp_path, "r1", "lab", "realtime", flush_period=0.02)
    monkeypatch.setattr(blackbox.os, "fsync", full)
    box.log(_state(0), 0.0)
    _until(lambda: box.dropped == 1, "the unsynced message counted")
    for step in range(1, 4):
        box.log(_state(step), step * 0.03)  # never waits, never raises
    box.close()
    assert box.dropped == 4
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert "black-box log: writing" in err
    assert "No space left on device; the log stops, the robot runs on" in err
