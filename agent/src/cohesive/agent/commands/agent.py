"""Run one robot: read its sensors, apply the law every δt, command its velocity, publish.

The agent declares a liveliness token, answers commands (goal, start, stop, set-law) on its
command key and reports health once a second. With --driver sim it is a soft robot: an ideal
actuator whose force sensor the twin feeds. With --driver serial it drives the robot's
microcontroller over --port (docs/serial-protocol.md): it tares the force sensor at start, stops
the robot at once when the link fails, and resumes when it comes back. --coupling adds the
twin's force from springs to virtual robots (a mixed trial). --clock lockstep makes the twin the
clock (soft robots only); realtime ticks on this machine's monotonic clock.

examples:
  cohesive agent scenarios/paper.toml --robot r1
  cohesive agent scenarios/paper.toml --robot r2 --clock lockstep --connect tcp/127.0.0.1:7447
  cohesive agent scenarios/paper.toml --robot r1 --driver serial --port /dev/ttyACM0
"""

from __future__ import annotations

import argparse
import sys
from typing import TextIO

from cohesive.agent.blackbox_flags import add_log_arguments
from cohesive.agent.scheduling import add_rt_priority_argument
from cohesive.cli.flags import add_scenario_argument, add_trial_arguments
from cohesive.protocols.session import add_network_arguments

SENSE_TIMEOUT = 0.5
"""A soft robot waits this fraction of δt for its force; a reading later than that is missed,
and the loop bridges a single miss with the last sample."""
REPORT_TIMEOUT = 0.75
"""A hardware robot whose latest sensor report is older than this fraction of δt is stopped: the
next update at the latest notices, within 2 δt of the last report."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive agent``."""
    add_scenario_argument(parser)
    parser.add_argument("--robot", required=True, metavar="ID", help="which robot this is")
    parser.add_argument(
        "--driver",
        choices=["sim", "serial"],
        default="sim",
        help="sim: a soft robot fed by the twin; serial: a microcontroller on --port "
        "(default: sim)",
    )
    parser.add_argument(
        "--port",
        metavar="URL",
        help="serial port: /dev/tty…, socket://HOST:PORT or loop:// (any pyserial URL)",
    )
    parser.add_argument(
        "--baud", type=int, default=115200, help="serial baud rate [bit/s] (default: 115200)"
    )
    parser.add_argument(
        "--coupling",
        action="store_true",
        help="serial: add the twin's emulated force from springs to virtual robots",
    )
    add_trial_arguments(parser)
    add_rt_priority_argument(parser)
    add_log_arguments(parser)
    add_network_arguments(parser, "the robot's id")


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive agent`` until stopped; returns the exit code."""
    import contextlib
    import gc
    from collections import Counter

    from cohesive.agent.blackbox import open_black_box
    from cohesive.agent.clock import FakeClock, MonotonicClock
    from cohesive.agent.drivers import Driver, HeldForce, SimDriver
    from cohesive.agent.gains import check_law, file_origins, pinned_eigenvalues
    from cohesive.agent.loop import AgentLoop
    from cohesive.agent.process import stop_on_signals
    from cohesive.agent.scheduling import apply_rt_priority
    from cohesive.agent.sensing import QueriedForce
    from cohesive.agent.serial_driver import LinkConfig, SerialDriver
    from cohesive.agent.transport import ZenohTransport
    from cohesive.protocols.errors import UserError
    from cohesive.protocols.scenario import load_scenario
    from cohesive.protocols.session import network_options, open_session

    scenario = load_scenario(args.scenario)
    if args.robot not in scenario.robot_ids:
        raise UserError(
            f"--robot: {args.robot!r} is not in {args.scenario}; robots: "
            f"{', '.join(scenario.robot_ids)}"
        )
    serial = args.driver == "serial"
    if serial and not args.port:
        raise UserError("--driver serial needs --port URL (for example /dev/ttyACM0)")
    if not serial and (args.port or args.coupling):
        raise UserError("--port and --coupling are for --driver serial")
    if serial and args.clock == "lockstep":
        raise UserError("--driver serial runs in real time; --clock lockstep is for soft robots")
    lambdas = pinned_eigenvalues(scenario)
    law = check_law(scenario.law, lambdas, scenario.dt, file_origins(args.scenario), args.law)
    options = network_options(args, args.robot)
    lockstep = args.clock == "lockstep"
    apply_rt_priority(args.rt_priority)
    box = open_black_box(args, args.robot, options.fleet, args.clock)
    with open_session(options, "client") as session, box or contextlib.nullcontext():
        clock = FakeClock() if lockstep else MonotonicClock()
        held = HeldForce() if lockstep else None
        timeout = SENSE_TIMEOUT * scenario.dt
        dropped: Counter[str] = Counter()
        driver: Driver
        if serial:
            robot = next(r for r in scenario.robots if r.id == args.robot)
            gain = robot.force_sign * robot.force_scale
            config = LinkConfig(args.port, args.baud, gain, REPORT_TIMEOUT * scenario.dt)
            coupling = (
                QueriedForce(session, options.fleet, args.robot, timeout, dropped, "coupling")
                if args.coupling
                else None
            )
            driver = SerialDriver(config, clock, dropped, coupling)
        else:
            forces = held or QueriedForce(session, options.fleet, args.robot, timeout, dropped)
            driver = SimDriver(clock, forces, scenario.hardware.max_speed)
        with (
            ZenohTransport(session, options.fleet, args.robot, lockstep) as network,
            driver,
        ):
            transport = box.tee(network, clock) if box else network
            loop = AgentLoop(
                scenario, args.robot, law, lambdas, driver, clock, transport, held, dropped
            )
            loop.timing = box.timing if box else None
            loop.opened = not args.opening_goal
            network.announce()
            print(
                f"cohesive agent: {args.robot} ({args.driver}, {args.clock}) on fleet "
                f"{options.fleet!r}: at rest, waiting for a start command (cohesive up)",
                file=sys.stderr,
                flush=True,
            )
            gc.freeze()  # what start-up allocated is never collected: shorter pauses in the loop
            with stop_on_signals(loop.stop):
                if lockstep:
                    loop.run_lockstep()
                else:
                    loop.run_realtime()
    return 0
