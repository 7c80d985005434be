"""Eq. 16, the filtered step, against its closed-form solution and scipy's IIR filter."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from cohesive.agent.trajectory import TustinLowPass, filtered_step
from tests.reference import filtered_step_closed_form


@pytest.mark.parametrize(("cutoff", "dt"), [(0.1, 0.03), (2.0, 0.01), (0.5, 0.2)])
def test_filtered_step_matches_closed_form(cutoff: float, dt: float) -> None:
    step = np.array([0.3, -0.5, 0.1])
    got = filtered_step(step, cutoff, dt, 3000)
    np.testing.assert_allclose(got, filtered_step_closed_form(step, cutoff, dt, 3000), atol=1e-13)


def test_low_pass_update_matches_scipy_lfilter_for_any_target_sequence() -> None:
    rng = np.random.default_rng(3)
    target = rng.normal(size=400)
    low_pass = TustinLowPass.design(0.7, 0.05)
    ours = np.zeros_like(target)
    for m in range(1, len(target)):
        ours[m] = low_pass.update(ours[m - 1], target[m], target[m - 1])
    # The same difference equation as a transfer function (b + b z⁻¹) / (1 − a z⁻¹), run over
    # y_ds[1:] with its state holding b·y_ds[0] + a·y_d[0] (y_d[0] = 0).
    reference = np.zeros_like(target)
    reference[1:], _ = lfilter(
        [low_pass.b, low_pass.b], [1.0, -low_pass.a], target[1:], zi=[low_pass.b * target[0]]
    )
    np.testing.assert_allclose(ours, reference, atol=1e-12)


def test_paper_trajectory_reaches_the_step_in_about_four_over_cutoff() -> None:
    """The paper: y_d reaches its 50 cm final value in about 4/ω_c = 40 s."""
    y_d = filtered_step([0.0, 0.5, 0.0], 0.1, 0.03, 4000)
    reached = np.argmax(y_d[:, 1] >= 0.98 * 0.5) * 0.03
    assert 38.0 < reached < 41.0
    assert y_d[-1, 1] == pytest.approx(0.5, rel=1e-5)
