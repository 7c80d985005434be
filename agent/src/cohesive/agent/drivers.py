"""The robot interface the loop drives, and the soft robot (simulated actuator and sensor).

A driver connects, reads (position and force, with the time of the reading), commands a
velocity for a duration and returns what it actually sent (after clamping), stops and closes; it
is a context manager. A command is position-target: the robot moves at the velocity for the
duration and then holds where it arrived, so an update that starts late finds the robot on its
target rather than past it. The serial driver for real microcontrollers
(``cohesive.agent.serial_driver``) implements the same interface.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import TracebackType
from typing import Protocol, Self

import numpy as np
import numpy.typing as npt

from cohesive.agent.clock import Clock
from cohesive.agent.motion import Motion

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Reading:
    """One sample of the robot's sensors."""

    time: float
    """When it was taken, on the loop's clock [s]."""
    position: Array
    """Displacement from home [m; world frame], shape (3,)."""
    force: Array | None
    """Force the object exerts [N; world frame], or None when no fresh reading exists."""
    age: float = 0.0
    """How long obtaining the force took [s] (0 for a local sensor)."""
    fault: str = ""
    """Why the robot cannot be driven now (a lost serial link, no sensor reports), or ""."""


class Driver(Protocol):
    """What the agent loop needs from a robot."""

    def connect(self) -> None:
        """Open the link; idempotent."""
        ...

    def read(self) -> Reading:
        """Sample position and force now."""
        ...

    def command(self, velocity: Array, duration: float) -> Array:
        """Move at ``velocity`` [m/s] for ``duration`` [s], then hold; returns the velocity
        actually sent (after clamping)."""
        ...

    def stop(self) -> None:
        """Command zero velocity at once."""
        ...

    def rehome(self) -> None:
        """Take where the robot is now as home, and tare its force sensor, for a new trial;
        blocks until done (a hardware robot's UserError when it cannot)."""
        ...

    def close(self) -> None:
        """Stop and release the link."""
        ...

    def __enter__(self) -> Driver: ...

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


class ForceSource(Protocol):
    """Where a soft robot's force sensor gets its value: the twin."""

    def sense(self, position: Array) -> tuple[Array, float] | None:
        """The force [N] at this instant for the robot at ``position`` [m], and how long getting
        it took [s]; None when no fresh value is available."""
        ...


class HeldForce:
    """A force set from outside before each reading (lockstep: the twin's tick)."""

    def __init__(self) -> None:
        self.value: Array | None = None

    def sense(self, position: Array) -> tuple[Array, float] | None:
        """The held value, consumed: each tick's force is read once."""
        value, self.value = self.value, None
        return None if value is None else (value, 0.0)


class ConnectedOnEnter:
    """``with driver:`` connects on entry and closes on exit; drivers inherit it."""

    def connect(self) -> None:
        """Open the link."""
        raise NotImplementedError

    def close(self) -> None:
        """Stop and release the link."""
        raise NotImplementedError

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class SimDriver(ConnectedOnEnter):
    """A soft robot: an ideal actuator that moves at the commanded velocity for the commanded
    duration and then holds, and a force sensor fed by ``forces``. ``max_speed`` [m/s] (the
    scenario's ``hardware.max_speed`` for ``cohesive agent``; None: no limit) scales a faster
    command down to it, keeping its direction, as the emulated velocity loop and the serial
    driver do. Call it from the loop's thread only."""

    def __init__(self, clock: Clock, forces: ForceSource, max_speed: float | None = None) -> None:
        self._clock = clock
        self._forces = forces
        self._max_speed = max_speed
        self._motion = Motion(np.zeros(3), np.zeros(3), clock.now(), 0.0)

    def connect(self) -> None:
        """Nothing to open."""

    def position(self) -> Array:
        """Where the ideal actuator is now [m]."""
        return self._motion.at(self._clock.now())

    def read(self) -> Reading:
        """Position now, and the force the source gives for it."""
        when = self._clock.now()
        position = self.position()
        sensed = self._forces.sense(position)
        if sensed is None:
            return Reading(when, position, None)
        force, age = sensed
        return Reading(when, position, force, age)

    def command(self, velocity: Array, duration: float) -> Array:
        """Move at ``velocity`` [m/s] for ``duration`` [s] from now, then hold; returns the
        velocity after clamping."""
        sent = np.asarray(velocity, dtype=np.float64)
        if self._max_speed is not None:
            speed = float(np.linalg.norm(sent))
            if speed > self._max_speed:
                sent = sent * (self._max_speed / speed)
        self._motion = Motion(self.position(), sent, self._clock.now(), duration)
        return sent

    def stop(self) -> None:
        """Hold where it is."""
        self.command(np.zeros(3), 0.0)

    def rehome(self) -> None:
        """Start afresh from home, at rest."""
        self._motion = Motion(np.zeros(3), np.zeros(3), self._clock.now(), 0.0)

    def close(self) -> None:
        """Stop; there is no link to release."""
        self.stop()


class Coupled(ConnectedOnEnter):
    """A hardware robot's ``driver`` with the twin's emulated ``coupling`` force added to each
    reading: springs whose other end is a robot without hardware (a mixed trial). A reading
    without its coupling force has no force, as a missed reading. Call it from the loop's
    thread only."""

    def __init__(self, driver: Driver, coupling: ForceSource) -> None:
        self._driver = driver
        self._coupling = coupling

    def connect(self) -> None:
        """Connect the robot."""
        self._driver.connect()

    def read(self) -> Reading:
        """The robot's reading, its force with the coupling added."""
        reading = self._driver.read()
        if reading.fault or reading.force is None:
            return reading
        sensed = self._coupling.sense(reading.position)
        if sensed is None:
            return Reading(reading.time, reading.position, None)
        coupling, age = sensed
        return Reading(reading.time, reading.position, reading.force + coupling, age)

    def command(self, velocity: Array, duration: float) -> Array:
        """Command the robot."""
        return self._driver.command(velocity, duration)

    def stop(self) -> None:
        """Stop the robot."""
        self._driver.stop()

    def rehome(self) -> None:
        """Re-home the robot."""
        self._driver.rehome()

    def close(self) -> None:
        """Close the robot's link."""
        self._driver.close()
