"""The serial driver's life with the in-process emulator on real ptys: an MCU that restarts in
the middle of a trial stops the robot until it is re-homed; firmware of another link version is
refused in one line naming both versions (rule H4 of docs/serial-protocol.md); the caller's
reads and waits feed the MCU's watchdog, and nothing else does; ``connect`` after ``close``
works; an unexpected error on the port's thread is counted, reported and followed by a
reconnect, which keeps the home when the MCU's boot id is the same (R2). The restart, the
watchdog and ``connect`` after ``close`` run against the emulator's Python firmware model and
against the reference firmware in C."""

from __future__ import annotations

import os
import threading
import time
import tty
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from cohesive.agent.clock import MonotonicClock
from cohesive.agent.gains import pinned_eigenvalues
from cohesive.agent.loop import AgentLoop
from cohesive.agent.scheduling import rt_priority_for_new_threads
from cohesive.agent.serial_driver import LinkConfig, SerialDriver, SerialLinkError
from cohesive.agent.transport import Inbound, MemoryTransport
from cohesive.protocols.hardware import FirmwareVariant, Rig
from cohesive.protocols.messages import Command, encode
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.serial_link import (
    Capabilities,
    Frame,
    FrameSplitter,
    Hello,
    SensorReport,
    decode_frame,
    encode_frame,
)
from cohesive.twin.emulation.emulator import Emulator
from tests.runtime import RT_PRIORITY
from tests.stalls import stall_retried

SCENARIO = load_scenario("scenarios/paper.toml")
DT = SCENARIO.dt
ROBOT = "r1"
RESOLUTION = SCENARIO.hardware.encoder_resolution
WATCHDOG = SCENARIO.hardware.watchdog


