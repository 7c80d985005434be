"""A scenario as TOML text, as a person writes one: unset fields and default tables left out."""

from __future__ import annotations

from typing import Any

import msgspec
import tomli_w

from cohesive.protocols.hardware import Hardware
from cohesive.protocols.scenario import Scenario, Workspace


def scenario_toml(scenario: Scenario) -> str:
    """``scenario`` as the text of a scenario file that loads back to it."""
    data = _without_nones(msgspec.to_builtins(scenario))
    if scenario.hardware == Hardware():
        del data["hardware"]
    if scenario.workspace == Workspace():
        del data["workspace"]
    for robot in data["robots"]:
        if robot.get("force_sign") == 1 and robot.get("force_scale") == 1.0:
            del robot["force_sign"], robot["force_scale"]
    return tomli_w.dumps(data)


def _without_nones(value: Any) -> Any:
    """TOML has no null: unset optional fields are left out."""
    if isinstance(value, dict):
        return {k: _without_nones(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_without_nones(v) for v in value]
    return value
