"""Run the digital twin: the object model, and every robot of the scenario that has no agent.

The twin tracks agents through their liveliness tokens and simulates the rest, vectorised, with
the same law code. It publishes a network snapshot every step (positions, forces, D[m], y_d).
Lockstep: the twin is the clock and waits for every agent's state each step. Real time: robots
move continuously; a soft robot's force is computed at the instant it reads it.

examples:
  cohesive twin scenarios/paper.toml --agents r1,r2 --clock lockstep
  cohesive twin scenarios/paper.toml --agents none --duration 20
"""

from __future__ import annotations

import argparse
import sys
from typing import TextIO

from cohesive.agent.scheduling import add_rt_priority_argument
from cohesive.cli.flags import (
    add_duration_argument,
    add_scenario_argument,
    add_trial_arguments,
    positive,
)
from cohesive.protocols.session import add_network_arguments
from cohesive.twin.commands.lines import id_list
from cohesive.twin.commands.robot_lists import add_robot_list_argument, robot_ids

DISCOVERY = 1.0
"""Without --agents, seconds spent listening for agents' tokens before the trial starts."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive twin``."""
    add_scenario_argument(parser)
    add_robot_list_argument(
        parser, "--agents", "robots run by agents", None, f"those alive after {DISCOVERY:g} s"
    )
    add_robot_list_argument(
        parser,
        "--hardware",
        "agents that are hardware robots; their springs to each other are measured, and the "
        "twin emulates only springs to the others (coupling force)",
        "none",
    )
    add_trial_arguments(parser)
    add_duration_argument(parser, "trial length", "; with --opening-goal, from that goal")
    parser.add_argument(
        "--timeout",
        type=positive,
        default=10.0,
        metavar="S",
        help="how long to wait for the agents' tokens, and in lockstep for each step [s] "
        "(default: 10)",
    )
    add_rt_priority_argument(parser)
    add_network_arguments(parser, "twin")


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive twin`` until the trial ends; returns the exit code."""
    import zenoh

    from cohesive.agent.clock import MonotonicClock
    from cohesive.agent.gains import check_law, file_origins
    from cohesive.agent.process import stop_on_signals
    from cohesive.agent.scheduling import apply_rt_priority
    from cohesive.protocols import keys
    from cohesive.protocols.session import network_options, open_session
    from cohesive.twin.law_check import load_network
    from cohesive.twin.node import LIVELINESS_QUEUE, TwinNode
    from cohesive.twin.runtime import TrialError, Twin

    scenario, network = load_network(args.scenario)
    law = check_law(
        scenario.law, network.spectrum.modes(), scenario.dt, file_origins(args.scenario), args.law
    )
    options = network_options(args, "twin")
    duration = args.duration or scenario.trajectory.duration
    steps = max(1, round(duration / scenario.dt))
    apply_rt_priority(args.rt_priority)
    with open_session(options, "client") as session:
        if args.agents is None:
            replies = session.liveliness().get(
                keys.every_robot(options.fleet, "alive"),
                handler=zenoh.handlers.FifoChannel(LIVELINESS_QUEUE),
                timeout=DISCOVERY,
            )
            alive = {keys.robot_of(str(r.ok.key_expr)) for r in replies if r.ok is not None}
            agents = [rid for rid in scenario.robot_ids if rid in alive]
        else:
            agents = robot_ids(args.agents, scenario.robot_ids, "--agents")
        virtual = [rid for rid in scenario.robot_ids if rid not in agents]
        hardware = robot_ids(args.hardware, agents, "--hardware") if agents else []
        clock = MonotonicClock()
        lockstep = args.clock == "lockstep"
        with TwinNode(session, options.fleet, virtual, clock, lockstep, scenario.dt) as node:
            twin = Twin(scenario, network, law, agents, node, clock, steps, hardware)
            twin.opened = not args.opening_goal
            node.serve_sensing(twin.answer_sensing)
            with stop_on_signals(twin.interrupt):
                try:
                    if agents:
                        _say(f"waiting up to {args.timeout:g} s for agents: {id_list(agents)}")
                    twin.wait_for_agents(args.timeout)
                    twin.status("ready")
                    _say(f"ready ({len(virtual)} virtual): waiting for a start command")
                    twin.wait_for_start()
                    twin.status("running")
                    if lockstep:
                        twin.run_lockstep(args.timeout)
                    else:
                        twin.run_realtime()
                except TrialError as exc:
                    twin.status("failed", str(exc), exc.lost)
                    print(f"cohesive twin: error: {exc}", file=sys.stderr)
                    return 1
                if twin.stop_reason:
                    twin.status("stopped", twin.stop_reason)
                    _say(twin.stop_reason)
                else:
                    twin.status("done")
    return 0


def _say(text: str) -> None:
    print(f"cohesive twin: {text}", file=sys.stderr, flush=True)
