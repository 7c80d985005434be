"""A soft robot's force sensor in real time: ask the twin at the instant of the reading (or,
for a hardware robot, the coupling force of its springs to virtual robots).

The request carries the robot's own measured position, and the twin answers with the force
from its neighbours' positions at that same instant, so the reading is never a step stale.
"""

from __future__ import annotations

import time
from collections import Counter
from typing import Literal

import numpy as np
import numpy.typing as npt
import zenoh

from cohesive.protocols import keys
from cohesive.protocols.messages import MessageError, SensedForce, SenseRequest, decode, encode

Array = npt.NDArray[np.float64]


class QueriedForce:
    """ForceSource over a Zenoh query; ``timeout`` [s] bounds each reading (a miss is None)."""

    def __init__(
        self,
        session: zenoh.Session,
        fleet: str,
        robot_id: str,
        timeout: float,
        dropped: Counter[str],
        kind: Literal["sensor", "coupling"] = "sensor",
    ) -> None:
        self._session = session
        self._key = keys.twin_sense(fleet, robot_id)
        self._robot = robot_id
        self._timeout = timeout
        self._dropped = dropped
        """Where malformed replies are counted (the agent's health reports it)."""
        self._kind: Literal["sensor", "coupling"] = kind
        """"sensor": a soft robot's whole force; "coupling": a hardware robot's springs to
        virtual robots only."""

    def sense(self, position: Array) -> tuple[Array, float] | None:
        """The force [N] at ``position`` [m] now, and the round trip [s]; None on a miss."""
        request = SenseRequest(
            robot=self._robot,
            kind=self._kind,
            position=(float(position[0]), float(position[1]), float(position[2])),
        )
        began = time.monotonic()
        replies = self._session.get(self._key, payload=encode(request), timeout=self._timeout)
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                sensed = decode(reply.ok.payload.to_bytes(), SensedForce)
            except MessageError:
                self._dropped["sense"] += 1
                continue
            if (sensed.robot, sensed.kind) != (self._robot, self._kind):
                self._dropped["sense"] += 1  # well-formed, but an answer to another request
                continue
            return np.array(sensed.force, dtype=np.float64), time.monotonic() - began
        return None
