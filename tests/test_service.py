"""The agent as a systemd service: its unit passes ``systemd-analyze verify`` without a
diagnostic, and a real agent process speaks sd_notify to a socket the test binds in systemd's
place: READY=1, then WATCHDOG=1 at least every WatchdogSec/2 from its control loop (real time
and lockstep), none while the process is frozen (SIGSTOP) and again once it runs (SIGCONT), and
STOPPING=1 on SIGINT, the unit's KillSignal. The gaps are the kernel's receive timestamps
(SO_TIMESTAMPNS), so the test process's own scheduling does not enter them."""

from __future__ import annotations

import itertools
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from cohesive.agent.clock import MonotonicClock
from cohesive.agent.drivers import SimDriver
from cohesive.agent.gains import pinned_eigenvalues
from cohesive.agent.loop import AgentLoop
from cohesive.agent.service import Notifier, RecordingNotifier
from cohesive.agent.transport import MemoryTransport
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions, open_session
from tests.runtime import RT_FLAGS, free_endpoint

UNIT = Path("deploy/cohesive-agent@.service")
INSTALLED = "/opt/cohesive/bin/cohesive"
"""ExecStart's program in the shipped unit."""
PAPER = "scenarios/paper.toml"
WATCHDOG = 0.4
"""WatchdogSec the test gives the agent [s]."""
LIMIT = WATCHDOG / 2
"""The largest gap allowed between pings [s] (sd_watchdog_enabled(3): every half of it)."""
WATCH = 3 * WATCHDOG
"""How long each stretch of pings is watched [s]."""
FROZEN = 2.5 * WATCHDOG
"""How long the agent is kept frozen [s]: longer than systemd would wait."""
TIMEOUT = 30.0
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


def test_the_unit_passes_systemd_analyze_verify(tmp_path: Path) -> None:
    program = tmp_path / "cohesive"
    program.write_text("#!/bin/sh\n")
    program.chmod(0o755)
    text = UNIT.read_text()
    assert text.count(INSTALLED) == 1
    unit = tmp_path / UNIT.name
    unit.write_text(text.replace(INSTALLED, str(program)))
    done = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", str(unit)],
        capture_output=True, text=True, timeout=TIMEOUT,
    )  # fmt: skip
    assert (done.returncode, done.stdout + done.stderr) == (0, "")


class _FakeSystemd:
    """A bound unix datagram socket, as systemd's notify socket, and what arrived on it."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(path)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)

    def receive(self, timeout: float) -> tuple[float, str] | None:
        """The next datagram within ``timeout`` [s]: (kernel receive time [s, CLOCK_REALTIME],
        text), or None."""
        self.sock.settimeout(max(timeout, 1e-3))
        try:
            data, ancillary, _, _ = self.sock.recvmsg(4096, 64)
        except TimeoutError:
            return None
        seconds, nanoseconds = struct.unpack("qq", ancillary[0][2][:16])
        return seconds + nanoseconds * 1e-9, data.decode()

    def during(self, duration: float) -> list[tuple[float, str]]:
        """Every datagram that arrives in the next ``duration`` [s]."""
        end = time.monotonic() + duration
        seen = []
        while (left := end - time.monotonic()) > 0:
            if (item := self.receive(left)) is not None:
                seen.append(item)
        return seen


@pytest.fixture
def systemd() -> Iterator[_FakeSystemd]:
    with tempfile.TemporaryDirectory(prefix="cohesive-") as folder:  # short: AF_UNIX paths
        fake = _FakeSystemd(os.path.join(folder, "notify"))
        try:
            yield fake
        finally:
            fake.sock.close()


def _frozen(pid: int) -> bool:
    """Whether the kernel has stopped process ``pid`` (state T in /proc/PID/stat)."""
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "T"


def _gaps(times: list[float]) -> list[float]:
    return [later - earlier for earlier, later in itertools.pairwise(times)]


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["realtime", "lockstep", "resident"])
def test_the_agent_pings_the_watchdog_from_its_loop_and_not_when_frozen(
    systemd: _FakeSystemd, mode: str, tmp_path: Path
) -> None:
    """A scenario's agent in either clock, and a resident agent idle between trials."""
    config = tmp_path / "r1.toml"
    config.write_text('id = "r1"\ndriver = "sim"\n')
    robot = ["--config", str(config)] if mode == "resident" else [PAPER, "--robot", "r1"]
    clock = [] if mode == "resident" else ["--clock", mode]
    endpoint = free_endpoint()
    env = {**os.environ, "NOTIFY_SOCKET": systemd.path, "WATCHDOG_USEC": str(int(WATCHDOG * 1e6))}
    env.pop("WATCHDOG_PID", None)
    with open_session(NetworkOptions(listen=(endpoint,)), "router"):
        agent = subprocess.Popen(
            [sys.executable, "-m", "cohesive.cli", "agent", *robot, *clock, "--connect",
             endpoint, *RT_FLAGS],
            env=env, stdin=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            first = systemd.receive(TIMEOUT)
            assert first is not None, "no READY=1"
            assert first[1].splitlines()[0] == "READY=1", first
            alive = [first, *systemd.during(WATCH)]
            assert {text for _, text in alive[1:]} == {"WATCHDOG=1"}, alive
            assert max(_gaps([when for when, _ in alive])) <= LIMIT, _gaps([w for w, _ in alive])

            os.kill(agent.pid, signal.SIGSTOP)
            deadline = time.monotonic() + TIMEOUT
            while not _frozen(agent.pid):
                assert time.monotonic() < deadline, "the agent never stopped"
                time.sleep(0.01)  # the kernel stops it within a scheduling tick
            stopped_at = time.time()
            late = [item for item in systemd.during(FROZEN) if item[0] > stopped_at]
            assert late == [], late

            os.kill(agent.pid, signal.SIGCONT)
            resumed_at = time.time()
            again = systemd.during(WATCH)
            assert again, "no ping after SIGCONT"
            assert {text for _, text in again} == {"WATCHDOG=1"}, again
            times = [resumed_at] + [when for when, _ in again]
            assert max(_gaps(times)) <= LIMIT, _gaps(times)

            agent.send_signal(signal.SIGINT)
            assert agent.wait(TIMEOUT) == 0
            last = [text for _, text in systemd.during(0.1)]
            assert [text.splitlines()[0] for text in last if "WATCHDOG" not in text] == [
                "STOPPING=1"
            ], last
        finally:
            if agent.poll() is None:
                os.kill(agent.pid, signal.SIGCONT)
                agent.kill()
                agent.wait(TIMEOUT)


class _HangingForce:
    """A force sensor that reads zero, or hangs (and its loop) from ``hang`` until ``release``."""

    def __init__(self) -> None:
        self.hang = threading.Event()
        self.hung = threading.Event()
        self.release = threading.Event()

    def sense(self, position: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], float]:
        if self.hang.is_set():
            self.hung.set()
            self.release.wait(TIMEOUT)
            self.hang.clear()
        return np.zeros(3), 0.0


