"""Maps a remote clock onto the local one from (local receipt, remote send) pairs.

Each pair gives receipt − send = offset + delivery [s], the offset being local − remote time.
No delivery is faster than some fastest one, so the lower edge of these samples is the offset
(plus that fastest delivery, which no one-way map can see), and its slope is the clocks' drift
[s/s]. The map keeps, for each ``BUCKET`` of receipts over the last ``WINDOW``, the bucket's
lowest sample with the drift taken out. The drift is the slope of the line below every bucket's
sample that is highest at their mean receipt (the lower hull's edge there: the linear program
of one-way skew estimation, as in Moon, Skelly and Towsley, 1999), clamped to ±``MAX_DRIFT``.
The estimate at t is the window's lowest sample carried forward to t by the drift: a linear
drift costs nothing however long the run, and no sample older than the window counts.

Jumps. A sample more than ``bound`` below the estimate claims a delivery faster than every one
of the window's by that much: a send time in the future (forged) or a remote clock that jumped
forward. It is refused unless ``CONFIRMATIONS`` come in a row; then the remote clock did jump,
and the map starts afresh from them. A sample more than ``bound`` above is a late delivery and
leaves the estimate, unless ``CONFIRMATIONS`` come in a row over ``BACK_SPAN``: the remote clock
jumped back (or restarted), and the map starts afresh from them. ``jumps`` counts both; the
drift is kept (the same crystal).

Pure; one thread (the caller locks). Each sample costs constant time, each ``BUCKET`` one pass
over the window's buckets (16).
"""

from __future__ import annotations

import itertools
import math
from collections import deque

WINDOW = 16.0
"""Seconds of receipts the map covers [s]: long enough that the fastest deliveries of 16 buckets
pin the drift, short beside a crystal's drift changing with temperature (minutes)."""
BUCKET = 1.0
"""Seconds of receipts [s] that keep one sample, their lowest: 33 states at the paper's δt of
30 ms, 200 reports at 5 ms, so each bucket holds a fast delivery."""
MAX_DRIFT = 500e-6
"""The largest drift [s/s] the map fits: quartz crystals are specified to ±10–100 ppm over
temperature and ageing, so two clocks differ by at most ~200 ppm, and Linux's NTP discipline
slews a clock by at most 500 ppm. A slope fitted to delivery noise in a young window is cut to
it; a clock beyond it (a ceramic resonator, ±0.5 %) is mapped late by up to its excess times
``WINDOW``."""
CONFIRMATIONS = 3
"""Samples in a row beyond the bound, on the same side, that show the remote clock jumped: one
forged send time is always refused; a real jump costs two samples."""
BACK_SPAN = 1.0
"""Seconds of receipts [s] that samples in a row above the bound must also span to show the
remote clock jumped back: a stall's backlog arrives in one burst and deliveries are on time
again after it, while a clock that went back is late in every sample for as long as one looks."""


