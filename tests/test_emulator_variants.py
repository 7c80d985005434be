"""Firmware variants of the emulator's model, each made by one flag of its rig (``[hardware]``
or ``[firmware]``), against the real commands: a firmware that reports too slowly for δt, lacks
the trial's axis, has a lower speed limit or speaks version 1 is refused by ``cohesive agent
--driver serial`` in one line naming the robot, the field, its value and what the trial needs
(exit code 2), and so is a trial of ``cohesive up --emulate``; an MCU that restarts mid-trial
ends the trial with exit code 1 and a line saying so. Never a trial with exit code 0. Version
negotiation the other way: a version-1 host's Hello gets Error 2 in a version-2 frame (H3)."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from cohesive.agent.scheduling import rt_priority_for_new_threads
from cohesive.protocols.hardware import FirmwareVariant, Hardware, Rig
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.serial_link import (
    ErrorCode,
    ErrorReport,
    FrameSplitter,
    Hello,
    decode_frame,
    encode_body,
)
from cohesive.twin.emulation.emulator import Emulator
from cohesive.twin.emulation.firmware import Firmware
from cohesive.twin.emulation.physics import RigPhysics
from tests.runtime import RT_FLAGS, RT_PRIORITY, free_endpoint

PAPER = "scenarios/paper.toml"
SCENARIO = load_scenario(PAPER)


@contextmanager
def _emulated(tmp_path: Path, rig: Rig) -> Iterator[Path]:
    """r1 on a port of an in-process emulator playing ``rig``; the port's path."""
    with rt_priority_for_new_threads(RT_PRIORITY), Emulator(
        SCENARIO, ["r1"], tmp_path / "ports", rig, seed=1
    ) as emulator:  # fmt: skip
        yield emulator.ports["r1"]


def _cohesive(*args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cohesive.cli", *args], capture_output=True, text=True,
        timeout=timeout,
    )  # fmt: skip


VARIANTS = {
    "reports-too-slow": (
        Rig(hardware=Hardware(report_period=0.0299)),
        "robot r1: Capabilities report_period 29.9 ms: the trial's δt 30 ms needs a report "
        "every 7.5 ms at most (δt/4)",
    ),
    "x-only": (
        Rig(firmware=FirmwareVariant(axes="x")),
        "robot r1: Capabilities axes x: the trial moves along y and the firmware lacks y",
    ),
    "slower": (
        Rig(hardware=Hardware(max_speed=0.03)),
        "robot r1: Capabilities max_speed 0.03 m/s: the trial's virtual source needs 0.04985 m/s",
    ),
    "version-1": (
        Rig(firmware=FirmwareVariant(link_version=1)),
        "the robot's firmware speaks serial link version 1, this host version 2: update one of "
        "them",
    ),
}


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_the_agent_refuses_each_misfit_in_one_line(tmp_path: Path, variant: str) -> None:
    rig, reason = VARIANTS[variant]
    with _emulated(tmp_path, rig) as port:
        done = _cohesive(
            "agent", PAPER, "--robot", "r1", "--driver", "serial", "--port", str(port),
            "--log-dir", "none", timeout=60,
        )  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert done.stderr.splitlines() == [f"cohesive agent: error: --port {port}: {reason}"]


def _rig_file(tmp_path: Path, text: str) -> str:
    path = tmp_path / "rig.toml"
    path.write_text(text, encoding="utf-8")
    return str(path)


def _up(rig: str) -> subprocess.CompletedProcess[str]:
    return _cohesive(
        "up", PAPER, "--emulate", "r1", "--rig", rig, "--duration", "3", *RT_FLAGS,
        "--listen", free_endpoint(), timeout=120,
    )  # fmt: skip


def test_up_refuses_a_firmware_without_the_trials_axis(tmp_path: Path) -> None:
    done = _up(_rig_file(tmp_path, '[firmware]\naxes = "xz"\n'))
    assert done.returncode == 2, done.stderr
    (line,) = done.stderr.splitlines()
    assert line.startswith("cohesive up: error: robot r1: its agent process exited (code 2): ")
    assert line.endswith("robot r1: Capabilities axes xz: the trial moves along y and the "
                         "firmware lacks y")  # fmt: skip


def test_an_mcu_that_restarts_mid_trial_ends_it_with_a_line(tmp_path: Path) -> None:
    done = _up(_rig_file(tmp_path, "[firmware]\nrestart_after = 1.3\n"))
    assert done.returncode == 1, done.stderr
    (line,) = done.stderr.splitlines()
    assert line.startswith(
        "cohesive up: error: robot r1: its agent process exited (code 1): cohesive agent: "
        "error: robot r1: the microcontroller restarted ("
    ), line
    assert line.endswith(
        "during the trial: its position reference is lost, so the trial ended; start it again"
    )


def test_a_version_1_hosts_hello_gets_the_version_error_in_a_version_2_frame() -> None:
    physics = RigPhysics(Hardware(), sp.csr_array(np.zeros((1, 1))), seed=1)
    firmware = Firmware(0, physics, sensor_gain=1.0)
    v1_hello = encode_body(bytes([1, Hello.TYPE, 0, 0, 1]))  # header 1, payload: version 1
    replies = [decode_frame(f) for f in FrameSplitter().feed(firmware.receive(v1_hello, 0.0))]
    assert [m for _, m in replies] == [ErrorReport(ErrorCode.UNSUPPORTED_VERSION, "speaks 2")]
    assert firmware.bad_frames == 0  # answered, not dropped
    version_1 = Firmware(0, physics, 1.0, FirmwareVariant(link_version=1))
    answer = version_1.receive(encode_body(bytes([2, Hello.TYPE, 0, 0, 2, 0, 0, 0, 0, 0, 0])), 0.0)
    assert version_1.bad_frames == 1  # a version-1 MCU cannot parse a version-2 Hello
    assert answer[:1] != b""  # its Error 1, in a version-1 frame the host refuses (H4)
