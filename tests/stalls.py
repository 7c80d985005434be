"""The host's stalls, as a thread of the test process sees them, and timing checks run again
when one spoiled them.

The virtual machines these tests run on lose their CPUs to their host for tens of ms at a time
(steal time, in spells). Every process stops then, this one too: a thread that sleeps 1 ms at a
time and finds it woke ``STALL_GAP`` late saw a stall. A timing check that fails while no stall
was seen fails the test at once; one that fails across a stall is run again, a bounded number
of times.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

STALL_GAP = 0.010
"""Seconds a 1 ms sleep of the watching thread may overrun before it counts as a stall of the
host: a third of the paper's δt, and twice Python's thread switch interval (5 ms), so that
another thread holding the GIL is not taken for the host."""
TICK = 0.001
"""Seconds the watching thread sleeps between looks at the clock."""
WATCH_PRIORITY = 30
"""SCHED_FIFO priority of the watching thread, above the trials' (tests.runtime.RT_PRIORITY),
so that only the host, not this machine's own processes, delays it (ignored without the right)."""
TRIES = 6
"""Runs of a timing check at most, when each failed across a stall."""
QUIET = 5.0
"""Seconds the host must go without a stall before a stalled run is followed by the next: its
stalls come in spells (full suites here saw four trials in a row stalled at 25–29 ms, then
none; a lab run, six in a row at 54–515 ms)."""
QUIET_WAIT = 60.0
"""The longest wait for that quiet [s]; the next run starts then anyway."""

Result = TypeVar("Result")


class StalledError(AssertionError):
    """A run that found by its own measure (its agents' loop jitter, say) that it was stalled:
    ``retried_on_stall`` runs it again, as one that failed across a stall of the host."""


class StallWatch:
    """A context in which a daemon thread measures the longest stall of the host [s]
    (``longest``, read from any thread)."""

    def __init__(self) -> None:
        self.longest = 0.0
        self._done = threading.Event()
        self._watching = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="stall-watch", daemon=True)

    def __enter__(self) -> StallWatch:
        self._thread.start()
        self._watching.wait()
        return self

    def __exit__(self, *exc: object) -> None:
        self._done.set()
        self._thread.join()

    @property
    def stalled(self) -> bool:
        """Whether a stall longer than STALL_GAP was seen."""
        return self.longest > STALL_GAP

    def _watch(self) -> None:
        with contextlib.suppress(OSError):  # without the right, a busy process looks like a stall
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(WATCH_PRIORITY))
        last = time.monotonic()
        self._watching.set()
        while True:
            done = self._done.wait(TICK)
            now = time.monotonic()  # also at the end: the last stall may be what ended the run
            self.longest = max(self.longest, now - last - TICK)
            if done:
                return
            last = now


def retried_on_stall(check: Callable[[], Result], tries: int = TRIES) -> Result:
    """``check()``'s result; its AssertionError when it failed with no stall seen (of the host,
    or a ``StalledError``), or when each of ``tries`` runs failed across one (then naming the
    stalls)."""
    stalls: list[float] = []
    while True:
        with StallWatch() as watch:  # judged once it ended: a stall may have ended the run
            try:
                return check()
            except AssertionError as exc:
                failure = exc
        stalls.append(round(1e3 * watch.longest, 1))
        stalled = watch.stalled or isinstance(failure, StalledError)
        if not stalled or len(stalls) == tries:
            if len(stalls) > 1:
                print(f"failed runs, the host's longest stall in each [ms]: {stalls}")
            raise failure
        wait_for_quiet()  # bounded: tries - 1 waits at most


def wait_for_quiet() -> float:
    """Wait until the host has gone QUIET s without a stall, QUIET_WAIT s at most; the seconds
    waited."""
    began = time.monotonic()
    while (left := began + QUIET_WAIT - time.monotonic()) > 0:  # bounded by QUIET_WAIT
        with StallWatch() as watch:
            time.sleep(min(QUIET, left))
        if not watch.stalled:
            break
    return time.monotonic() - began


def stall_retried(test: Callable[..., None]) -> Callable[..., None]:
    """``test`` run by ``retried_on_stall``, each run with a fresh folder of its own inside its
    ``tmp_path`` fixture, when it takes one."""

    @functools.wraps(test)
    def run(*args: object, **kwargs: object) -> None:
        runs = itertools.count()

        def once() -> None:
            fresh = dict(kwargs)
            if isinstance(given := kwargs.get("tmp_path"), Path):
                fresh["tmp_path"] = folder = given / f"run{next(runs)}"
                folder.mkdir()
            test(*args, **fresh)

        retried_on_stall(once)

    return run