def _wait_for(condition: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out after {timeout} s waiting for {what}"
        time.sleep(0.005)


@contextmanager
def _emulated(
    tmp_path: Path, variant: FirmwareVariant | None = None, firmware: str = "python"
) -> Iterator[Emulator]:
    rig = Rig(firmware=variant or FirmwareVariant())
    with rt_priority_for_new_threads(RT_PRIORITY), Emulator(
        SCENARIO, [ROBOT, "r2"], tmp_path, rig, seed=2, firmware=firmware
    ) as emulator:  # fmt: skip
        yield emulator


def _driver(emulator: Emulator, dropped: Counter[str] | None = None) -> SerialDriver:
    link = LinkConfig(str(emulator.ports[ROBOT]), report_timeout=0.75 * DT)
    return SerialDriver(link, MonotonicClock(), Counter() if dropped is None else dropped)


@stall_retried
def test_an_mcu_restart_mid_trial_stops_the_robot_until_it_is_rehomed(
    tmp_path: Path, firmware_kind: str
) -> None:
    with (
        _emulated(tmp_path, firmware=firmware_kind) as emulator,
        rt_priority_for_new_threads(RT_PRIORITY),
    ):
        dropped: Counter[str] = Counter()
        transport = MemoryTransport()
        driver = _driver(emulator, dropped)
        with driver:
            loop = AgentLoop(SCENARIO, ROBOT, SCENARIO.law, pinned_eigenvalues(SCENARIO), driver,
                             MonotonicClock(), transport, dropped=dropped)  # fmt: skip
            transport.inbox.put(Inbound(encode(Command(kind="start"))))
            thread = threading.Thread(target=loop.run_realtime, daemon=True)
            thread.start()
            try:
                _wait_for(lambda: emulator.firmware[0].commands > 10, 5, "the trial to run")
                _wait_for(  # under way: the leader r1 is moving towards its goal
                    lambda: float(np.linalg.norm(emulator.physics.velocity[0])) > 0.005,
                    5,
                    "the leader to move",
                )
                emulator.restart(ROBOT)
                restarted = time.monotonic()
                _wait_for(lambda: bool(loop.fault), 1, "the fault")
                assert "restarted" in loop.fault
                time.sleep(0.2)  # the robot comes to rest
                held = emulator.physics.position[0].copy()
                commands = emulator.firmware[0].commands
                time.sleep(0.6)
                assert "restarted" in loop.fault  # it stays
                since = [s for s in list(transport.states) if s.time > restarted + 0.2]
                assert since
                assert all(not s.running and s.fault for s in since)
                moved = np.abs(emulator.physics.position[0] - held).max()
                assert moved <= 2 * RESOLUTION  # stopped: the trial did not resume
                assert emulator.firmware[0].commands == commands  # no velocity command at all
                driver.rehome()
                _wait_for(lambda: not loop.fault, 1, "the trial to resume")
                _wait_for(lambda: emulator.firmware[0].commands > commands, 1, "commands")
            finally:
                loop.stop()
                thread.join(5)
    assert not thread.is_alive()


def _answer_with(
    version: int, capabilities_version: int, done: threading.Event
) -> Callable[[int], None]:
    """An MCU on the pty ``fd`` speaking frames of ``version`` whose Capabilities claim
    ``capabilities_version``, reporting every 5 ms until ``done``."""

    def serve(fd: int) -> None:
        splitter, start = FrameSplitter(), time.monotonic()
        os.set_blocking(fd, False)
        for seq in range(1000):  # 5 s at most
            if done.is_set():
                return
            try:
                data = os.read(fd, 4096)
            except (BlockingIOError, OSError):
                data = b""
            for raw in splitter.feed(data):
                if isinstance(decode_frame(raw)[1], Hello):
                    answer = Capabilities(
                        capabilities_version, 7, 90, 5000, 1000, 0.05, 1e-4, 10.0, 0, 0, 1
                    )
                    os.write(fd, encode_frame(answer, seq, version))
            report = SensorReport(round((time.monotonic() - start) * 1e6), (0, 0, 0), (0, 0, 0), 1)
            try:
                os.write(fd, encode_frame(report, seq, version))
            except OSError:
                return
            time.sleep(0.005)

    return serve


@pytest.mark.parametrize(
    ("frames", "claimed"), [(1, 1), (2, 7)], ids=["other-frames", "other-capabilities"]
)
def test_incompatible_firmware_is_one_line_naming_both_versions(
    tmp_path: Path, frames: int, claimed: int
) -> None:
    mcu, host = os.openpty()
    tty.setraw(host)
    link = tmp_path / "mcu"
    link.symlink_to(os.ttyname(host))
    done = threading.Event()
    firmware = threading.Thread(target=_answer_with(frames, claimed, done), args=(mcu,))
    firmware.start()
    driver = SerialDriver(LinkConfig(str(link)), MonotonicClock(), Counter())
    began = time.monotonic()
    with pytest.raises(SerialLinkError) as refused:
        driver.connect()
    took = time.monotonic() - began
    done.set()
    firmware.join()
    os.close(mcu)
    os.close(host)
    assert str(refused.value) == (
        f"--port {link}: the robot's firmware speaks serial link version {claimed}, this host "
        "version 2: update one of them"
    )
    assert took < 1.0  # said at once, not after the connect timeout


def test_the_emulated_version_1_firmware_is_refused(tmp_path: Path) -> None:
    with (
        _emulated(tmp_path, FirmwareVariant(link_version=1)) as emulator,
        pytest.raises(SerialLinkError, match="speaks serial link version 1, this host version 2"),
    ):
        _driver(emulator).connect()
    assert emulator.firmware[0].bad_frames >= 1  # it dropped the Hello: a v1 MCU cannot parse it


@stall_retried
def test_reads_and_rehome_feed_the_watchdog_and_a_stalled_caller_lets_it_trip(
    tmp_path: Path, firmware_kind: str
) -> None:
    with _emulated(tmp_path, firmware=firmware_kind) as emulator, _driver(emulator) as driver:
        firmware = emulator.firmware[0]
        driver.command(np.zeros(3), 0.0)  # the first command arms the motors
        _wait_for(lambda: not firmware.watchdog_tripped, 1, "the first command")
        driver.rehome()  # 20 reports: longer than the watchdog, with no command
        assert not firmware.watchdog_tripped
        until = time.monotonic() + 0.5
        while time.monotonic() < until:  # a loop at rest: it reads every δt, commands nothing
            assert driver.read().fault == ""
            time.sleep(DT)
        assert not firmware.watchdog_tripped
        stalled = time.monotonic()  # the caller stops: the port's thread must not feed it
        _wait_for(lambda: firmware.watchdog_tripped, 1, "the watchdog")
        assert time.monotonic() - stalled < WATCHDOG + 0.1


@stall_retried
def test_connect_after_close_starts_afresh(tmp_path: Path, firmware_kind: str) -> None:
    with _emulated(tmp_path, firmware=firmware_kind) as emulator:
        driver = _driver(emulator)
        for _ in range(2):
            driver.connect()
            reading = driver.read()
            driver.close()
            assert reading.fault == ""
            assert reading.force is not None


def test_an_unexpected_error_on_the_ports_thread_is_counted_reported_and_reconnected(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    dropped: Counter[str] = Counter()
    with _emulated(tmp_path) as emulator, _driver(emulator, dropped) as driver:
        receive = SerialDriver._receive
        armed = threading.Event()

        def failing(self: SerialDriver, message: Frame, receipt: float) -> None:
            if armed.is_set() and isinstance(message, SensorReport):
                armed.clear()
                raise ValueError("injected")
            receive(self, message, receipt)

        monkeypatch.setattr(SerialDriver, "_receive", failing)
        armed.set()
        faults: set[str] = set()
        deadline = time.monotonic() + 3.0
        while not (dropped["serial_reader"] and driver.reconnects and "" in faults):
            assert time.monotonic() < deadline, faults
            fault = driver.read().fault
            faults.add(fault if fault or driver.reconnects else "before the reconnect")
            time.sleep(0.002)
        assert dropped["serial_reader"] == 1
        assert "serial reader failed (ValueError: injected)" in faults
        assert not any("restarted" in fault for fault in faults)  # the same boot id: a glitch
