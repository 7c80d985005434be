"""Moving robots on their serial links to measure stiffness sums (calibration's I/O).

Every robot is held still (a zero command each δt keeps its watchdog fed) while one moves a
known distance along ``direction`` and back. Forces and positions are averaged over a window at
rest before and after the move. Runs on the caller's thread.
"""

from __future__ import annotations

import numpy as np

from cohesive.agent.clock import Clock
from cohesive.agent.drivers import Array, Driver, Reading
from cohesive.twin.calibration import CalibrationError

SETTLE = 0.5
"""Seconds to wait after a move before averaging."""
AVERAGE = 1.0
"""Seconds of readings averaged at each rest position."""
PATIENCE = 1.0
"""Seconds a robot may go without a good reading (a stall) before calibration gives up."""


class Probe:
    """Drives ``drivers`` (robot id → connected driver) at period ``dt`` [s] on ``clock``."""

    def __init__(self, drivers: dict[str, Driver], clock: Clock, dt: float, direction: Array):
        self.drivers = drivers
        self.clock = clock
        self.dt = dt
        self.direction = direction / np.linalg.norm(direction)
        self._next = clock.now()
        self._good = {robot_id: clock.now() for robot_id in drivers}

    def _tick(self, moving: str | None = None, velocity: Array | None = None) -> dict[str, Reading]:
        """One period: read every robot, command ``moving`` at ``velocity``, hold the rest.
        Returns the good readings; a robot without one for PATIENCE is a CalibrationError."""
        self._next = max(self._next + self.dt, self.clock.now())
        self.clock.sleep_until(self._next)
        readings: dict[str, Reading] = {}
        for robot_id, driver in self.drivers.items():
            reading = driver.read()
            if reading.fault or reading.force is None:
                if reading.time - self._good[robot_id] > PATIENCE:
                    raise CalibrationError(f"robot {robot_id}: {reading.fault or 'no force'}")
            else:
                self._good[robot_id] = reading.time
                readings[robot_id] = reading
            if robot_id == moving and velocity is not None:
                driver.command(velocity, self.dt)
            else:
                driver.command(np.zeros(3), 0.0)
        return readings

    def rest(self, robot_id: str) -> tuple[Array, Array]:
        """Hold everyone for SETTLE, then ``robot_id``'s mean position [m] and force [N]."""
        for _ in range(round(SETTLE / self.dt)):
            self._tick()
        ticks = [self._tick() for _ in range(round(AVERAGE / self.dt))]
        samples = [readings[robot_id] for readings in ticks if robot_id in readings]
        position = np.mean([s.position for s in samples], axis=0)
        force = np.mean([s.force for s in samples if s.force is not None], axis=0)
        return position, force

    def move(self, robot_id: str, distance: float, speed: float) -> None:
        """Move ``robot_id`` by ``distance`` [m] along the direction at ``speed`` [m/s]."""
        steps = max(1, round(abs(distance) / (speed * self.dt)))
        velocity = self.direction * (distance / (steps * self.dt))
        for _ in range(steps):
            self._tick(robot_id, velocity)

    def stiffness_sum(self, robot_id: str, distance: float, speed: float) -> float:
        """Σ_j k_ij [N/m] for ``robot_id``: its force change over its displacement, along the
        direction, then it goes back."""
        before_y, before_f = self.rest(robot_id)
        self.move(robot_id, distance, speed)
        after_y, after_f = self.rest(robot_id)
        self.move(robot_id, -distance, speed)
        moved = float(np.dot(after_y - before_y, self.direction))
        if abs(moved) < 0.5 * abs(distance):
            raise CalibrationError(
                f"robot {robot_id} moved {moved:.4g} m of the {distance:g} m asked; is it free "
                "to move?"
            )
        return float(np.dot(after_f - before_f, self.direction)) / moved
