"""Argument types and flags that commands of more than one package take.

Each type rejects a bad value with one line; each flag states its unit and its default once.
Only argparse and the standard library: a robot with just the agent installed uses them too.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from pathlib import Path

LAW_KINDS = ("baseline", "dsr")
CLOCK_HELP = (
    "realtime: every process ticks on its own monotonic clock every δt; lockstep: the twin is "
    "the clock and each step waits for every robot (soft robots only; fast and exact) "
    "(default: realtime)"
)


def positive(value: str) -> float:
    """A finite number > 0."""
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
    if not (math.isfinite(number) and number > 0.0):
        raise argparse.ArgumentTypeError(f"{value!r}: allowed is a finite number > 0")
    return number


def whole(value: str) -> int:
    """A whole number ≥ 0."""
    try:
        number = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a whole number") from None
    if number < 0:
        raise argparse.ArgumentTypeError(f"{value!r}: allowed is a whole number ≥ 0")
    return number


def output_file(*suffixes: str) -> Callable[[str], str]:
    """A file to write later, checked now: its folder exists and is writable, and its name ends
    with one of ``suffixes`` (any name when none are given)."""

    def check(value: str) -> str:
        path = Path(value)
        if suffixes and path.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(
                f"{value!r}: allowed is a file name ending in {' or '.join(suffixes)}"
            )
        folder = path.parent if str(path.parent) else Path(".")
        if not folder.is_dir():
            raise argparse.ArgumentTypeError(f"{value!r}: folder {str(folder)!r} does not exist")
        if not os.access(folder, os.W_OK):
            raise argparse.ArgumentTypeError(f"{value!r}: folder {str(folder)!r} is not writable")
        return value

    return check


def folder_to_fill(value: str) -> str:
    """A folder to write into: it exists, or its parent does (then it is made)."""
    path = Path(value)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{value!r} exists and is not a folder")
    parent = path if path.is_dir() else path.parent
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(
            f"{value!r}: folder {str(parent)!r} does not exist; create it first"
        )
    if not os.access(parent, os.W_OK):
        raise argparse.ArgumentTypeError(f"{value!r}: folder {str(parent)!r} is not writable")
    return value


def add_scenario_argument(parser: argparse.ArgumentParser) -> None:
    """The SCENARIO positional: the scenario file."""
    parser.add_argument("scenario", metavar="SCENARIO", help="scenario file (TOML)")


def add_json_argument(parser: argparse.ArgumentParser) -> None:
    """--json: one JSON object on stdout instead of text."""
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object (default: a text report)"
    )


def add_law_argument(parser: argparse.ArgumentParser) -> None:
    """--law: run this law instead of the scenario's law.kind."""
    parser.add_argument(
        "--law", choices=LAW_KINDS, help="the law to run (default: the scenario's law.kind)"
    )


def add_clock_argument(parser: argparse.ArgumentParser, help_text: str = CLOCK_HELP) -> None:
    """--clock realtime|lockstep, realtime by default; ``help_text`` states that default."""
    parser.add_argument(
        "--clock", choices=["realtime", "lockstep"], default="realtime", help=help_text
    )


def add_duration_argument(parser: argparse.ArgumentParser, what: str, then: str = "") -> None:
    """--duration S [s], the scenario's trajectory.duration by default; ``what`` it is the length
    of, ``then`` anything the help adds after the default."""
    parser.add_argument(
        "--duration",
        type=positive,
        metavar="S",
        help=f"{what} [s] (default: the scenario's trajectory.duration){then}",
    )


def add_trial_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags that each process of one trial takes (``agent`` and ``twin``)."""
    add_clock_argument(parser)
    add_law_argument(parser)
    parser.add_argument(
        "--opening-goal",
        action="store_true",
        help="refuse goals until the trial's own opening goal arrives, so that none is "
        "silently replaced by it (cohesive up starts its processes so)",
    )
