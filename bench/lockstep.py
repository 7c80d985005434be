"""Lockstep trial throughput (steps/s) with agent processes, against raw Zenoh round trips.

Each trial is what ``cohesive up --clock lockstep`` runs: the router in this process, one agent
process per robot and the twin. Only the stepping phase is timed, from the twin's "running"
status to its "done" status (both seen here, through the same router); process start-up is
reported apart. The baseline, in the same run, is a raw ping-pong between two client processes
through a router hosted by this process: a lockstep step needs at least one such round trip
(tick out, states back), so "round trips per step" = ping-pong rate ÷ steps/s says how many
bare round trips one step costs.

The ping-pong runs twice per round: with one core kept busy by a spinning process, and on the
otherwise idle machine. One sample in flight leaves the cores idle between messages, and on
this kind of machine waking an idle core is slow enough to make the idle rate several times
lower; a lockstep trial keeps every core busy, so the busy-core rate is the one it is measured
against, and the idle one is shown beside it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

import msgspec
import zenoh
from _common import free_endpoint, guarded_main, machine

from cohesive.protocols.credentials import FleetKeys
from cohesive.protocols.messages import MessageError, TwinStatus, decode
from cohesive.protocols.scenario import Law, Scenario, parse_scenario
from cohesive.protocols.session import NetworkOptions, open_session
from cohesive.twin.launcher import Launcher, Plan
from cohesive.twin.law_check import load_network
from cohesive.twin.topologies import Options, chain

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
"""The 4-robot chain of the paper; other agent counts get a chain built in code."""
ECHO = Path(__file__).resolve().with_name("_echo.py")
DEFAULT_AGENTS = (4, 16)
CHAIN_LAW = Law(kind="dsr", alpha=0.39, beta=0.05, gamma=0.02)
"""Gains for chains of 5 N/m springs of any length: λ_max < 20 N/m, so Lemma 1 allows
β < 4/(20 (0.39·0.03 + 2)) ≈ 0.099 m/N and Eq. 6 allows γ < 0.1 m/N."""
PING_BATCHES = 3
"""Timed ping-pong batches per baseline run; the fastest counts."""
PING_TIMEOUT = 120.0
"""Seconds a baseline run may take before it is abandoned."""
GRACE = 5.0
"""Seconds a child gets after SIGTERM before SIGKILL."""
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
"""Units of /proc's CPU times per second."""
AIM = {4: 1000.0}
"""The aim [steps/s] per agent count."""


@dataclass(frozen=True)
class Trial:
    """One lockstep trial's timing [s]."""

    steps: int
    stepping_s: float
    """Twin's "running" status to its "done" status."""
    run_s: float
    """Launcher's "running" report to the end of ``run()`` (includes the twin's exit and the
    metrics over every snapshot)."""
    startup_s: float
    """``run()`` called to the launcher's "running" report: processes up, goal and start sent."""
    cpu_s: float
    """CPU time (user + system, every thread) of the agents, the twin and this process (the
    router and the launcher) over the stepping window; nan where /proc cannot say."""


@dataclass(frozen=True)
class PingPong:
    """One baseline run: raw round trips through the router."""

    busy_core: bool
    """Whether a spinning process kept one core busy during the run."""
    rate: float
    """Round trips per second, fastest batch."""
    p50_us: float
    p99_us: float


@dataclass(frozen=True)
class Row:
    """One line of the report: the best trial of one agent count."""

    agents: int
    scenario: str
    steps: int
    steps_per_s: float
    ms_per_step: float
    round_trips_per_step: float
    """Busy-core ping-pong rate ÷ steps/s."""
    round_trips_per_step_idle: float
    """Idle-machine ping-pong rate ÷ steps/s."""
    run_steps_per_s: float
    """steps ÷ ``Trial.run_s`` of the same best trial: the launcher-side window."""
    startup_s: float


def parse_counts(text: str) -> tuple[int, ...]:
    """'4,16' → (4, 16); each count must be at least 2 (a chain needs a spring)."""
    try:
        counts = tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError:
        counts = ()
    if not counts or min(counts) < 2:
        raise argparse.ArgumentTypeError(f"{text!r}: give agent counts ≥ 2, e.g. 4,16")
    return counts


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(item) for item in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def _toml_pairs(table: dict[str, Any]) -> list[str]:
    return [f"{key} = {_toml_value(value)}" for key, value in table.items() if value is not None]


