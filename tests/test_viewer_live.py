"""``cohesive view`` against a live lockstep trial: started before any router, it waits and
says so, then follows the whole trial, and it only observes. A spy session subscribes to every
key of the fleet, answers (by dropping) every query on it and watches every liveliness token:
all it sees must come from the trial itself (the launcher's goal and start, the robots' and
twin's messages and tokens), never from the viewer. Its mistakes (a busy port, an address of
another machine, a cut or empty recording) are one line each. Every wait is on a readiness
signal, bounded; ports are free ones.
"""

from __future__ import annotations

import contextlib
import re
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from cohesive.protocols import keys
from cohesive.protocols.messages import Snapshot, encode
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions
from cohesive.twin.launcher import Launcher, Plan
from cohesive.viewer.recording import Recording
from tests.conftest import Outcome
from tests.runtime import free_endpoint
from tests.spying import Spy
from tests.viewing import TIMEOUT, ViewerProcess

PAPER = "scenarios/paper.toml"
FLEET = "watched"


class WatchedLauncher(Launcher):
    """A trial whose router, once up, waits for the viewer's subscription and gets a spy
    before any robot starts."""

    def __init__(
        self, plan: Plan, endpoint: str, viewer: ViewerProcess, stack: contextlib.ExitStack
    ) -> None:
        super().__init__(plan, NetworkOptions(listen=(endpoint,), fleet=FLEET), lambda _: None)
        self.endpoint = endpoint
        self._stack = stack
        self.viewer = viewer
        self.spy: Spy | None = None

    def _open(self) -> zenoh.Session:
        session = super()._open()
        probe = session.declare_publisher(keys.twin(FLEET, "probe"))
        deadline = time.monotonic() + TIMEOUT
        while not probe.matching_status.matching:  # the viewer's subscription to the fleet
            assert time.monotonic() < deadline, "the viewer never subscribed"
            time.sleep(0.02)  # polling interval, bounded by TIMEOUT
        probe.undeclare()  # type: ignore[no-untyped-call]
        self.spy = Spy(self.endpoint, FLEET)
        self._stack.callback(self.spy.close)
        return session


@pytest.mark.slow
def test_the_viewer_waits_for_the_trial_follows_it_and_never_publishes_or_queries() -> None:
    scenario = load_scenario(PAPER)
    plan = Plan(PAPER, scenario, scenario.robot_ids, "lockstep", "dsr", 3.0)
    endpoint = free_endpoint()
    with contextlib.ExitStack() as stack:
        viewer = ViewerProcess("--connect", endpoint, "--fleet", FLEET, "--scenario", PAPER)
        stack.callback(viewer.stop)
        assert (
            viewer.wait_said("waiting")
            == f"cohesive view: waiting for fleet {FLEET!r} on {endpoint} …"
        )
        launcher = WatchedLauncher(plan, endpoint, viewer, stack)
        try:
            steps = launcher.run().count - 1
            spy = launcher.spy
            assert spy is not None
            said = viewer.wait_said("trial 1")
            deadline = time.monotonic() + TIMEOUT
            while spy.count(keys.twin(FLEET, "snapshot")) < steps + 1:  # the spy is a hop behind
                assert time.monotonic() < deadline, "the spy missed snapshots"
                time.sleep(0.02)  # polling interval, bounded by TIMEOUT
            with spy.lock:
                queries = Counter(spy.queries)
                samples = dict(spy.samples)
                tokens = set(spy.tokens)
            code = viewer.finish(signal.SIGINT)
        finally:
            launcher.close()
    robots = keys.every_robot(FLEET, "command")
    assert queries == {
        (robots, "goal"): 1,
        (keys.twin(FLEET, "command"), "goal"): 1,
        (robots, "start"): 1,
        (keys.twin(FLEET, "command"), "start"): 1,
    }, "only the launcher's commands"
    published = {keys.twin(FLEET, leaf) for leaf in ("tick", "snapshot", "status")}
    for rid in scenario.robot_ids:
        published |= {keys.robot_state(FLEET, rid), keys.robot_health(FLEET, rid)}
    assert set(samples) <= published, sorted(set(samples) - published)
    assert samples[keys.twin(FLEET, "snapshot")] == steps + 1
    alive = {keys.robot_alive(FLEET, rid) for rid in scenario.robot_ids}
    assert tokens == alive | {keys.twin(FLEET, "alive")}

    # The twin's first status the viewer hears is "ready", or "running" on a loaded machine.
    assert said in {
        f"cohesive view: trial 1 of fleet {FLEET!r}: 4 robots, twin {phase}"
        for phase in ("ready", "running")
    }, said
    assert code == 0, viewer.errors
    last = viewer.errors[-1]
    pattern = r"cohesive view: stopped after (\d+) frames; (\d+) messages received, (\d+) dropped"
    found = re.fullmatch(pattern, last)
    assert found, viewer.errors
    frames, received, dropped = map(int, found.groups())
    assert frames > 0
    assert dropped == 0
    assert received >= steps + 1 + len(scenario.robots), "every snapshot and some states"


