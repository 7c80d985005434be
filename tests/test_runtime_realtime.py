"""A real-time trial with four agent processes tracks the simulator: D̄ within 10 % over the
same 5 s (D̄ peaks within the first 3 s), its steps δt apart in real time, and every agent's
loop on its period, with few overruns, its jitter and its sensing age measured and small.

Each agent reports once a second (``Health``). A robot's typical second, the median of its
reports while it runs, must show a jitter p99 below a third of a period, a sensing age p99 below
two thirds of one and a mean period within 10 % of δt. What each bound catches: a loop on
relative deadlines (it drifts, then skips) or waking half a period late has a jitter p99 near
δt/2 or more; one that sleeps a whole period late skips every other deadline, so its mean period
is 2 δt and it overruns at every update; a force that waits for the twin's next tick is up to a
period old; a twin ticking late stretches its steps beyond δt each.

The control processes run under SCHED_FIFO (``--rt-priority``), as on a robot. Under the normal
scheduler, a stall of a process while D peaks spoils a trial by tens of per cent or more on a
loaded 2-core machine (measured at a load of 6–10: +497 % and two trials that never started;
under SCHED_FIFO at the same load, +10 %, +77 % and +12 % for the mixed hardware trial). A
trial still gets a second attempt; a systematic error fails both."""

from __future__ import annotations

import contextlib
import json
import os
import statistics
import subprocess
import sys
from collections import defaultdict
from collections.abc import Iterator

import pytest
import zenoh

from cohesive.protocols import keys
from cohesive.protocols.messages import Health, MessageError, decode
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions
from cohesive.twin.launcher import Launcher, Plan
from cohesive.twin.metrics import TrialMetrics
from tests.runtime import RT_PRIORITY, free_endpoint

PAPER = "scenarios/paper.toml"
SCENARIO = load_scenario(PAPER)
DURATION = 5.0
STEPS = round(DURATION / SCENARIO.dt)
PERIOD_MS = 1e3 * SCENARIO.dt
ATTEMPTS = 2
TOLERANCE = 0.10
"""D̄ against the simulator's, relative: +1 to +4 % on a quiet machine, +6.2 and +6.3 % at a
load of 5 from other work (SCHED_FIFO keeps stalls out, not the extra latency); the baseline
law in place of the DSR is +900 %."""
JITTER_BOUND_MS = PERIOD_MS / 3
"""A robot's typical jitter p99 stays below a third of a period [ms] (measured: 0.2–6 ms)."""
AGE_BOUND_MS = 2 * PERIOD_MS / 3
"""A robot's typical sensing age p99 stays below two thirds of a period [ms] (measured: 3.6–16
ms, the most on a loaded machine); a force that waits for the twin's tick has one near δt."""
OVERRUN_SHARE = 0.1
"""An agent may overrun at most this share of the trial's updates: a stall of the machine costs
a few (measured: 3–9 in a trial), a loop a period late overruns at every update."""


class TimedLauncher(Launcher):
    """``cohesive up``'s trial, keeping every health report the agents send."""

    reports: zenoh.Subscriber[zenoh.handlers.Handler[zenoh.Sample]]

    def _open(self) -> zenoh.Session:
        session = super()._open()
        self.reports = session.declare_subscriber(
            keys.every_robot(self.fleet, "health"), zenoh.handlers.FifoChannel(100_000)
        )
        self._entities.append(self.reports)  # undeclared by close
        return session

    def running_reports(self) -> dict[str, list[Health]]:
        """Each robot's reports of seconds in which it ran the law (call before ``close``)."""
        found: dict[str, list[Health]] = defaultdict(list)
        while (sample := self.reports.try_recv()) is not None:
            try:
                health = decode(sample.payload.to_bytes(), Health)
            except MessageError:
                continue
            if health.jitter_p99_ms > 0.0:  # jitter is measured only while running
                found[health.robot].append(health)
        return found


def _reference() -> float:
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "sim", PAPER, "--duration", str(DURATION),
         "--json"],
        capture_output=True, text=True, check=True, timeout=300,
    )  # fmt: skip
    value: float = json.loads(done.stdout)["max_deformation_m"]
    return value


def _problems(metrics: TrialMetrics, launcher: TimedLauncher, reference: float) -> list[str]:
    """What in this trial is out of bounds (empty when all is well)."""
    problems = []
    deviation = float(metrics.deformation.max()) / reference - 1.0
    if abs(deviation) > TOLERANCE:
        problems.append(f"D̄ {100 * deviation:+.1f} % from the simulator")
    times = {s.step: s.time for s in launcher.observed.snapshots.values()}
    steps, span = max(times) - min(times), times[max(times)] - times[min(times)]
    if abs(span - steps * SCENARIO.dt) > 0.02 * steps * SCENARIO.dt:
        problems.append(f"the twin's {steps} steps took {span:.2f} s")
    reports = launcher.running_reports()
    assert sorted(reports) == SCENARIO.robot_ids, sorted(reports)
    for robot, healths in sorted(reports.items()):
        typical = {
            "jitter p99": (statistics.median(h.jitter_p99_ms for h in healths), JITTER_BOUND_MS),
            "sensing age p99": (
                statistics.median(h.sensing_age_p99_ms for h in healths),
                AGE_BOUND_MS,
            ),
        }
        for what, (value, bound) in typical.items():
            if not 0.0 < value < bound:
                problems.append(f"{robot}: {what} {value:.1f} ms")
        period = statistics.median(h.period_mean_ms for h in healths)
        if abs(period - PERIOD_MS) > 0.1 * PERIOD_MS:
            problems.append(f"{robot}: mean period {period:.1f} ms")
        if healths[-1].overruns > OVERRUN_SHARE * STEPS:
            problems.append(f"{robot}: {healths[-1].overruns} overruns")
    return problems


@pytest.mark.slow
def test_realtime_trial_with_four_agents_tracks_the_simulator() -> None:
    reference = _reference()
    plan = Plan(
        PAPER, SCENARIO, SCENARIO.robot_ids, "realtime", "dsr", DURATION, rt_priority=RT_PRIORITY
    )
    attempts: list[list[str]] = []
    endpoint = free_endpoint()
    with router(endpoint):  # the trial's traffic under SCHED_FIFO too, not in this process
        for _ in range(ATTEMPTS):
            attempts.append(_trial(plan, endpoint, reference))
            if not attempts[-1]:
                break
    assert not attempts[-1], f"every trial was out of bounds: {attempts}"


@contextlib.contextmanager
def router(endpoint: str) -> Iterator[None]:
    """``cohesive router`` on ``endpoint`` under SCHED_FIFO, while inside."""
    process = subprocess.Popen(
        [sys.executable, "-m", "cohesive.cli", "router", "--listen", endpoint, "--rt-priority",
         str(RT_PRIORITY)],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert process.stdout is not None
        assert process.stdout.readline() == f"router listening on {endpoint}\n"
        yield
    finally:
        process.terminate()
        process.wait(30)


def _trial(plan: Plan, endpoint: str, reference: float) -> list[str]:
    """One trial through the router at ``endpoint``; what in it is out of bounds."""
    launcher = TimedLauncher(plan, NetworkOptions(), lambda _: None, router=endpoint)
    try:
        metrics = launcher.run()
        assert metrics.count == STEPS + 1
        agents = [child for child in launcher.children if child.name != "twin"]
        assert [os.sched_getscheduler(a.process.pid) for a in agents] == [os.SCHED_FIFO] * 4
        return _problems(metrics, launcher, reference)
    finally:
        launcher.close()
