"""Helpers for the distributed-runtime tests: free ports, and the Launcher run in-process."""

from __future__ import annotations

import socket

from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions
from cohesive.twin.launcher import Launcher, Plan
from cohesive.twin.metrics import TrialMetrics


def free_endpoint() -> str:
    """A tcp/127.0.0.1 endpoint on a port nothing listens on now."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{probe.getsockname()[1]}"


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
