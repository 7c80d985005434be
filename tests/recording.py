"""Helpers for tests that record: ``cohesive record`` as a child process, bounded waits, and a
real trial recorded whole, with the recorder subscribed before any robot process starts."""

from __future__ import annotations

import contextlib
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import zenoh
from mcap.records import Message as McapMessage

from cohesive.protocols import keys
from cohesive.protocols.messages import Snapshot, decode, encode
from cohesive.protocols.session import NetworkOptions
from cohesive.twin.launcher import Launcher, Plan
from cohesive.twin.metrics import TrialMetrics
from cohesive.viewer.recording import Recording
from cohesive.viewer.salvage import intact_records
from tests.conftest import PAPER
from tests.runtime import free_endpoint

TIMEOUT = 30.0
"""Seconds any one wait may take before the test fails."""


class RecorderProcess:
    """``cohesive record`` as a child process; its stderr is read line by line on a thread."""

    def __init__(self, endpoint: str, out: Path, fleet: str, *extra: str) -> None:
        argv = [sys.executable, "-m", "cohesive.cli", "record", "--connect", endpoint]
        self.process = subprocess.Popen(
            [*argv, "--fleet", fleet, "--out", str(out), *extra],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: queue.SimpleQueue[str] = queue.SimpleQueue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            self.lines.put(line.rstrip("\n"))
        self.lines.put("")  # end of output

    def wait_line(self, text: str) -> str:
        """The first stderr line holding ``text``; fails on exit or after TIMEOUT."""
        deadline = time.monotonic() + TIMEOUT
        while True:
            line = self.lines.get(timeout=max(deadline - time.monotonic(), 0.001))
            self.seen.append(line)
            if text in line:
                return line
            if line == "" and self.process.poll() is not None:
                raise AssertionError(f"the recorder exited: {self.seen}")

    def stop(self, sig: int) -> tuple[int, list[str]]:
        """Send ``sig``; the exit code and every stderr line after the ones already seen."""
        self.process.send_signal(sig)
        code = self.process.wait(TIMEOUT)
        rest = []
        while (line := self.lines.get(timeout=TIMEOUT)) != "":
            rest.append(line)
        return code, rest

    def end(self) -> None:
        """End the process if a failed test left it running, printing what it said."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(TIMEOUT)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
            with contextlib.suppress(queue.Empty):
                while line := self.lines.get(timeout=1.0):
                    self.seen.append(line)
            print("recorder stderr:", *self.seen, sep="\n  ")


@contextlib.contextmanager
def recorder(endpoint: str, out: Path, fleet: str, *extra: str) -> Iterator[RecorderProcess]:
    """A running recorder, past its "recording" line; killed on the way out if still alive."""
    child = RecorderProcess(endpoint, out, fleet, *extra)
    try:
        child.wait_line("recording")
        yield child
    finally:
        child.end()


def wait_for(condition: Callable[[], bool], what: str) -> None:
    """Poll ``condition`` every 20 ms until it holds; fail after TIMEOUT."""
    deadline = time.monotonic() + TIMEOUT
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)  # polling interval, bounded above by TIMEOUT


def wait_subscribed(publisher: zenoh.Publisher) -> None:
    """Until a subscriber (the recorder's) matches ``publisher``."""
    # matching_status is a MatchingStatus (the stub says bool, and any object is truthy)
    wait_for(lambda: publisher.matching_status.matching, "the recorder's subscription")


class GatedLauncher(Launcher):
    """A trial whose router, once up, runs ``on_router`` before any robot process starts."""

    def __init__(
        self,
        plan: Plan,
        endpoint: str,
        fleet: str,
        on_router: Callable[[zenoh.Session], None],
    ) -> None:
        super().__init__(plan, NetworkOptions(listen=(endpoint,), fleet=fleet), lambda _: None)
        self._on_router = on_router

    def _open(self) -> zenoh.Session:
        session = super()._open()
        self._on_router(session)
        return session


def snapshot_steps(path: Path, fleet: str) -> list[int]:
    """Steps of the snapshots recorded so far, in file order."""
    with intact_records(path) as reading:
        records = list(reading)
    snapshot_channels = {
        r.id for r in records if getattr(r, "topic", None) == keys.twin(fleet, "snapshot")
    }
    return [
        decode(r.data, Snapshot).step
        for r in records
        if isinstance(r, McapMessage) and r.channel_id in snapshot_channels
    ]


def record_trial(
    plan: Plan, out: Path, fleet: str, *extra: str
) -> tuple[TrialMetrics, int, list[str]]:
    """Run ``plan`` with ``cohesive record --out out`` subscribed before any robot starts; once
    every snapshot is on disk, SIGINT. Returns the trial's metrics and the recorder's exit code
    and last stderr lines."""
    endpoint = free_endpoint()
    with contextlib.ExitStack() as stack:
        children: list[RecorderProcess] = []

        def start_recorder(session: zenoh.Session) -> None:
            children.append(stack.enter_context(recorder(endpoint, out, fleet, *extra)))
            probe = session.declare_publisher(keys.twin(fleet, "probe"))
            wait_subscribed(probe)
            probe.undeclare()  # type: ignore[no-untyped-call]

        launcher = GatedLauncher(plan, endpoint, fleet, start_recorder)
        try:
            metrics = launcher.run()
            steps = list(range(metrics.count))
            wait_for(lambda: snapshot_steps(out, fleet) == steps, "every snapshot")
            code, lines = children[0].stop(signal.SIGINT)
        finally:
            launcher.close()
    return metrics, code, lines


def write_snapshots(path: Path, fleet: str, snapshots: Iterable[tuple[int, Snapshot]]) -> None:
    """A finished recording of ``snapshots`` (log time [ns], snapshot), in that order, on the
    fleet's snapshot key, with the paper's scenario in the metadata as ``--scenario`` puts it."""
    info = {
        "cohesive": {"fleet": fleet},
        "scenario": {"path": str(PAPER), "text": PAPER.read_text(encoding="utf-8")},
    }
    with path.open("xb") as output:
        recording = Recording(output, info)
        for at, snapshot in snapshots:
            recording.write(keys.twin(fleet, "snapshot"), encode(snapshot), at, at)
        recording.finish()
