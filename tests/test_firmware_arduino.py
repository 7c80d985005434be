"""The Arduino example (examples/arduino/cohesive_robot) built on the host against a stub of the
Arduino API (tests/arduino_host) with the firmware core, and run for 60 ms of simulated time:
it reports from power-up, answers a Hello with its Capabilities, reads its encoder and load cell
through its HAL, and drives its motor forwards under a forward command."""

from __future__ import annotations

import struct
import subprocess
from pathlib import Path

from cohesive.protocols.serial_link import (
    Capabilities,
    FrameSplitter,
    Hello,
    SensorReport,
    Status,
    VelocityCommand,
    decode_frame,
    encode_frame,
)
from cohesive.twin.emulation.native_build import SOURCE_DIR, compiler
from tests.firmware_c import WARNINGS

SKETCH = Path("examples/arduino/cohesive_robot/cohesive_robot.ino")
STUB = Path("tests/arduino_host")
ADC = 530
"""What the stub's analogRead returns; the sketch's zero is 512."""


def _f32(value: float) -> float:
    result: float = struct.unpack("<f", struct.pack("<f", value))[0]
    return result


def _build(tmp_path: Path) -> Path:
    objects = []
    for name in ("cohesive_link", "cohesive_fw", "cohesive_run"):
        obj = tmp_path / f"{name}.o"
        subprocess.run([compiler(), *WARNINGS, "-c", str(SOURCE_DIR / f"{name}.c"), "-o",
                        str(obj)], check=True)  # fmt: skip
        objects.append(str(obj))
    program = tmp_path / "sketch"
    done = subprocess.run(
        ["g++", "-std=c++11", "-Wall", "-Wextra", "-Werror", f"-I{STUB}", f"-I{SOURCE_DIR}",
         "-x", "c++", str(SKETCH), "-x", "none", str(STUB / "host.cpp"), *objects, "-o",
         str(program)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return program


def test_the_sketch_reports_answers_hello_and_drives_its_motor(tmp_path: Path) -> None:
    hello = encode_frame(Hello(), 0).hex()
    command = encode_frame(VelocityCommand((0.02, 0.0, 0.0), 100_000), 1).hex()
    done = subprocess.run(
        [str(_build(tmp_path)), f"1000:{hello}", f"10000:{command}"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    out, before, after, _ = done.stdout.splitlines()
    frames = [decode_frame(raw)[1] for raw in FrameSplitter().feed(bytes.fromhex(out[4:]))]
    capabilities = [f for f in frames if isinstance(f, Capabilities)]
    assert len(capabilities) == 1
    caps = capabilities[0]
    assert (caps.axes, caps.force_unit, caps.force_range) == (1, 1, 500.0)
    assert caps.encoder_resolution == _f32(1e-4)
    assert caps.boot_id != 0
    reports = [f for f in frames if isinstance(f, SensorReport)]
    times = [r.mcu_time_us for r in reports]
    assert times == list(range(0, 60_000, 5000))  # S1: from power-up, every report period
    assert reports[0].status & Status.NO_HELLO
    assert not reports[-1].status & (Status.NO_HELLO | Status.WATCHDOG_TRIPPED)
    assert all(r.force == (ADC - 512.0, 0.0, 0.0) for r in reports)
    edges = sum(1 for t in range(20_000, reports[-1].mcu_time_us + 1, 10_000))
    assert reports[-1].position == (_f32(edges * _f32(1e-4)), 0.0, 0.0)
    assert before == "pwm 0 dir 1"  # holding at rest before the command
    pwm, direction = int(after.split()[1]), int(after.split()[3])
    assert pwm > 0
    assert direction == 1  # forwards: the reference runs ahead of the encoder
