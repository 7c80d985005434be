"""`cohesive stop` during a trial ends it as the operator meant: `up` says "stopped by operator",
prints the metrics of the steps done and exits with its own code; later goals are refused."""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh

from cohesive.agent.transport import Inbound
from cohesive.protocols import keys
from cohesive.protocols.errors import UserError
from cohesive.protocols.messages import Command, Snapshot, decode, encode
from cohesive.protocols.session import NetworkOptions, open_session
from cohesive.twin.commands.up import EXIT_STOPPED
from tests.conftest import PAPER
from tests.runtime import free_endpoint
from tests.test_agent_loop import ScriptedForce, _loop
from tests.test_operator import _run

TIMEOUT = 60.0


def _wait_for_step(session: zenoh.Session, fleet: str, step: int) -> None:
    """Until the twin publishes the snapshot of ``step``."""
    steps: queue.SimpleQueue[int] = queue.SimpleQueue()
    subscriber = session.declare_subscriber(
        keys.twin(fleet, "snapshot"),
        lambda sample: steps.put(decode(sample.payload.to_bytes(), Snapshot).step),
    )
    try:
        while steps.get(timeout=TIMEOUT) < step:
            pass
    finally:
        subscriber.undeclare()  # type: ignore[no-untyped-call]


def _session_when_listening(endpoint: str, fleet: str) -> zenoh.Session:
    """A client session, once `up`'s router listens (a bounded poll)."""
    deadline = time.monotonic() + TIMEOUT
    while True:
        try:
            return open_session(NetworkOptions(connect=(endpoint,), fleet=fleet), "client")
        except UserError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)  # until the router listens, bounded by TIMEOUT


@pytest.mark.slow
def test_stop_mid_trial_is_reported_as_a_stop_with_the_metrics_so_far() -> None:
    endpoint, fleet = free_endpoint(), "stopped"
    net = ["--connect", endpoint, "--fleet", fleet]
    up = subprocess.Popen(
        [sys.executable, "-m", "cohesive.cli", "up", str(PAPER), "--clock", "lockstep",
         "--duration", "600", "--json", "--listen", endpoint, "--fleet", fleet],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    try:
        with _session_when_listening(endpoint, fleet) as session:
            _wait_for_step(session, fleet, 50)
        stop = _run("stop", *net)
        assert stop.returncode == 0, stop.stdout + stop.stderr
        assert stop.stdout.count("accepted") == 5, stop.stdout
        out, err = up.communicate(timeout=TIMEOUT)
    finally:
        if up.poll() is None:
            up.kill()
            up.communicate()
    assert up.returncode == EXIT_STOPPED, err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if "stopped by operator" in line]
    assert len(lines) == 1, err
    summary = json.loads(out)
    assert summary["stopped"] == "stopped by operator"
    assert 50 <= summary["steps"] < 20_000
    assert f"after {summary['steps']} of 20000 steps" in lines[0]
    assert 0.0 < summary["max_deformation_m"] < 0.01


def test_goals_and_starts_after_a_stop_are_refused_with_the_reason() -> None:
    loop, transport, _ = _loop("r1", ScriptedForce([np.zeros(3)] * 3))
    for command in (
        Command(kind="goal", goal=(0.0, 0.5, 0.0), opening=True),
        Command(kind="start"),
        Command(kind="stop"),
        Command(kind="goal", goal=(0.0, 0.2, 0.0)),
        Command(kind="start"),
        Command(kind="stop"),
    ):
        transport.inbox.put(Inbound(encode(command)))
    loop.run_realtime()
    verdicts = [(r.accepted, r.reason.split(":")[0]) for r in transport.replies]
    assert verdicts == [(True, ""), (True, ""), (True, ""), (False, "goal"), (False, "start"),
                        (True, "")]  # fmt: skip
    assert all("stopped by operator" in r.reason for r in transport.replies[3:5])
    assert not loop.running
    assert loop.source is not None
    np.testing.assert_array_equal(loop.source.goal, [0.0, 0.5, 0.0])
