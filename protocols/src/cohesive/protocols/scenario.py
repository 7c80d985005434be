"""The scenario file (TOML): the robot network, its object, the law and the trajectory.

Units are SI throughout: positions in m, stiffnesses in N/m, gains in 1/s and m/N, times in s.
``load_scenario`` is the only way in: it rejects unknown keys, non-finite numbers, malformed
graphs and robots that no leader reaches, each with a one-line ``ScenarioError`` naming the file,
the field and what is allowed. Gains are checked against the stability bounds by the twin, which
owns the eigenvalues. Every struct is frozen and forbids unknown fields, so a typo never passes
silently.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import msgspec

from cohesive.protocols.config_file import ConfigError as ScenarioError
from cohesive.protocols.config_file import parse_config, read_config
from cohesive.protocols.hardware import Hardware

Positive = Annotated[float, msgspec.Meta(gt=0.0)]
Vector3 = tuple[float, float, float]
LawKind = Literal["dsr", "baseline"]
RobotId = Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z0-9_-]{1,64}$")]


class Law(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Which update law every robot runs, with its gains. A gain is needed only by its law."""

    kind: LawKind = "dsr"
    """"dsr" is the cohesive DSR law (paper Eq. 13/14); "baseline" is Eq. 1/4."""
    alpha: Positive | None = None
    """α [1/s]: sets the DSR settling time, T_s ≈ 4/α."""
    beta: Positive | None = None
    """β [m/N]: scales the DSR self-reinforcement; best near 2/(λ_min + λ_max)."""
    gamma: Positive | None = None
    """γ [m/N]: the baseline update gain; stable below 2/λ_max (Eq. 6)."""
    delay_steps: Annotated[int, msgspec.Meta(ge=1, le=1000)] = 1
    """N in the DSR delay τ = N·δt (paper Remark 3); 1 is the paper's choice."""


class Robot(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """One robot holding the object."""

    id: RobotId
    """Unique name; letters, digits, '-' and '_' so that it can appear in network keys."""
    home: Vector3 = (0.0, 0.0, 0.0)
    """Position where the object is undeformed [m; world frame]; displacements start here."""
    leader_stiffness: Positive | None = None
    """k̂_{k,d} [N/m], the virtual spring to the source; set only for leaders."""
    force_sign: Literal[1, -1] = 1
    """Hardware: +1 when the sensor reads the object's force f_k as positive along the world
    axes, −1 when it is mounted the other way round."""
    force_scale: Positive = 1.0
    """Hardware: newtons per unit of the raw sensor reading (1 when the MCU reports newtons)."""


class Spring(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """The object's effective stiffness between two robots (paper Eq. 3)."""

    between: tuple[RobotId, RobotId]
    """The two robots' ids."""
    stiffness: Positive
    """k̂_{k,j} [N/m]."""


class Trajectory(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """The virtual source's motion: a step filtered by a first-order Tustin low-pass (Eq. 16)."""

    kind: Literal["filtered_step"] = "filtered_step"
    """The only kind so far: Eq. 16."""
    step: Vector3
    """Displacement of the virtual source [m; world frame]."""
    cutoff: Positive
    """ω_c [rad/s]; the source reaches the step in about 4/ω_c seconds."""
    duration: Positive
    """Length of the run [s]."""


class Workspace(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Where a goal may put the virtual source; agents refuse goals outside it."""

    lower: Vector3 = (-10.0, -10.0, -10.0)
    """Smallest displacement per axis [m; world frame]."""
    upper: Vector3 = (10.0, 10.0, 10.0)
    """Largest displacement per axis [m; world frame]."""

    def contains(self, point: Vector3) -> bool:
        """Whether ``point`` [m] lies inside, bounds included."""
        return all(lo <= x <= hi for lo, x, hi in zip(self.lower, point, self.upper, strict=True))


class Scenario(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A whole trial: network, object, law and trajectory."""

    name: Annotated[str, msgspec.Meta(min_length=1)]
    """Human-readable name, shown in reports."""
    dt: Positive
    """δt [s], the update period of every robot."""
    law: Law
    robots: Annotated[list[Robot], msgspec.Meta(min_length=1)]
    springs: list[Spring] = msgspec.field(default_factory=list)
    trajectory: Trajectory
    workspace: Workspace = Workspace()
    hardware: Hardware = Hardware()
    """The robots' hardware as the emulator plays it (``cohesive emulate``)."""

    @property
    def robot_ids(self) -> list[str]:
        """Robot ids in file order; this order indexes every per-robot array."""
        return [robot.id for robot in self.robots]

    @property
    def steps(self) -> int:
        """Number of updates in the trajectory's duration."""
        return max(1, round(self.trajectory.duration / self.dt))


def load_scenario(path: str | Path) -> Scenario:
    """Read, parse and validate a scenario file. Raises ``ScenarioError``."""
    scenario = read_config(path, Scenario)
    _check_graph(scenario, str(path))
    return scenario


def parse_scenario(text: str, source: str = "<scenario>") -> Scenario:
    """Parse and validate scenario TOML text; ``source`` names it in errors."""
    scenario = parse_config(text, Scenario, source)
    _check_graph(scenario, source)
    return scenario


def _check_graph(scenario: Scenario, source: str) -> None:
    """Unique ids, springs between known distinct robots, and every robot reached by a leader."""
    index_of: dict[str, int] = {}
    for index, robot in enumerate(scenario.robots):
        if robot.id in index_of:
            raise ScenarioError(
                source,
                f"robots[{index}].id",
                f"duplicate id {robot.id!r} (first at robots[{index_of[robot.id]}]); "
                "ids must be unique",
            )
        index_of[robot.id] = index
    neighbours: dict[str, set[str]] = {robot_id: set() for robot_id in index_of}
    first_spring: dict[frozenset[str], int] = {}
    for index, spring in enumerate(scenario.springs):
        field = f"springs[{index}].between"
        for end in spring.between:
            if end not in index_of:
                raise ScenarioError(
                    source, field, f"unknown robot {end!r}; known robots: {', '.join(index_of)}"
                )
        a, b = spring.between
        if a == b:
            raise ScenarioError(source, field, f"joins {a!r} to itself; give two different robots")
        pair = frozenset(spring.between)
        if pair in first_spring:
            raise ScenarioError(
                source,
                field,
                f"{a!r} and {b!r} are already joined by springs[{first_spring[pair]}]; "
                "give one spring per pair with the combined stiffness",
            )
        first_spring[pair] = index
        neighbours[a].add(b)
        neighbours[b].add(a)
    leaders = [robot.id for robot in scenario.robots if robot.leader_stiffness is not None]
    if not leaders:
        raise ScenarioError(
            source, "robots", "no leader; give at least one robot a leader_stiffness > 0 [N/m]"
        )
    reached = set(leaders)
    frontier = list(leaders)
    while frontier:
        for other in neighbours[frontier.pop()] - reached:
            reached.add(other)
            frontier.append(other)
    unreached = [robot_id for robot_id in index_of if robot_id not in reached]
    if unreached:
        raise ScenarioError(
            source,
            "springs",
            f"robots {', '.join(unreached)} are connected to no leader, so the pinned Laplacian "
            "is singular; join them by springs to a leader or give one a leader_stiffness",
        )


__all__ = [
    "Hardware",
    "Law",
    "LawKind",
    "Robot",
    "Scenario",
    "ScenarioError",
    "Spring",
    "Trajectory",
    "Workspace",
    "load_scenario",
    "parse_scenario",
]
