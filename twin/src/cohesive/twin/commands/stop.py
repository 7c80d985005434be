"""Stop every robot of the fleet at once (zero velocity) and end the twin's trial.

examples:
  cohesive stop
  cohesive stop --fleet wing-7
"""

from __future__ import annotations

import argparse
from typing import TextIO

from cohesive.protocols.session import add_network_arguments
from cohesive.twin.commands.fleet_command import send_and_report


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive stop``."""
    add_network_arguments(parser, "operator")


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Send stop; returns the exit code."""
    from cohesive.protocols.messages import Command

    return send_and_report(args, Command(kind="stop"), out)
