"""Move the virtual source: every leader (agent or virtual) and the twin get the new goal.

Each robot validates the goal (finite, inside the scenario's workspace) and answers; the
command prints every answer and exits 1 if any robot refused, 3 if none answered.

examples:
  cohesive goal 0 0.5 0
  cohesive goal 0.2 0.1 0 --fleet wing-7 --connect tcp/10.0.0.2:7447
"""

from __future__ import annotations

import argparse
from typing import TextIO

from cohesive.protocols.session import add_network_arguments
from cohesive.twin.commands.fleet_command import send_and_report


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive goal``."""
    for axis in "XYZ":
        parser.add_argument(axis, type=float, help=f"goal displacement along {axis.lower()} [m]")
    add_network_arguments(parser, "operator")


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Send the goal; returns the exit code."""
    from cohesive.protocols.messages import Command

    return send_and_report(args, Command(kind="goal", goal=(args.X, args.Y, args.Z)), out)
