"""The emulator: rig physics and firmware for the listed robots, in real time, on ptys.

One thread runs the loop at ``loop_rate`` on absolute deadlines. Between ticks it waits on the
ptys with ``select`` and hands each command to the firmware stamped with its arrival time, so a
command's ramp starts when it arrived, not at the next tick. After a stall longer than
``MAX_CATCH_UP`` (the process was stopped) the physics skips ahead instead of racing; the MCUs'
clocks, like real ones, keep counting through it.
"""

from __future__ import annotations

import select
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import scipy.sparse as sp

from cohesive.protocols.hardware import Hardware, Rig
from cohesive.protocols.scenario import Scenario
from cohesive.twin.emulation.firmware import Firmware
from cohesive.twin.emulation.physics import RigPhysics
from cohesive.twin.emulation.ptys import RobotPty
from cohesive.twin.network import spring_laplacian

MAX_CATCH_UP = 0.05
"""Seconds of physics the loop catches up after a stall; beyond that it skips ahead."""


def rig_laplacian(scenario: Scenario, robots: list[str], rig: Rig | None) -> sp.csr_array:
    """The true spring Laplacian [N/m] among ``robots``: the scenario's springs between two of
    them, with the rig's stiffness where it gives one."""
    true = {frozenset(s.between): s.stiffness for s in (rig.springs if rig else [])}
    listed = set(robots)
    springs = [
        (*spring.between, true.get(frozenset(spring.between), spring.stiffness))
        for spring in scenario.springs
        if listed.issuperset(spring.between)
    ]
    return spring_laplacian(robots, springs)


@dataclass(frozen=True)
class EmulatorStats:
    """Counts over the emulator's life."""

    ticks: int
    skipped: float
    """Seconds of physics skipped after stalls."""
    commands: dict[str, int]
    bad_frames: dict[str, int]
    lost_writes: int


class Emulator:
    """The listed robots of ``scenario`` on ptys linked under ``links``. ``start`` runs the
    loop on its own thread; ``close`` stops it and removes the ptys."""

    def __init__(
        self,
        scenario: Scenario,
        robots: list[str],
        links: Path,
        rig: Rig | None = None,
        seed: int | None = None,
    ) -> None:
        hardware: Hardware = rig.hardware if rig and rig.hardware else scenario.hardware
        self.robots = robots
        self.physics = RigPhysics(hardware, rig_laplacian(scenario, robots, rig), seed)
        config = {robot.id: robot for robot in scenario.robots}
        self.firmware = [
            Firmware(k, self.physics, config[rid].force_sign * config[rid].force_scale)
            for k, rid in enumerate(robots)
        ]
        links.mkdir(parents=True, exist_ok=True)
        self.ptys = [RobotPty(links / rid) for rid in robots]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="emulator", daemon=True)
        self._ticks = 0
        self._skipped = 0.0
        self._lost = 0
        self._start = 0.0
        self._powered = 0.0
        """When the MCUs powered up: their clocks run from here, through stalls too."""

    @property
    def ports(self) -> dict[str, Path]:
        """Robot id → the path an agent opens."""
        return {rid: pty.link for rid, pty in zip(self.robots, self.ptys, strict=True)}

    def start(self) -> None:
        """Run the loop on its own thread."""
        self._start = self._powered = time.monotonic()
        self._thread.start()

    def _write(self, pty: RobotPty, data: bytes) -> None:
        if data and not pty.write(data):
            self._lost += 1

    def _serve(self, timeout: float) -> None:
        """Wait up to ``timeout`` s for commands and hand them over with their arrival time."""
        readable, _, _ = select.select([p.master for p in self.ptys], [], [], max(timeout, 0.0))
        if not readable:
            return
        now = time.monotonic() - self._start
        for pty, firmware in zip(self.ptys, self.firmware, strict=True):
            if pty.master in readable and (data := pty.read()):
                self._write(pty, firmware.receive(data, max(now, self.physics.time)))

    def _tick(self) -> None:
        self.physics.step()
        self._ticks += 1
        encoder = self.physics.encoder()
        load_cell = self.physics.load_cell()
        t = self.physics.time
        clock_us = round((time.monotonic() - self._powered) * 1e6)
        for k, (pty, firmware) in enumerate(zip(self.ptys, self.firmware, strict=True)):
            self._write(pty, firmware.tick(t, clock_us, encoder[k], load_cell[k]))

    def _run(self) -> None:
        h = self.physics.h
        while not self._stop.is_set():
            behind = time.monotonic() - self._start - self.physics.time
            if behind > MAX_CATCH_UP:
                skip = behind - h
                self._start += skip
                self._skipped += skip
            for _ in range(int((time.monotonic() - self._start - self.physics.time) / h)):
                self._tick()  # at most MAX_CATCH_UP of steps: the ptys are served after them
            self._serve(self._start + self.physics.time + h - time.monotonic())

    def stats(self) -> EmulatorStats:
        """Counts so far (read from any thread; approximate while running)."""
        return EmulatorStats(
            ticks=self._ticks,
            skipped=self._skipped,
            commands={rid: fw.commands for rid, fw in zip(self.robots, self.firmware, strict=True)},
            bad_frames={
                rid: fw.bad_frames for rid, fw in zip(self.robots, self.firmware, strict=True)
            },
            lost_writes=self._lost,
        )

    def close(self) -> None:
        """Stop the loop and remove the ptys."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        for pty in self.ptys:
            pty.close()

    def __enter__(self) -> Emulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
