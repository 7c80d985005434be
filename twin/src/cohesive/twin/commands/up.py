"""Run a whole trial on this machine: the Zenoh router, one agent process per listed robot,
the twin for the rest, then the same metrics as `cohesive sim`, from the observed network.

The router listens on tcp/127.0.0.1:7447 unless --listen says otherwise, so a recorder or
viewer started by hand joins the trial. Ctrl-C ends every process cleanly. With --view the
viewer stays open after the trial, until Ctrl-C (--view-exit: it ends with the trial).

Hardware robots run real time, always as agent processes with the serial driver: --emulate
starts `cohesive emulate` for them (ptys, rig physics), --serial ID=PORT uses real ports. Their
springs to each other are physical; springs to the other robots are emulated by the twin.

A goal sent (cohesive goal) before the trial's own goal is out is refused: "trial not started
yet". cohesive stop ends the trial early: up says so and prints the metrics of the steps done.

exit codes: 0 the trial ran to its end; 1 it failed (the line names the robot or process and
why); 2 a mistake in a flag or file; 4 stopped early by cohesive stop; 130 interrupted (Ctrl-C).

examples:
  cohesive up scenarios/paper.toml --clock lockstep --json
  cohesive up scenarios/paper.toml --clock lockstep --record trial.mcap
  cohesive up scenarios/paper.toml --duration 30 --view
  cohesive up scenarios/paper.toml --clock lockstep --view 8081 --view-exit
  cohesive up scenarios/paper.toml --agents r1,r2 --clock realtime --duration 20
  cohesive up scenarios/paper.toml --emulate all --duration 20
  cohesive up scenarios/paper.toml --emulate r1,r2 --agents none
  cohesive up scenarios/paper.toml --serial r1=/dev/ttyACM0 --serial r2=/dev/ttyACM1
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TextIO

from cohesive.agent.scheduling import add_rt_priority_argument
from cohesive.protocols.scenario import Scenario
from cohesive.protocols.session import add_network_arguments
from cohesive.twin.commands.flags import output_file, positive
from cohesive.twin.commands.lines import id_list

if TYPE_CHECKING:
    from cohesive.twin.launcher import Launcher, Plan, TrialStoppedError
    from cohesive.twin.metrics import TrialMetrics

EXIT_FAILED = 1
"""The trial failed: the line says which robot or process, and why."""
EXIT_STOPPED = 4
"""A stop command (cohesive stop) or a signal to the twin ended the trial early."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive up``."""
    parser.add_argument("scenario", metavar="SCENARIO", help="scenario file (TOML)")
    parser.add_argument(
        "--agents",
        default="all",
        metavar="all|none|ID,ID…",
        help="robots run as agent processes; the twin simulates the rest (default: all)",
    )
    parser.add_argument(
        "--clock",
        choices=["lockstep", "realtime"],
        default="realtime",
        help="realtime: every process on its own clock, the trial lasts --duration; lockstep: "
        "the twin is the clock, as fast as the processes go, equal to cohesive sim "
        "(default: realtime)",
    )
    parser.add_argument(
        "--law", choices=["baseline", "dsr"], help="the law to run (default: the scenario's)"
    )
    parser.add_argument(
        "--duration",
        type=positive,
        metavar="S",
        help="trial length [s] (default: the scenario's trajectory.duration)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--record",
        type=output_file(".mcap"),
        metavar="FILE.mcap",
        help="record every message of the trial (cohesive record)",
    )
    parser.add_argument(
        "--view",
        nargs="?",
        const="default",
        type=int,
        metavar="PORT",
        help="watch live in the browser (cohesive view) on HTTP port PORT; a PORT that is taken "
        "is an error (default: no viewer; --view alone: 8080 or the next free port)",
    )
    parser.add_argument(
        "--view-exit",
        action="store_true",
        help="end the viewer with the trial (default: it stays open until Ctrl-C)",
    )
    add_hardware_arguments(parser)
    add_rt_priority_argument(parser)
    add_network_arguments(parser)


