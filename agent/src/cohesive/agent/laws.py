"""The update laws, as pure functions of one robot's own quantities.

Every argument may be a scalar (one robot on one axis, as an agent calls it) or a numpy array
(every robot and axis at once, as the twin calls it); arrays broadcast, so pass per-robot
stiffnesses shaped (n, 1) beside positions shaped (n, 3). Positions are displacements from the
undeformed configuration [m]; forces are what the object exerts on the robot [N], positive when
the robot is ahead of its neighbours (paper Eq. 3); the virtual-source force is added here.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import numpy.typing as npt

Value = TypeVar("Value", float, npt.NDArray[np.float64])


def baseline_update(
    y: Value, f: Value, leader_stiffness: Value | float, y_d: Value | float, gamma: float
) -> Value:
    """Paper Eq. 1–2: y[m+1] = y[m] − γ (f[m] + k̂_d (y[m] − y_d[m])).

    y [m], f [N], leader_stiffness k̂_d [N/m] (0 for a follower), y_d [m], gamma γ [m/N].
    """
    return y - gamma * (f + leader_stiffness * (y - y_d))


def dsr_update(
    y: Value,
    y_past: Value,
    f: Value,
    f_past: Value,
    leader_stiffness: Value | float,
    y_d: Value | float,
    alpha: float,
    beta: float,
    dt: float,
    delay_steps: int = 1,
) -> Value:
    """Paper Eq. 14, the cohesive DSR law, with the N-step delay of Remark 3.

    y[m+1] = y − αβδt f + αβδt k̂_d (y_d − y) + [(1 − β k̂_d)(y − y_past) − β (f − f_past)] / N

    y_past and f_past are the robot's own position [m] and force [N] N = ``delay_steps``
    updates ago (zero before the start); alpha α [1/s], beta β [m/N], dt δt [s].
    """
    gain = alpha * beta * dt
    reinforcement = (1.0 - beta * leader_stiffness) * (y - y_past) - beta * (f - f_past)
    return y - gain * f + gain * leader_stiffness * (y_d - y) + reinforcement / delay_steps
