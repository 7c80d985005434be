"""The stall watch of the timing tests: a real stall (this process stopped by SIGSTOP, and
continued by a child 50 ms later) is seen and excuses a failed run; a failure with no stall is
not run again; a run that says it stalled is; the next run waits for the host to go quiet."""

from __future__ import annotations

import os
import signal
import subprocess
import threading

import pytest

from tests import stalls
from tests.stalls import StalledError, StallWatch, retried_on_stall, wait_for_quiet


def _stopped_for(seconds: float) -> None:
    """Stop this whole process for ``seconds``, as the virtual machine's host stops it."""
    subprocess.Popen(["sh", "-c", f"sleep {seconds}; kill -CONT {os.getpid()}"])
    os.kill(os.getpid(), signal.SIGSTOP)  # not catchable: every thread stops


def test_a_stopped_process_is_a_stall_and_a_quiet_one_is_not() -> None:
    with StallWatch() as quiet:
        _ = sum(range(100_000))
    with StallWatch() as stopped:
        _stopped_for(0.05)
    assert not quiet.stalled, quiet.longest
    assert stopped.stalled
    assert 0.04 <= stopped.longest <= 1.0, stopped.longest


def test_a_failure_without_a_stall_is_not_run_again() -> None:
    runs = []

    def check() -> None:
        runs.append(1)
        raise AssertionError("off")

    with pytest.raises(AssertionError, match="off"):
        retried_on_stall(check)
    assert len(runs) == 1


def test_a_failure_across_a_stall_is_run_again_a_bounded_number_of_times(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(stalls, "QUIET", 0.0)
    runs = []

    def check(passes_at: int) -> int:
        runs.append(1)
        if len(runs) < passes_at:
            _stopped_for(0.05)
            raise AssertionError("stalled")
        return len(runs)

    assert retried_on_stall(lambda: check(2)) == 2
    runs.clear()
    with pytest.raises(AssertionError, match="stalled"):
        retried_on_stall(lambda: check(10), tries=3)
    assert len(runs) == 3


def test_a_run_that_says_it_stalled_is_run_again(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(stalls, "QUIET", 0.0)
    runs = []

    def check() -> int:
        runs.append(1)
        if len(runs) == 1:
            raise StalledError("loop jitter p99 30 ms")
        return len(runs)

    assert retried_on_stall(check) == 2


def test_the_next_run_waits_for_the_host_to_go_quiet(monkeypatch: pytest.MonkeyPatch) -> None:
    """A stall in the first QUIET window starts another: two windows at least."""
    monkeypatch.setattr(stalls, "QUIET", 0.3)
    stopper = threading.Timer(0.1, _stopped_for, args=(0.05,))
    stopper.start()
    try:
        waited = wait_for_quiet()
    finally:
        stopper.join()
    assert waited >= 0.6, waited
