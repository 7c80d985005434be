"""Scenarios built in code for common networks: chains, rings and grids of equal springs.

For tests, benchmarks and large networks that no one writes by hand. Robots are spaced
``Options.spacing`` metres apart along x (and y for grids); the first robot leads by default.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from cohesive.protocols.scenario import Law, Robot, Scenario, Spring, Trajectory

PAPER_TRAJECTORY = Trajectory(step=(0.0, 0.5, 0.0), cutoff=0.1, duration=120.0)
"""The paper's 50 cm move along y, filtered at ω_c = 0.1 rad/s, for 120 s."""


@dataclass(frozen=True)
class Options:
    """What every built network shares."""

    stiffness: float = 5.0
    """Every spring's and every leader's stiffness [N/m] (the paper's 0.05 N/cm)."""
    spacing: float = 0.3
    """Distance between neighbouring homes [m]."""
    leaders: Sequence[int] = (0,)
    """Indices of the leading robots, in id order (r1 is index 0)."""
    law: Law = field(default_factory=Law)
    dt: float = 0.03
    """Update period δt [s]."""
    trajectory: Trajectory = PAPER_TRAJECTORY


def _scenario(
    name: str,
    homes: Sequence[tuple[float, float, float]],
    pairs: Sequence[tuple[int, int]],
    options: Options,
) -> Scenario:
    lead = set(options.leaders)
    k = options.stiffness
    robots = [
        Robot(id=f"r{i + 1}", home=home, leader_stiffness=k if i in lead else None)
        for i, home in enumerate(homes)
    ]
    springs = [Spring(between=(f"r{a + 1}", f"r{b + 1}"), stiffness=k) for a, b in pairs]
    return Scenario(
        name=name,
        dt=options.dt,
        law=options.law,
        robots=robots,
        springs=springs,
        trajectory=options.trajectory,
    )


def chain(n: int, options: Options = Options()) -> Scenario:
    """n robots in a line, neighbours joined by springs."""
    homes = [(i * options.spacing, 0.0, 0.0) for i in range(n)]
    return _scenario(f"chain-{n}", homes, [(i, i + 1) for i in range(n - 1)], options)


def ring(n: int, options: Options = Options()) -> Scenario:
    """A chain of n ≥ 3 robots closed into a loop."""
    homes = [(i * options.spacing, 0.0, 0.0) for i in range(n)]
    return _scenario(f"ring-{n}", homes, [(i, (i + 1) % n) for i in range(n)], options)


def grid(rows: int, cols: int, options: Options = Options()) -> Scenario:
    """rows × cols robots, each joined to its right and lower neighbours; row-major ids."""
    s = options.spacing
    homes = [(c * s, r * s, 0.0) for r in range(rows) for c in range(cols)]
    pairs = [(r * cols + c, r * cols + c + 1) for r in range(rows) for c in range(cols - 1)]
    pairs += [(r * cols + c, (r + 1) * cols + c) for r in range(rows - 1) for c in range(cols)]
    return _scenario(f"grid-{rows}x{cols}", homes, pairs, options)
