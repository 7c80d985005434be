"""The serial driver against the in-process emulator on a real pty, and over socket://: the tare
removes the load cell's bias, the robot's sign and scale give newtons in the world frame,
readings are carried forward to the instant of the read, and flag mistakes are one line."""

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
from cohesive.protocols.scenario import Robot, load_scenario
from cohesive.twin.emulation.emulator import Emulator
from tests.runtime import RT_PRIORITY

PAPER = load_scenario("scenarios/paper.toml")


def _flipped(robot: Robot) -> Robot:
    return msgspec.structs.replace(robot, force_sign=-1, force_scale=2.0)


SCENARIO = msgspec.structs.replace(PAPER, robots=[_flipped(r) for r in PAPER.robots])
RIG = Rig(hardware=Hardware(force_noise=0.0005, force_bias=0.05))


def _sleep_until(moment: float) -> None:
    time.sleep(max(0.0, moment - time.monotonic()))


def test_tare_sign_scale_and_readings_carried_to_the_read(tmp_path: Path) -> None:
    clock = MonotonicClock()
    with (
        rt_priority_for_new_threads(RT_PRIORITY),  # this loop, the emulator and the driver
        Emulator(SCENARIO, ["r1", "r2"], tmp_path, RIG, seed=3) as emulator,
    ):
        gain = -1 * 2.0  # the robot's force_sign × force_scale, as the agent passes it
        link = LinkConfig(str(emulator.ports["r2"]), force_gain=gain)
        with SerialDriver(link, clock, Counter()) as driver:
            at_rest = driver.read()
            assert at_rest.force is not None
            assert np.all(np.abs(at_rest.force) < 0.002)  # the 0.05 N bias is tared away
            errors = []
            start = time.monotonic()
            for k in range(40):  # r2 moves +y at 0.03 m/s in position-target steps
                deadline = start + (k + 1) * PAPER.dt
                reading = driver.read()
                errors.append(reading.position[1] - emulator.physics.position[1, 1])
                driver.command(np.array([0.0, 0.03, 0.0]), deadline - time.monotonic())
                _sleep_until(deadline)
            time.sleep(0.3)
            reading = driver.read()
    resolution = RIG.hardware.encoder_resolution if RIG.hardware else 0.0
    assert np.max(np.abs(errors[1:])) < 2 * resolution + 1e-4
    moved = reading.position[1]
    assert moved == pytest.approx(0.03 * 40 * PAPER.dt, rel=0.03)
    assert reading.force is not None
    # r2 moved ahead of r1 on the 5 N/m spring: f_2 = k (y_2 − y_1) > 0, in newtons.
    assert reading.force[1] == pytest.approx(5.0 * moved, rel=0.03)


def _bridge(server: socket.socket, device: Path, stop: threading.Event) -> None:
    """Serve one TCP client, relaying to the pty at ``device`` (a serial-to-network gateway)."""
    import os
    import select
    import tty

    connection, _ = server.accept()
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
