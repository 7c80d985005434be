"""Whether a resident robot can run an offered trial: pure checks of a TrialOffer against the
robot's own config (``robot.toml``), and the scenario the robot then runs.

An offer is refused, with the reason, when its text is damaged (its SHA-256), its scenario is
invalid or leaves this robot out, its gains fail the law checks, its virtual source would need
the robot faster than its own ``max_speed``, its workspace leaves the robot's envelope, or the
Capabilities its microcontroller sent do not fit the trial (``cohesive.agent.fit``: axes,
report period, loop rate, watchdog, speed limit, force range). Where
the scenario gives a hardware fact the robot's config also gives, the robot's own wins: the
scenario it runs takes the robot's speed limit, and each difference is reported.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import msgspec
import numpy as np
import numpy.typing as npt

from cohesive.agent.fit import fit_problem, trial_needs
from cohesive.agent.gains import GainError, check_law, file_origins, pinned_eigenvalues
from cohesive.protocols.errors import UserError
from cohesive.protocols.messages import TrialOffer
from cohesive.protocols.robot_config import RobotConfig
from cohesive.protocols.scenario import Law, Scenario, parse_scenario, source_peak_speed
from cohesive.protocols.serial_link import Capabilities


@dataclass(frozen=True)
class Accepted:
    """A trial this robot can run."""

    scenario: Scenario
    """The offered scenario with the robot's own hardware facts."""
    law: Law
    lambdas: npt.NDArray[np.float64]
    differences: dict[str, str]


def scenario_digest(text: str) -> str:
    """Hex SHA-256 of the scenario text's UTF-8 bytes (``TrialOffer.sha256``)."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def check_offer(
    offer: TrialOffer, config: RobotConfig, capabilities: Capabilities | None = None
) -> Accepted | str:
    """The trial ``offer`` asks of the robot ``config`` describes, or why it is refused;
    ``capabilities`` are its microcontroller's, for a hardware robot whose link is up."""
    if scenario_digest(offer.scenario) != offer.sha256:
        return "scenario: its SHA-256 does not match the offer's; the text was damaged"
    source = f"trial {offer.trial}"
    try:
        scenario = parse_scenario(offer.scenario, source)
    except UserError as exc:
        return str(exc)
    if config.id not in scenario.robot_ids:
        return f"{source}: robots: {config.id} is not in it ({', '.join(scenario.robot_ids)})"
    if config.driver == "serial" and offer.clock == "lockstep":
        return "clock: a hardware robot runs in real time; lockstep is for soft robots"
    if config.driver == "sim" and offer.coupling:
        return "coupling: is for hardware robots; this one is a soft robot (driver sim)"
    if problem := limits_problem(scenario, config):
        return problem
    if capabilities is not None:
        needs = trial_needs(scenario, config.id)
        sign, scale = config.force_sign, config.force_scale
        if problem := fit_problem(config.id, capabilities, needs, sign, scale):
            return problem
    lambdas = pinned_eigenvalues(scenario)
    try:
        law = check_law(scenario.law, lambdas, scenario.dt, file_origins(source), offer.law)
    except GainError as exc:
        return str(exc)
    hardware = msgspec.structs.replace(scenario.hardware, max_speed=config.max_speed)
    own = msgspec.structs.replace(scenario, hardware=hardware)
    return Accepted(own, law, lambdas, differences(scenario, config))


def limits_problem(scenario: Scenario, config: RobotConfig) -> str:
    """Why the trial leaves the robot's own limits (speed, envelope), or ""."""
    trajectory = scenario.trajectory
    distance = math.hypot(*trajectory.step)
    speed = source_peak_speed(distance, trajectory.cutoff, scenario.dt)
    if speed > config.max_speed:
        return (
            f"trajectory: its virtual source needs {speed:.3g} m/s; this robot's max_speed is "
            f"{config.max_speed:g} m/s (robot.toml)"
        )
    workspace, envelope = scenario.workspace, config.envelope
    for axis in range(3):
        if (
            workspace.lower[axis] < envelope.lower[axis]
            or workspace.upper[axis] > envelope.upper[axis]
        ):
            return (
                f"workspace: {list(workspace.lower)} … {list(workspace.upper)} m leaves this "
                f"robot's envelope {list(envelope.lower)} … {list(envelope.upper)} m (robot.toml) "
                f"on axis {axis}"
            )
    return ""


def differences(scenario: Scenario, config: RobotConfig) -> dict[str, str]:
    """Field → how the robot's config differs from the scenario's value (the robot's wins)."""
    robot = next(r for r in scenario.robots if r.id == config.id)
    pairs = {"max_speed": (config.max_speed, scenario.hardware.max_speed)}
    if config.driver == "serial":
        pairs["force_sign"] = (config.force_sign, robot.force_sign)
        pairs["force_scale"] = (config.force_scale, robot.force_scale)
    return {
        field: f"robot.toml {own:g}, scenario {theirs:g}: the robot's own is used"
        for field, (own, theirs) in pairs.items()
        if own != theirs
    }
