"""Run one robot: read its sensors, apply the law every δt, command its velocity, publish.

The agent declares a liveliness token, answers commands (goal, start, stop, set-law) on its
command key and reports health once a second. With --driver sim it is a soft robot: an ideal
actuator whose force sensor the twin feeds. With --driver serial it drives the robot's
microcontroller over --port (docs/serial-protocol.md): it tares the force sensor at start, stops
the robot at once when the link fails, and resumes when it comes back. --coupling adds the
twin's force from springs to virtual robots (a mixed trial). --clock lockstep makes the twin the
clock (soft robots only); realtime ticks on this machine's monotonic clock.

With --config robot.toml it is resident: it runs no scenario of its own, stays present
between trials and takes each trial the operator offers (cohesive up --resident), checked
against the robot's own limits; the robot's hardware facts (port, force sign and scale, speed
limit, envelope) come from that file. It waits as long as it takes for its fleet's router, and
for systemd (Type=notify) it says READY=1 and pings the watchdog from its loop. A second agent
for a robot already on the fleet is refused, naming the first.

With --driver serial the microcontroller is handshaken, checked and tared before the agent
joins the network: firmware that does not fit the trial (docs/serial-protocol.md, rule C3: its
axes, report period, loop rate, watchdog, speed limit or force range) is refused in one line
naming the robot, the field, its value and what the trial needs. A microcontroller that
restarts during the trial ends it (rule R2): its position reference is lost.

exit codes: 0 stopped (SIGTERM, SIGINT); 1 the microcontroller restarted during the trial; 2 a
mistake in a flag or file, or a port or firmware that does not fit the trial.

examples:
  cohesive agent --config /etc/cohesive/r1.toml
  cohesive agent scenarios/paper.toml --robot r1
  cohesive agent scenarios/paper.toml --robot r2 --clock lockstep --connect tcp/127.0.0.1:7447
  cohesive agent scenarios/paper.toml --robot r1 --driver serial --port /dev/ttyACM0
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, TextIO

from cohesive.agent.blackbox_flags import add_log_arguments
from cohesive.agent.scheduling import add_rt_priority_argument
from cohesive.cli.flags import add_trial_arguments
from cohesive.protocols.session import add_network_arguments

if TYPE_CHECKING:
    from collections import Counter

    from cohesive.agent.clock import Clock
    from cohesive.agent.presence import Presence
    from cohesive.agent.serial_driver import SerialDriver
    from cohesive.agent.service import Notifier
    from cohesive.protocols.scenario import Scenario
    from cohesive.protocols.serial_link import Capabilities

SENSE_TIMEOUT = 0.5
"""A soft robot waits this fraction of δt for its force; a reading later than that is missed,
and the loop bridges a single miss with the last sample."""
REPORT_TIMEOUT = 0.75
"""A hardware robot whose latest sensor report is older than this fraction of δt is stopped: the
next update at the latest notices, within 2 δt of the last report."""
EXIT_RESTARTED = 1
"""The exit code of a one-trial agent whose microcontroller restarted during the trial."""
RESIDENT_DT = 0.03
"""The δt [s] a resident hardware robot's report timeout is set for before any trial: the
paper's."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive agent``."""
    parser.add_argument(
        "scenario",
        metavar="SCENARIO",
        nargs="?",
        help="scenario file (TOML) of the one trial to run; none with --config",
    )
    parser.add_argument(
        "--config",
        metavar="ROBOT.toml",
        help="run resident with this robot's own config, taking trials from the operator "
        "(default: run SCENARIO once)",
    )
    parser.add_argument(
        "--robot", metavar="ID", help="which robot this is (default: --config's id)"
    )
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
    from cohesive.protocols.errors import UserError

    if args.config is None:
        if args.scenario is None or args.robot is None:
            raise UserError("give SCENARIO and --robot ID, or --config ROBOT.toml to run resident")
        return _run_scenario(args)
    given = [
        flag
        for flag, value, default in (
            ("SCENARIO", args.scenario, None),
            ("--robot", args.robot, None),
            ("--driver", args.driver, "sim"),
            ("--port", args.port, None),
            ("--baud", args.baud, 115200),
            ("--coupling", args.coupling, False),
            ("--clock", args.clock, "realtime"),
            ("--law", args.law, None),
            ("--opening-goal", args.opening_goal, False),
        )
        if value != default
    ]
    if given:
        raise UserError(
            f"--config: {', '.join(given)} come from the robot's config or each trial's offer; "
            "drop them"
        )
    return _run_resident(args)