def scenario_toml(scenario: Scenario) -> str:
    """The scenario as TOML text (msgspec.toml.encode needs tomli_w, which is not installed)."""
    data: dict[str, Any] = msgspec.to_builtins(scenario)
    scalars = {k: v for k, v in data.items() if not isinstance(v, dict | list)}
    lines = _toml_pairs(scalars)
    for key, value in data.items():
        if isinstance(value, dict):
            lines += ["", f"[{key}]", *_toml_pairs(value)]
        elif isinstance(value, list):
            for item in value:
                lines += ["", f"[[{key}]]", *_toml_pairs(item)]
    text = "\n".join(lines) + "\n"
    if parse_scenario(text, "<generated>") != scenario:
        raise AssertionError("the generated TOML does not read back as the same scenario")
    return text


def scenario_file(agents: int, folder: Path) -> Path:
    """paper.toml for 4 agents, else a chain of ``agents`` robots written into ``folder``."""
    if agents == 4:
        return PAPER
    path = folder / f"chain-{agents}.toml"
    path.write_text(scenario_toml(chain(agents, Options(law=CHAIN_LAW))), encoding="utf-8")
    return path


def cpu_seconds(pids: Sequence[int]) -> float:
    """CPU time [s] (user + system, every thread) used so far by this process and by ``pids``
    (from /proc, so a child must not be reaped yet); nan when one cannot be read."""
    total = time.process_time()
    for pid in pids:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text(encoding="ascii")
        except OSError:
            return math.nan
        fields = stat.rsplit(")", 1)[1].split()  # after the command name, which may hold spaces
        total += (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime, stime
    return total


class TimedLauncher(Launcher):
    """A Launcher that notes when the twin reports "running" and "done", and its own
    "running" progress report [time.perf_counter s], and the CPU time of the trial's
    processes at both statuses [s]."""

    def __init__(self, plan: Plan, options: NetworkOptions) -> None:
        super().__init__(plan, options, self._note_progress)
        self.reported_running: float | None = None
        self.twin_running: float | None = None
        self.twin_done: float | None = None
        self.cpu_running = math.nan
        self.cpu_done = math.nan
        self._times = threading.Lock()

    def _note_progress(self, text: str) -> None:
        if text.startswith("running") and self.reported_running is None:
            self.reported_running = time.perf_counter()

    def _on_status(self, sample: zenoh.Sample) -> None:
        now = time.perf_counter()
        super()._on_status(sample)
        try:
            phase = decode(sample.payload.to_bytes(), TwinStatus).phase
        except MessageError:
            return
        with self._times:
            if phase == "running" and self.twin_running is None:
                self.twin_running = now
                self.cpu_running = cpu_seconds([c.process.pid for c in self.children])
            elif phase == "done" and self.twin_done is None:
                self.twin_done = now
                self.cpu_done = cpu_seconds([c.process.pid for c in self.children])


def trial(path: Path, steps: int, options: NetworkOptions | None = None) -> Trial:
    """One lockstep trial of ``steps`` steps with every robot of ``path`` as an agent process,
    the router here with ``options`` (default: plain links on a free loopback port)."""
    scenario, _ = load_network(path)
    plan = Plan(
        scenario_path=str(path),
        scenario=scenario,
        agents=scenario.robot_ids,
        clock="lockstep",
        law=scenario.law.kind,
        duration=steps * scenario.dt,
    )
    launcher = TimedLauncher(plan, options or NetworkOptions(listen=(free_endpoint(),)))
    try:
        called = time.perf_counter()
        metrics = launcher.run()
        ended = time.perf_counter()
    finally:
        launcher.close()
    done = metrics.count - 1
    start, stop = launcher.twin_running, launcher.twin_done
    reported = launcher.reported_running
    if start is None or stop is None or reported is None or done != steps:
        raise RuntimeError(f"{path.name}: the trial ran {done} of {steps} steps or lost its status")
    cpu_s = launcher.cpu_done - launcher.cpu_running
    return Trial(done, stop - start, ended - reported, reported - called, cpu_s)


def end_child(child: subprocess.Popen[Any]) -> None:
    """SIGTERM, then SIGKILL after the grace period; always reaps."""
    if child.poll() is None:
        child.terminate()
        try:
            child.wait(GRACE)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


def _as(keys: FleetKeys | None, identity: str) -> list[str]:
    """The flags that make an ``_echo.py`` child ``identity`` of ``keys``; none without."""
    return [] if keys is None else ["--secure", str(keys.folder), "--identity", identity]


def ping_pong(count: int, busy_core: bool, keys: FleetKeys | None = None) -> PingPong:
    """Raw round trips between two client processes through a router hosted here; with one core
    kept busy by a spinning child process when ``busy_core``. With ``keys``, every link is mTLS
    (the router as ``router``, the children as ``operator`` and ``observer``) and the router
    enforces no ACL: the cost of the TLS links alone."""
    options = NetworkOptions(listen=(free_endpoint(),))
    if keys is not None:
        tls = keys.identity("router")
        options = NetworkOptions(listen=(free_endpoint("tls"),), tls=tls, secure=str(keys.folder))
    endpoint = options.listen[0]
    session = open_session(options, "router")
    children: list[subprocess.Popen[Any]] = []
    try:
        base = [sys.executable, str(ECHO)]
        batches = ["--batches", str(PING_BATCHES)]
        if busy_core:
            children.append(subprocess.Popen([*base, "spin"], stdin=subprocess.DEVNULL))
        children.append(
            subprocess.Popen(
                [*base, "echo", "--connect", endpoint, *_as(keys, "observer")],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
            )
        )
        pinger_as = _as(keys, "operator")
        pinger = subprocess.Popen(
            [*base, "ping", "--connect", endpoint, "--count", str(count), *batches, *pinger_as],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            text=True,
        )
        children.append(pinger)
        out, _ = pinger.communicate(timeout=PING_TIMEOUT)
        lines = out.strip().splitlines()
        report: dict[str, Any] = json.loads(lines[-1]) if lines else {"error": "no output"}
        if "error" in report or pinger.returncode != 0:
            raise RuntimeError(f"ping-pong failed: {report.get('error', pinger.returncode)}")
        rate = float(max(report["rates"]))
        return PingPong(busy_core, rate, report["p50_us"], report["p99_us"])
    finally:
        for child in reversed(children):
            end_child(child)
        session.close()  # type: ignore[no-untyped-call]


def best_of(runs: Sequence[Callable[[], Any]], repeats: int) -> list[list[Any]]:
    """Every result of ``repeats`` rounds of ``runs``, interleaved so that all see the same load."""
    results: list[list[Any]] = [[] for _ in runs]
    for _ in range(repeats):
        for k, run in enumerate(runs):
            results[k].append(run())
    return results


def make_row(agents: int, path: Path, trials: list[Trial], busy: float, idle: float) -> Row:
    """The row for the fastest of ``trials`` (by stepping time)."""
    best = min(trials, key=lambda t: t.stepping_s)
    steps_per_s = best.steps / best.stepping_s
    return Row(
        agents=agents,
        scenario=path.name,
        steps=best.steps,
        steps_per_s=steps_per_s,
        ms_per_step=1e3 / steps_per_s,
        round_trips_per_step=busy / steps_per_s,
        round_trips_per_step_idle=idle / steps_per_s,
        run_steps_per_s=best.steps / best.run_s,
        startup_s=min(t.startup_s for t in trials),
    )


def format_table(rows: Sequence[Row]) -> str:
    """The trial rows."""
    lines = [
        f"{'agents':>6}  {'steps':>6}  {'steps/s':>8}  {'ms/step':>7}  {'round trips/step':>16}  "
        f"{'(idle)':>7}  {'run() steps/s':>13}  {'start-up s':>10}"
    ]
    for row in rows:
        lines.append(
            f"{row.agents:>6}  {row.steps:>6}  {row.steps_per_s:>8.1f}  {row.ms_per_step:>7.3f}  "
            f"{row.round_trips_per_step:>15.2f}×  {row.round_trips_per_step_idle:>6.2f}×  "
            f"{row.run_steps_per_s:>13.1f}  "
            f"{row.startup_s:>10.1f}"
        )
    return "\n".join(lines)


def verdict(row: Row, aim: float, busy_rate: float) -> str:
    """Whether ``row`` meets ``aim`` [steps/s], and the ratio to the busy-core ping-pong rate
    [round trips/s] measured in the same run: what the aim asks of this machine."""
    met = "met" if row.steps_per_s >= aim else "NOT met"
    return (
        f"aim ≥ {aim:g} steps/s with {row.agents} agents: {met}, {row.steps_per_s:.0f} steps/s "
        f"({100 * row.steps_per_s / aim:.0f} % of it)\n"
        f"ratio: {row.steps_per_s:.0f} steps/s ÷ {busy_rate:.0f} ping-pong round trips/s = "
        f"{row.steps_per_s / busy_rate:.3f}, i.e. one step per {row.round_trips_per_step:.2f} "
        f"round trips; the aim needs one step per ≤ {busy_rate / aim:.2f} round trips here"
    )


def parser() -> argparse.ArgumentParser:
    """The command line."""
    ap = argparse.ArgumentParser(
        prog="bench/lockstep.py",
        description=(
            "Lockstep steps per second of a whole trial (router here, one agent process per "
            "robot, the twin), for each agent count: 4 runs scenarios/paper.toml, any other "
            "count a chain built in code. Only stepping is timed (twin 'running' → 'done'). "
            "Beside it, measured in the same run: raw Zenoh ping-pong round trips between two "
            "processes through a router hosted here, with one core kept busy (as a trial keeps "
            "them) and on the idle machine (waking idle cores is slow). 'round trips/step' = "
            "busy-core ping-pong rate ÷ steps/s is the figure to compare across machines (≥ 1: "
            "a step needs one round trip at least)."
        ),
    )
    ap.add_argument(
        "--agents",
        type=parse_counts,
        default=DEFAULT_AGENTS,
        help="comma-separated agent counts (default: 4,16)",
    )
    ap.add_argument(
        "--steps",
        type=int,
        default=3000,
        help="lockstep steps per trial; the trial's --duration is steps·δt (default: 3000, "
        "90 s of trial time at δt = 0.03 s)",
    )
    ap.add_argument(
        "--repeats",
        type=int,
        default=2,
        help="rounds of (ping-pong with a core kept busy, ping-pong idle, every trial), "
        "interleaved; the fastest of each is reported (default: 2)",
    )
    ap.add_argument(
        "--round-trips",
        type=int,
        default=2000,
        help=f"ping-pong round trips per batch, {PING_BATCHES} batches per round (default: 2000)",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    return ap


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print the table (or JSON)."""
    if args.steps < 10 or args.repeats < 1 or args.round_trips < 10:
        parser().error("--steps and --round-trips must be ≥ 10, --repeats ≥ 1")
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench-lockstep-") as folder:
        paths = [scenario_file(n, Path(folder)) for n in args.agents]
        runs: list[Callable[[], Any]] = [
            partial(ping_pong, args.round_trips, True),
            partial(ping_pong, args.round_trips, False),
        ]
        runs += [partial(trial, path, args.steps) for path in paths]
        results = best_of(runs, args.repeats)
    busy = max(results[0], key=lambda p: p.rate)
    idle = max(results[1], key=lambda p: p.rate)
    rows = [
        make_row(n, path, trials, busy.rate, idle.rate)
        for n, path, trials in zip(args.agents, paths, results[2:], strict=True)
    ]
    wall_s = time.perf_counter() - started
    if args.json:
        report = {
            "steps": args.steps,
            "repeats": args.repeats,
            **machine(zenoh="eclipse-zenoh"),
            "ping_pong_busy_core": asdict(busy),
            "ping_pong_idle": asdict(idle),
            "ping_pong_rates": {
                "busy_core": [p.rate for p in results[0]],
                "idle": [p.rate for p in results[1]],
            },
            "results": [asdict(row) for row in rows],
            "aims": [
                {
                    "agents": row.agents,
                    "steps_per_s": AIM[row.agents],
                    "met": row.steps_per_s >= AIM[row.agents],
                    "ratio": row.steps_per_s / busy.rate,
                    "round_trips_per_step_needed": busy.rate / AIM[row.agents],
                }
                for row in rows
                if row.agents in AIM
            ],
            "trials": [[asdict(t) for t in trials] for trials in results[2:]],
            "wall_s": wall_s,
        }
        json.dump(report, sys.stdout, indent=2, ensure_ascii=False)
        print()
        return 0
    info = machine(zenoh="eclipse-zenoh")
    print(
        f"cohesive lockstep trial vs raw Zenoh ping-pong — best of {args.repeats}, "
        f"{args.steps} steps per trial\n"
        f"python {info['python']}, zenoh {info['zenoh']}, {info['cpus']} cpus "
        f"({info['machine']})\n\n"
        f"raw ping-pong, 2 clients via a router here, 100 B:\n"
        f"  one core kept busy  {busy.rate:>7.0f} round trips/s (RTT p50 {busy.p50_us:.0f} µs, "
        f"p99 {busy.p99_us:.0f} µs)\n"
        f"  idle machine        {idle.rate:>7.0f} round trips/s (RTT p50 {idle.p50_us:.0f} µs, "
        f"p99 {idle.p99_us:.0f} µs)\n"
    )
    print(format_table(rows))
    for row in rows:
        if row.agents in AIM:
            print()
            print(verdict(row, AIM[row.agents], busy.rate))
    print(f"\nwhole run {wall_s:.1f} s")
    if any(not math.isfinite(row.steps_per_s) for row in rows):
        return 1
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the command line and run (see ``_common.guarded_main``)."""
    return guarded_main("lockstep.py", parser(), run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
