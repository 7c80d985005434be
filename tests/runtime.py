"""Helpers for the distributed-runtime tests: free ports, and the Launcher run in-process."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any, TypeVar

import zenoh

from cohesive.protocols import keys
from cohesive.protocols.errors import UserError
from cohesive.protocols.messages import MessageError, TwinStatus, decode
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions, open_session
from cohesive.twin.launcher import Launcher, Plan
from cohesive.twin.metrics import TrialMetrics
from tests.stalls import StalledError, retried_on_stall

RT_PRIORITY = 10
"""SCHED_FIFO priority of the real-time trials' control processes (CI runs as root): a trial
measures the control system, not the stalls other processes on a 2-core machine cause."""
RT_FLAGS = ["--realtime-priority", str(RT_PRIORITY)]
"""The flag that gives a command's control processes RT_PRIORITY."""
STALL_MS = 10.0
"""A trial whose agents' loop jitter p99 passed this [ms], a third of δt, was stalled."""

DSR_RANGE = (0.7, 1.6)
"""A real-time trial with hardware robots has its DSR D̄ between these multiples of the
simulator's."""

Result = TypeVar("Result")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


def free_endpoint() -> str:
    """A tcp/127.0.0.1 endpoint on a port nothing listens on now."""
    return f"tcp/127.0.0.1:{free_port()}"


def wait_for_phase(endpoint: str, fleet: str, phase: str, timeout: float = 120.0) -> None:
    """Return once the twin of ``fleet`` behind the router at ``endpoint`` reports ``phase``
    (the router may not be up yet); AssertionError after ``timeout`` [s]."""
    deadline = time.monotonic() + timeout
    options = NetworkOptions(connect=(endpoint,), fleet=fleet)
    while True:
        try:
            session = open_session(options, "client")
            break
        except UserError:
            assert time.monotonic() < deadline, f"no router at {endpoint}"
            time.sleep(0.1)  # until the router is up, bounded by the deadline
    with session:
        statuses = session.declare_subscriber(
            keys.twin(fleet, "status"), zenoh.handlers.FifoChannel(1000)
        )
        seen = []
        while (left := deadline - time.monotonic()) > 0:
            sample = statuses.try_recv()
            if sample is None:
                time.sleep(min(0.05, left))  # polling, bounded by the deadline
                continue
            try:
                seen.append(decode(sample.payload.to_bytes(), TwinStatus).phase)
            except MessageError:
                continue
            if seen[-1] == phase:
                return
        raise AssertionError(f"the twin never reported {phase}; it reported {seen}")


def leftovers(port: int) -> list[str]:
    """Command lines of cohesive processes still running with ``--port port``."""
    found = subprocess.run(["pgrep", "-af", f"--port {port}"], capture_output=True, text=True)
    return [line for line in found.stdout.splitlines() if "cohesive.cli" in line]


def launch(
    path: str, agents: list[str], clock: str, law: str, duration: float | None = None
) -> tuple[TrialMetrics, Launcher]:
    """Run one trial as ``cohesive up`` would; returns its metrics and the closed launcher."""
    scenario = load_scenario(path)
    plan = Plan(
        scenario_path=path,
        scenario=scenario,
        agents=agents,
        clock=clock,
        law=law,
        duration=duration or scenario.trajectory.duration,
    )
    launcher = Launcher(plan, NetworkOptions(listen=(free_endpoint(),)), lambda text: None)
    try:
        return launcher.run(), launcher
    finally:
        launcher.close()


def unstalled(
    trial: Callable[[], Result],
    jitter_ms: Callable[[Result], float],
    check: Callable[[Result], None] | None = None,
    limit_ms: float = STALL_MS,
) -> Result:
    """The first run of ``trial`` (``tests.stalls.retried_on_stall``: TRIES at most) that was
    not stalled: its loop jitter p99 (``jitter_ms`` of its result [ms]: the largest any agent
    reported) stayed within ``limit_ms``. With ``check``, the first whose result passes it,
    stalled or not. A run whose ``trial`` or ``check`` failed (AssertionError) is run again only
    when it was stalled, by its jitter or by a stall of the host. SCHED_FIFO keeps other
    processes from stalling a trial, not the virtual machine's host, and a stall while D peaks
    spoils D̄."""

    def once() -> Result:
        result = trial()
        jitter = jitter_ms(result)
        try:
            if check is not None:
                check(result)
                return result
        except AssertionError as failure:
            if jitter <= limit_ms:
                raise
            raise StalledError(f"{failure} (loop jitter p99 {jitter:.1f} ms)") from failure
        if jitter > limit_ms:
            raise StalledError(f"loop jitter p99 {jitter:.1f} ms > {limit_ms} ms")
        return result

    return retried_on_stall(once)


def dsr_problem(value: float, simulated: float) -> str:
    """Why a hardware trial's DSR D̄ ``value`` [m] is off the simulator's, or ""."""
    low, high = DSR_RANGE
    ratio = value / simulated
    return "" if low <= ratio <= high else f"DSR D̄ {ratio:.2f} × the simulator's"


def jitter_ms(result: dict[str, Any]) -> float:
    """The loop jitter p99 [ms] a ``cohesive up --json`` result reports, its agents' largest."""
    value: float = result["loop_jitter_p99_ms"]
    return value


def cohesive_json(*args: str, timeout: float = 180.0) -> dict[str, Any]:
    """Run ``cohesive ARGS…`` as a process; its JSON output, once it exits 0."""
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", *args], capture_output=True, text=True,
        timeout=timeout,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    result: dict[str, Any] = json.loads(done.stdout)
    return result


def wait_said(name: str, process: subprocess.Popen[str], log: Callable[[], str], line: str,
              timeout: float) -> None:  # fmt: skip
    """Wait until the output of ``process`` (``log()``, named ``name``) holds ``line``; fails
    when it exits first or after ``timeout`` [s]."""
    deadline = time.monotonic() + timeout
    while line not in log():
        code = process.poll()
        assert code is None, f"{name} exited ({code}): {log()}"
        assert time.monotonic() < deadline, f"{name} did not say {line!r}: {log()}"
        time.sleep(0.1)  # polling the log, bounded by the deadline
