"""Clocks the loops are given, never create: the real monotonic clock and a fake for tests.

Modelled on trio's injectable Clock and MockClock. Times are seconds on a monotonic scale.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """A monotonic time source a loop can sleep on."""

    def now(self) -> float:
        """Current time [s]."""
        ...

    def sleep_until(self, deadline: float) -> None:
        """Return at ``deadline`` [s] or at once if it has passed."""
        ...


class MonotonicClock:
    """The process's monotonic clock (``time.monotonic``)."""

    def now(self) -> float:
        """Current time [s]."""
        return time.monotonic()

    def sleep_until(self, deadline: float) -> None:
        """Sleep until ``deadline`` [s]."""
        delay = deadline - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)


class FakeClock:
    """A clock that moves only when told to (or when slept on); for tests and lockstep."""

    def __init__(self, start: float = 0.0) -> None:
        self._now = start

    def now(self) -> float:
        """Current fake time [s]."""
        return self._now

    def set(self, when: float) -> None:
        """Jump to ``when`` [s] (never backwards)."""
        self._now = max(self._now, when)

    def advance(self, seconds: float) -> None:
        """Move forward by ``seconds``."""
        self._now += seconds

    def sleep_until(self, deadline: float) -> None:
        """Jump to ``deadline`` at once."""
        self.set(deadline)
