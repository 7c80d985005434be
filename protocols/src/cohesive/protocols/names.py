"""Names that stand in network keys: robot ids (the scenario's and every message's) and fleets."""

from __future__ import annotations

import re
from typing import Annotated

import msgspec

KEY_NAME = r"^[A-Za-z0-9_-]{1,64}$"
"""A name that can stand in a Zenoh key (no '/', '*' or '$'): 1–64 letters, digits, '-' or '_'."""

RobotId = Annotated[str, msgspec.Meta(pattern=KEY_NAME)]
"""A robot's id, as the scenario names it and every message carries it."""

TrialId = Annotated[str, msgspec.Meta(pattern=KEY_NAME)]
"""A trial's id (``cohesive up`` makes one per run); it stands in the operator's key."""

RESERVED = re.compile(r"^(twin|router|ca|all|none|(operator|observer)(-\d+)?)$")
"""Names a robot may not have: the twin's and the router's (keys, replies and identities), the
fleet's CA files, the words of ``--agents all|none``, and the operators' and observers'
identities (``cohesive keys``)."""


def reserved_problem(robot_id: str) -> str:
    """Why ``robot_id`` cannot name a robot, or "" when it can."""
    if RESERVED.match(robot_id):
        return f"{robot_id!r} is reserved (twin, router, ca, all, none, operator…, observer…)"
    return ""
