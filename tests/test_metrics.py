"""Deformation (Eq. 9 in 3-D) and force magnitudes against brute force."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cohesive.twin.metrics import TrialMetrics, deformation, largest_norm
from tests.reference import pairwise_deformation


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("shape", ["3d", "plane", "line", "two-axis line", "one point"])
def test_deformation_equals_brute_force(seed: int, shape: str) -> None:
    rng = np.random.default_rng(seed)
    n = 40
    if shape == "3d":
        points = rng.normal(size=(n, 3))
    elif shape == "plane":
        points = np.column_stack([rng.normal(size=(n, 2)), np.full(n, 0.7)])
    elif shape == "line":
        points = np.column_stack([np.zeros(n), rng.normal(size=n), np.zeros(n)])
    elif shape == "two-axis line":
        points = np.outer(rng.normal(size=n), [0.6, 0.0, -0.8]) + np.array([1.0, 2.0, 3.0])
    else:
        points = np.tile([0.1, 0.2, 0.3], (n, 1))
    assert deformation(points) == pytest.approx(pairwise_deformation(points), rel=1e-12, abs=1e-15)


def test_one_axis_deformation_is_max_minus_min() -> None:
    y = np.array([0.3, -0.1, 0.25, 0.0])
    assert deformation(y) == pytest.approx(0.4)
    assert deformation(np.column_stack([np.zeros(4), y, np.zeros(4)])) == pytest.approx(0.4)


def test_largest_norm_is_the_largest_row_length() -> None:
    forces = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, -6.0], [1.0, 1.0, 1.0]])
    assert largest_norm(forces) == pytest.approx(6.0)
    assert largest_norm(np.array([0.2, -0.9])) == pytest.approx(0.9)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    st.integers(min_value=1, max_value=5),
    st.integers(min_value=1, max_value=40),
    st.integers(min_value=1, max_value=4),
    st.sampled_from(["line", "plane", "space"]),
    st.integers(min_value=0, max_value=2**31),
)
def test_steps_taken_a_block_at_a_time_give_what_one_at_a_time_gives(
    robots: int, steps: int, span: int, shape: str, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    positions = rng.normal(size=(steps, robots, 3))
    if shape == "line":
        positions[:, :, [0, 2]] = 0.0
    elif shape == "plane":
        positions[:, :, 2] = 0.0
    if steps > 2:
        positions[steps // 2, 0, 1] = np.nan  # a diverged sample
    forces = rng.normal(size=(steps, robots, 3))
    target = np.array([0.0, 0.5, 0.0])
    one, blocks = TrialMetrics(target, 0.03, steps, span), TrialMetrics(target, 0.03, steps, span)
    for y, f in zip(positions, forces, strict=True):
        one.observe(y, f)
    cuts = sorted(rng.choice(np.arange(1, steps + 1), size=min(3, steps), replace=False))
    for start, end in zip([0, *cuts[:-1]], cuts, strict=True):
        blocks.observe_steps(positions[start:end], forces[start:end])
    blocks.observe_steps(positions[cuts[-1] :], forces[cuts[-1] :])
    np.testing.assert_array_equal(blocks.deformation, one.deformation)
    np.testing.assert_array_equal(blocks.largest_force, one.largest_force)
    assert (blocks.settling_time, blocks.count) == (one.settling_time, one.count)
    for name in ("max_deformation", "max_force", "max_speed"):
        assert getattr(blocks, name) == pytest.approx(getattr(one, name), rel=1e-15, nan_ok=True)
