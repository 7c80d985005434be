"""``cohesive twin --clock lockstep --timeout S``: an agent that stops answering ticks fails the
trial after S seconds at the step it missed, naming the robot, in one line and with exit 1.

The test plays r2's agent itself on a router it hosts: a liveliness token and, for the first
ticks only, r2's state. Every wait is on a status or a line, bounded; the port is a free one."""

from __future__ import annotations

import queue
import subprocess
import sys
import time

import zenoh

from cohesive.protocols import keys
from cohesive.protocols.messages import (
    Command,
    MessageError,
    RobotState,
    Tick,
    TwinStatus,
    decode,
    encode,
)
from cohesive.protocols.session import NetworkOptions, open_session
from tests.runtime import free_endpoint

FLEET = "stalled"
TIMEOUT = 0.5
"""The twin's --timeout [s]."""
ANSWERED = 3
"""Ticks r2 answers before it goes silent: the twin must fail at step 3."""
STARTUP = 60.0
"""Seconds a twin process may take to start on a loaded machine."""


def _state(step: int) -> RobotState:
    return RobotState(robot="r2", step=step, time=0.0, position=(0.0, 0.0, 0.0),
                      origin=(0.0, 0.0, 0.0), force=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0),
                      command_time=0.0, hold_after=0.0, law="dsr", running=True)  # fmt: skip


def test_an_agent_that_misses_a_lockstep_step_fails_the_trial_after_the_timeout() -> None:
    endpoint = free_endpoint()
    statuses: queue.SimpleQueue[tuple[float, TwinStatus]] = queue.SimpleQueue()
    answered: list[int] = []
    router = open_session(NetworkOptions(listen=(endpoint,), fleet=FLEET), "router")
    state_key = keys.robot_state(FLEET, "r2")

    def on_status(sample: zenoh.Sample) -> None:
        statuses.put((time.monotonic(), decode(sample.payload.to_bytes(), TwinStatus)))

    def on_tick(sample: zenoh.Sample) -> None:
        try:
            step = decode(sample.payload.to_bytes(), Tick).step
        except MessageError:
            return
        if step < ANSWERED:
            answered.append(step)
            router.put(state_key, encode(_state(step)))

    entities = [
        router.declare_subscriber(keys.twin(FLEET, "status"), on_status),
        router.declare_subscriber(keys.twin(FLEET, "tick"), on_tick),
        router.liveliness().declare_token(keys.robot_alive(FLEET, "r2")),
    ]
    twin = subprocess.Popen(
        [sys.executable, "-m", "cohesive.cli", "twin", "scenarios/paper.toml", "--agents", "r2",
         "--clock", "lockstep", "--timeout", str(TIMEOUT), "--duration", "60",
         "--connect", endpoint, "--fleet", FLEET],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + STARTUP
        phase = ""
        while phase != "ready":
            phase = statuses.get(timeout=max(deadline - time.monotonic(), 0.001))[1].phase
        replies = list(
            router.get(keys.twin(FLEET, "command"), payload=encode(Command(kind="start")))
        )
        assert len(replies) == 1
        started = time.monotonic()
        failed_at, status = started, TwinStatus(phase="ready", agents=[], virtual=[], steps=0)
        while status.phase != "failed":
            failed_at, status = statuses.get(timeout=10 * TIMEOUT + 5.0)
        _, err = twin.communicate(timeout=30.0)
    finally:
        if twin.poll() is None:
            twin.kill()
            twin.communicate()
        for entity in entities:
            entity.undeclare()  # type: ignore[attr-defined]
        router.close()  # type: ignore[no-untyped-call]
    message = f"lockstep step {ANSWERED}: no state from r2 within {TIMEOUT:g} s"
    assert answered == list(range(ANSWERED))
    assert status.reason == message
    assert TIMEOUT <= failed_at - started < TIMEOUT + 2.0, failed_at - started
    assert twin.returncode == 1
    assert err.strip().splitlines()[-1] == f"cohesive twin: error: {message}"
    assert "Traceback" not in err
