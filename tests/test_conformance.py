"""``cohesive conformance`` against the emulator's firmware, through the real command: the Python
model and the reference firmware in C each pass every rule that binds the MCU in
docs/serial-protocol.md, and the tool checks each of them (the rule numbers it reports are the
document's MCU rules, read from the document); a version-1 variant fails H4; and a port that is
not an emulator's is refused without --yes before anything is sent to it. The emulator runs in
this process under SCHED_FIFO, but the virtual machine's host can still stall it past the rules'
timing (a report every 5 ms, within 2.5 ms): a run that fails a rule while the emulator's loop
fell more than SLACK behind, or while the host stalled this process, is run again (``unstalled``
of tests/runtime.py)."""

from __future__ import annotations

import itertools
import json
import os
import re
import subprocess
import sys
import tty
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from cohesive.agent.scheduling import rt_priority_for_new_threads
from cohesive.protocols.hardware import FirmwareVariant, Rig
from cohesive.protocols.scenario import load_scenario
from cohesive.twin.emulation.emulator import Emulator
from tests.runtime import RT_PRIORITY, unstalled

SCENARIO = load_scenario("scenarios/paper.toml")
DOCUMENT = Path("docs/serial-protocol.md").read_text(encoding="utf-8")
SLACK = 0.1 * SCENARIO.hardware.report_period + 2 / SCENARIO.hardware.loop_rate
"""How late a report may be under rule S1 [s]: an emulator loop later than this was stalled."""


def _mcu_rules() -> set[str]:
    """The numbers of the document's rules that bind the MCU ("(MCU)" or "(both)")."""
    return set(re.findall(r"\*\*([A-Z]\d)\*\* \((?:MCU|both)\)", DOCUMENT))


@contextmanager
def _emulated(
    tmp_path: Path, rig: Rig | None = None, firmware: str = "python"
) -> Iterator[Emulator]:
    with rt_priority_for_new_threads(RT_PRIORITY), Emulator(
        SCENARIO, ["r1"], tmp_path / "ports", rig, seed=1, firmware=firmware
    ) as emulator:  # fmt: skip
        yield emulator


def _conformance(*args: str) -> tuple[int, Any, str]:
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "conformance", *args],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    return (
        done.returncode,
        json.loads(done.stdout) if "--json" in args else done.stdout,
        done.stderr,
    )


def test_the_emulated_firmware_passes_every_rule(tmp_path: Path, firmware_kind: str) -> None:
    attempts = itertools.count()

    def attempt() -> tuple[int, Any, str, float]:
        with _emulated(tmp_path / str(next(attempts)), firmware=firmware_kind) as emulator:
            code, result, err = _conformance("--port", str(emulator.ports["r1"]), "--json")
            return code, result, err, 1e3 * emulator.stats().latest

    def passing(outcome: tuple[int, Any, str, float]) -> None:
        code, result, err, _ = outcome
        failed = [r for r in result["rules"] if r["passed"] is not True]
        assert not failed, failed
        assert code == 0, err
        assert result["passed"] is True

    _, result, _, _ = unstalled(attempt, lambda outcome: outcome[3], passing, 1e3 * SLACK)
    checked = {r["rule"] for r in result["rules"]}
    assert len(_mcu_rules()) >= 30
    assert checked == _mcu_rules(), checked ^ _mcu_rules()


def test_a_version_1_firmware_fails_h4(tmp_path: Path) -> None:
    with _emulated(tmp_path, Rig(firmware=FirmwareVariant(link_version=1))) as emulator:
        code, out, _ = _conformance("--port", str(emulator.ports["r1"]))
    assert code == 1
    assert out.splitlines()[0] == "FAIL H4  the MCU speaks link version 2: its frames carry [1]"


def test_a_port_that_is_not_an_emulators_needs_yes(tmp_path: Path) -> None:
    board, host = os.openpty()
    tty.setraw(host)
    os.set_blocking(board, False)
    link = tmp_path / "board"
    link.symlink_to(os.ttyname(host))
    try:
        code, out, err = _conformance("--port", str(link))
        try:
            sent = os.read(board, 4096)
        except BlockingIOError:
            sent = b""
    finally:
        os.close(board)
        os.close(host)
    assert code == 2
    assert err.splitlines() == [
        f"cohesive conformance: error: --port {link}: this drives the robot on it, by up to 2 mm "
        "at 5 mm/s per check (1 mm at its own speed limit for the clamp); clear its path and "
        "give --yes"
    ]
    assert (out, sent) == ("", b"")
