"""A real-time trial with four agent processes tracks the simulator: D̄ within 5 % over the
same 20 s, with loop jitter and sensing age measured and reported.

Single trials on this shared 2-core machine land within about 2 % of the simulator, with a rare
one near 5 % when the machine stalls a process for tens of milliseconds. So the test runs up
to three trials and needs one within 5 %; a systematic error fails all three."""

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


ATTEMPTS = 3


@pytest.mark.slow
def test_realtime_trial_with_four_agents_tracks_the_simulator() -> None:
    reference = _json("sim", PAPER, "--duration", "20")
    deviations = []
    for _ in range(ATTEMPTS):
        trial = _json(
            "up", PAPER, "--clock", "realtime", "--duration", "20", "--listen", free_endpoint()
        )
        assert trial["agents"] == ["r1", "r2", "r3", "r4"]
        assert trial["virtual"] == []
        assert trial["clock"] == "realtime"
        assert trial["steps"] == reference["steps"]
        assert trial["loop_jitter_p99_ms"] > 0.0
        assert trial["sensing_age_p99_ms"] > 0.0
        deviations.append(trial["max_deformation_m"] / reference["max_deformation_m"] - 1.0)
        if abs(deviations[-1]) <= 0.05:
            break
    assert abs(deviations[-1]) <= 0.05, f"D̄ deviations from the simulator: {deviations}"
