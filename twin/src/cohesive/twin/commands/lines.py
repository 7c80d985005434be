"""Wording shared by the twin's commands, so that long fleets print short lines."""

from __future__ import annotations

from collections.abc import Sequence

SHOWN_IDS = 8
"""Past this many robot ids, a line shows the count, the first two and the last."""


def id_list(ids: Sequence[str], most: int = SHOWN_IDS) -> str:
    """ "r1, r2, r3", "none", or past ``most`` ids "1000 robots: r1, r2, … r1000"."""
    if not ids:
        return "none"
    if len(ids) <= most:
        return ", ".join(ids)
    return f"{len(ids)} robots: {ids[0]}, {ids[1]}, … {ids[-1]}"


def plural(count: int, noun: str) -> str:
    """ "1 trial", "3 trials"."""
    return f"{count} {noun}" if count == 1 else f"{count} {noun}s"
