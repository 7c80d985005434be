"""Real-time loop jitter of the agents in a whole trial, against a bare sleep-until-deadline loop.

The trial is what ``cohesive up --clock realtime`` runs: the router in this process, one agent
process per robot of scenarios/paper.toml, and the twin. Each agent reports once a second its
jitter |actual − scheduled| start of an update, p50 and p99 over that second (``Health``); only
reports covering the steady stepping phase count (received from SETTLE = 2 s after the twin's
"running" status to its "done" status); the first seconds of stepping are reported apart.

Two baselines run the agents' own timing loop (absolute deadlines t0 + m·δt on
``time.monotonic``, ``time.sleep`` to each, the same overrun rule) with nothing else in it, in
as many child processes as there are agents: *idle*, before the trial, and *alongside*, during
it, so that they see the same load. Both are cut into the same 1 s windows and summarised like
the agents' reports, with about as many windows, so the ratios compare like with like:
agent ÷ idle is what the whole trial costs a loop on this machine; agent ÷ alongside is what
the agent process itself adds.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
import zenoh
from _common import free_endpoint, guarded_main, machine

from cohesive.agent.loop import HEALTH_PERIOD
from cohesive.protocols.messages import Health, MessageError, TwinStatus, decode
from cohesive.protocols.session import NetworkOptions
from cohesive.twin.launcher import Launcher, Plan
from cohesive.twin.law_check import load_network

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
AIM_P99_MS = 1.0
"""The aim: agents' jitter p99 under 1 ms."""
GRACE = 5.0
"""Seconds a child gets after SIGTERM before SIGKILL, and to print its samples."""
CHILD_MARGIN = 120.0
"""Seconds beyond the trial's duration after which an alongside loop stops by itself."""
SETTLE = 2.0
"""Seconds after the twin's "running" status that count as the start of stepping, reported
apart from the steady state: the report arriving about 1 s in covers the switch to stepping."""
CHILD_START = 10.0
"""Seconds a bare-loop child may take to start (imports on a loaded machine)."""


@dataclass(frozen=True)
class Summary:
    """Jitter [ms] over 1 s windows (about 33 updates each, so a window's p99 is nearly its
    largest value): p50 = median of the windows' p50s; p99 = largest window p99 (what
    ``cohesive up`` reports); p99_typical = median of the windows' p99s; over_aim = windows
    whose p99 ≥ AIM_P99_MS; overruns = updates that started a whole period late; pooled_p99 =
    p99 of every sample at once (bare loops only, nan for agents, whose reports hold no
    samples)."""

    windows: int
    p50_ms: float
    p99_ms: float
    p99_typical_ms: float
    over_aim: int
    overruns: int
    pooled_p99_ms: float


@dataclass(frozen=True)
class Trial:
    """What the agents reported during the stepping phase."""

    agents: Summary
    sensing_age_p99_ms: float
    """Largest window p99 of the agents' sensing round trips (query to the twin) [ms]."""
    sensing_age_p99_typical_ms: float
    launcher_jitter_p99_ms: float
    """``cohesive up``'s loop_jitter_p99_ms: the largest window p99 of any report, start-up
    windows included."""
    launcher_sensing_age_p99_ms: float
    start_p99_ms: float
    """Largest p99 of the reports received in the first SETTLE s of stepping [ms]."""
    stepping_s: float
    startup_s: float


def sleep_loop(dt: float, duration: float, stop: threading.Event | None = None) -> list[float]:
    """The agents' timing loop with nothing in it, for ``duration`` [s] or until ``stop``:
    (start time [s], jitter [s], deadlines skipped) per update, flattened.

    Deadlines are t0 + m·δt on time.monotonic; an update starting a whole period late skips to
    the next deadline, as ``AgentLoop.run_realtime`` does.
    """
    start = time.monotonic()
    end = start + duration
    samples: list[float] = []
    index = 0
    while stop is None or not stop.is_set():
        deadline = start + index * dt
        if deadline > end:
            break
        delay = deadline - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)
        began = time.monotonic()
        late = began - deadline
        skipped = 0
        if late >= dt:
            skipped = math.floor(late / dt)
            index += skipped
            deadline = start + index * dt
        samples += [began, abs(began - deadline), float(skipped)]
        index += 1
    return samples