def add_hardware_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags that put robots on hardware (``up`` and ``trials``)."""
    parser.add_argument(
        "--emulate", metavar="all|ID,ID…", help="robots on the hardware emulator (serial ptys)"
    )
    parser.add_argument(
        "--serial",
        action="append",
        default=[],
        metavar="ID=PORT",
        help="a robot on a real serial port (repeat per robot)",
    )
    parser.add_argument(
        "--rig",
        metavar="RIG.toml",
        help="--emulate: the true rig's springs and hardware (default: the scenario's)",
    )
    parser.add_argument(
        "--seed", type=int, help="--emulate: the sensor-noise seed (default: a fresh one)"
    )


def status_line(tty: bool) -> Callable[[str], None]:
    """A progress callback that rewrites one line of stderr on a terminal, silent otherwise."""

    def progress(text: str) -> None:
        if tty:
            print(f"\r{text:60}", end="", file=sys.stderr, flush=True)

    return progress


def parse_serial(values: list[str], known: list[str]) -> dict[str, str]:
    """--serial ID=PORT flags as robot id → port."""
    from cohesive.protocols.errors import UserError

    ports: dict[str, str] = {}
    for value in values:
        robot_id, _, port = value.partition("=")
        if robot_id not in known or not port:
            raise UserError(f"--serial: {value!r} is not ID=PORT with ID one of {', '.join(known)}")
        ports[robot_id] = port
    return ports


def hardware_plan(args: argparse.Namespace, scenario: Scenario) -> tuple[dict[str, str], list[str]]:
    """(serial ports, emulated robots) from the flags, checked."""
    from cohesive.protocols.errors import UserError
    from cohesive.twin.commands.twin import parse_ids

    known = scenario.robot_ids
    serial = parse_serial(args.serial, known)
    emulate = parse_ids(args.emulate, known, "--emulate") if args.emulate else []
    both = sorted(set(serial) & set(emulate))
    if both:
        raise UserError(f"--serial and --emulate both name {', '.join(both)}; give each once")
    if (serial or emulate) and args.clock == "lockstep":
        raise UserError("hardware robots run in real time; drop --clock lockstep")
    if (args.rig or args.seed is not None) and not emulate:
        raise UserError("--rig and --seed are for --emulate")
    return serial, emulate


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive up``; returns the exit code."""
    from cohesive.agent.gains import check_law, file_origins
    from cohesive.agent.process import interrupt_on_sigterm
    from cohesive.protocols.errors import UserError
    from cohesive.protocols.session import network_options
    from cohesive.twin.commands.twin import parse_ids
    from cohesive.twin.launcher import Launcher, Plan, Viewing
    from cohesive.twin.law_check import load_network

    if args.view_exit and args.view is None:
        raise UserError("--view-exit: it ends the viewer of --view; give --view too")
    scenario, network = load_network(args.scenario)
    law = check_law(
        scenario.law, network.spectrum.modes(), scenario.dt, file_origins(args.scenario), args.law
    )
    serial, emulate = hardware_plan(args, scenario)
    agents = (
        set(parse_ids(args.agents, scenario.robot_ids, "--agents")) | set(serial) | set(emulate)
    )
    plan = Plan(
        scenario_path=args.scenario,
        scenario=scenario,
        agents=[rid for rid in scenario.robot_ids if rid in agents],
        clock=args.clock,
        law=law.kind,
        duration=args.duration or scenario.trajectory.duration,
        serial=serial,
        emulate=emulate,
        seed=args.seed,
        rig=args.rig,
        record=args.record,
        rt_priority=args.rt_priority,
        view=None
        if args.view is None
        else Viewing(None if args.view == "default" else args.view, args.view_exit),
    )
    tty = sys.stderr.isatty()
    progress = status_line(tty)

    def announce(line: str) -> None:
        print(f"\r{line:60}" if tty else line, file=sys.stderr, flush=True)

    launcher = Launcher(plan, network_options(args), progress, announce=announce)
    with interrupt_on_sigterm():
        try:
            code = _trial(launcher, args, out, tty)
            out.flush()
            launcher.hold_viewer()
            return code
        finally:
            launcher.end_viewer()


