"""How the twin maps one robot's clock onto its own, from the send times robots state.

Every robot state says when its command went out on the robot's clock (``command_time``); the
twin notes when it arrived on its own. receipt − send is the clocks' offset plus that message's
delivery time, so the smallest value seen is the offset plus the fastest delivery. The twin
takes the smallest over the last ``OFFSET_WINDOW`` seconds of receipts, so the estimate follows
the clocks' drift and forgets any one sample within the window.

A sample below the estimate by more than the bound claims a delivery faster than every one of
the last window's by that much. Delivery jitter does not do that (see ``offset_bound``); a send
time in the future does, so such a state is refused and the estimate stays. Only the same claim
from ``CONFIRMATIONS`` states in a row is taken: then the window's deliveries were all late (a
stall at the trial's start, a loaded machine), and the new level is the truth. A future send
time that comes first, before any genuine state, passes out of the window within
``OFFSET_WINDOW``. Pure; one thread (the caller locks).
"""

from __future__ import annotations

from collections import deque

OFFSET_WINDOW = 1.0
"""Seconds of receipts the estimate is the smallest sample of: about 33 states at the paper's
δt, enough to hold a fast delivery, and short beside crystal drift (~50 ppm: 50 µs per s)."""
BOUND_PERIODS = 3
"""The bound in update periods δt (``offset_bound``)."""
CONFIRMATIONS = 3
"""States in a row below the bound that set a new, lower estimate: a robot whose first states
came late is refused for two periods, not a whole window; one forged state is always refused."""


def offset_bound(dt: float) -> float:
    """The largest step down [s] the estimate takes from one state, for update period δt [s]:
    3 δt. A soft robot waits at most δt/2 for its force and stops after two missed readings,
    so a network whose deliveries vary by more than about δt stops the trial's robots anyway;
    a sample faster than the whole last second's by 3 δt is not delivery jitter but a send time
    in the future (forged, or a robot clock that jumped)."""
    return BOUND_PERIODS * dt


class OffsetEstimate:
    """One robot's clock offset [s] (twin clock − robot clock + the fastest delivery)."""

    def __init__(self, bound: float, window: float = OFFSET_WINDOW) -> None:
        self.bound = bound
        """The largest step down [s] one sample may take."""
        self.window = window
        """Seconds of receipts the estimate covers [s]."""
        self._below = 0
        """Samples in a row refused so far for lying below the bound."""
        self._samples: deque[tuple[float, float]] = deque()
        """(receipt [s], receipt − send [s]) within the window, in order of receipt, the
        second value strictly increasing: the front is the smallest, and a sample is dropped
        once a later one is smaller, since it can no longer be the window's smallest."""

    def update(self, receipt: float, sent: float) -> float | None:
        """The estimate [s] with a state sent at ``sent`` (robot clock) received at ``receipt``
        (twin clock); None, leaving the estimate as it was, for a sample more than ``bound``
        below it, unless CONFIRMATIONS such samples came in a row."""
        samples = self._samples
        while samples and receipt - samples[0][0] > self.window:
            samples.popleft()
        value = receipt - sent
        if samples and value < samples[0][1] - self.bound:
            self._below += 1
            if self._below < CONFIRMATIONS:
                return None
        self._below = 0
        while samples and samples[-1][1] >= value:
            samples.pop()
        samples.append((receipt, value))
        return samples[0][1]
