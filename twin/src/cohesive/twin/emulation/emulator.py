"""The emulator: rig physics and firmware for the listed robots, in real time, on ptys.

One thread runs the loop at ``loop_rate`` on absolute deadlines. Between ticks it waits on the
ptys with ``select`` and hands each command to the firmware stamped with its arrival time, so a
command's ramp starts when it arrived, not at the next tick. After a stall longer than
``MAX_CATCH_UP`` (the process was stopped) the physics skips ahead instead of racing; the MCUs'
clocks, like real ones, keep counting through it. ``stats().latest`` says how far the loop fell
behind: an emulated MCU keeps the protocol's timing only as well as its host lets it.

Each time a robot's watchdog stops it (it tripped, and the robot slowed below
``STOPPED_SPEED``) its ``RobotStatus`` goes to ``watchdog_stops``; ``wait_stopped`` waits for
every robot to be so, as when its agent died. ``restart`` restarts one robot's MCU, and the
rig's firmware variant (``[firmware] restart_after``) has each one restart by itself once. The
folder of port links holds EMULATOR_MARKER while the emulator runs.

``firmware`` picks each MCU's code: "python", the reference model (``firmware.Firmware``, whose
velocity loop is the physics' own), or "c", the reference firmware in C that boards run
(``native_firmware.NativeFirmware``, built on first use), whose loop computes the drive of
every step.
"""

from __future__ import annotations

import contextlib
import queue
import random
import select
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from cohesive.protocols.hardware import EMULATOR_MARKER, FirmwareVariant, Hardware, Rig
from cohesive.protocols.scenario import Scenario
from cohesive.twin.emulation.firmware import Firmware
from cohesive.twin.emulation.native_firmware import NativeFirmware
from cohesive.twin.emulation.physics import RigPhysics
from cohesive.twin.emulation.ptys import RobotPty
from cohesive.twin.network import spring_laplacian

MAX_CATCH_UP = 0.05
"""Seconds of physics the loop catches up after a stall; beyond that it skips ahead."""
ORPHAN_WATCH = 1.0
"""Seconds an emulator whose launcher is gone waits for every robot's watchdog to stop it: the
orphaned agents' last commands come within their loop's period, the watchdog trips after that,
and it all fits in the lifeline's ORPHAN_GRACE."""
STOPPED_SPEED = 1e-3
"""A robot slower than this [m/s] has stopped: a robot holding on a quantised encoder dithers
around its count at a few tenths of a mm/s."""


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
    latest: float
    """The longest the loop fell behind real time [s]: a stall of the process or its host."""
    commands: dict[str, int]
    bad_frames: dict[str, int]
    lost_writes: int


@dataclass(frozen=True)
class RobotStatus:
    """One emulated robot's state, as its MCU and rig show it."""

    robot: str
    watchdog_tripped: bool
    speed: float
    """True speed [m/s]."""
    unfed: float
    """Seconds since a command or heartbeat last fed its watchdog."""

    @property
    def stopped_by_watchdog(self) -> bool:
        """Its watchdog tripped and it has stopped."""
        return self.watchdog_tripped and self.speed < STOPPED_SPEED

    def describe(self) -> str:
        """One phrase: "r1 stopped by its watchdog (0.0000 m/s, 131 ms unfed)"."""
        if self.stopped_by_watchdog:
            state = "stopped by its watchdog"
        elif self.watchdog_tripped:
            state = "stopping by its watchdog"
        else:
            state = "driven"
        return f"{self.robot} {state} ({self.speed:.4f} m/s, {1e3 * self.unfed:.0f} ms unfed)"


