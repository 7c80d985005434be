"""Check a robot's firmware against the serial protocol (docs/serial-protocol.md), rule by rule:
the handshake and version errors, framing (garbage, truncated, overlong and partial frames, CRC
errors), the report rate and content, command semantics (pre-emption, zero duration, NaN and
infinity), the speed clamp, stop, emergency stop, latch and re-arm, the watchdog's arming and
expiry, heartbeats, sequence numbers and reset detection.

It prints one line per rule: PASS, FAIL or SKIP (could not be exercised), the rule's number and
what was seen; the exit code is 1 when any rule failed. It moves the robot: by at most 2 mm per
check at 5 mm/s (or half the robot's speed limit, when lower), driving it back after each move;
the speed clamp's check moves 1 mm at the robot's own limit. It warns first and needs --yes,
except on a port of `cohesive emulate` (a link in a folder holding .cohesive-emulator).
The whole run takes about 15 s. Run it with the robot free to move a few millimetres along its
first axis, and nothing else on the port.

exit codes: 0 every rule passed (or was skipped); 1 a rule failed; 2 a mistake in a flag, no
--yes on a real robot, or a port that cannot be opened.

examples:
  cohesive conformance --port /dev/ttyACM0 --yes
  cohesive conformance --port /tmp/cohesive-ports/r1 --json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TextIO

from cohesive.cli.flags import add_json_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive conformance``."""
    parser.add_argument(
        "--port",
        required=True,
        metavar="URL",
        help="the board's port: /dev/tty…, socket://HOST:PORT (any pyserial URL)",
    )
    parser.add_argument(
        "--baud", type=int, default=115200, help="serial baud rate [bit/s] (default: 115200)"
    )
    parser.add_argument(
        "--yes",
        action="store_true",
        help="the robot may move a few millimetres: drive it without asking (default: refuse "
        "on anything but an emulator's port)",
    )
    add_json_argument(parser)


def emulated(port: str) -> bool:
    """Whether ``port`` is a link that ``cohesive emulate`` made (its folder has the marker)."""
    from cohesive.protocols.hardware import EMULATOR_MARKER

    path = Path(port)
    return path.is_symlink() and (path.parent / EMULATOR_MARKER).is_file()


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive conformance``; returns the exit code."""
    import serial

    from cohesive.agent.conformance import TEST_SPEED, run_checks
    from cohesive.agent.conformance_probe import TRAVEL
    from cohesive.protocols.errors import UserError

    if not args.yes and not emulated(args.port):
        raise UserError(
            f"--port {args.port}: this drives the robot on it, by up to {1e3 * TRAVEL:g} mm at "
            f"{1e3 * TEST_SPEED:g} mm/s per check (1 mm at its own speed limit for the clamp); "
            "clear its path and give --yes"
        )
    try:
        port = serial.serial_for_url(args.port, baudrate=args.baud, timeout=0.005)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise UserError(f"--port {args.port}: {exc}") from None
    with port:
        outcomes = run_checks(port)
    failed = [o for o in outcomes if o.passed is False]
    if args.json:
        rules = [
            {"rule": o.rule, "title": o.title, "passed": o.passed, "seen": o.seen} for o in outcomes
        ]
        json.dump({"port": args.port, "passed": not failed, "rules": rules}, out)
        out.write("\n")
    else:
        for o in outcomes:
            verdict = {True: "PASS", False: "FAIL", None: "SKIP"}[o.passed]
            out.write(f"{verdict} {o.rule:<3} {o.title}: {o.seen}\n")
        out.write(
            f"{len(outcomes) - len(failed)} of {len(outcomes)} checks passed or skipped"
            + (f"; failed: {', '.join(sorted({o.rule for o in failed}))}\n" if failed else "\n")
        )
    return 1 if failed else 0
