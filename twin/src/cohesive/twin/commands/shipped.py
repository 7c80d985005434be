"""The paper's scenario as shipped, for the commands whose --scenario is optional."""

from __future__ import annotations

from pathlib import Path

from cohesive.protocols.errors import UserError

SHIPPED = "scenarios/paper.toml"
"""Looked for under the working folder first, then in the source tree."""


def scenario_path(given: str | None) -> Path:
    """``given``, or the shipped paper scenario; UserError when that cannot be found."""
    if given is not None:
        return Path(given)
    for candidate in (Path(SHIPPED), Path(__file__).resolve().parents[5] / SHIPPED):
        if candidate.is_file():
            return candidate
    raise UserError(f"--scenario: {SHIPPED} is not here nor in the source tree; give a FILE")
