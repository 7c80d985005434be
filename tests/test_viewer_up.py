"""`cohesive up --view`: the viewer stays open after the trial until Ctrl-C (and leaves no
process behind then), and a --view port that is taken is one line with exit code 2."""

from __future__ import annotations

import json
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable

import pytest

from tests.conftest import Outcome
from tests.runtime import free_endpoint, free_port, leftovers

PAPER = "scenarios/paper.toml"
TIMEOUT = 120.0
"""Seconds any one wait may take before the test fails."""


def _up(*flags: str) -> list[str]:
    """``cohesive up`` of a one-second lockstep trial of the paper, every robot virtual (only
    the twin to start: quick), with ``flags``."""
    return [sys.executable, "-m", "cohesive.cli", "up", PAPER, "--clock", "lockstep",
            "--duration", "1", "--agents", "none", "--listen", free_endpoint(), *flags]  # fmt: skip


@pytest.mark.slow
def test_up_keeps_the_viewer_open_after_the_trial_until_ctrl_c() -> None:
    port = free_port()
    up = subprocess.Popen(
        _up("--view", str(port), "--json"),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: queue.SimpleQueue[str | None] = queue.SimpleQueue()

    def read() -> None:
        assert up.stderr is not None
        for line in up.stderr:
            lines.put(line.rstrip("\n"))
        lines.put(None)

    threading.Thread(target=read, daemon=True).start()
    said: list[str] = []
    held = f"viewer: still open at http://127.0.0.1:{port} (Ctrl-C to close the viewer)"
    try:
        deadline = time.monotonic() + TIMEOUT
        while held not in said:
            line = lines.get(timeout=max(deadline - time.monotonic(), 0.001))
            assert line is not None, f"up ended without keeping its viewer: {said}"
            said.append(line)
        with urllib.request.urlopen(f"http://127.0.0.1:{port}", timeout=TIMEOUT) as page:
            assert page.status == 200  # the trial is over and the viewer still serves
        assert up.poll() is None
        up.send_signal(signal.SIGINT)
        code = up.wait(TIMEOUT)
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    assert code == 0, said
    assert said[0] == f"viewer: http://127.0.0.1:{port}"
    assert up.stdout is not None
    assert json.loads(up.stdout.read())["steps"] == 33  # round(1 s / 0.03 s)
    assert leftovers(port) == []


def test_a_view_port_that_is_taken_is_one_line_with_exit_2() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = subprocess.run(
            _up("--view", str(port)), capture_output=True, text=True, timeout=TIMEOUT
        )
    assert done.returncode == 2, done.stderr
    assert done.stderr.splitlines() == [
        f"cohesive up: error: --view: {port} is in use on 127.0.0.1; choose another, or 0 for "
        "any free port"
    ]
    assert leftovers(port) == []


def test_view_exit_needs_view(cohesive: Callable[..., Outcome]) -> None:
    outcome = cohesive("up", PAPER, "--view-exit")
    assert outcome.code == 2
    assert outcome.err.splitlines() == [
        "cohesive up: error: --view-exit: it ends the viewer of --view; give --view too"
    ]
