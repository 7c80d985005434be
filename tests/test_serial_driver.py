"""The serial driver against the in-process emulator on a real pty, and over socket://: the tare
removes the load cell's bias, the robot's sign and scale give newtons in the world frame,
readings are carried forward to the instant of the read, and flag mistakes are one line. The
force is checked on the paper's chain and on grid9's centre robot, moving diagonally against
three springs of the rig at once."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import msgspec
import numpy as np
import pytest

from cohesive.agent.clock import MonotonicClock
from cohesive.agent.scheduling import rt_priority_for_new_threads
from cohesive.agent.serial_driver import LinkConfig, SerialDriver
from cohesive.protocols.hardware import Hardware, Rig
from cohesive.protocols.scenario import Robot, Scenario, load_scenario
from cohesive.twin.emulation.emulator import Emulator
from tests.runtime import RT_PRIORITY
from tests.stalls import stall_retried

Vector = tuple[float, float, float]


def _flipped(robot: Robot) -> Robot:
    return msgspec.structs.replace(robot, force_sign=-1, force_scale=2.0)


def _flipped_scenario(path: str) -> Scenario:
    """The scenario at ``path`` with every robot's load cell mounted reversed, at 2 N a unit."""
    scenario = load_scenario(path)
    return msgspec.structs.replace(scenario, robots=[_flipped(r) for r in scenario.robots])


SCENARIO = _flipped_scenario("scenarios/paper.toml")
RIG = Rig(hardware=Hardware(force_noise=0.0005, force_bias=0.05))


def _sleep_until(moment: float) -> None:
    time.sleep(max(0.0, moment - time.monotonic()))


def _physical_stiffness(scenario: Scenario, robot: str, emulated: list[str]) -> float:
    """Σ k̂ [N/m] of ``robot``'s springs whose other end the emulator plays too, by hand from
    the scenario's springs (a spring to a robot not emulated is no part of the rig)."""
    total = 0.0
    for spring in scenario.springs:
        a, b = spring.between
        if robot in (a, b) and (b if a == robot else a) in emulated:
            total += spring.stiffness
    return total


@pytest.mark.parametrize(
    ("path", "emulated", "robot", "velocity"),
    [
        ("scenarios/paper.toml", ["r1", "r2"], "r2", (0.0, 0.03, 0.0)),
        # grid9's centre: springs to r2, r4 and r6 on the rig, and none to r8, not emulated.
        ("scenarios/grid9.toml", ["r2", "r4", "r5", "r6"], "r5", (0.03, 0.02, 0.0)),
    ],
)
@stall_retried
def test_tare_sign_scale_and_readings_carried_to_the_read(
    tmp_path: Path, path: str, emulated: list[str], robot: str, velocity: Vector
) -> None:
    scenario = _flipped_scenario(path)
    row = emulated.index(robot)
    clock = MonotonicClock()
    with (
        rt_priority_for_new_threads(RT_PRIORITY),  # this loop, the emulator and the driver
        Emulator(scenario, emulated, tmp_path, RIG, seed=3) as emulator,
    ):
        gain = -1 * 2.0  # the robot's force_sign × force_scale, as the agent passes it
        link = LinkConfig(str(emulator.ports[robot]), force_gain=gain)
        with SerialDriver(link, clock, Counter()) as driver:
            at_rest = driver.read()
            assert at_rest.force is not None
            assert np.all(np.abs(at_rest.force) < 0.002)  # the 0.05 N bias is tared away
            errors = []
            commanded = 0.0  # seconds of motion sent: a late loop sends a shorter step
            start = time.monotonic()
            for k in range(40):  # the robot moves at ``velocity`` in position-target steps
                deadline = start + (k + 1) * scenario.dt
                before = emulator.physics.position[row].copy()
                reading = driver.read()
                after = emulator.physics.position[row].copy()
                # Off where the rig went during the read (a stall of this test widens that),
                # and went on to while its physics is behind the clock the reading is for.
                ahead = np.abs(velocity) * emulator.lag()
                low, high = np.minimum(before, after) - ahead, np.maximum(before, after) + ahead
                errors.append(reading.position - np.clip(reading.position, low, high))
                duration = max(deadline - time.monotonic(), 0.0)
                driver.command(np.array(velocity), duration)
                commanded += duration
                _sleep_until(deadline)
            time.sleep(0.3)
            reading = driver.read()
    resolution = RIG.hardware.encoder_resolution if RIG.hardware else 0.0
    assert np.max(np.abs(errors[1:])) < 2 * resolution + 1e-4
    moved = reading.position
    planned = np.array(velocity) * commanded
    assert np.linalg.norm(moved - planned) <= 0.03 * np.linalg.norm(planned), moved
    assert reading.force is not None
    # The robot moved ahead of its resting neighbours on the rig: f = Σ k (y − y_j), newtons.
    expected = _physical_stiffness(scenario, robot, emulated) * moved
    assert np.linalg.norm(reading.force - expected) <= 0.03 * np.linalg.norm(expected), (
        reading.force,
        expected,
    )


def _bridge(server: socket.socket, device: Path, stop: threading.Event) -> None:
    """Serve one TCP client, relaying to the pty at ``device`` (a serial-to-network gateway)."""
    import os
    import select
    import tty

    connection, _ = server.accept()
    connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # as ser2net does
    fd = os.open(device, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd)
    with connection:
        while not stop.is_set():
            readable, _, _ = select.select([connection, fd], [], [], 0.05)
            if connection in readable:
                data = connection.recv(4096)
                if not data:
                    break
                os.write(fd, data)
            if fd in readable:
                connection.sendall(os.read(fd, 4096))
    os.close(fd)


@stall_retried
def test_a_socket_url_reaches_the_robot(tmp_path: Path) -> None:
    stop = threading.Event()
    with (
        Emulator(SCENARIO, ["r1"], tmp_path, RIG, seed=1) as emulator,
        socket.create_server(("127.0.0.1", 0)) as server,
    ):
        port = server.getsockname()[1]
        thread = threading.Thread(
            target=_bridge, args=(server, emulator.ports["r1"], stop), daemon=True
        )
        thread.start()
        link = LinkConfig(f"socket://127.0.0.1:{port}", force_gain=-2.0)
        with SerialDriver(link, MonotonicClock(), Counter()) as driver:
            reading = driver.read()
        stop.set()
        thread.join(5)
    assert reading.fault == ""
    assert reading.force is not None


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--driver", "serial"], "--driver serial needs --port URL"),
        (["--port", "/dev/ttyACM0"], "--port and --coupling are for --driver serial"),
        (["--driver", "serial", "--port", "loop://", "--clock", "lockstep"], "real time"),
    ],
)
def test_serial_flag_mistakes_are_one_line(flags: list[str], message: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "agent", "scenarios/paper.toml", "--robot", "r1",
         *flags],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1
    assert message in done.stderr
