"""Send one operator command to the fleet and print every robot's answer (goal, stop).

exit codes: 0 every robot accepted; 1 a robot refused; 3 no robot answered.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    from cohesive.protocols.messages import Command

EXIT_REFUSED = 1
EXIT_NO_REPLY = 3


def send_and_report(args: argparse.Namespace, command: Command, out: TextIO) -> int:
    """Send ``command`` to the fleet, print each reply; the exit code says how it went."""
    import math

    from cohesive.protocols.errors import UserError
    from cohesive.protocols.session import network_options, open_session
    from cohesive.twin import operator

    if command.goal is not None and not all(math.isfinite(x) for x in command.goal):
        raise UserError("X Y Z: every coordinate must be a finite number [m]")
    options = network_options(args, "operator")
    if options.tls is not None and options.tls.role != "operator":
        raise UserError(
            f"--identity {options.tls.name}: only an operator may command the fleet, and the "
            f"router refuses the {options.tls.role} role; use an operator's identity"
        )
    with open_session(options, "client") as session:
        replies = operator.send(session, options.fleet, command)
    if not replies:
        out.write(f"no robot of fleet {options.fleet!r} answered\n")
        return EXIT_NO_REPLY
    for reply in sorted(replies, key=lambda r: r.robot):
        verdict = "accepted" if reply.accepted else f"refused: {reply.reason}"
        out.write(f"{reply.robot}: {verdict}\n")
    return 0 if all(reply.accepted for reply in replies) else EXIT_REFUSED
