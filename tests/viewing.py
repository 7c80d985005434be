"""Helpers for the viewer tests: a lockstep trial recorded to MCAP, and ``cohesive view`` run as
a child process that reports its URL."""

from __future__ import annotations

import contextlib
import queue
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions
from cohesive.twin.launcher import Launcher, Plan
from cohesive.viewer.recorder import Recorder
from cohesive.viewer.recording import Recording
from tests.runtime import free_endpoint

TIMEOUT = 60.0
"""Seconds any one wait may take before a test fails."""
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
WAIT_MS = 60_000
"""Longest wait for the page to show something [ms] (software WebGL on 2 busy cores)."""


def chromium() -> str:
    """Debian's Chromium; fails the test (never skips) when it is not installed."""
    path = shutil.which("chromium")
    if path is None:
        pytest.fail("chromium is not installed: `apt-get install -y chromium` (.ci/run does it)")
    return path


class RecordingLauncher(Launcher):
    """A trial whose router session also records every message of the fleet to ``out``."""

    def __init__(self, plan: Plan, fleet: str, out: Path) -> None:
        options = NetworkOptions(listen=(free_endpoint(),), fleet=fleet)
        super().__init__(plan, options, lambda _: None)
        self._output = out.open("xb")
        text = Path(plan.scenario_path).read_text(encoding="utf-8")
        info = {
            "cohesive": {"fleet": fleet},
            "scenario": {"path": plan.scenario_path, "text": text},
        }
        self.recording = Recording(self._output, info)
        self.recorder: Recorder | None = None

    def _open(self) -> zenoh.Session:
        session = super()._open()
        self.recorder = Recorder(session, self.fleet, self.recording)
        self.recorder.start()
        return session

    def finish(self) -> None:
        """Stop recording once the last snapshot is in, and finish the file."""
        if self.recorder is not None:
            self.recorder.stop()
        self.recording.finish()
        self._output.close()


def record_lockstep(scenario_path: str, out: Path, fleet: str, duration: float) -> int:
    """Run a lockstep trial with every robot an agent, recorded whole; returns its steps."""
    scenario = load_scenario(scenario_path)
    plan = Plan(scenario_path, scenario, scenario.robot_ids, "lockstep", "dsr", duration)
    launcher = RecordingLauncher(plan, fleet, out)
    try:
        metrics = launcher.run()
    finally:
        launcher.close()
        launcher.finish()
    return metrics.count - 1


class ViewerProcess:
    """``cohesive view ARGS…`` as a child process; ``url`` once it serves."""

    def __init__(self, *args: str) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "cohesive.cli", "view", "--port", "0", *args],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self._lines: queue.SimpleQueue[str] = queue.SimpleQueue()
        self._said: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self.errors: list[str] = []
        threading.Thread(target=self._read_stdout, daemon=True).start()
        self._stderr = threading.Thread(target=self._read_stderr, daemon=True)
        self._stderr.start()
        self.url = self._wait_url()

    def _read_stdout(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self._lines.put(line.strip())
        self._lines.put("")

    def _read_stderr(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            self.errors.append(line.rstrip("\n"))
            self._said.put(line.rstrip("\n"))
        self._said.put(None)  # end of output

    def wait_said(self, text: str) -> str:
        """The next stderr line that holds ``text`` (lines before it are passed over); fails
        when the viewer's stderr ends first or after TIMEOUT."""
        deadline = time.monotonic() + TIMEOUT
        while True:
            try:
                line = self._said.get(timeout=max(deadline - time.monotonic(), 0.001))
            except queue.Empty:
                raise AssertionError(f"the viewer never said {text!r}: {self.errors}") from None
            if line is None:
                raise AssertionError(f"the viewer ended without saying {text!r}: {self.errors}")
            if text in line:
                return line

    def _wait_url(self) -> str:
        deadline = time.monotonic() + TIMEOUT
        while True:
            try:
                line = self._lines.get(timeout=max(deadline - time.monotonic(), 0.001))
            except queue.Empty:
                raise AssertionError(f"the viewer printed no URL: {self.errors}") from None
            if line.startswith("cohesive view: serving "):
                return line.removeprefix("cohesive view: serving ")
            if line == "" and self.process.poll() is not None:
                raise AssertionError(f"the viewer exited: {self.errors}")

    def finish(self, sig: int) -> int:
        """Send ``sig``; the exit code, once the process and its stderr have ended."""
        self.process.send_signal(sig)
        code = self.process.wait(TIMEOUT)
        self._stderr.join(TIMEOUT)
        return code

    def stop(self) -> int:
        """SIGTERM, and the exit code (SIGKILL if it does not exit in TIMEOUT)."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(TIMEOUT)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        return self.process.returncode


@contextlib.contextmanager
def viewer(*args: str) -> Iterator[ViewerProcess]:
    """A serving viewer, stopped (and its stderr printed) on the way out."""
    child = ViewerProcess(*args)
    try:
        yield child
    finally:
        child.stop()
        print("viewer stderr:", *child.errors, sep="\n  ")
