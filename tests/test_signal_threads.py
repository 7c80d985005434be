"""A Ctrl-C that the kernel hands to one of a process's other threads (Zenoh's, the emulator's)
still ends `cohesive router` and `cohesive emulate`: their main threads wake to run the
handler. The signal goes to one chosen thread with tgkill(2)."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import PAPER
from tests.runtime import free_endpoint

EXIT_WAIT = 20.0
"""Seconds the process gets to end after the signal."""


def _tgkill(pid: int, tid: int, signum: int) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.tgkill(pid, tid, signum) != 0:
        raise OSError(ctypes.get_errno(), f"tgkill {pid} {tid}")


def _other_thread(pid: int) -> int:
    """A thread of ``pid`` that is not its main thread."""
    others = [int(tid) for tid in os.listdir(f"/proc/{pid}/task") if int(tid) != pid]
    assert others, f"process {pid} runs one thread"
    return others[-1]


@pytest.mark.parametrize(
    ("argv", "ready"),
    [
        (["router", "--listen", "ENDPOINT"], "router listening on"),
        (["emulate", str(PAPER), "--robots", "r1", "--links", "LINKS"], "ready"),
    ],
    ids=["router", "emulate"],
)
def test_a_signal_on_another_thread_ends_the_process(
    tmp_path: Path, argv: list[str], ready: str
) -> None:
    args = [
        {"ENDPOINT": free_endpoint(), "LINKS": str(tmp_path / "links")}.get(arg, arg)
        for arg in argv
    ]
    process = subprocess.Popen(
        [sys.executable, "-m", "cohesive.cli", *args],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        assert process.stdout is not None
        lines = []
        for line in process.stdout:  # bounded: the process prints a few lines, then waits
            lines.append(line)
            if ready in line:
                break
        assert any(ready in line for line in lines), lines
        _tgkill(process.pid, _other_thread(process.pid), signal.SIGINT)
        assert process.wait(EXIT_WAIT) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
