"""Run a whole trial on this machine: the Zenoh router, one agent process per listed robot,
the twin for the rest, then the same metrics as `cohesive sim`, from the observed network.

The router listens on tcp/127.0.0.1:7447 unless --listen says otherwise, so a recorder or
viewer started by hand joins the trial. Ctrl-C ends every process cleanly. With --view the
viewer stays open after the trial, until Ctrl-C (--view-exit: it ends with the trial).

Hardware robots run real time, always as agent processes with the serial driver: --emulate
starts `cohesive emulate` for them (ptys, rig physics; --firmware c: running the reference
firmware in C instead of its Python model), --serial ID=PORT uses real ports. Their springs to
each other are physical; springs to the other robots are emulated by the twin.

--resident ID,ID… invites robots whose resident agents (cohesive agent --config robot.toml) are
on the fleet; --resident all, every one present whose robot the scenario names. Each is offered
the trial and checks it against its own limits; one missing or refusing stops the trial before
it starts, naming the robot and why.
The other robots run as --agents and --emulate say. With --connect up joins that router (cohesive
router, where the resident robots are) instead of hosting one.

A goal sent (cohesive goal) before the trial's own goal is out is refused: "trial not started
yet". cohesive stop ends the trial early: up says so and prints the metrics of the steps done.

exit codes: 0 the trial ran to its end; 1 it failed (the line names the robot or process and
why); 2 a mistake in a flag or file, or a robot whose agent refused the trial (its port, or its
firmware does not fit: the agent's own line says which field and what the trial needs); 3 the
network to the robots went and each finishes the trial by itself (hardware robots without
coupling: their own logs hold it); 4 stopped early by cohesive stop; 130 interrupted (Ctrl-C).

examples:
  cohesive up scenarios/paper.toml --clock lockstep --json
  cohesive up scenarios/paper.toml --clock lockstep --record trial.mcap
  cohesive up scenarios/paper.toml --duration 30 --view
  cohesive up scenarios/paper.toml --clock lockstep --view 8081 --view-exit
  cohesive up scenarios/paper.toml --agents r1,r2 --clock realtime --duration 20
  cohesive up scenarios/paper.toml --emulate all --duration 20
  cohesive up scenarios/paper.toml --emulate all --firmware c --duration 20
  cohesive up scenarios/paper.toml --emulate all --record trial.mcap --robot-logs logs
  cohesive up scenarios/paper.toml --emulate r1,r2 --agents none
  cohesive up scenarios/paper.toml --serial r1=/dev/ttyACM0 --serial r2=/dev/ttyACM1
  cohesive up scenarios/paper.toml --resident all --connect tcp/192.168.1.10:7447
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING, Any, TextIO

from cohesive.agent.scheduling import add_rt_priority_argument
from cohesive.cli.flags import (
    add_clock_argument,
    add_duration_argument,
    add_json_argument,
    add_law_argument,
    add_scenario_argument,
    folder_to_fill,
    output_file,
)
from cohesive.protocols.scenario import Scenario
from cohesive.protocols.session import add_network_arguments
from cohesive.twin.commands.firmware_flag import add_firmware_argument
from cohesive.twin.commands.lines import id_list
from cohesive.twin.commands.robot_lists import add_robot_list_argument, robot_ids, serial_ports
from cohesive.twin.commands.terminal import announcer, status_line

if TYPE_CHECKING:
    from cohesive.twin.launcher import Launcher, Plan, TrialStoppedError, Viewing
    from cohesive.twin.metrics import TrialMetrics

EXIT_FAILED = 1
"""The trial failed: the line says which robot or process, and why."""
EXIT_LOST = 3
"""The network to the trial's robots went, and each finishes the trial by itself: the metrics
cover the steps seen until then, and the robots' own logs hold the rest."""
EXIT_STOPPED = 4
"""A stop command (cohesive stop) or a signal to the twin ended the trial early."""
CLOCK_HELP = (
    "realtime: every process on its own clock, the trial lasts --duration; lockstep: the twin "
    "is the clock, as fast as the processes go, equal to cohesive sim (default: realtime)"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive up``."""
    add_scenario_argument(parser)
    add_robot_list_argument(
        parser, "--agents", "robots run as agent processes; the twin simulates the rest", "all"
    )
    add_robot_list_argument(
        parser,
        "--resident",
        "robots whose resident agents on the fleet are invited; all: every one present",
        "none",
    )
    add_clock_argument(parser, CLOCK_HELP)
    add_law_argument(parser)
    add_duration_argument(parser, "trial length")
    add_json_argument(parser)
    parser.add_argument(
        "--record",
        type=output_file(".mcap"),
        metavar="FILE.mcap",
        help="record every message of the trial (cohesive record) (default: no recording)",
    )
    parser.add_argument(
        "--robot-logs",
        type=folder_to_fill,
        metavar="DIR",
        help="the agents it starts write their black-box logs into DIR (cohesive agent "
        "--log-dir; read them with cohesive report --robot-logs DIR) (default: none, the "
        "recording is the laptop's record)",
    )
    _add_view_arguments(parser)
    _add_hardware_arguments(parser)
    add_rt_priority_argument(parser)
    add_network_arguments(parser, "router, the router it hosts")


def _add_view_arguments(parser: argparse.ArgumentParser) -> None:
    """--view [PORT] and --view-exit."""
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


def _add_hardware_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags that put robots on hardware."""
    add_robot_list_argument(
        parser, "--emulate", "robots on the hardware emulator (serial ptys)", None, "none"
    )
    parser.add_argument(
        "--serial",
        action="append",
        default=[],
        metavar="ID=PORT",
        help="a robot on a real serial port, repeated per robot (default: none)",
    )
    parser.add_argument(
        "--rig",
        metavar="RIG.toml",
        help="--emulate: the true rig's springs and hardware (default: the scenario's)",
    )
    parser.add_argument(
        "--seed", type=int, help="--emulate: the sensor-noise seed (default: a fresh one)"
    )
    add_firmware_argument(parser, "--emulate: ")


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive up``; returns the exit code."""
    from cohesive.agent.process import interrupt_on_sigterm
    from cohesive.protocols.errors import UserError
    from cohesive.protocols.session import network_options
    from cohesive.twin.launcher import Launcher

    tty = sys.stderr.isatty()
    plan = _plan(args)
    options = network_options(args, "router")
    router = None
    if options.connect:
        if options.listen:
            raise UserError("--connect joins a router and --listen hosts one; give one of them")
        router = options.connect[0]
    launcher = Launcher(plan, options, status_line(tty), router, announcer(tty))
    with interrupt_on_sigterm():
        try:
            code = _trial(launcher, args, out, tty)
            out.flush()
            launcher.hold_viewer()
            return code
        finally:
            launcher.end_viewer()


def _plan(args: argparse.Namespace) -> Plan:
    """The trial the flags ask for, checked: the scenario, its law and where each robot runs."""
    from cohesive.agent.gains import check_law, file_origins
    from cohesive.protocols.errors import UserError
    from cohesive.twin.launcher import Plan
    from cohesive.twin.law_check import load_network

    viewing = _viewing(args)
    scenario, network = load_network(args.scenario)
    law = check_law(
        scenario.law, network.spectrum.modes(), scenario.dt, file_origins(args.scenario), args.law
    )
    serial, emulate = _hardware(args, scenario)
    resident_all = args.resident == "all"
    resident = [] if resident_all else robot_ids(args.resident, scenario.robot_ids, "--resident")
    if both := sorted(set(resident) & {*serial, *emulate}):
        raise UserError(
            f"--resident and --serial/--emulate both name {', '.join(both)}; a resident robot "
            "drives its own hardware"
        )
    agents = set(robot_ids(args.agents, scenario.robot_ids, "--agents")) | set(serial)
    agents |= {*emulate, *resident}
    return Plan(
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
        firmware=args.firmware,
        record=args.record,
        robot_logs=args.robot_logs,
        rt_priority=args.rt_priority,
        view=viewing,
        resident=[rid for rid in scenario.robot_ids if rid in resident],
        resident_all=resident_all,
    )


def _viewing(args: argparse.Namespace) -> Viewing | None:
    """The live viewer --view and --view-exit ask for; None without --view."""
    from cohesive.protocols.errors import UserError
    from cohesive.twin.launcher import Viewing

    if args.view is None:
        if args.view_exit:
            raise UserError("--view-exit: it ends the viewer of --view; give --view too")
        return None
    return Viewing(None if args.view == "default" else args.view, args.view_exit)


def _hardware(args: argparse.Namespace, scenario: Scenario) -> tuple[dict[str, str], list[str]]:
    """(serial ports, emulated robots) from the flags, checked."""
    from cohesive.protocols.errors import UserError

    known = scenario.robot_ids
    serial = serial_ports(args.serial, known)
    emulate = robot_ids(args.emulate, known, "--emulate") if args.emulate else []
    both = sorted(set(serial) & set(emulate))
    if both:
        raise UserError(f"--serial and --emulate both name {', '.join(both)}; give each once")
    if (serial or emulate) and args.clock == "lockstep":
        raise UserError("hardware robots run in real time; drop --clock lockstep")
    if (args.rig or args.seed is not None) and not emulate:
        raise UserError("--rig and --seed are for --emulate")
    if args.firmware != "python" and not emulate:
        raise UserError(f"--firmware {args.firmware} is for --emulate")
    return serial, emulate


def _trial(launcher: Launcher, args: argparse.Namespace, out: TextIO, tty: bool) -> int:
    """Run the trial and print its metrics; the exit code (EXIT_FAILED after saying why)."""
    from cohesive.cli import EXIT_USER_ERROR
    from cohesive.twin.launcher import (
        LaunchError,
        LostContactError,
        RefusedError,
        TrialStoppedError,
    )

    stopped: TrialStoppedError | None = None
    try:
        metrics: TrialMetrics | None = launcher.run()
    except TrialStoppedError as exc:
        stopped, metrics = exc, exc.metrics
    except LaunchError as exc:
        if tty:
            print(file=sys.stderr)
        print(f"cohesive up: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR if isinstance(exc, RefusedError) else EXIT_FAILED
    finally:
        launcher.close()
        if launcher.recorder_summary():
            print(launcher.recorder_summary(), file=sys.stderr)
    if tty:
        print(file=sys.stderr)
    if stopped is not None:
        _say_stopped(stopped, metrics)
    if metrics is not None:
        _print_metrics(launcher, metrics, stopped, args.json, out)
    if stopped is None:
        return 0
    return EXIT_LOST if isinstance(stopped, LostContactError) else EXIT_STOPPED


def _say_stopped(stopped: TrialStoppedError, metrics: TrialMetrics | None) -> None:
    """One line on stderr: why the trial ended early, and after how many steps."""
    done = 0 if metrics is None else metrics.count - 1
    print(
        f"cohesive up: {stopped.reason} after {done} of {stopped.planned} steps"
        + ("; the metrics below cover those" if metrics is not None else ""),
        file=sys.stderr,
    )


def _print_metrics(
    launcher: Launcher,
    metrics: TrialMetrics,
    stopped: TrialStoppedError | None,
    as_json: bool,
    out: TextIO,
) -> None:
    """The trial's metrics on ``out``: one JSON object, or text."""
    plan = launcher.plan
    summary = _summary(plan, plan.scenario, metrics, launcher, stopped)
    if as_json:
        json.dump(summary, out)
        out.write("\n")
    else:
        out.write(_text(plan, plan.scenario, metrics, summary))


def _summary(
    plan: Plan,
    scenario: Scenario,
    metrics: TrialMetrics,
    launcher: Launcher,
    stopped: TrialStoppedError | None,
) -> dict[str, Any]:
    """The JSON object of ``cohesive up --json``."""
    from cohesive.twin.launcher import LostContactError

    observed = launcher.observed
    return {
        "law": plan.law,
        "max_deformation_m": float(metrics.deformation.max()),
        "max_force_n": float(metrics.largest_force.max()),
        "settling_time_s": metrics.settling_time,
        "max_speed_m_s": metrics.max_speed,
        "steps": metrics.count - 1,
        "stopped": "" if stopped is None else stopped.reason,
        "lost": stopped.lost if isinstance(stopped, LostContactError) else [],
        "clock": plan.clock,
        "agents": plan.agents,
        "hardware": plan.hardware,
        "resident": plan.resident,
        "virtual": [rid for rid in scenario.robot_ids if rid not in plan.agents],
        "loop_jitter_p99_ms": observed.jitter_p99_ms,
        "sensing_age_p99_ms": observed.sensing_age_p99_ms,
        "dropped": launcher.dropped(),
        "faults": launcher.faults(),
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
        + "".join(f"  fault                  {fault}\n" for fault in summary["faults"].values())
    )