def _recording(path: Path) -> bytes:
    """A finished recording of a few snapshots and statuses; its bytes."""
    with path.open("xb") as output:
        recording = Recording(output, {"cohesive": {"fleet": FLEET}})
        for step in range(20):
            at = (1 + step) * 30_000_000
            snapshot = Snapshot(
                step=step,
                time=0.03 * step,
                positions=bytes(4 * 24),
                forces=bytes(4 * 24),
                deformation=0.0,
                source=(0.0, 0.0, 0.0),
            )
            recording.write(keys.twin(FLEET, "snapshot"), encode(snapshot), at, at)
        recording.finish()
    return path.read_bytes()


def _one_line(outcome: Outcome, text: str) -> None:
    assert outcome.code == 2, outcome
    lines = outcome.err.strip().splitlines()
    assert len(lines) == 1, outcome.err
    assert lines[0].startswith("cohesive view: error: "), outcome.err
    assert text in lines[0], outcome.err


@pytest.fixture
def taken_port() -> Iterator[int]:
    """A loopback port something listens on for the test's duration."""
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        yield taken.getsockname()[1]


MISTAKES = {
    "missing": (("--replay", "{tmp}/missing.mcap"), "--replay: cannot read"),
    "magic-only": (
        ("--replay", "{tmp}/magic.mcap"),
        "--replay: {tmp}/magic.mcap holds nothing after the MCAP magic",
    ),
    "cut-off": (
        ("--replay", "{tmp}/cut.mcap"),
        "--replay: {tmp}/cut.mcap is cut off (it does not end as a finished recording); "
        "`cohesive record --salvage {tmp}/cut.mcap` writes a replayable copy",
    ),
    "bad-endpoint": (("--connect", "nonsense"), "--connect"),
    "not-a-port": (("--port", "70000"), "--port: 70000 is not a port"),
}
"""Flags of `cohesive view` ({tmp}: the test's folder) and the text of the one line they give."""


@pytest.mark.parametrize(("argv", "text"), MISTAKES.values(), ids=MISTAKES.keys())
def test_view_mistakes_are_one_line_with_exit_2(
    argv: tuple[str, ...], text: str, tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    data = _recording(tmp_path / "good.mcap")
    (tmp_path / "magic.mcap").write_bytes(data[:8])  # `head -c 8 good.mcap`
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) * 2 // 3])
    outcome = cohesive("view", "--port", "0", *(arg.format(tmp=tmp_path) for arg in argv))
    _one_line(outcome, text.format(tmp=tmp_path))


@pytest.mark.parametrize("where", ["host", "port"])
def test_view_where_it_cannot_serve_is_one_line_with_exit_2(
    where: str, tmp_path: Path, taken_port: int
) -> None:
    """An address of another machine (viser alone would hang), or a given port in use (viser
    alone would take the next one)."""
    _recording(tmp_path / "good.mcap")  # a replay: it reaches the HTTP server with no network
    flags, text = {
        "host": (["--host", "1.2.3.4"], "--host: cannot serve on 1.2.3.4"),
        "port": (["--port", str(taken_port)], f"--port: {taken_port} is in use on 127.0.0.1"),
    }[where]
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "view", "--replay", str(tmp_path / "good.mcap"),
         *flags],
        capture_output=True, text=True, timeout=TIMEOUT, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    _one_line(Outcome(done.returncode, done.stdout, done.stderr), text)