def summarise(runs: Sequence[Sequence[float]], since: float, until: float) -> Summary:
    """Cut each loop's samples in [since, until) into HEALTH_PERIOD windows and summarise
    all the windows together, as the agents' reports are."""
    p50s: list[float] = []
    p99s: list[float] = []
    inside: list[Any] = []
    overruns = 0
    for samples in runs:
        times = np.asarray(samples[0::3])
        jitter = np.asarray(samples[1::3])
        skipped = np.asarray(samples[2::3])
        begin = since
        while begin + HEALTH_PERIOD <= until:
            window = (times >= begin) & (times < begin + HEALTH_PERIOD)
            if window.any():
                p50s.append(1e3 * float(np.percentile(jitter[window], 50)))
                p99s.append(1e3 * float(np.percentile(jitter[window], 99)))
            begin += HEALTH_PERIOD
        kept = (times >= since) & (times < begin)
        inside.append(jitter[kept])
        overruns += int(skipped[kept].sum())
    pooled = np.concatenate(inside) if inside else np.empty(0)
    pooled_p99 = 1e3 * float(np.percentile(pooled, 99)) if pooled.size else math.nan
    return from_windows(p50s, p99s, overruns, pooled_p99)


def from_windows(
    p50s: Sequence[float], p99s: Sequence[float], overruns: int, pooled_p99_ms: float = math.nan
) -> Summary:
    """The summary of per-window p50s and p99s [ms]."""
    if not p50s:
        return Summary(0, math.nan, math.nan, math.nan, 0, overruns, pooled_p99_ms)
    return Summary(
        windows=len(p50s),
        p50_ms=float(np.median(p50s)),
        p99_ms=float(np.max(p99s)),
        p99_typical_ms=float(np.median(p99s)),
        over_aim=sum(1 for p in p99s if p >= AIM_P99_MS),
        overruns=overruns,
        pooled_p99_ms=pooled_p99_ms,
    )


def loop_main(dt: float, duration: float) -> int:
    """Child mode: run the bare loop until SIGTERM/SIGINT or ``duration``; print the samples."""
    stop = threading.Event()

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, handler)
    print(json.dumps(sleep_loop(dt, duration, stop)), flush=True)
    return 0


def start_loops(count: int, dt: float, duration: float) -> list[subprocess.Popen[str]]:
    """``count`` bare loops, one per child process, each for ``duration`` [s] at most."""
    argv = [sys.executable, str(Path(__file__).resolve()), "--loop", f"{dt!r},{duration!r}"]
    children: list[subprocess.Popen[str]] = []
    try:
        for _ in range(count):
            children.append(
                subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True)
            )
    except BaseException:
        kill_loops(children)
        raise
    return children


def kill_loops(children: Sequence[subprocess.Popen[str]]) -> None:
    """SIGKILL every child still running, and reap them all."""
    for child in children:
        if child.poll() is None:
            child.kill()
        child.wait()
        if child.stdout is not None:
            child.stdout.close()


