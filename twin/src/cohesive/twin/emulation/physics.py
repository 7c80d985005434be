"""Rig physics for the emulated robots: PI plus feed-forward velocity loops (the paper's Fig. 4)
driving first-order motors, wheel encoders, and load cells on the object's springs.

Pure and vectorised: one ``RigPhysics`` holds every emulated robot as rows of (n, 3) arrays and
advances them by fixed steps of 1/loop_rate. Call it from one thread. SI units; positions are
displacements from home [m; world frame], and the force f_k is the paper's Σ_j k_kj (y_k − y_j).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from cohesive.protocols.hardware import Hardware

Array = npt.NDArray[np.float64]


class RigPhysics:
    """``n`` robots joined by springs ``laplacian`` (n × n, N/m), all at rest at home."""

    def __init__(self, hardware: Hardware, laplacian: sp.csr_array, seed: int | None) -> None:
        self.hardware = hardware
        self.laplacian = laplacian
        n = laplacian.shape[0]
        self.h = 1.0 / hardware.loop_rate
        """The fixed step [s]."""
        self.time = 0.0
        """Physics time [s] since start."""
        self.position = np.zeros((n, 3))
        """True displacement [m]."""
        self.velocity = np.zeros((n, 3))
        """True velocity [m/s]."""
        self.speed_estimate = np.zeros((n, 3))
        """The MCU's filtered encoder speed [m/s]."""
        self._counts = np.zeros((n, 3))
        self._ramp_origin = np.zeros((n, 3))
        self._ramp_velocity = np.zeros((n, 3))
        self._ramp_start = np.zeros((n, 1))
        self._ramp_length = np.zeros((n, 1))
        self.enabled = np.ones(n, dtype=bool)
        """Motors powered; a stopped robot holds its reference with the loop still closed."""
        self.limited = np.zeros(n, dtype=bool)
        """Whether the speed limit clipped the drive in the last step."""
        self._rng = np.random.default_rng(seed)

    def reference(self, time: float) -> Array:
        """Where each robot's velocity loop wants it at ``time`` [m]: the ramp of its last
        command, exact in time, then holding at its end."""
        elapsed = np.clip(time - self._ramp_start, 0.0, self._ramp_length)
        result: Array = self._ramp_origin + self._ramp_velocity * elapsed
        return result

    def command(self, robot: int, velocity: Array, duration: float, time: float) -> None:
        """Robot ``robot`` moves at ``velocity`` [m/s] for ``duration`` [s] from ``time`` [s],
        starting from its current reference, then holds."""
        self._ramp_origin[robot] = self.reference(time)[robot]
        self._ramp_velocity[robot] = velocity
        self._ramp_start[robot] = time
        self._ramp_length[robot] = duration

    def hold(self, robot: int, time: float) -> None:
        """Stop robot ``robot`` where its reference is at ``time``."""
        self.command(robot, np.zeros(3), 0.0, time)

    def encoder(self) -> Array:
        """Encoder readings [m]: the true position quantised to the resolution."""
        resolution = self.hardware.encoder_resolution
        result: Array = np.round(self.position / resolution) * resolution
        return result

    def true_force(self) -> Array:
        """f_k = Σ_j k_kj (y_k − y_j) [N], shape (n, 3)."""
        result: Array = self.laplacian @ self.position
        return result

    def load_cell(self) -> Array:
        """What each load cell reads [N]: the true force plus bias and noise, saturated."""
        hw = self.hardware
        noise = hw.force_noise * self._rng.standard_normal(self.position.shape)
        reading = self.true_force() + hw.force_bias + noise
        result: Array = np.clip(reading, -hw.force_range, hw.force_range)
        return result

    def step(self) -> None:
        """Advance one fixed step: the MCU's velocity loop, then the motors and wheels."""
        self.advance(self.loop_drive())

    def loop_drive(self) -> Array:
        """The Python model's velocity loop for the next step: the drive [m/s], shape (n, 3),
        from the encoder now and each reference at the step's end (zero while disabled)."""
        hw = self.hardware
        h = self.h
        counts = self.encoder()
        measured = (counts - self._counts) / h
        self._counts = counts
        self.speed_estimate += (h / hw.velocity_filter) * (measured - self.speed_estimate)
        end = self.time + h
        moving = (end - self._ramp_start > 0.0) & (end - self._ramp_start < self._ramp_length)
        wanted = np.where(moving, self._ramp_velocity, 0.0)
        error = self.reference(end) - counts
        drive = hw.kff * wanted + hw.kp * (wanted - self.speed_estimate) + hw.ki * error
        speed = np.linalg.norm(drive, axis=1, keepdims=True)
        scale = np.minimum(1.0, hw.max_speed / np.maximum(speed, 1e-300))
        self.limited = scale[:, 0] < 1.0
        result: Array = np.where(self.enabled[:, None], drive * scale, 0.0)
        return result

    def advance(self, drive: Array) -> None:
        """One fixed step of the motors and wheels under ``drive`` [m/s], shape (n, 3), from
        whichever velocity loop computed it."""
        hw = self.hardware
        h = self.h
        pull = hw.back_drive * self.true_force()
        self.velocity += (h / hw.motor_time_constant) * (drive - pull - self.velocity)
        self.position += self.velocity * h
        self.time += h
