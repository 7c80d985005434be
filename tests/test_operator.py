"""Processes started by hand find each other: a router, an agent and a twin; the operator's
goal and stop commands reach every robot and are validated; SIGTERM and Ctrl-C end cleanly."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from tests.runtime import free_endpoint, wait_for_phase

PAPER = "scenarios/paper.toml"
pytestmark = pytest.mark.slow


def _cohesive(*argv: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "cohesive.cli", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cohesive.cli", *argv],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )


@contextmanager
def _router(endpoint: str) -> Iterator[subprocess.Popen[str]]:
    router = _cohesive("router", "--listen", endpoint)
    try:
        assert router.stdout is not None
        assert router.stdout.readline().startswith("router listening on")
        yield router
    finally:
        router.send_signal(signal.SIGINT)
        try:
            router.communicate(timeout=20)
        finally:
            if router.poll() is None:  # it hung: fail, and leave no process behind
                router.kill()
                router.wait()


def test_goal_and_stop_reach_every_robot() -> None:
    endpoint = free_endpoint()
    net = ["--connect", endpoint, "--fleet", "operator"]
    with _router(endpoint):
        agent = _cohesive("agent", PAPER, "--robot", "r1", *net)
        twin = _cohesive("twin", PAPER, "--agents", "r1", "--duration", "600", *net)
        try:
            # Every robot answers only once the agent and the twin are up; retry (bounded).
            for _ in range(100):
                done = _run("goal", "0", "0.5", "0", *net)
                if done.stdout.count("accepted") == 5:
                    break
            assert done.returncode == 0, done.stdout + done.stderr
            assert done.stdout.splitlines() == [
                "r1: accepted",
                "r2: accepted",
                "r3: accepted",
                "r4: accepted",
                "twin: accepted",
            ]
            refused = _run("goal", "0", "50", "0", *net)
            assert refused.returncode == 1
            assert (
                "r1: refused: goal: [0.0, 50.0, 0.0] m is outside the workspace" in refused.stdout
            )
            bad = _run("goal", "0", "nan", "0", *net)
            assert bad.returncode == 2
            assert "every coordinate must be a finite number" in bad.stderr
            stopped = _run("stop", *net)
            assert stopped.returncode == 0
            assert twin.wait(timeout=20) == 0  # the twin's trial ends on stop
            agent.send_signal(signal.SIGTERM)
            assert agent.wait(timeout=20) == 0  # no hang at exit
        finally:
            for process in (agent, twin):
                if process.poll() is None:
                    process.kill()
                process.communicate()
        nobody = _run("stop", "--connect", endpoint, "--fleet", "nobody")
        assert nobody.returncode == 3
        assert "no robot of fleet 'nobody' answered" in nobody.stdout


def test_no_router_is_a_one_line_error() -> None:
    done = _run("goal", "0", "0.5", "0", "--connect", free_endpoint())
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1
    assert "cannot open a Zenoh session" in done.stderr


def test_ctrl_c_ends_a_trial_with_no_orphans() -> None:
    endpoint = free_endpoint()
    fleet = f"ctrlc-{os.getpid()}"
    up = _cohesive("up", PAPER, "--clock", "realtime", "--duration", "600",
                   "--listen", endpoint, "--fleet", fleet)  # fmt: skip
    try:
        wait_for_phase(endpoint, fleet, "running")
        # The robots refuse goals through the warm-up, until the trial's own goal is out;
        # retry (bounded) while they say so.
        for _ in range(20):
            goal = _run("goal", "0", "0.5", "0", "--connect", endpoint, "--fleet", fleet)
            if "trial not started yet" not in goal.stdout:
                break
        assert goal.returncode == 0, goal.stdout + goal.stderr
        up.send_signal(signal.SIGINT)
        _, err = up.communicate(timeout=30)
    finally:
        if up.poll() is None:
            up.kill()
            up.communicate()
    assert up.returncode == 130
    assert "Traceback" not in err
    from tests.test_runtime_faults import _processes_of

    assert _processes_of(fleet) == []
