"""Play the microcontrollers of the listed robots and the physical springs between them, on
ptys, in real time, until Ctrl-C.

Each robot gets a pty behind a stable link (DIR/<id>), printed once ready as "<id> <path>".
Each time a robot's watchdog stops it (no command or heartbeat for [hardware] watchdog), a line
says so: "<id> stopped by its watchdog (<speed> m/s, <ms> ms unfed)". The last line gives every
robot's state. Started by a launcher that dies (cohesive up killed), it keeps its physics running
until every robot's watchdog has stopped it, at most 1 s, as real robots would stop.
The physics runs at the [hardware] loop rate (1 kHz by default): a PI plus feed-forward velocity
loop with a motor lag and a speed limit, quantised encoders, and load cells with noise and bias.
--rig gives the true rig when it differs from the scenario (other stiffnesses, other hardware),
and its [firmware] table a firmware that departs from the serial protocol (docs/serial-
protocol.md) in one way: link_version = 1, axes = "x", restart_after = 2.0 [s]. The folder of
links holds .cohesive-emulator while it runs: cohesive conformance drives its ports without
--yes. --firmware c runs the reference firmware in C (firmware/ of the repository, the code a
board runs) in place of the Python model; its shared library is built with the system's cc on
first use into ~/.cache/cohesive/firmware/ ($XDG_CACHE_HOME).

examples:
  cohesive emulate scenarios/paper.toml --robots all
  cohesive agent scenarios/paper.toml --robot r1 --driver serial --port /tmp/cohesive-ports/r1
  cohesive emulate scenarios/paper.toml --robots r1,r2 --rig stiffer.toml --seed 3
  cohesive emulate scenarios/paper.toml --robots all --firmware c
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from cohesive.agent.scheduling import add_rt_priority_argument
from cohesive.cli.flags import add_scenario_argument, folder_to_fill
from cohesive.twin.commands.firmware_flag import add_firmware_argument
from cohesive.twin.commands.robot_lists import add_robot_list_argument, robot_ids

if TYPE_CHECKING:
    from cohesive.twin.emulation.emulator import Emulator


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive emulate``."""
    add_scenario_argument(parser)
    add_robot_list_argument(parser, "--robots", "robots the emulator plays", "all")
    parser.add_argument(
        "--rig",
        metavar="RIG.toml",
        help="the true rig: springs [N/m] and [hardware] (default: the scenario's)",
    )
    parser.add_argument("--seed", type=int, help="sensor-noise seed (default: fresh each run)")
    add_firmware_argument(parser, "")
    parser.add_argument(
        "--links",
        type=folder_to_fill,
        metavar="DIR",
        help="folder for the ports' stable links; it or its parent must exist "
        "(default: a new temporary folder)",
    )
    add_rt_priority_argument(parser)


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive emulate`` until SIGINT or SIGTERM; returns the exit code."""
    import threading

    from cohesive.agent.process import (
        before_orphan_exit,
        say_ready,
        stop_on_signals,
        wait_on_main_thread,
    )
    from cohesive.agent.scheduling import apply_rt_priority
    from cohesive.protocols.hardware import load_rig
    from cohesive.protocols.scenario import load_scenario
    from cohesive.twin.emulation.emulator import ORPHAN_WATCH, Emulator

    scenario = load_scenario(args.scenario)
    robots = robot_ids(args.robots, scenario.robot_ids, "--robots")
    pairs = {frozenset(spring.between) for spring in scenario.springs}
    rig = load_rig(args.rig, pairs) if args.rig else None
    apply_rt_priority(args.rt_priority)
    with tempfile.TemporaryDirectory(prefix="cohesive-ports-") as default_links:
        links = Path(args.links or default_links)
        done = threading.Event()
        with Emulator(scenario, robots, links, rig, args.seed, args.firmware) as emulator:
            printer = threading.Thread(target=_print_stops, args=(emulator, out), daemon=True)
            with (
                stop_on_signals(done.set),  # before "ready": a Ctrl-C right after it ends cleanly
                before_orphan_exit(lambda: emulator.wait_stopped(ORPHAN_WATCH)),
            ):
                for robot_id, port in emulator.ports.items():
                    out.write(f"{robot_id} {port}\n")
                say_ready("ready", out)
                printer.start()
                wait_on_main_thread(done)
            stats, last = emulator.stats(), emulator.statuses()
        emulator.watchdog_stops.put(None)
        printer.join()
        print(
            f"cohesive emulate: {stats.ticks} physics steps, {sum(stats.commands.values())} "
            f"commands, {sum(stats.bad_frames.values())} bad frames, "
            f"{stats.skipped:.3f} s skipped after stalls",
            file=sys.stderr,
        )
        print(
            f"cohesive emulate: last state: {'; '.join(s.describe() for s in last)}",
            file=sys.stderr,
            flush=True,
        )
    return 0


def _print_stops(emulator: Emulator, out: TextIO) -> None:
    """Print each stop by a watchdog as it comes, until None (on its own thread: the physics
    never waits for the output)."""
    while (status := emulator.watchdog_stops.get()) is not None:
        out.write(f"{status.describe()}\n")
        out.flush()
