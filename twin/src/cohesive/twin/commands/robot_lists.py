"""Flags that name robots of the scenario: lists (all, none or ID,ID…) and ID=PORT pairs, each
checked against the scenario's robots, one line on a mistake."""

from __future__ import annotations

import argparse

from cohesive.protocols.errors import UserError

LIST_METAVAR = "all|none|ID,ID…"


def add_robot_list_argument(
    parser: argparse.ArgumentParser, flag: str, what: str, default: str | None, shown: str = ""
) -> None:
    """A robot-list flag; ``what`` says what the robots do, ``shown`` describes the default when
    it is not a list itself (None: decided when the command runs)."""
    parser.add_argument(
        flag, default=default, metavar=LIST_METAVAR, help=f"{what} (default: {shown or default})"
    )


def robot_ids(value: str, known: list[str], flag: str) -> list[str]:
    """A robot-list value as ids: "all", "none" or ID,ID…, each a robot of the scenario."""
    if value == "all":
        return list(known)
    if value == "none":
        return []
    ids = [part.strip() for part in value.split(",") if part.strip()]
    unknown = [rid for rid in ids if rid not in known]
    if unknown or not ids:
        raise UserError(
            f"{flag}: {', '.join(unknown) or repr(value)} not in the scenario; allowed: all, "
            f"none or ids from {', '.join(known)}"
        )
    return ids


def serial_ports(values: list[str], known: list[str]) -> dict[str, str]:
    """--serial ID=PORT flags as robot id → port."""
    ports: dict[str, str] = {}
    for value in values:
        robot_id, _, port = value.partition("=")
        if robot_id not in known or not port:
            raise UserError(f"--serial: {value!r} is not ID=PORT with ID one of {', '.join(known)}")
        ports[robot_id] = port
    return ports
