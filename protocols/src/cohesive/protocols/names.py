"""Names that stand in network keys: robot ids (the scenario's and every message's) and fleets."""

from __future__ import annotations

from typing import Annotated

import msgspec

KEY_NAME = r"^[A-Za-z0-9_-]{1,64}$"
"""A name that can stand in a Zenoh key (no '/', '*' or '$'): 1–64 letters, digits, '-' or '_'."""

RobotId = Annotated[str, msgspec.Meta(pattern=KEY_NAME)]
"""A robot's id, as the scenario names it and every message carries it."""
