"""Helpers for the distributed-runtime tests: free ports, and the Launcher run in-process."""

from __future__ import annotations

import socket
import subprocess

from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions
from cohesive.twin.launcher import Launcher, Plan
from cohesive.twin.metrics import TrialMetrics

RT_PRIORITY = 10
"""SCHED_FIFO priority of the real-time trials' control processes (CI runs as root): a trial
measures the control system, not the stalls other processes on a 2-core machine cause."""
RT_FLAGS = ["--rt-priority", str(RT_PRIORITY)]
"""The flag that gives a command's control processes RT_PRIORITY."""


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


def free_endpoint() -> str:
    """A tcp/127.0.0.1 endpoint on a port nothing listens on now."""
    return f"tcp/127.0.0.1:{free_port()}"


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
