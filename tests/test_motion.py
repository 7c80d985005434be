"""The position-target rule (``cohesive.agent.motion``) against integrating its velocity: the
robot moves at the commanded velocity from ``since`` for ``hold`` seconds, and is still before
and after."""

from __future__ import annotations

import numpy as np
import pytest

from cohesive.agent.motion import Array, Motion

STEPS = 100_000
"""Midpoint-rule steps over the integration span."""


def _integrated(
    origin: Array, velocity: Array, since: float, hold: float, at: float
) -> tuple[Array, float]:
    """origin + ∫ v(t) dt up to ``at``, v piecewise constant: ``velocity`` on [since, since +
    hold), zero elsewhere; and the integration step [s]."""
    start = min(since, at) - 1.0
    edges = np.linspace(start, at, STEPS + 1)
    middles = 0.5 * (edges[1:] + edges[:-1])
    moving = (middles >= since) & (middles < since + max(hold, 0.0))
    step = (at - start) / STEPS
    return origin + velocity * (np.count_nonzero(moving) * step), step


ORIGIN = np.array([0.3, -1.2, 0.05])
VELOCITY = np.array([0.2, 0.1, -0.4])
SINCE, HOLD = 2.0, 0.75


@pytest.mark.parametrize(
    ("since", "hold", "at"),
    [
        (SINCE, HOLD, SINCE - 0.5),  # before the command: at its origin
        (SINCE, HOLD, SINCE),  # as it goes out
        (SINCE, HOLD, SINCE + 0.3),  # under way
        (SINCE, HOLD, SINCE + HOLD),  # arriving
        (SINCE, HOLD, SINCE + HOLD + 2.0),  # holding after it
        (SINCE, 0.0, SINCE + 1.0),  # zero hold: never moves
        (SINCE, -0.2, SINCE + 1.0),  # the command ended before since: never moves
    ],
)
def test_one_robot_moves_as_its_velocity_integrates(since: float, hold: float, at: float) -> None:
    expected, step = _integrated(ORIGIN, VELOCITY, since, hold, at)
    got = Motion(ORIGIN, VELOCITY, since, hold).at(at)
    assert got.shape == (3,)
    np.testing.assert_allclose(got, expected, rtol=0.0, atol=2 * step * np.abs(VELOCITY).max())


def test_a_block_of_robots_each_follows_its_own_since_and_hold() -> None:
    rng = np.random.default_rng(7)
    n, at = 6, 5.0
    origin = rng.normal(size=(n, 3))
    velocity = rng.normal(size=(n, 3))
    since = np.array([6.0, 4.0, 4.5, 1.0, 4.9, 3.0])  # before, during, during, after, ...
    hold = np.array([1.0, 2.0, 0.2, 3.0, 0.0, 0.5])
    got = Motion(origin, velocity, since, hold).at(at)
    assert got.shape == (n, 3)
    for k in range(n):
        expected, step = _integrated(origin[k], velocity[k], since[k], hold[k], at)
        np.testing.assert_allclose(
            got[k], expected, rtol=0.0, atol=2 * step * np.abs(velocity[k]).max()
        )
