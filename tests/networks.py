"""Hypothesis strategies for random robot networks, and scenario text for CLI tests."""

from __future__ import annotations

from dataclasses import dataclass

from hypothesis import strategies as st

from cohesive.protocols.scenario import Law, Robot, Scenario, Spring, Trajectory


@dataclass(frozen=True)
class RandomNetwork:
    """A connected network: springs (a, b, k̂) and leaders {index: k̂_d}."""

    n: int
    springs: list[tuple[int, int, float]]
    leaders: dict[int, float]

    def scenario(
        self, law: Law, dt: float = 0.03, step: tuple[float, float, float] = (0.0, 0.5, 0.0)
    ) -> Scenario:
        """The same network as a Scenario."""
        robots = [
            Robot(id=f"r{k}", home=(0.3 * k, 0.0, 0.0), leader_stiffness=self.leaders.get(k))
            for k in range(self.n)
        ]
        springs = [Spring(between=(f"r{a}", f"r{b}"), stiffness=k) for a, b, k in self.springs]
        trajectory = Trajectory(step=step, cutoff=0.1, duration=1.0)
        return Scenario(
            name="random", dt=dt, law=law, robots=robots, springs=springs, trajectory=trajectory
        )


stiffness = st.floats(min_value=0.5, max_value=20.0, allow_nan=False)


@st.composite
def networks(draw: st.DrawFn, max_robots: int = 8) -> RandomNetwork:
    """A random connected undirected graph: a random spanning tree plus extra edges."""
    n = draw(st.integers(min_value=1, max_value=max_robots))
    edges: dict[tuple[int, int], float] = {}
    for k in range(1, n):
        parent = draw(st.integers(min_value=0, max_value=k - 1))
        edges[(parent, k)] = draw(stiffness)
    extra = draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), max_size=n))
    for a, b in extra:
        if a != b and (min(a, b), max(a, b)) not in edges:
            edges[(min(a, b), max(a, b))] = draw(stiffness)
    leader_ids = draw(st.sets(st.integers(0, n - 1), min_size=1, max_size=max(1, n // 2 + 1)))
    leaders = {k: draw(stiffness) for k in sorted(leader_ids)}
    return RandomNetwork(n, [(a, b, k) for (a, b), k in edges.items()], leaders)
