"""`cohesive up` in real time counts a robot lost when its health has been silent for
HEALTH_SILENCE of the launcher's awake time; a stall of the launcher's process or of its host,
which holds back the robots' health too, counts as AWAKE_STEP at most, and loses no robot."""

from __future__ import annotations

import numpy as np

from cohesive.twin.launcher import AWAKE_STEP, HEALTH_SILENCE, Observed, look

LOOK = 0.05
"""Seconds between the launcher's looks while a trial runs."""


def _looking(observed: Observed, since: float, until: float) -> list[str]:
    """Look every LOOK s from ``since`` to ``until`` [s]; the robots silent at the last look."""
    silent: list[str] = []
    for now in np.arange(since, until + LOOK / 2, LOOK):
        silent = look(observed, float(now))
    return silent


def _heard(observed: Observed, *robots: str) -> None:
    observed.heard_awake.update(dict.fromkeys(robots, observed.awake))


def test_a_robot_silent_while_the_launcher_looks_on_is_lost() -> None:
    observed = Observed()
    _looking(observed, 0.0, 1.0)
    _heard(observed, "r1", "r2")
    for second in range(1, 4):  # r2 keeps reporting, r1 has gone
        _looking(observed, second, second + 1.0)
        _heard(observed, "r2")
    assert _looking(observed, 4.0, 4.2) == ["r1"]


def test_a_stall_of_the_launcher_loses_no_robot() -> None:
    observed = Observed()
    _looking(observed, 0.0, 1.0)
    _heard(observed, "r1")
    assert _looking(observed, 1.5, 1.6) == []
    assert look(observed, 1.6 + 10.0) == []  # ten seconds without a look: a stall
    assert observed.awake == AWAKE_STEP + 1.6


def test_the_silence_is_counted_from_the_latest_report() -> None:
    observed = Observed()
    _heard(observed, "r1")
    assert _looking(observed, 0.0, HEALTH_SILENCE - 0.2) == []
    assert _looking(observed, HEALTH_SILENCE, HEALTH_SILENCE + 0.3) == ["r1"]
