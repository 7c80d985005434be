"""The virtual source's trajectory (paper Eq. 16): a step through a first-order Tustin low-pass.

y_d[m] = a y_d[m−1] + b (y_ds[m] + y_ds[m−1]),
a = (2 − ω_c δt)/(2 + ω_c δt),  b = ω_c δt/(2 + ω_c δt)

Pure: the caller keeps the previous values, so a leader can change its goal at any step.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import numpy.typing as npt

Value = TypeVar("Value", float, npt.NDArray[np.float64])


@dataclass(frozen=True)
class TustinLowPass:
    """The filter coefficients for cutoff ω_c [rad/s] at period δt [s]."""

    a: float
    b: float

    @classmethod
    def design(cls, cutoff: float, dt: float) -> TustinLowPass:
        """Coefficients of Eq. 16 for cutoff ω_c [rad/s] and update period δt [s]."""
        wdt = cutoff * dt
        return cls(a=(2.0 - wdt) / (2.0 + wdt), b=wdt / (2.0 + wdt))

    def update(self, y_d_prev: Value, target: Value, target_prev: Value) -> Value:
        """Next y_d [m] from the previous output and the current and previous targets y_ds [m]."""
        return self.a * y_d_prev + self.b * (target + target_prev)


def filtered_step_stream(
    step: npt.ArrayLike, cutoff: float, dt: float
) -> Iterator[npt.NDArray[np.float64]]:
    """y_d[m] for m = 0, 1, … without end when y_ds[m] = ``step`` for m > 0 and 0 at m = 0 [m].

    One value at a time, so a run of any length needs O(1) memory.
    """
    target = np.asarray(step, dtype=np.float64)
    low_pass = TustinLowPass.design(cutoff, dt)
    value = np.zeros_like(target)
    yield value
    value = low_pass.update(value, target, np.zeros_like(target))
    while True:
        yield value
        value = low_pass.update(value, target, target)


def filtered_step(
    step: npt.ArrayLike, cutoff: float, dt: float, steps: int
) -> npt.NDArray[np.float64]:
    """y_d[m] for m = 0…steps−1 of ``filtered_step_stream``; shape (steps, *shape of step)."""
    shape = np.shape(step)
    values = itertools.islice(filtered_step_stream(step, cutoff, dt), steps)
    return np.array(list(values), dtype=np.float64).reshape(steps, *shape)