class ClockMap:
    """The offset [s] of a remote clock from the local one (local − remote + the fastest
    delivery), following a linear drift and recovering from jumps. Pure; one thread (the
    caller locks)."""

    def __init__(self, bound: float, window: float = WINDOW, bucket: float = BUCKET) -> None:
        """``bound``: the largest step [s] one sample may take the estimate down (and the most a
        delivery may be late before it counts towards a backward jump)."""
        self.bound = bound
        self.window = window
        self.bucket = bucket
        self.drift = 0.0
        """The fitted drift [s/s]: how fast the offset grows per second of local time."""
        self.jumps = 0
        """Jumps of the remote clock taken (either way)."""
        self._closed: deque[tuple[float, float]] = deque()
        """Each closed bucket's lowest (receipt [s], receipt − send [s]), oldest first."""
        self._open: tuple[float, float] | None = None
        """The open bucket's lowest sample so far."""
        self._open_until = -math.inf
        """When the open bucket closes [s, local]."""
        self._floor = math.inf
        """The closed buckets' lowest receipt − send − drift · receipt [s]."""
        self._pending: list[tuple[float, float]] = []
        """Samples in a row beyond the bound on side ``_side`` (−1 below, +1 above)."""
        self._side = 0

    def update(self, receipt: float, sent: float) -> float | None:
        """The offset [s] at ``receipt`` (local clock [s]) with a message sent at ``sent``
        (remote clock [s]): local time = remote time + offset. None, leaving the map as it was,
        for a sample more than ``bound`` below the estimate that no jump confirms."""
        value = receipt - sent
        self._roll(receipt)
        if self._open is None and not self._closed:  # the first, or after a window's silence
            self._pending.clear()
            self._add(receipt, value)
            return self._estimate(receipt)
        estimate = self._estimate(receipt)
        side = -1 if value < estimate - self.bound else 1 if value > estimate + self.bound else 0
        if side == 0:
            self._pending.clear()
            self._add(receipt, value)
            return self._estimate(receipt)
        if side != self._side:
            self._pending.clear()
            self._side = side
        self._pending.append((receipt, value))
        spanned = side < 0 or receipt - self._pending[0][0] >= BACK_SPAN
        if len(self._pending) >= CONFIRMATIONS and spanned:
            self._start(self._pending)
            return self._estimate(receipt)
        if side < 0:
            return None
        self._add(receipt, value)  # a late delivery: above the lowest, it moves nothing
        return estimate

    def restart(self, receipt: float, sent: float) -> float:
        """Start afresh from this one sample (the caller knows the remote clock jumped), keeping
        the drift; its offset [s]."""
        self._start([(receipt, receipt - sent)])
        return self._estimate(receipt)

    def _start(self, samples: list[tuple[float, float]]) -> None:
        self.jumps += 1
        kept = list(samples)
        self._closed.clear()
        self._open, self._open_until, self._floor = None, -math.inf, math.inf
        self._pending.clear()
        for receipt, value in kept:
            self._roll(receipt)
            self._add(receipt, value)

    def _estimate(self, at: float) -> float:
        floor = self._floor
        if self._open is not None:
            floor = min(floor, self._open[1] - self.drift * self._open[0])
        return floor + self.drift * at

    def _add(self, receipt: float, value: float) -> None:
        if self._open is None:
            self._open, self._open_until = (receipt, value), receipt + self.bucket
        elif value - self.drift * receipt < self._open[1] - self.drift * self._open[0]:
            self._open = (receipt, value)

    def _roll(self, receipt: float) -> None:
        """Close the open bucket once ``receipt`` is past it, forget buckets older than the
        window, and fit the drift again."""
        if self._open is None or receipt < self._open_until:
            return
        self._closed.append(self._open)
        self._open = None
        while self._closed and receipt - self._closed[0][0] > self.window:
            self._closed.popleft()
        self.drift = _fit(self._closed, self.drift)
        self._floor = min((v - self.drift * r for r, v in self._closed), default=math.inf)


def _fit(points: deque[tuple[float, float]], drift: float) -> float:
    """The slope [s/s] of the lower hull of ``points`` (in order of receipt) at their mean
    receipt, clamped to ±MAX_DRIFT; ``drift`` when fewer than two points."""
    if len(points) < 2:
        return drift
    mean = sum(r for r, _ in points) / len(points)
    hull: list[tuple[float, float]] = []
    for r, v in points:
        while len(hull) >= 2:
            (r0, v0), (r1, v1) = hull[-2], hull[-1]
            if (r1 - r0) * (v - v0) - (v1 - v0) * (r - r0) > 0:
                break
            hull.pop()
        hull.append((r, v))
    edges = itertools.pairwise(hull)  # the last one ends past the mean
    (r0, v0), (r1, v1) = next(edge for edge in edges if edge[1][0] >= mean)
    return max(-MAX_DRIFT, min(MAX_DRIFT, (v1 - v0) / (r1 - r0)))
