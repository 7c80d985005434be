"""Stiffness calibration by the paper's procedure (Sec. IV-A), generalised to any tree.

Moving robot i alone by y_i makes its own sensor read f_i = y_i Σ_j k_ij: the sum of its
springs' stiffnesses. On a chain the paper peels these sums from the end (k̂₁₂ = f₁/y₁,
k̂₂₃ = f₂/y₂ − k̂₁₂, …); on a tree the same peeling works from the leaves inward, each robot
contributing the one spring of its not yet known. A cycle leaves more springs than sums, so a
network with one cannot be identified this way. Pure: no ports, no clock.
"""

from __future__ import annotations

from dataclasses import dataclass

from cohesive.protocols.errors import UserError
from cohesive.protocols.scenario import Scenario

Pair = frozenset[str]


class CalibrationError(UserError):
    """The network cannot be identified, or a measurement is unusable."""


@dataclass(frozen=True)
class Step:
    """Move ``robot`` and read its force; its unknown spring is the one to ``towards``."""

    robot: str
    towards: str


def identification_order(scenario: Scenario) -> list[Step]:
    """The robots to move, leaves first, each identifying one spring. CalibrationError when the
    springs contain a cycle, naming it."""
    neighbours: dict[str, set[str]] = {rid: set() for rid in scenario.robot_ids}
    for spring in scenario.springs:
        a, b = spring.between
        neighbours[a].add(b)
        neighbours[b].add(a)
    remaining = {rid: set(others) for rid, others in neighbours.items()}
    order: list[Step] = []
    leaves = [rid for rid in scenario.robot_ids if len(remaining[rid]) == 1]
    while leaves:
        leaf = leaves.pop(0)
        if len(remaining[leaf]) != 1:
            continue
        (other,) = remaining[leaf]
        order.append(Step(leaf, other))
        remaining[leaf].clear()
        remaining[other].discard(leaf)
        if len(remaining[other]) == 1:
            leaves.append(other)
    if len(order) < len(scenario.springs):
        cycle = sorted(rid for rid, others in remaining.items() if others)
        raise CalibrationError(
            f"{scenario.name}: the springs among {', '.join(cycle)} form a cycle; moving one "
            "robot at a time measures only each robot's sum of stiffnesses, which identifies a "
            "tree (a chain, a star) but not a network with cycles"
        )
    return order


def stiffnesses(order: list[Step], sums: dict[str, float]) -> dict[Pair, float]:
    """Each spring's k̂ [N/m] from the measured sums Σ_j k_ij [N/m] of the robots in ``order``."""
    known: dict[Pair, float] = {}
    for step in order:
        others = sum(k for pair, k in known.items() if step.robot in pair)
        known[frozenset((step.robot, step.towards))] = sums[step.robot] - others
    return known