def _run_resident(args: argparse.Namespace) -> int:
    """``cohesive agent --config``: resident until stopped."""
    import threading
    from collections import Counter

    from cohesive.agent.blackbox import BlackBox, log_folder
    from cohesive.agent.blackbox_flags import MiB
    from cohesive.agent.clock import MonotonicClock
    from cohesive.agent.drivers import Driver
    from cohesive.agent.presence import Presence
    from cohesive.agent.process import stop_on_signals
    from cohesive.agent.resident import ResidentAgent
    from cohesive.agent.scheduling import apply_rt_priority
    from cohesive.agent.serial_driver import LinkConfig, SerialDriver
    from cohesive.agent.service import Notifier
    from cohesive.protocols.robot_config import load_robot_config
    from cohesive.protocols.session import network_options, open_when_routed

    config = load_robot_config(args.config)
    options = network_options(args, config.id)
    if args.log_dir is None and config.log_dir:
        args.log_dir = config.log_dir
    folder = log_folder(args)
    sizes = (round(args.log_file_size * MiB), round(args.log_total_size * MiB))

    def black_box(clock: str) -> BlackBox | None:
        """One trial's black-box log, for its clock."""
        if folder is None:
            return None
        return BlackBox(folder, config.id, options.fleet, clock, *sizes)

    apply_rt_priority(args.rt_priority, lock_memory=True)
    notifier = Notifier.from_environment()
    dropped: Counter[str] = Counter()
    driver: Driver | None = None
    if config.driver == "serial":
        gain = config.force_sign * config.force_scale
        link = LinkConfig(config.port, config.baud, gain, REPORT_TIMEOUT * RESIDENT_DT, RESIDENT_DT)
        driver = SerialDriver(link, MonotonicClock(), dropped)
    ended = threading.Event()
    print(
        f"cohesive agent: {config.id}: waiting for the fleet's router "
        f"({', '.join(options.connect) or 'the default endpoint'})",
        file=sys.stderr,
        flush=True,
    )
    with stop_on_signals(ended.set):
        session = open_when_routed(options, ended)
    if session is None:
        return 0
    with session:
        if driver is not None:
            driver.connect()
        try:
            resident = ResidentAgent(
                config, session, options.fleet, driver, dropped, notifier, black_box
            )
            where = f"serial on {config.port}" if config.port else "sim"
            with Presence(session, options.fleet, config.id, resident.describe) as presence:
                _present_and_run(
                    presence,
                    notifier,
                    f"{config.id} (resident, {where})",
                    options.fleet,
                    "idle",
                    f"waiting for a trial (cohesive up --resident {config.id})",
                    resident.stop,
                    resident.run,
                )
        finally:
            if driver is not None:
                driver.close()
    return 0


