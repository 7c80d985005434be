"""The emulator's parts against hand computations: rig physics (ramps land, the speed limit
holds, encoders quantise, load cells read k·Δy plus bias and noise) and the firmware (handshake,
watchdog, stop and latched e-stop, bad frames counted)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from cohesive.protocols.hardware import Hardware
from cohesive.protocols.serial_link import (
    Capabilities,
    ErrorReport,
    FrameSplitter,
    Hello,
    SensorReport,
    Status,
    Stop,
    VelocityCommand,
    decode_frame,
    encode_frame,
)
from cohesive.twin.emulation.firmware import Firmware
from cohesive.twin.emulation.physics import RigPhysics

TWO = sp.csr_array(np.array([[4.0, -4.0], [-4.0, 4.0]]))
"""Two robots on one 4 N/m spring."""


def _run(physics: RigPhysics, seconds: float) -> None:
    for _ in range(round(seconds / physics.h)):
        physics.step()


def test_a_ramp_lands_on_its_target_within_one_count() -> None:
    physics = RigPhysics(Hardware(force_noise=0.0), TWO, seed=1)
    physics.command(0, np.array([0.0, 0.03, 0.0]), 0.4, physics.time)
    _run(physics, 1.0)
    hw = physics.hardware
    assert physics.position[0, 1] == pytest.approx(0.03 * 0.4, abs=hw.encoder_resolution)
    assert np.all(np.abs(physics.position[1]) < hw.encoder_resolution)  # the other robot held


def test_a_command_that_arrives_between_ticks_keeps_its_exact_length() -> None:
    physics = RigPhysics(Hardware(force_noise=0.0, encoder_resolution=1e-7), TWO, seed=1)
    _run(physics, 0.0104)
    physics.command(0, np.array([0.04, 0.0, 0.0]), 0.0305, physics.time + 0.0004)
    _run(physics, 0.5)
    assert physics.reference(physics.time)[0, 0] == pytest.approx(0.04 * 0.0305, rel=1e-12)
    assert physics.position[0, 0] == pytest.approx(0.04 * 0.0305, abs=2e-6)


def test_the_speed_limit_holds() -> None:
    physics = RigPhysics(Hardware(force_noise=0.0), TWO, seed=1)
    physics.command(0, np.array([0.3, 0.4, 0.0]), 1.0, physics.time)
    speeds = []
    for _ in range(500):
        physics.step()
        speeds.append(float(np.linalg.norm(physics.velocity[0])))
    assert max(speeds) <= physics.hardware.max_speed * (1 + 1e-9)
    assert max(speeds) > 0.95 * physics.hardware.max_speed
    assert physics.limited[0]


def test_encoders_quantise_and_load_cells_read_spring_bias_and_noise() -> None:
    hardware = Hardware(force_noise=0.01, force_bias=0.02)
    physics = RigPhysics(hardware, TWO, seed=7)
    physics.command(1, np.array([0.02, 0.0, 0.0]), 1.0, physics.time)
    _run(physics, 1.5)
    counts = physics.encoder() / hardware.encoder_resolution
    assert np.allclose(counts, np.round(counts))
    stretch = physics.position[1, 0] - physics.position[0, 0]
    samples = np.array([physics.load_cell()[0] for _ in range(4000)])
    # f_0 = k (y_0 − y_1): the spring pulls robot 0 towards robot 1, which moved ahead.
    assert samples[:, 0].mean() == pytest.approx(-4.0 * stretch + 0.02, abs=0.001)
    assert samples[:, 0].std() == pytest.approx(0.01, rel=0.05)
    assert samples[:, 1].mean() == pytest.approx(0.02, abs=0.001)


class _Host:
    """The host's end of one firmware: frames in, decoded frames out."""

    def __init__(self, firmware: Firmware) -> None:
        self.firmware = firmware
        self.splitter = FrameSplitter()
        self.seq = 0

    def send(self, message: object, time: float) -> list[object]:
        data = encode_frame(message, self.seq)  # type: ignore[arg-type]
        self.seq += 1
        return self._decode(self.firmware.receive(data, time))

    def _decode(self, data: bytes) -> list[object]:
        return [decode_frame(frame)[1] for frame in self.splitter.feed(data)]

    def run(self, until: float) -> list[SensorReport]:
        physics = self.firmware.physics
        reports: list[SensorReport] = []
        while physics.time < until:
            physics.step()
            data = self.firmware.tick(
                physics.time,
                round(physics.time * 1e6),
                physics.encoder()[self.firmware.index],
                physics.load_cell()[self.firmware.index],
            )
            reports += [m for m in self._decode(data) if isinstance(m, SensorReport)]
        return reports


def test_handshake_reports_and_watchdog() -> None:
    hardware = Hardware(force_noise=0.0, force_bias=0.0)
    physics = RigPhysics(hardware, TWO, seed=1)
    host = _Host(Firmware(0, physics, sensor_gain=-2.0))
    (capabilities,) = host.send(Hello(), 0.0)
    assert isinstance(capabilities, Capabilities)
    assert (capabilities.version, capabilities.axes, capabilities.watchdog_ms) == (2, 0b111, 90)
    assert capabilities.max_speed == pytest.approx(hardware.max_speed)  # f32 on the wire
    host.send(VelocityCommand((0.0, 0.02, 0.0), 200_000), physics.time)
    reports = host.run(0.1)
    assert len(reports) == pytest.approx(0.1 / hardware.report_period, abs=1)
    assert all(r.status & Status.MOTORS_ENABLED for r in reports)
    # The raw reading is the force divided by the configured gain (sign −1, scale 2).
    last = reports[-1]
    assert last.force[1] == pytest.approx(4.0 * last.position[1] / -2.0, abs=1e-3)
    # No command for longer than the watchdog: the robot holds and the status says why.
    reports = host.run(0.4)
    assert reports[-1].status & Status.WATCHDOG_TRIPPED
    held = physics.position[0, 1]
    assert held < 0.02 * 0.2  # stopped before the 200 ms command ran out
    host.run(0.6)
    assert physics.position[0, 1] == pytest.approx(held, abs=2 * hardware.encoder_resolution)


def test_emergency_stop_latches_until_hello_and_bad_frames_are_counted() -> None:
    physics = RigPhysics(Hardware(force_noise=0.0), TWO, seed=1)
    firmware = Firmware(0, physics, sensor_gain=1.0)
    host = _Host(firmware)
    host.send(Hello(), 0.0)
    host.send(Stop(Stop.EMERGENCY), 0.0)
    host.send(VelocityCommand((0.02, 0.0, 0.0), 500_000), 0.0)
    reports = host.run(0.3)
    assert reports[-1].status & Status.ESTOP_LATCHED
    assert not reports[-1].status & Status.MOTORS_ENABLED
    assert abs(physics.position[0, 0]) < physics.hardware.encoder_resolution
    host.send(Hello(), physics.time)
    host.send(VelocityCommand((0.02, 0.0, 0.0), 100_000), physics.time)
    host.run(0.6)
    assert physics.position[0, 0] == pytest.approx(0.002, abs=2e-4)
    replies = host._decode(firmware.receive(b"\x05garbage\x00\x03\x01\x00", physics.time))
    assert firmware.bad_frames == 2
    assert [type(r) for r in replies] == [ErrorReport]  # at most one Error a second
    assert firmware.refused == 1  # the command during the latch
    assert firmware.stops == 1
