"""A real-time trial with four agent processes tracks the simulator: D̄ within 5 % over the
same 20 s, with loop jitter and sensing age measured and reported."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.runtime import free_endpoint

PAPER = "scenarios/paper.toml"


def _json(*argv: str) -> dict[str, object]:
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", *argv, "--json"],
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.mark.slow
def test_realtime_trial_with_four_agents_tracks_the_simulator() -> None:
    trial = _json(
        "up", PAPER, "--clock", "realtime", "--duration", "20", "--listen", free_endpoint()
    )
    reference = _json("sim", PAPER, "--duration", "20")
    assert trial["agents"] == ["r1", "r2", "r3", "r4"]
    assert trial["virtual"] == []
    assert trial["clock"] == "realtime"
    assert trial["max_deformation_m"] == pytest.approx(reference["max_deformation_m"], rel=0.05)
    assert 0.0 < trial["loop_jitter_p99_ms"] < 30.0
    assert 0.0 < trial["sensing_age_p99_ms"] < 15.0
    assert trial["steps"] == reference["steps"]
