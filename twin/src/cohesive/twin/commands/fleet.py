"""List every robot present on the fleet: id, host, version, driver, state, trial, loop jitter,
sensing age, fault and when it was last seen. It only reads: each agent answers for itself on
its info queryable, and presence is its liveliness token. --watch redraws every second until
Ctrl-C and keeps a robot that left, marked gone.

exit codes: 0 robots listed; 3 no robot present (once, without --watch).

examples:
  cohesive fleet
  cohesive fleet --json
  cohesive fleet --watch --connect tcp/192.168.1.10:7447
"""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING, TextIO

from cohesive.cli.flags import add_json_argument
from cohesive.protocols.session import add_network_arguments

if TYPE_CHECKING:
    import zenoh

    from cohesive.twin.fleet_view import Sighting

EXIT_NONE = 3
WATCH_PERIOD = 1.0
"""Seconds between redraws of --watch."""
INFO_TIMEOUT = 1.0
"""Seconds every robot has to answer for itself."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive fleet``."""
    add_json_argument(parser)
    parser.add_argument(
        "--watch",
        action="store_true",
        help="redraw every second until Ctrl-C; with --json one object per line (default: once)",
    )
    add_network_arguments(parser, "observer")


def run(args: argparse.Namespace, out: TextIO) -> int:
    """List the fleet once, or until Ctrl-C with --watch; returns the exit code."""
    import time

    from cohesive.agent.process import interrupt_on_sigterm
    from cohesive.protocols.session import network_options, open_session
    from cohesive.twin.fleet_view import Sighting, row, table

    options = network_options(args, "observer")
    seen: dict[str, Sighting] = {}
    with open_session(options, "client") as session, interrupt_on_sigterm():
        try:
            while True:
                now = time.monotonic()
                current = _sightings(session, options.fleet, now)
                for robot_id, old in seen.items():
                    if robot_id not in current:
                        current[robot_id] = Sighting(robot_id, old.info, old.seen_at, False)
                seen = dict(sorted(current.items())) if args.watch else current
                rows = [row(s, now) for _, s in sorted(current.items())]
                if args.json:
                    out.write(json.dumps({"fleet": options.fleet, "robots": rows}) + "\n")
                else:
                    out.write(
                        ("\x1b[H\x1b[J" if args.watch and out.isatty() else "")
                        + table(options.fleet, rows)
                    )
                out.flush()
                if not args.watch:
                    return 0 if rows else EXIT_NONE
                time.sleep(WATCH_PERIOD)
        except KeyboardInterrupt:
            return 0


def _sightings(session: zenoh.Session, fleet: str, now: float) -> dict[str, Sighting]:
    """Every robot present now, with its info when it answers."""
    import zenoh

    from cohesive.agent.presence import present
    from cohesive.protocols import keys
    from cohesive.protocols.messages import MessageError, RobotInfo, decode
    from cohesive.twin.fleet_view import Sighting

    found = {
        rid: Sighting(rid, None, now)
        for rid in present(session, keys.every_robot(fleet, "alive"), INFO_TIMEOUT)
    }
    replies = session.get(
        keys.every_robot(fleet, "info"),
        timeout=INFO_TIMEOUT,
        consolidation=zenoh.ConsolidationMode.NONE,
        handler=zenoh.handlers.FifoChannel(10_000),
    )
    for reply in replies:
        if reply.ok is None:
            continue
        try:
            info = decode(reply.ok.payload.to_bytes(), RobotInfo)
        except MessageError:
            continue
        if info.robot in found:
            found[info.robot] = Sighting(info.robot, info, now)
    return found