def finish_loops(children: Sequence[subprocess.Popen[str]], stop: bool, wait: float) -> list[Any]:
    """Each child's samples, after SIGTERM to all at once when ``stop`` (else after waiting up
    to ``wait`` s more for them to end); a child that prints nothing in time is left out.
    Every child is reaped on the way out."""
    runs: list[Any] = []
    try:
        if stop:
            for child in children:
                if child.poll() is None:
                    child.terminate()
        deadline = time.monotonic() + wait + GRACE
        for child in children:
            try:
                out, _ = child.communicate(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                continue
            lines = out.strip().splitlines()
            if lines:
                runs.append(json.loads(lines[-1]))
    finally:
        kill_loops(children)
    return runs


def idle_loops(count: int, dt: float, duration: float) -> Summary:
    """``count`` bare loops at once, with nothing else of this benchmark running; the first
    second (other children still importing) is left out."""
    children = start_loops(count, dt, duration + HEALTH_PERIOD)
    runs = finish_loops(children, stop=False, wait=duration + HEALTH_PERIOD + CHILD_START)
    runs = [r for r in runs if r]
    if not runs:
        return from_windows([], [], 0)
    since = max(r[0] for r in runs) + HEALTH_PERIOD
    until = min(r[-3] for r in runs)
    return summarise(runs, since, until)


# --- the trial --------------------------------------------------------------------------


class HealthLauncher(Launcher):
    """A Launcher that keeps every Health report and when it arrived, and when the twin
    reported "running" and "done" [time.monotonic s]."""

    def __init__(self, plan: Plan, options: NetworkOptions) -> None:
        super().__init__(plan, options, lambda text: None)
        self.reports: list[tuple[float, Health]] = []
        self.running_at: float | None = None
        self.done_at: float | None = None
        self._times = threading.Lock()

    def _on_health(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        super()._on_health(sample)
        try:
            health = decode(sample.payload.to_bytes(), Health)
        except MessageError:
            return
        with self._times:
            self.reports.append((now, health))

    def _on_status(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        super()._on_status(sample)
        try:
            phase = decode(sample.payload.to_bytes(), TwinStatus).phase
        except MessageError:
            return
        with self._times:
            if phase == "running" and self.running_at is None:
                self.running_at = now
            elif phase == "done" and self.done_at is None:
                self.done_at = now

    def stepping(self) -> tuple[list[Health], int]:
        """Reports received from SETTLE s after "running" to "done" (each covers the second
        before it), and the overruns in them."""
        with self._times:
            since, until = self.running_at, self.done_at
            reports = list(self.reports)
        if since is None or until is None:
            return [], 0
        since += SETTLE
        inside = [h for at, h in reports if since <= at <= until]
        before: dict[str, int] = {}
        after: dict[str, int] = {}
        for at, health in reports:
            if at < since:
                before[health.robot] = health.overruns
            elif at <= until:
                after[health.robot] = health.overruns
        overruns = sum(count - before.get(robot, 0) for robot, count in after.items())
        return inside, overruns

    def start_of_stepping(self) -> list[Health]:
        """Reports received in the first SETTLE s after "running"."""
        with self._times:
            since = self.running_at
            reports = list(self.reports)
        if since is None:
            return []
        return [h for at, h in reports if since < at < since + SETTLE]


def trial(
    duration: float,
    loops: int,
    options: NetworkOptions | None = None,
    rt_priority: int | None = None,
) -> tuple[Trial, Summary | None, Summary | None]:
    """One real-time trial of paper.toml with every robot an agent process, and ``loops`` bare
    loops in child processes alongside it: their summaries over the same steady stepping phase
    and over the start of stepping. The router runs here with ``options`` (default: plain
    links on a free loopback port); ``rt_priority``: the trial's SCHED_FIFO priority, None for
    the normal scheduler."""
    scenario, _ = load_network(PAPER)
    plan = Plan(
        scenario_path=str(PAPER),
        scenario=scenario,
        agents=scenario.robot_ids,
        clock="realtime",
        law=scenario.law.kind,
        duration=duration,
        rt_priority=rt_priority,
    )
    launcher = HealthLauncher(plan, options or NetworkOptions(listen=(free_endpoint(),)))
    children: list[subprocess.Popen[str]] = []
    runs: list[Any] = []
    try:
        children = start_loops(loops, scenario.dt, duration + CHILD_MARGIN)
        called = time.monotonic()
        launcher.run()
    finally:
        try:
            runs = finish_loops(children, stop=True, wait=0.0)
        finally:
            launcher.close()
    since, until = launcher.running_at, launcher.done_at
    reports, overruns = launcher.stepping()
    if since is None or until is None or not reports:
        raise RuntimeError("the trial ended without a running/done status or health reports")
    ages = [h.sensing_age_p99_ms for h in reports]
    start = launcher.start_of_stepping()
    result = Trial(
        agents=from_windows(
            [h.jitter_p50_ms for h in reports], [h.jitter_p99_ms for h in reports], overruns
        ),
        sensing_age_p99_ms=float(np.max(ages)),
        sensing_age_p99_typical_ms=float(np.median(ages)),
        launcher_jitter_p99_ms=launcher.observed.jitter_p99_ms,
        launcher_sensing_age_p99_ms=launcher.observed.sensing_age_p99_ms,
        start_p99_ms=max((h.jitter_p99_ms for h in start), default=math.nan),
        stepping_s=until - since,
        startup_s=since - called,
    )
    steady = since + SETTLE - HEALTH_PERIOD
    loaded = summarise(runs, steady, until) if loops else None
    loaded_start = summarise(runs, steady - SETTLE, steady) if loops else None
    return result, loaded, loaded_start


# --- the report -------------------------------------------------------------------------


def ratio(value: float, base: float) -> float:
    """value ÷ base, inf when the base is 0."""
    return value / base if base > 0.0 else math.inf


def verdict(p99_ms: float) -> str:
    """Whether ``p99_ms`` meets the aim."""
    return "met" if p99_ms < AIM_P99_MS else "NOT met"


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None, so the output is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, list):
        return [json_safe(item) for item in value]
    return value


def format_report(
    dt: float,
    trial: Trial,
    idle: Summary,
    loaded: Summary | None,
    loaded_start: Summary | None,
    duration: float,
    loops: int,
) -> str:
    """The table."""
    info = machine(zenoh="eclipse-zenoh")
    lines = [
        f"cohesive real-time trial (paper.toml, 4 agents + twin) vs {loops} bare sleep loops — "
        f"δt = {1e3 * dt:g} ms, {duration:g} s each",
        f"python {info['python']}, zenoh {info['zenoh']}, {info['cpus']} cpus ({info['machine']})",
        "",
        f"{'loop jitter [ms], 1 s windows':<32}  {'windows':>7}  {'p50':>6}  {'p99 median':>10}  "
        f"{'p99 max':>7}  {f'p99 ≥ {AIM_P99_MS:g} ms':>10}  {'overruns':>8}  {'pooled p99':>10}",
    ]
    rows: list[tuple[str, Summary]] = [("agents (Health reports)", trial.agents)]
    rows.append(("bare loops, idle", idle))
    if loaded is not None:
        rows.append(("bare loops, alongside the trial", loaded))
    for name, s in rows:
        pooled = "—" if math.isnan(s.pooled_p99_ms) else f"{s.pooled_p99_ms:.3f}"
        lines.append(
            f"{name:<32}  {s.windows:>7}  {s.p50_ms:>6.3f}  {s.p99_typical_ms:>10.3f}  "
            f"{s.p99_ms:>7.3f}  {s.over_aim:>10}  {s.overruns:>8}  {pooled:>10}"
        )
    lines.append("")
    bases: list[tuple[str, Summary]] = [("idle", idle)]
    if loaded is not None:
        bases.append(("alongside", loaded))
    for name, base in bases:
        lines.append(
            f"agents ÷ {name + ':':<10}  p50 {ratio(trial.agents.p50_ms, base.p50_ms):6.2f}×  "
            f"p99 median {ratio(trial.agents.p99_typical_ms, base.p99_typical_ms):6.2f}×  "
            f"p99 max {ratio(trial.agents.p99_ms, base.p99_ms):6.2f}×"
        )
    a = trial.agents
    lines += [
        "",
        f"aim p99 < {AIM_P99_MS:g} ms: typical window {verdict(a.p99_typical_ms)} "
        f"({a.p99_typical_ms:.3f} ms); worst window {verdict(a.p99_ms)} ({a.p99_ms:.3f} ms); "
        f"{a.over_aim} of {a.windows} windows at or above",
        f"sensing age p99: max {trial.sensing_age_p99_ms:.3f} ms, median "
        f"{trial.sensing_age_p99_typical_ms:.3f} ms",
        f"first {SETTLE:g} s of stepping (left out above): agents' worst window p99 "
        f"{trial.start_p99_ms:.3f} ms"
        + (f", bare loops' {loaded_start.p99_ms:.3f} ms" if loaded_start is not None else ""),
        f"cohesive up would print: loop_jitter_p99_ms {trial.launcher_jitter_p99_ms:.3f}, "
        f"sensing_age_p99_ms {trial.launcher_sensing_age_p99_ms:.3f} (start-up included)",
        f"stepping {trial.stepping_s:.1f} s after {trial.startup_s:.1f} s of start-up",
    ]
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    """The command line."""
    ap = argparse.ArgumentParser(
        prog="bench/realtime.py",
        description=(
            "Loop jitter |actual − scheduled start| of the agents in a real-time trial of "
            "scenarios/paper.toml (router here, 4 agent processes, the twin), from their "
            "once-a-second Health reports, beside the same loop with nothing in it (sleep to "
            "absolute deadlines t0 + m·δt), one per child process, run idle before the trial "
            "and again alongside it. Ratios agent ÷ bare are the figures to compare across "
            "machines."
        ),
    )
    ap.add_argument(
        "--duration",
        type=float,
        default=20.0,
        help="seconds of stepping in the trial, and of the idle bare loops (default: 20)",
    )
    ap.add_argument(
        "--loops",
        type=int,
        default=4,
        help="bare loops, one per child process, idle and alongside the trial; as many as "
        "agents gives as many 1 s windows (default: 4; 0 skips the one alongside)",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    ap.add_argument("--loop", help=argparse.SUPPRESS)
    return ap


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print the table (or JSON)."""
    if args.loop:
        dt, duration = (float(part) for part in args.loop.split(","))
        return loop_main(dt, duration)
    if not args.duration >= SETTLE + 2 * HEALTH_PERIOD or args.loops < 0:
        parser().error(
            f"--duration must be at least {SETTLE + 2 * HEALTH_PERIOD:g} s (the first "
            f"{SETTLE:g} s of stepping are reported apart) and --loops ≥ 0"
        )
    started = time.perf_counter()
    scenario, _ = load_network(PAPER)
    dt = scenario.dt
    idle = idle_loops(max(1, args.loops), dt, args.duration)
    result, loaded, loaded_start = trial(args.duration, args.loops)
    wall_s = time.perf_counter() - started
    if args.json:
        report = {
            "dt": dt,
            "duration": args.duration,
            "loops": args.loops,
            **machine(zenoh="eclipse-zenoh"),
            "agents": asdict(result.agents),
            "idle": asdict(idle),
            "alongside": asdict(loaded) if loaded is not None else None,
            "alongside_start": asdict(loaded_start) if loaded_start is not None else None,
            "trial": asdict(result),
            "wall_s": wall_s,
        }
        json.dump(json_safe(report), sys.stdout, indent=2, ensure_ascii=False, allow_nan=False)
        print()
    else:
        loops = max(1, args.loops)
        print(format_report(dt, result, idle, loaded, loaded_start, args.duration, loops))
        print(f"\nwhole run {wall_s:.1f} s")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the command line and run (see ``_common.guarded_main``)."""
    return guarded_main("realtime.py", parser(), run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
