"""The C firmware (firmware/cohesive_fw.c, through the emulator's binding) against the Python
model it ports (cohesive.twin.emulation.firmware with the rig's own velocity loop), over a whole
scripted trial of the paper's four robots: handshake, ramps that pre-empt each other, clamped
commands, a zero-duration one, a NaN and a Hello during a clamped one (each leaves the robot
holding, bit 3 clear), heartbeats, a watchdog trip, Stop, an emergency stop that refuses
commands until the next Hello, and a bad frame.

The Python model runs the physics closed loop; the C firmware is fed the same inputs at the same
instants (the encoder, the load cells, the host's bytes) and must give the same motor drive at
every step and the same frames: reports with the same times, status bits and encoder positions,
forces within f32 rounding, and the same Capabilities and Error codes. Times are whole
microseconds, the C clock's resolution.

Tolerance of the drive, DRIVE_TOLERANCE = 1e-6 m/s: the C core computes in f32 (24-bit
mantissa), the model in f64. The reference, a chain of ramps (V2), is then held to about
2⁻²⁴ × 0.1 m ≈ 6 nm per rounding for positions under 0.1 m; a few such roundings (≤ 30 nm) times
the position gain ki = 30 /s is 1e-6 m/s, and the other terms round to ~1e-9 m/s. It is 2e-5 of
the 0.05 m/s speed limit and 1 % of one encoder count (0.1 mm) per second: nothing a robot
shows. (Measured: 5e-8 m/s.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.serial_link import (
    Capabilities,
    ErrorReport,
    Frame,
    FrameSplitter,
    Heartbeat,
    Hello,
    SensorReport,
    Status,
    Stop,
    VelocityCommand,
    decode_frame,
    encode_frame,
)
from cohesive.twin.emulation.emulator import rig_laplacian
from cohesive.twin.emulation.firmware import Firmware
from cohesive.twin.emulation.native_firmware import NativeFirmware
from cohesive.twin.emulation.physics import RigPhysics

SCENARIO = load_scenario("scenarios/paper.toml")
ROBOTS = SCENARIO.robot_ids
STEPS = 3200
"""Loop steps of the trial (3.2 s at 1 kHz)."""
DRIVE_TOLERANCE = 1e-6
"""Largest difference of a drive component [m/s] (the module's docstring says why)."""


def _script() -> list[tuple[int, bytes]]:
    """(arrival [µs], bytes) of the host's frames, between loop ticks (an odd µs offset)."""
    seq = iter(range(1 << 16))
    out: list[tuple[int, bytes]] = [(7_337, encode_frame(Hello(), next(seq)))]
    for k in range(1, 100):
        t = 30_000 * k + 411
        if 1_200_000 <= t < 1_400_000:
            continue  # silence: the watchdog trips
        if k % 7 == 3:
            out.append((t - 15_000, encode_frame(Heartbeat(t), next(seq))))
        velocity = (0.03 * math.sin(k / 5), 0.01 * math.cos(k / 3), 0.004)
        duration = 45_000 if k % 4 else 20_000  # pre-empted, or holding before the next
        if k in (20, 29, 54):
            velocity = (0.08, 0.03, 0.0)  # clamped to the limit (V5)
        if k in (29, 54):
            duration = 300_000  # still running at the next frame
        if k == 25:
            duration = 0  # holds (V3)
        if k == 30:
            velocity = (math.nan, 0.0, 0.0)  # refused (V4)
        if k == 39:
            duration = 300_000  # still running when the silence trips the watchdog (W2)
        out.append((t, encode_frame(VelocityCommand(velocity, duration), next(seq))))
        if k == 50:
            out.append((t + 5_000, b"\x05\x01\x02\x03\x04\x00"))  # a bad frame (F2)
        if k == 60:
            out.append((t + 7_000, encode_frame(Stop(Stop.HOLD), next(seq))))
        if k == 70:
            out.append((t + 7_000, encode_frame(Stop(Stop.EMERGENCY), next(seq))))
        if k in (54, 80):
            out.append((t + 9_000, encode_frame(Hello(), next(seq))))
    return sorted(out, key=lambda item: item[0])


@dataclass
class Trace:
    """What one firmware did over the trial."""

    drives: list[np.ndarray]
    frames: list[list[tuple[int, Frame]]]


def _frames(splitter: FrameSplitter, data: bytes, step: int) -> list[tuple[int, Frame]]:
    return [(step, decode_frame(raw)[1]) for raw in splitter.feed(data)]


def _run() -> tuple[Trace, Trace]:
    physics = RigPhysics(SCENARIO.hardware, rig_laplacian(SCENARIO, ROBOTS, None), seed=4)
    config = {robot.id: robot for robot in SCENARIO.robots}
    gains = [config[rid].force_sign * config[rid].force_scale for rid in ROBOTS]
    model = [Firmware(k, physics, gains[k]) for k in range(len(ROBOTS))]
    native = [NativeFirmware(k, physics, gains[k]) for k in range(len(ROBOTS))]
    splitters = [[FrameSplitter() for _ in ROBOTS] for _ in range(2)]
    python, c = Trace([], [[] for _ in ROBOTS]), Trace([], [[] for _ in ROBOTS])
    script = _script()
    for step in range(STEPS):
        start_us = round(physics.time * 1e6)
        while script and script[0][0] < start_us + 1000:
            at, data = script.pop(0)
            for k in range(len(ROBOTS)):
                python.frames[k] += _frames(
                    splitters[0][k], model[k].receive(data, at * 1e-6), step
                )
                c.frames[k] += _frames(splitters[1][k], native[k].receive(data, at * 1e-6), step)
        encoder = physics.encoder()
        end = physics.time + physics.h
        c.drives.append(np.array([fw.control(end, encoder[k]) for k, fw in enumerate(native)]))
        drive = physics.loop_drive()
        python.drives.append(drive)
        physics.advance(drive)
        encoder, load_cell, now = physics.encoder(), physics.load_cell(), physics.time
        clock_us = round(now * 1e6)
        for k in range(len(ROBOTS)):
            out = model[k].tick(now, clock_us, encoder[k], load_cell[k])
            python.frames[k] += _frames(splitters[0][k], out, step)
            out = native[k].tick(now, clock_us, encoder[k], load_cell[k])
            c.frames[k] += _frames(splitters[1][k], out, step)
    return python, c


def _same_frame(p: Frame, c: Frame) -> None:
    assert type(p) is type(c), (p, c)
    if isinstance(p, SensorReport) and isinstance(c, SensorReport):
        assert (p.mcu_time_us, p.status) == (c.mcu_time_us, c.status), (p, c)
        np.testing.assert_allclose(c.position, p.position, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(c.force, p.force, rtol=1e-6, atol=1e-7)
    elif isinstance(p, ErrorReport) and isinstance(c, ErrorReport):
        assert p.code == c.code, (p, c)
    else:
        assert p == c, (p, c)


def test_the_c_firmware_gives_the_python_models_drive_and_frames_over_a_trial() -> None:
    python, c = _run()
    difference = np.abs(np.array(c.drives) - np.array(python.drives))
    assert difference.max() <= DRIVE_TOLERANCE, (difference.max(), np.argmax(difference))
    drives = np.array(python.drives)
    assert np.abs(drives).max() > 0.04  # the trial moved the robots, up to the speed limit
    for k in range(len(ROBOTS)):
        assert [step for step, _ in c.frames[k]] == [step for step, _ in python.frames[k]]
        for (_, p), (_, n) in zip(python.frames[k], c.frames[k], strict=True):
            _same_frame(p, n)
    frames = [frame for _, frame in python.frames[0]]
    statuses = {f.status for f in frames if isinstance(f, SensorReport)}
    codes = {f.code for f in frames if isinstance(f, ErrorReport)}
    assert sum(isinstance(f, Capabilities) for f in frames) == 3
    assert codes == {1, 5}  # the bad frame; the NaN and the commands during the e-stop
    for bit in (0b1, 0b10, 0b100, 0b1000, 0b100000):  # every status bit the script exercises
        assert any(status & bit for status in statuses), bit
    reports = [(f.mcu_time_us, f.status) for f in frames if isinstance(f, SensorReport)]

    def limited(since: int, until: int) -> set[bool]:
        return {bool(status & Status.SPEED_LIMITED) for t, status in reports if since < t < until}

    for clamped, held in ((29 * 30_000, 30 * 30_000), (54 * 30_000, 54 * 30_000 + 9_000)):
        assert limited(clamped + 1000, held) == {True}  # the clamped command runs
        assert limited(held + 1000, held + 30_000) == {False}  # V4, H5: the robot holds