def _run_scenario(args: argparse.Namespace) -> int:
    """``cohesive agent SCENARIO --robot ID``: one trial's agent, until stopped."""
    import contextlib
    from collections import Counter

    from cohesive.agent.blackbox import open_black_box
    from cohesive.agent.clock import FakeClock, MonotonicClock
    from cohesive.agent.drivers import Coupled, Driver, HeldForce, SimDriver
    from cohesive.agent.gains import check_law, file_origins, pinned_eigenvalues
    from cohesive.agent.loop import AgentLoop
    from cohesive.agent.presence import Presence, scenario_agent_info
    from cohesive.agent.scheduling import apply_rt_priority
    from cohesive.agent.sensing import QueriedForce
    from cohesive.agent.service import Notifier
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
    apply_rt_priority(args.rt_priority, lock_memory=True)
    box = open_black_box(args, args.robot, options.fleet, args.clock)
    clock = FakeClock() if lockstep else MonotonicClock()
    dropped: Counter[str] = Counter()
    restarts: list[str] = []
    """Why the MCU restarted during the trial, if it did: the trial cannot go on."""
    hardware = _connected_serial(args, scenario, clock, dropped) if serial else None
    with (
        contextlib.closing(hardware) if hardware else contextlib.nullcontext(),
        open_session(options, "client") as session,
        box or contextlib.nullcontext(),
    ):
        held = HeldForce() if lockstep else None
        timeout = SENSE_TIMEOUT * scenario.dt
        driver: Driver
        if hardware is not None:
            driver = hardware
            if args.coupling:
                coupling = QueriedForce(
                    session, options.fleet, args.robot, timeout, dropped, "coupling"
                )
                driver = Coupled(driver, coupling)
        else:
            forces = held or QueriedForce(session, options.fleet, args.robot, timeout, dropped)
            driver = SimDriver(clock, forces, scenario.hardware.max_speed)
        with (
            ZenohTransport(session, options.fleet, args.robot, lockstep) as network,
            driver,
        ):
            notifier = Notifier.from_environment()
            transport = box.tee(network, clock) if box else network
            loop = AgentLoop(
                scenario,
                args.robot,
                law,
                lambdas,
                driver,
                clock,
                transport,
                held,
                dropped,
                notifier,
            )
            loop.timing = box.timing if box else None
            loop.opened = not args.opening_goal
            if hardware is not None:

                def restarted(why: str) -> None:
                    restarts.append(why)
                    loop.stop()

                hardware.on_restart = restarted
            describe = scenario_agent_info(loop, args.driver, args.port or "")
            with Presence(session, options.fleet, args.robot, describe) as presence:
                _present_and_run(
                    presence,
                    notifier,
                    f"{args.robot} ({args.driver}, {args.clock})",
                    options.fleet,
                    "at rest",
                    "waiting for a start command (cohesive up)",
                    loop.stop,
                    loop.run_lockstep if lockstep else loop.run_realtime,
                )
    if restarts:
        print(
            f"cohesive agent: error: robot {args.robot}: {restarts[0]} during the trial: its "
            "position reference is lost, so the trial ended; start it again",
            file=sys.stderr,
        )
        return EXIT_RESTARTED
    return 0


def _connected_serial(
    args: argparse.Namespace, scenario: Scenario, clock: Clock, dropped: Counter[str]
) -> SerialDriver:
    """The robot's microcontroller, handshaken, checked against the trial (rule C3 of
    docs/serial-protocol.md) and tared, before any network: SerialLinkError, one line, when it
    does not answer or does not fit."""
    from cohesive.agent.fit import fit_problem, trial_needs
    from cohesive.agent.serial_driver import LinkConfig, SerialDriver

    robot = next(r for r in scenario.robots if r.id == args.robot)
    gain = robot.force_sign * robot.force_scale
    config = LinkConfig(args.port, args.baud, gain, REPORT_TIMEOUT * scenario.dt, scenario.dt)
    needs = trial_needs(scenario, robot.id)

    def fit(capabilities: Capabilities) -> str:
        return fit_problem(robot.id, capabilities, needs, robot.force_sign, robot.force_scale)

    driver = SerialDriver(config, clock, dropped, fit)
    driver.connect()
    return driver


def _present_and_run(
    presence: Presence,
    notifier: Notifier,
    robot: str,
    fleet: str,
    state: str,
    waiting: str,
    stop: Callable[[], None],
    run: Callable[[], None],
) -> None:
    """Announce the robot (``robot`` names it), tell systemd its ``state`` and the user what it
    is ``waiting`` for too, and ``run`` until SIGTERM or SIGINT calls ``stop``."""
    import gc

    from cohesive.agent.process import stop_on_signals

    presence.announce()
    notifier.ready(f"{robot}: {state}")
    print(
        f"cohesive agent: {robot} on fleet {fleet!r}: {state}, {waiting}",
        file=sys.stderr,
        flush=True,
    )
    gc.freeze()  # what start-up allocated is never collected: shorter pauses in the loop
    with stop_on_signals(stop):
        run()
    notifier.stopping(f"{robot}: stopping the robot and closing the session")
