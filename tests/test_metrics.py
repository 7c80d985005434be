"""Deformation (Eq. 9 in 3-D) and force magnitudes against brute force."""

from __future__ import annotations

import numpy as np
import pytest

from cohesive.twin.metrics import deformation, largest_norm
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
