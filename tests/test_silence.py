"""`cohesive up` in real time counts a robot lost when its health has been silent for
HEALTH_SILENCE while the twin's snapshots of as long came; a stall of the launcher's process or
of its host, which holds back the snapshots too, loses no robot."""

from __future__ import annotations

from cohesive.protocols.messages import Snapshot
from cohesive.twin.launcher import HEALTH_SILENCE, Observed, silent

DT = 0.03


def _observed(snapshots: int, heard: dict[str, tuple[float, int]]) -> Observed:
    """``snapshots`` snapshots seen, and each robot's latest health at (time [s], snapshots
    seen then)."""
    observed = Observed()
    blank = Snapshot(
        step=0, time=0.0, positions=b"", forces=b"", deformation=0.0, source=(0.0, 0.0, 0.0)
    )
    observed.snapshots = dict.fromkeys(range(snapshots), blank)
    observed.heard = {rid: at for rid, (at, _) in heard.items()}
    observed.heard_after = {rid: count for rid, (_, count) in heard.items()}
    return observed


def test_a_robot_silent_while_the_twin_runs_on_is_lost() -> None:
    now = 100.0
    running = round(3.0 / DT)  # 3 s of snapshots since r1's last health
    observed = _observed(1000, {"r1": (now - 3.0, 1000 - running), "r2": (now - 0.5, 990)})
    assert silent(observed, now, DT) == ["r1"]


def test_a_stall_that_held_back_the_snapshots_too_loses_no_robot() -> None:
    now = 100.0
    observed = _observed(1000, {"r1": (now - 3.0, 995), "r2": (now - 3.0, 990)})
    assert silent(observed, now, DT) == []


def test_the_silence_must_last_in_time_as_well() -> None:
    now = 100.0
    observed = _observed(1000, {"r1": (now - HEALTH_SILENCE / 2, 0)})
    assert silent(observed, now, DT) == []
