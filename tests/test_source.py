"""The virtual source y_d that a trial reports follows Eq. 16 whoever simulates the leaders: the
twin computes it even when every leader is an agent process (the default, and the demo's)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cohesive.protocols.scenario import load_scenario
from cohesive.twin.launcher import Plan
from cohesive.viewer.recorded import read_recording
from cohesive.viewer.report import analyse
from tests.conftest import PAPER
from tests.recording import record_trial

STEPS = 100
"""`up --duration 3` at δt = 0.03 s: snapshots 0…100."""


def tustin_source(step: float, cutoff: float, dt: float, samples: int) -> np.ndarray:
    """Eq. 16 written out: y_d[m] = a y_d[m−1] + b (y_ds[m] + y_ds[m−1]), y_ds[m] = step for
    m > 0 and 0 at m = 0."""
    a = (2.0 - cutoff * dt) / (2.0 + cutoff * dt)
    b = cutoff * dt / (2.0 + cutoff * dt)
    command = np.full(samples, step)
    command[0] = 0.0
    out = np.zeros(samples)
    for m in range(1, samples):
        out[m] = a * out[m - 1] + b * (command[m] + command[m - 1])
    return out


@pytest.mark.slow
@pytest.mark.parametrize("agents", ["all", "none"])
def test_the_reported_source_is_eq_16_with_agents_or_virtual_leaders(
    tmp_path: Path, agents: str
) -> None:
    scenario = load_scenario(PAPER)
    ids = scenario.robot_ids if agents == "all" else []
    plan = Plan(str(PAPER), scenario, ids, "lockstep", "dsr", STEPS * scenario.dt)
    out = tmp_path / f"{agents}.mcap"
    _, code, lines = record_trial(plan, out, f"src{agents}", "--scenario", str(PAPER))
    assert code == 0, lines

    report = analyse(read_recording(out))
    along_y = scenario.trajectory.step[1]
    expected = tustin_source(along_y, scenario.trajectory.cutoff, scenario.dt, STEPS + 1)
    assert report.first_step == 0
    np.testing.assert_allclose(report.series.source, expected, rtol=1e-12, atol=1e-15)
    assert report.series.source[-1] > 0.1  # it moves: 0.129 m at step 99 of the paper