def _trial(launcher: Launcher, args: argparse.Namespace, out: TextIO, tty: bool) -> int:
    """Run the trial and print its metrics; the exit code (EXIT_FAILED after saying why)."""
    from cohesive.twin.launcher import LaunchError, TrialStoppedError

    plan, scenario = launcher.plan, launcher.plan.scenario
    stopped: TrialStoppedError | None = None
    try:
        metrics: TrialMetrics | None = launcher.run()
    except TrialStoppedError as exc:
        stopped, metrics = exc, exc.metrics
    except LaunchError as exc:
        if tty:
            print(file=sys.stderr)
        print(f"cohesive up: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    finally:
        launcher.close()
        if launcher.recorder_summary():
            print(launcher.recorder_summary(), file=sys.stderr)
    if tty:
        print(file=sys.stderr)
    if stopped is not None:
        done = 0 if metrics is None else metrics.count - 1
        print(
            f"cohesive up: {stopped.reason} after {done} of {stopped.planned} steps"
            + ("; the metrics below cover those" if metrics is not None else ""),
            file=sys.stderr,
        )
    if metrics is not None:
        summary = _summary(plan, scenario, metrics, launcher, stopped)
        if args.json:
            json.dump(summary, out)
            out.write("\n")
        else:
            out.write(_text(plan, scenario, metrics, summary))
    return 0 if stopped is None else EXIT_STOPPED


def _summary(
    plan: Plan,
    scenario: Scenario,
    metrics: TrialMetrics,
    launcher: Launcher,
    stopped: TrialStoppedError | None,
) -> dict[str, Any]:
    """The JSON object of ``cohesive up --json``."""
    observed = launcher.observed
    return {
        "law": plan.law,
        "max_deformation_m": float(metrics.deformation.max()),
        "max_force_n": float(metrics.largest_force.max()),
        "settling_time_s": metrics.settling_time,
        "max_speed_m_s": metrics.max_speed,
        "steps": metrics.count - 1,
        "stopped": "" if stopped is None else stopped.reason,
        "clock": plan.clock,
        "agents": plan.agents,
        "hardware": plan.hardware,
        "virtual": [rid for rid in scenario.robot_ids if rid not in plan.agents],
        "loop_jitter_p99_ms": observed.jitter_p99_ms,
        "sensing_age_p99_ms": observed.sensing_age_p99_ms,
        "dropped": launcher.dropped(),
    }


def _text(plan: Plan, scenario: Scenario, metrics: TrialMetrics, summary: dict[str, Any]) -> str:
    """The trial's metrics as ``cohesive up`` prints them."""
    settled = metrics.settling_time
    timing = (
        f"  loop jitter p99        {summary['loop_jitter_p99_ms']:.3f} ms\n"
        f"  sensing age p99        {summary['sensing_age_p99_ms']:.3f} ms\n"
        if plan.clock == "realtime"
        else "  timing                 lockstep: the twin is the clock\n"
    )
    return (
        f"{scenario.name}: {plan.clock} trial, law {plan.law}; agents: {id_list(plan.agents)}; "
        f"virtual: {id_list(summary['virtual'])}\n"
        f"  max deformation D̄      {summary['max_deformation_m']:.6f} m\n"
        f"  max force f̄            {summary['max_force_n']:.6f} N\n"
        f"  settling time (2 %)    "
        + ("not settled" if settled is None else f"{settled:.2f} s")
        + f"\n  max speed              {metrics.max_speed:.5f} m/s\n"
        + timing
    )
