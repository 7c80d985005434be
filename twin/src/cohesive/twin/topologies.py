"""Scenarios built in code for common networks: chains, rings and grids of equal springs.

For tests, benchmarks and large networks that no one writes by hand. Robots are spaced
``spacing`` metres apart along x (and y for grids); the first robot leads unless told otherwise.
"""

from __future__ import annotations

from collections.abc import Sequence

from cohesive.protocols.scenario import Law, Robot, Scenario, Spring, Trajectory

PAPER_TRAJECTORY = Trajectory(step=(0.0, 0.5, 0.0), cutoff=0.1, duration=120.0)
"""The paper's 50 cm move along y, filtered at ω_c = 0.1 rad/s, for 120 s."""


def _scenario(
    name: str,
    homes: Sequence[tuple[float, float, float]],
    pairs: Sequence[tuple[int, int]],
    stiffness: float,
    leaders: Sequence[int],
    law: Law,
    dt: float,
    trajectory: Trajectory,
) -> Scenario:
    lead = set(leaders)
    robots = [
        Robot(id=f"r{k + 1}", home=home, leader_stiffness=stiffness if k in lead else None)
        for k, home in enumerate(homes)
    ]
    springs = [Spring(between=(f"r{a + 1}", f"r{b + 1}"), stiffness=stiffness) for a, b in pairs]
    return Scenario(
        name=name, dt=dt, law=law, robots=robots, springs=springs, trajectory=trajectory
    )


def chain(
    n: int,
    *,
    stiffness: float = 5.0,
    spacing: float = 0.3,
    leaders: Sequence[int] = (0,),
    law: Law | None = None,
    dt: float = 0.03,
    trajectory: Trajectory = PAPER_TRAJECTORY,
) -> Scenario:
    """n robots in a line, neighbours joined by springs of ``stiffness`` [N/m]."""
    homes = [(k * spacing, 0.0, 0.0) for k in range(n)]
    pairs = [(k, k + 1) for k in range(n - 1)]
    return _scenario(f"chain-{n}", homes, pairs, stiffness, leaders, law or Law(), dt, trajectory)


def ring(
    n: int,
    *,
    stiffness: float = 5.0,
    spacing: float = 0.3,
    leaders: Sequence[int] = (0,),
    law: Law | None = None,
    dt: float = 0.03,
    trajectory: Trajectory = PAPER_TRAJECTORY,
) -> Scenario:
    """A chain of n ≥ 3 robots closed into a loop."""
    base = chain(
        n,
        stiffness=stiffness,
        spacing=spacing,
        leaders=leaders,
        law=law,
        dt=dt,
        trajectory=trajectory,
    )
    closing = Spring(between=(f"r{n}", "r1"), stiffness=stiffness)
    return Scenario(
        name=f"ring-{n}",
        dt=dt,
        law=base.law,
        robots=base.robots,
        springs=[*base.springs, closing],
        trajectory=trajectory,
    )


def grid(
    rows: int,
    cols: int,
    *,
    stiffness: float = 5.0,
    spacing: float = 0.3,
    leaders: Sequence[int] = (0,),
    law: Law | None = None,
    dt: float = 0.03,
    trajectory: Trajectory = PAPER_TRAJECTORY,
) -> Scenario:
    """rows × cols robots, each joined to its right and lower neighbours; row-major ids."""
    homes = [(c * spacing, r * spacing, 0.0) for r in range(rows) for c in range(cols)]
    pairs = [(r * cols + c, r * cols + c + 1) for r in range(rows) for c in range(cols - 1)]
    pairs += [(r * cols + c, (r + 1) * cols + c) for r in range(rows - 1) for c in range(cols)]
    return _scenario(
        f"grid-{rows}x{cols}", homes, pairs, stiffness, leaders, law or Law(), dt, trajectory
    )
