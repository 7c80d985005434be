"""The replay clock: a position on the trial's time axis that runs at a chosen speed while
playing, stops at the end, and jumps when scrubbed.

Thread-safe: GUI callbacks play, pause, seek and change speed while the loop thread reads.
The wall clock is injected (``time.monotonic`` by default) so tests can drive it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

SPEEDS = (0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0)
"""Playback speeds offered (trial seconds per wall second)."""


class Playback:
    """Position [s of trial time] in ``span``; starts at its beginning, playing at 1×."""

    def __init__(
        self,
        span: tuple[float, float],
        clock: Callable[[], float] = time.monotonic,
        playing: bool = True,
    ) -> None:
        self.span = span
        self._clock = clock
        self._lock = threading.Lock()
        self._anchor = span[0]
        """Position when the wall clock read ``_since``."""
        self._since = clock()
        self._speed = 1.0
        self._playing = playing
        self.seeks = 0
        """Counts jumps (a scrub or a restart at the end), so a reader knows to re-read."""

    def _position(self, now: float) -> float:
        """Caller holds the lock."""
        if not self._playing:
            return self._anchor
        position = self._anchor + (now - self._since) * self._speed
        if position >= self.span[1]:
            self._anchor, self._since, self._playing = self.span[1], now, False
            return self.span[1]
        return position

    def _rebase(self) -> float:
        """Fix the anchor at the current position; caller holds the lock."""
        now = self._clock()
        self._anchor, self._since = self._position(now), now
        return now

    def state(self) -> tuple[float, bool, float]:
        """(position [s], playing, speed) now."""
        with self._lock:
            return self._position(self._clock()), self._playing, self._speed

    def play(self) -> None:
        """Run from here (from the beginning when at the end)."""
        with self._lock:
            self._rebase()
            if self._anchor >= self.span[1]:
                self._anchor = self.span[0]
                self.seeks += 1
            self._playing = True

    def pause(self) -> None:
        """Hold the current position."""
        with self._lock:
            self._rebase()
            self._playing = False

    def seek(self, position: float) -> None:
        """Jump to ``position`` [s], clamped to the span."""
        with self._lock:
            self._rebase()
            self._anchor = min(max(position, self.span[0]), self.span[1])
            self.seeks += 1

    def set_speed(self, speed: float) -> None:
        """Trial seconds per wall second from now on (> 0)."""
        if not speed > 0:
            raise ValueError(f"speed {speed} must be > 0")
        with self._lock:
            self._rebase()
            self._speed = speed
