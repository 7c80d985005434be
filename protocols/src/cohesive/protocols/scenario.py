"""The scenario file (TOML): the robot network, its object, the law and the trajectory.

Units are SI throughout: positions in m, stiffnesses in N/m, gains in 1/s and m/N, times in s.
``load_scenario`` is the only way in: it rejects unknown keys, non-finite numbers, malformed
graphs, robots that no leader reaches, an empty workspace or one without home, a trajectory that
leaves the workspace or needs the virtual source faster than the robots' speed limit, and a
watchdog shorter than δt, each with a one-line ``ScenarioError`` naming the file, the field and
what is allowed. Gains are checked against the stability bounds by the twin, which owns the
eigenvalues. Every struct is frozen and forbids unknown fields, so a typo never passes
silently.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from cohesive.protocols.config_file import ConfigError as ScenarioError
from cohesive.protocols.config_file import parse_config, read_config
from cohesive.protocols.hardware import Hardware
from cohesive.protocols.names import RobotId, reserved_problem

Positive = Annotated[float, msgspec.Meta(gt=0.0)]
Vector3 = tuple[float, float, float]
LawKind = Literal["dsr", "baseline"]
_AXES = "xyz"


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
    """Where a goal may put the virtual source, and where every robot must stay: agents refuse
    goals outside it, and a robot whose law's target leaves it stops (its position envelope).
    Bounds are displacements from home, as goals are, so a robot's home plays no part."""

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
    """The robots' hardware as the emulator plays it (``cohesive emulate``); its ``max_speed``
    limits the soft and virtual robots too."""

    @property
    def robot_ids(self) -> list[str]:
        """Robot ids in file order; this order indexes every per-robot array."""
        return [robot.id for robot in self.robots]

    @property
    def steps(self) -> int:
        """Number of updates in the trajectory's duration."""
        return max(1, round(self.trajectory.duration / self.dt))


def source_peak_speed(distance: float, cutoff: float, dt: float) -> float:
    """The virtual source's largest speed [m/s] when its goal moves by ``distance`` [m] while it
    rests, for cutoff ω_c [rad/s] and period δt [s].

    From rest, Eq. 16 moves y_d by b·d in the first update, by 2b(1 − b)·d in the second and
    then by a times the previous one (b = ω_cδt/(2 + ω_cδt), a = 1 − 2b, |a| < 1). The larger
    of the first two, over δt, is the peak: the second, 4ω_c·d/(2 + ω_cδt)², while ω_cδt ≤ 2
    (the paper's 0.5 m at 0.1 rad/s: 0.0499 m/s), else the first.
    """
    b = cutoff * dt / (2.0 + cutoff * dt)
    return distance * max(b, 2.0 * b * (1.0 - b)) / dt


def load_scenario(path: str | Path) -> Scenario:
    """Read, parse and validate a scenario file. Raises ``ScenarioError``."""
    scenario = read_config(path, Scenario)
    _check(scenario, str(path))
    return scenario


def parse_scenario(text: str, source: str = "<scenario>") -> Scenario:
    """Parse and validate scenario TOML text; ``source`` names it in errors."""
    scenario = parse_config(text, Scenario, source)
    _check(scenario, source)
    return scenario


def _check(scenario: Scenario, source: str) -> None:
    """The checks that span several fields."""
    _check_graph(scenario, source)
    _check_motion(scenario, source)


def _check_motion(scenario: Scenario, source: str) -> None:
    """A workspace with room on every axis, a trajectory step inside it whose source the robots
    can follow (the launcher sends the step as the goal, and goal_problem checks the same), and
    a watchdog that outlasts one period's command."""
    workspace = scenario.workspace
    for axis, (lower, upper) in enumerate(zip(workspace.lower, workspace.upper, strict=True)):
        if lower > upper:
            raise ScenarioError(
                source,
                "workspace",
                f"lower[{axis}] = {lower:g} m is above upper[{axis}] = {upper:g} m "
                f"({_AXES[axis]} axis); each lower bound must be at most its upper bound",
            )
    if not workspace.contains((0.0, 0.0, 0.0)):
        raise ScenarioError(
            source,
            "workspace",
            f"{list(workspace.lower)} … {list(workspace.upper)} m leaves out home, where every "
            "robot starts (bounds are displacements from home); give lower ≤ 0 ≤ upper per axis",
        )
    trajectory = scenario.trajectory
    if not workspace.contains(trajectory.step):
        raise ScenarioError(
            source,
            "trajectory.step",
            f"{list(trajectory.step)} m is outside the workspace {list(workspace.lower)} … "
            f"{list(workspace.upper)} m; give a step inside it (both are displacements from home)",
        )
    distance = math.dist(trajectory.step, (0.0, 0.0, 0.0))
    speed = source_peak_speed(distance, trajectory.cutoff, scenario.dt)
    limit = scenario.hardware.max_speed
    if speed > limit:
        raise ScenarioError(
            source,
            "trajectory",
            f"the step of {distance:g} m at cutoff {trajectory.cutoff:g} rad/s needs the virtual "
            f"source to move at {speed:.3g} m/s; the robots' limit hardware.max_speed is "
            f"{limit:g} m/s: lower trajectory.cutoff or the step",
        )
    if scenario.hardware.watchdog <= scenario.dt:
        raise ScenarioError(
            source,
            "hardware.watchdog",
            f"{scenario.hardware.watchdog:g} s would stop the motors before the next command; "
            f"give more than dt = {scenario.dt:g} s (the default, 0.09 s, is three of the "
            "paper's periods)",
        )


def _check_graph(scenario: Scenario, source: str) -> None:
    """Unique ids, springs between known distinct robots, and every robot reached by a leader."""
    index_of: dict[str, int] = {}
    for index, robot in enumerate(scenario.robots):
        if reserved := reserved_problem(robot.id):
            raise ScenarioError(source, f"robots[{index}].id", f"{reserved}; choose another id")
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
            f"{'robot' if len(unreached) == 1 else 'robots'} {', '.join(unreached)} "
            f"{'is' if len(unreached) == 1 else 'are'} connected to no leader, so the pinned "
            "Laplacian is singular; join each by springs to a leader or give it a leader_stiffness",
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
    "source_peak_speed",
]
