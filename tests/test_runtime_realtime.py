"""A real-time trial with an agent process per robot tracks the simulator, on the paper's chain
of four and on a ring of six: D̄ within 10 % of `cohesive sim`'s over the same 5 s (D̄ peaks
within the first 3 s on both), its steps δt apart in real time, and every agent's loop on its
period, with few overruns, its jitter and its sensing age measured and small.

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
trial whose agents reported a loop jitter p99 above STALL_MS was stalled and runs again
(``unstalled`` of tests/runtime.py); the first unstalled trial must be within every bound."""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import statistics
import subprocess
import sys
import time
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
from tests.runtime import RT_PRIORITY, free_endpoint, unstalled

NETWORKS = ["scenarios/paper.toml", "tests/scenarios/ring6.toml"]
"""The paper's chain of four, and a ring of six led from one robot: a cycle, so the force of the
leader's motion reaches the far side of the ring by two paths."""
DURATION = 5.0
TOLERANCE = 0.10
"""D̄ against the simulator's, relative. The chain: +1 to +4 % on a quiet machine, +6.2 and
+6.3 % at a load of 5 from other work (SCHED_FIFO keeps stalls out, not the extra latency); the
baseline law in place of the DSR is +900 %. The ring, six agents and the twin on 2 cores: +0.4
to +1.9 % in 5 trials (largest jitter p99 2.6–6.4 ms, sensing age p99 6.6–12.4 ms); the
baseline law in place of the DSR is +657 %."""
JITTER_SHARE = 1 / 3
"""A robot's typical jitter p99 stays below this share of a period (measured: 0.2–6 ms)."""
AGE_SHARE = 2 / 3
"""A robot's typical sensing age p99 stays below this share of a period (measured: 3.6–16 ms,
the most on a loaded machine); a force that waits for the twin's tick has one near δt."""
OVERRUN_SHARE = 0.1
"""An agent may overrun at most this share of the trial's updates: a stall of the machine costs
a few (measured: 3–9 in a trial), a loop a period late overruns at every update."""
GRID_GAPS = 3
"""Gaps between the first snapshots after the goal that the twin's grid lock may widen."""


class TimedLauncher(Launcher):
    """``cohesive up``'s trial, keeping every health report the agents send."""

    reports: zenoh.Subscriber[zenoh.handlers.Handler[zenoh.Sample]]
    arrivals: list[float]
    """When each snapshot came while measuring [s, monotonic clock] (zenoh's thread)."""

    def _open(self) -> zenoh.Session:
        self.arrivals = []
        session = super()._open()
        self.reports = session.declare_subscriber(
            keys.every_robot(self.fleet, "health"), zenoh.handlers.FifoChannel(100_000)
        )
        self._entities.append(self.reports)  # undeclared by close
        return session

    def _on_snapshot(self, sample: zenoh.Sample) -> None:
        if self.observed.measuring:
            self.arrivals.append(time.monotonic())
        super()._on_snapshot(sample)

    def twin_late_ms(self) -> float:
        """The longest a snapshot came after δt without one while measuring [ms], past the
        first GRID_GAPS (the twin moves its grid by up to δt/2 at the goal): a stall of the
        twin or the router, which the agents' loop jitter does not show."""
        gaps = [b - a for a, b in itertools.pairwise(self.arrivals)][GRID_GAPS:]
        return 1e3 * max([gap - self.plan.scenario.dt for gap in gaps] + [0.0])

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


def _reference(path: str) -> float:
    """The simulator's D̄ [m] for the scenario at ``path`` over DURATION."""
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "sim", path, "--duration", str(DURATION),
         "--json"],
        capture_output=True, text=True, check=True, timeout=300,
    )  # fmt: skip
    value: float = json.loads(done.stdout)["max_deformation_m"]
    return value


def _problems(metrics: TrialMetrics, launcher: TimedLauncher, reference: float) -> list[str]:
    """What in this trial is out of bounds (empty when all is well)."""
    scenario = launcher.plan.scenario
    period_ms = 1e3 * scenario.dt
    problems = []
    deviation = float(metrics.deformation.max()) / reference - 1.0
    if abs(deviation) > TOLERANCE:
        problems.append(f"D̄ {100 * deviation:+.1f} % from the simulator")
    times = {s.step: s.time for s in launcher.observed.snapshots.values()}
    steps, span = max(times) - min(times), times[max(times)] - times[min(times)]
    if abs(span - steps * scenario.dt) > 0.02 * steps * scenario.dt:
        problems.append(f"the twin's {steps} steps took {span:.2f} s")
    reports = launcher.running_reports()
    assert sorted(reports) == sorted(scenario.robot_ids), sorted(reports)
    for robot, healths in sorted(reports.items()):
        typical = {
            "jitter p99": (
                statistics.median(h.jitter_p99_ms for h in healths),
                JITTER_SHARE * period_ms,
            ),
            "sensing age p99": (
                statistics.median(h.sensing_age_p99_ms for h in healths),
                AGE_SHARE * period_ms,
            ),
        }
        for what, (value, bound) in typical.items():
            if not 0.0 < value < bound:
                problems.append(f"{robot}: {what} {value:.1f} ms")
        period = statistics.median(h.period_mean_ms for h in healths)
        if abs(period - period_ms) > 0.1 * period_ms:
            problems.append(f"{robot}: mean period {period:.1f} ms")
        if healths[-1].overruns > OVERRUN_SHARE * DURATION / scenario.dt:
            problems.append(f"{robot}: {healths[-1].overruns} overruns")
    return problems


@pytest.mark.slow
@pytest.mark.parametrize("path", NETWORKS)
def test_realtime_trial_with_an_agent_per_robot_tracks_the_simulator(path: str) -> None:
    scenario = load_scenario(path)
    reference = _reference(path)
    plan = Plan(
        path, scenario, scenario.robot_ids, "realtime", "dsr", DURATION, rt_priority=RT_PRIORITY
    )
    endpoint = free_endpoint()
    with router(endpoint):  # the trial's traffic under SCHED_FIFO too, not in this process
        unstalled(lambda: _trial(plan, endpoint, reference), lambda trial: trial[0], _within_bounds)


def _within_bounds(trial: tuple[float, list[str]]) -> None:
    jitter_ms, problems = trial
    assert not problems, f"{problems} (stalled up to {jitter_ms:.1f} ms)"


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


def _trial(plan: Plan, endpoint: str, reference: float) -> tuple[float, list[str]]:
    """One trial through the router at ``endpoint``: how stalled it was [ms] (the largest loop
    jitter p99 an agent reported, or the twin's longest lateness when larger), and what in the
    trial is out of bounds."""
    launcher = TimedLauncher(plan, NetworkOptions(), lambda _: None, router=endpoint)
    try:
        metrics = launcher.run()
        assert metrics.count == round(DURATION / plan.scenario.dt) + 1
        agents = [child for child in launcher.children if child.name != "twin"]
        schedulers = [os.sched_getscheduler(a.process.pid) for a in agents]
        assert schedulers == [os.SCHED_FIFO] * len(plan.agents)
        stalled = max(launcher.observed.jitter_p99_ms, launcher.twin_late_ms())
        return stalled, _problems(metrics, launcher, reference)
    finally:
        launcher.close()