def _wait_until(check: Callable[[], bool]) -> None:
    """Return once ``check()`` holds; AssertionError after TIMEOUT [s]."""
    deadline = time.monotonic() + TIMEOUT
    while not check():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.005)  # polling, bounded by the deadline


def test_a_hung_loop_stops_the_pings_while_its_process_runs() -> None:
    scenario = load_scenario(PAPER)
    clock, force = MonotonicClock(), _HangingForce()
    notifier = RecordingNotifier(0.05)
    loop = AgentLoop(
        scenario, "r1", scenario.law, pinned_eigenvalues(scenario), SimDriver(clock, force),
        clock, MemoryTransport(), notifier=notifier,
    )  # fmt: skip
    runner = threading.Thread(target=loop.run_realtime)
    runner.start()
    try:
        _wait_until(lambda: len(notifier.sent) >= 3)
        force.hang.set()
        _wait_until(force.hung.is_set)
        before = len(notifier.sent)
        time.sleep(10 * 0.05)  # ten ping intervals of a hung loop
        assert len(notifier.sent) == before
        force.release.set()
        _wait_until(lambda: len(notifier.sent) > before)
    finally:
        force.release.set()
        loop.stop()
        runner.join(TIMEOUT)


def test_without_a_notify_socket_nothing_is_sent() -> None:
    notifier = Notifier.from_environment({"WATCHDOG_USEC": "400000"})
    assert notifier.interval is None
    notifier.ready("at rest")
    notifier.beat()
    notifier.stopping()


def test_an_abstract_socket_gets_the_messages_and_status_lines() -> None:
    name = f"cohesive-test-{os.getpid()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind("\0" + name)
        sock.settimeout(TIMEOUT)
        notifier = Notifier.from_environment({"NOTIFY_SOCKET": "@" + name})
        notifier.ready("r1 at rest")
        notifier.status("running")
        notifier.beat()  # no WATCHDOG_USEC: no watchdog, nothing sent
        notifier.stopping()
        received = [sock.recv(4096).decode() for _ in range(3)]
        sock.settimeout(0.1)
        with pytest.raises(TimeoutError):
            sock.recv(4096)
    assert received == ["READY=1\nSTATUS=r1 at rest", "STATUS=running", "STOPPING=1"]


@pytest.mark.parametrize(
    ("environ", "interval"),
    [
        ({"WATCHDOG_USEC": "2000000"}, 0.5),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())}, 0.5),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}, None),
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "soon"}, None),
        ({}, None),
    ],
)
def test_the_watchdog_is_pinged_every_quarter_of_watchdog_sec_for_this_process_only(
    environ: dict[str, str], interval: float | None
) -> None:
    notifier = Notifier.from_environment({"NOTIFY_SOCKET": "/run/systemd/notify", **environ})
    assert notifier.interval == interval


def test_beats_are_sent_only_when_due() -> None:
    now = [0.0]
    notifier = RecordingNotifier(0.125, lambda: now[0])
    sent_at = []
    for step in range(64):  # 1 s of updates every 1/64 s (binary fractions: exact sums)
        now[0] = step / 64
        before = len(notifier.sent)
        notifier.beat()
        if len(notifier.sent) > before:
            sent_at.append(step)
    assert sent_at == [0, 8, 16, 24, 32, 40, 48, 56]
    assert set(notifier.sent) == {"WATCHDOG=1"}
