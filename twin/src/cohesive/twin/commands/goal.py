"""Move the virtual source: every leader (agent or virtual) and the twin get the new goal.

Each robot validates the goal (finite, inside the scenario's workspace) and answers; the
command prints every answer and exits 1 if any robot refused, 3 if none answered.

examples:
  cohesive goal 0 0.5 0
  cohesive goal 0.2 0.1 0 --fleet wing-7 --connect tcp/10.0.0.2:7447
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, TextIO

from cohesive.protocols.session import add_network_arguments

if TYPE_CHECKING:
    from cohesive.protocols.messages import Command

EXIT_REFUSED = 1
EXIT_NO_REPLY = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive goal``."""
    for axis in "XYZ":
        parser.add_argument(axis, type=float, help=f"goal displacement along {axis.lower()} [m]")
    add_network_arguments(parser)


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Send the goal; returns the exit code."""
    from cohesive.protocols.messages import Command

    return send_and_report(args, Command(kind="goal", goal=(args.X, args.Y, args.Z)), out)


def send_and_report(args: argparse.Namespace, command: Command, out: TextIO) -> int:
    """Send ``command`` to the fleet, print each reply; the exit code says how it went."""
    import math

    from cohesive.protocols.errors import UserError
    from cohesive.protocols.session import network_options, open_session
    from cohesive.twin import operator

    if command.goal is not None and not all(math.isfinite(x) for x in command.goal):
        raise UserError("X Y Z: every coordinate must be a finite number [m]")
    options = network_options(args)
    with open_session(options, "client") as session:
        replies = operator.send(session, options.fleet, command)
    if not replies:
        out.write(f"no robot of fleet {options.fleet!r} answered\n")
        return EXIT_NO_REPLY
    for reply in sorted(replies, key=lambda r: r.robot):
        verdict = "accepted" if reply.accepted else f"refused: {reply.reason}"
        out.write(f"{reply.robot}: {verdict}\n")
    return 0 if all(reply.accepted for reply in replies) else EXIT_REFUSED
