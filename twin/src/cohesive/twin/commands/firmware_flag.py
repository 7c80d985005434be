"""The --firmware flag of ``cohesive emulate`` and ``cohesive up``: which MCU code the emulator
runs."""

from __future__ import annotations

import argparse

FIRMWARES = ("python", "c")
"""The Python model (cohesive.twin.emulation.firmware), or the reference firmware in C
(firmware/ of the repository, cohesive.twin.emulation.native_firmware)."""


def add_firmware_argument(parser: argparse.ArgumentParser, prefix: str) -> None:
    """Add --firmware; ``prefix`` starts its help ("--emulate: ")."""
    parser.add_argument(
        "--firmware",
        choices=FIRMWARES,
        default="python",
        help=f"{prefix}the MCUs' code: the Python model, or the reference firmware in C built "
        "with cc on first use (default: python)",
    )