class Emulator:
    """The listed robots of ``scenario`` on ptys linked under ``links``. ``start`` runs the
    loop on its own thread; ``close`` stops it and removes the ptys. The rig's ``[firmware]``
    variant is every robot's firmware."""

    def __init__(
        self,
        scenario: Scenario,
        robots: list[str],
        links: Path,
        rig: Rig | None = None,
        seed: int | None = None,
        firmware: str = "python",
    ) -> None:
        if firmware not in ("python", "c"):
            raise ValueError(f"firmware {firmware!r}: the emulator runs 'python' or 'c'")
        hardware: Hardware = rig.hardware if rig and rig.hardware else scenario.hardware
        self.robots = robots
        self.physics = RigPhysics(hardware, rig_laplacian(scenario, robots, rig), seed)
        config = {robot.id: robot for robot in scenario.robots}
        self._gains = [config[rid].force_sign * config[rid].force_scale for rid in robots]
        self.variant = rig.firmware if rig else FirmwareVariant()
        self._native = firmware == "c"
        self._boot = random.SystemRandom().getrandbits(32)
        """The boot id before the next MCU's power-up (each power-up takes the next one); not
        from ``seed``: two emulators with one seed are still two MCUs."""
        self.firmware: list[Firmware | NativeFirmware] = [
            self._firmware(k) for k in range(len(robots))
        ]
        self._restarted = [False] * len(robots)
        """Whether each robot's variant restart (restart_after) happened."""
        links.mkdir(parents=True, exist_ok=True)
        self._marker = links / EMULATOR_MARKER
        self._marker.write_text("ports of cohesive emulate\n", encoding="utf-8")
        self.ptys = [RobotPty(links / rid) for rid in robots]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="emulator", daemon=True)
        self._ticks = 0
        self._skipped = 0.0
        self._latest = 0.0
        self._lost = 0
        self._start = 0.0
        self._powered = [0.0] * len(robots)
        """When each MCU powered up (monotonic): its clock runs from here, through stalls too."""
        self._restarts: queue.SimpleQueue[int] = queue.SimpleQueue()
        self._stopped = [True] * len(robots)
        """Whether each robot's stop by its watchdog was reported (none is driven at start)."""
        self._changed = threading.Condition()
        self.watchdog_stops: queue.SimpleQueue[RobotStatus | None] = queue.SimpleQueue()
        """Each stop of a robot by its watchdog, as it happens (from the loop's thread); a
        reader may put None to end its own reading."""

    def _firmware(self, index: int) -> Firmware | NativeFirmware:
        self._boot = (self._boot + 1) % (1 << 32) or 1
        kind = NativeFirmware if self._native else Firmware
        return kind(index, self.physics, self._gains[index], self.variant, self._boot)

    @property
    def ports(self) -> dict[str, Path]:
        """Robot id → the path an agent opens."""
        return {rid: pty.link for rid, pty in zip(self.robots, self.ptys, strict=True)}

    def start(self) -> None:
        """Run the loop on its own thread."""
        self._start = time.monotonic()
        self._powered = [self._start] * len(self.robots)
        self._thread.start()

    def restart(self, robot: str) -> None:
        """Restart ``robot``'s MCU at the next tick (any thread): its clock and encoder count
        from zero again and its motors hold until a command, as after a brown-out."""
        self._restarts.put(self.robots.index(robot))

    def _restart_pending(self) -> None:
        if after := self.variant.restart_after:
            for k, firmware in enumerate(self.firmware):
                began = firmware.first_command_at
                if (
                    not self._restarted[k]
                    and began is not None
                    and self.physics.time >= began + after
                ):
                    self._restarted[k] = True
                    self._restarts.put(k)
        while not self._restarts.empty():
            k = self._restarts.get()
            self.physics.hold(k, self.physics.time)
            self.firmware[k] = self._firmware(k)
            self._powered[k] = time.monotonic()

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
        self._restart_pending()
        self._step()
        self._ticks += 1
        encoder = self.physics.encoder()
        load_cell = self.physics.load_cell()
        t = self.physics.time
        now = time.monotonic()
        for k, (pty, firmware) in enumerate(zip(self.ptys, self.firmware, strict=True)):
            clock_us = round((now - self._powered[k]) * 1e6)
            self._write(pty, firmware.tick(t, clock_us, encoder[k], load_cell[k]))
        self._note_watchdog_stops()

    def _step(self) -> None:
        """One physics step under the MCUs' velocity loops: the C firmware's drive, or the
        Python model's (the physics' own loop)."""
        if not self._native:
            self.physics.step()
            return
        encoder = self.physics.encoder()
        end = self.physics.time + self.physics.h
        drive = np.zeros_like(encoder)
        for k, firmware in enumerate(self.firmware):
            if isinstance(firmware, NativeFirmware):
                drive[k] = firmware.control(end, encoder[k])
        self.physics.advance(drive)

    def _note_watchdog_stops(self) -> None:
        """Report each robot that its watchdog has newly stopped."""
        tripped = np.array([firmware.watchdog_tripped for firmware in self.firmware])
        if not any(tripped) and not any(self._stopped):
            return
        stopped = tripped & (np.linalg.norm(self.physics.velocity, axis=1) < STOPPED_SPEED)
        for k in range(len(self.robots)):
            if stopped[k] and not self._stopped[k]:
                self.watchdog_stops.put(self.status(k))
            self._stopped[k] = bool(stopped[k]) or (self._stopped[k] and tripped[k])
        with self._changed:
            self._changed.notify_all()

    def lag(self) -> float:
        """How far [s] the rig's physics is behind the host clock now, a step at most when the
        loop keeps up (any thread; approximate while running)."""
        return max(time.monotonic() - self._start - self.physics.time, 0.0)

    def status(self, index: int) -> RobotStatus:
        """Robot ``index``'s state now (any thread; approximate while running)."""
        firmware = self.firmware[index]
        return RobotStatus(
            robot=self.robots[index],
            watchdog_tripped=firmware.watchdog_tripped,
            speed=float(np.linalg.norm(self.physics.velocity[index])),
            unfed=max(self.physics.time - firmware.fed_at, 0.0),  # fed by a frame in flight
        )

    def statuses(self) -> list[RobotStatus]:
        """Every robot's state now (any thread; approximate while running)."""
        return [self.status(k) for k in range(len(self.robots))]

    def wait_stopped(self, timeout: float) -> bool:
        """Wait up to ``timeout`` [s] for every robot to be stopped by its watchdog (with the
        loop running); whether they are."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while not all(s.stopped_by_watchdog for s in self.statuses()):
                left = deadline - time.monotonic()
                if left <= 0 or not self._thread.is_alive():
                    return False
                self._changed.wait(left)
        return True

    def _run(self) -> None:
        h = self.physics.h
        while not self._stop.is_set():
            behind = self.lag()
            self._latest = max(self._latest, behind - h)  # a step is due every h
            if behind > MAX_CATCH_UP:
                skip = behind - h
                self._start += skip
                self._skipped += skip
                for firmware in self.firmware:
                    if isinstance(firmware, NativeFirmware):
                        firmware.skip(skip)
            for _ in range(int((time.monotonic() - self._start - self.physics.time) / h)):
                self._tick()  # at most MAX_CATCH_UP of steps: the ptys are served after them
            self._serve(self._start + self.physics.time + h - time.monotonic())

    def stats(self) -> EmulatorStats:
        """Counts so far (read from any thread; approximate while running)."""
        return EmulatorStats(
            ticks=self._ticks,
            skipped=self._skipped,
            latest=self._latest,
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
        with contextlib.suppress(FileNotFoundError):
            self._marker.unlink()

    def __enter__(self) -> Emulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
