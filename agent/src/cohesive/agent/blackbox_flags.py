"""The flags of the black-box log (``cohesive.agent.blackbox``): where it goes and how large it
grows. Only argparse and the standard library, so building the command line imports no MCAP.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from cohesive.cli.flags import positive

MiB = 1024 * 1024
FILE_SIZE_MIB = 16.0
"""Default size past which a file is finished and the next begun [MiB]."""
TOTAL_SIZE_MIB = 256.0
"""Default bound on a robot's log files together [MiB]; the oldest go first."""


def default_log_dir() -> Path:
    """$STATE_DIRECTORY (its first folder) when systemd sets it, else
    ~/.local/state/cohesive/robot-logs."""
    state = os.environ.get("STATE_DIRECTORY", "").split(":")[0]
    if state:
        return Path(state)
    return Path.home() / ".local" / "state" / "cohesive" / "robot-logs"


def add_log_arguments(parser: argparse.ArgumentParser) -> None:
    """--log-dir, --log-file-size and --log-total-size (the black-box log)."""
    parser.add_argument(
        "--log-dir",
        metavar="DIR",
        help="folder of the robot's black-box log (MCAP, read by cohesive report --robot-logs); "
        "'none': no log (default: $STATE_DIRECTORY when systemd sets it, else "
        "~/.local/state/cohesive/robot-logs)",
    )
    parser.add_argument(
        "--log-file-size",
        type=positive,
        default=FILE_SIZE_MIB,
        metavar="MIB",
        help=f"begin a new log file past this size [MiB] (default: {FILE_SIZE_MIB:g})",
    )
    parser.add_argument(
        "--log-total-size",
        type=positive,
        default=TOTAL_SIZE_MIB,
        metavar="MIB",
        help="delete the robot's oldest log files while together they pass this size [MiB] "
        f"(default: {TOTAL_SIZE_MIB:g})",
    )
