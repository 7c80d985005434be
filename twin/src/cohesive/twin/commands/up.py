"""Run a whole trial on this machine: the Zenoh router, one agent process per listed robot,
the twin for the rest, then the same metrics as `cohesive sim`, from the observed network.

The router listens on tcp/127.0.0.1:7447 unless --listen says otherwise, so a recorder or
viewer started by hand joins the trial. Ctrl-C ends every process cleanly.

examples:
  cohesive up scenarios/paper.toml --clock lockstep --json
  cohesive up scenarios/paper.toml --agents r1,r2 --clock realtime --duration 20
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import TextIO

from cohesive.protocols.session import add_network_arguments
from cohesive.twin.commands.flags import positive


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive up``."""
    parser.add_argument("scenario", metavar="SCENARIO", help="scenario file (TOML)")
    parser.add_argument(
        "--agents", default="all", metavar="all|none|ID,ID…", help="robots run as processes"
    )
    parser.add_argument("--clock", choices=["lockstep", "realtime"], default="realtime")
    parser.add_argument("--law", choices=["baseline", "dsr"], help="default: the scenario's")
    parser.add_argument("--duration", type=positive, metavar="S", help="default: the file's")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    add_network_arguments(parser)


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive up``; returns the exit code."""
    from cohesive.agent.gains import check_law, file_origins
    from cohesive.agent.process import interrupt_on_sigterm
    from cohesive.protocols.session import network_options
    from cohesive.twin.commands.twin import parse_ids
    from cohesive.twin.launcher import Launcher, LaunchError, Plan
    from cohesive.twin.law_check import load_network

    scenario, network = load_network(args.scenario)
    law = check_law(
        scenario.law, network.spectrum.modes(), scenario.dt, file_origins(args.scenario), args.law
    )
    plan = Plan(
        scenario_path=args.scenario,
        scenario=scenario,
        agents=parse_ids(args.agents, scenario.robot_ids, "--agents"),
        clock=args.clock,
        law=law.kind,
        duration=args.duration or scenario.trajectory.duration,
    )
    tty = sys.stderr.isatty()

    def progress(text: str) -> None:
        if tty:
            print(f"\r{text:60}", end="", file=sys.stderr, flush=True)

    launcher = Launcher(plan, network_options(args), progress)
    try:
        with interrupt_on_sigterm():
            metrics = launcher.run()
    except LaunchError as exc:
        if tty:
            print(file=sys.stderr)
        print(f"cohesive up: error: {exc}", file=sys.stderr)
        return 1
    finally:
        launcher.close()
    if tty:
        print(file=sys.stderr)
    observed = launcher.observed
    virtual = [rid for rid in scenario.robot_ids if rid not in plan.agents]
    summary = {
        "law": plan.law,
        "max_deformation_m": float(metrics.deformation.max()),
        "max_force_n": float(metrics.largest_force.max()),
        "settling_time_s": metrics.settling_time,
        "max_speed_m_s": metrics.max_speed,
        "steps": metrics.count - 1,
        "clock": plan.clock,
        "agents": plan.agents,
        "virtual": virtual,
        "loop_jitter_p99_ms": observed.jitter_p99_ms,
        "sensing_age_p99_ms": observed.sensing_age_p99_ms,
        "dropped": launcher.dropped(),
    }
    if args.json:
        json.dump(summary, out)
        out.write("\n")
    else:
        settled = metrics.settling_time
        timing = (
            f"  loop jitter p99        {observed.jitter_p99_ms:.3f} ms\n"
            f"  sensing age p99        {observed.sensing_age_p99_ms:.3f} ms\n"
            if plan.clock == "realtime"
            else "  timing                 lockstep: the twin is the clock\n"
        )
        out.write(
            f"{scenario.name}: {plan.clock} trial, law {plan.law}; agents: "
            f"{', '.join(plan.agents) or 'none'}; virtual: {', '.join(virtual) or 'none'}\n"
            f"  max deformation D̄      {summary['max_deformation_m']:.6f} m\n"
            f"  max force f̄            {summary['max_force_n']:.6f} N\n"
            f"  settling time (2 %)    "
            + ("not settled" if settled is None else f"{settled:.2f} s")
            + f"\n  max speed              {metrics.max_speed:.5f} m/s\n"
            + timing
        )
    return 0
