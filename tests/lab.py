"""A lab of machines for tests across hosts: each machine a Linux network namespace with its own
address and its own CLOCK_MONOTONIC (a time namespace), joined to one switch. Needs root (CI
runs as root).

Every machine's link is a veth pair to a bridge in a switch namespace, on 10.77.0.0/24. A link
can be cut and restored (the switch's end goes down, so nothing on it gets through, and no
connection is reset: a partition, as when a cable is pulled), or be built as a degraded link
instead: two TAP devices with a userspace relay between them (``TapRelay``) that can delay and
lose Ethernet frames, since this kernel has no netem. The kernel's TCP then meets real loss.

Each machine also has its own hostname (a UTS namespace). A process runs on a machine with
``nsenter`` into its namespaces: what it starts shares them.
The files of the trial (logs, robot configs, keys) are ordinary files that every machine sees,
as a lab's shared folder would be. ``close`` ends every process the lab started and removes
every namespace and interface, also after a failure.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import heapq
import os
import random
import select
import shlex
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from cohesive.agent.scheduling import rt_priority_for_new_threads
from tests.runtime import wait_said

CLI = [sys.executable, "-m", "cohesive.cli"]
SUBNET = "10.77.0"
"""The lab's /24: the machines' addresses are SUBNET.<n>."""
RELAY_PRIORITY = 20
"""SCHED_FIFO priority of a relayed link's thread, and of a cut: above the trials' control
processes, as the kernel's own networking is."""
STOP_WAIT = 10.0
"""Seconds a process gets to end after SIGINT before it is killed."""
_TUNSETIFF = 0x400454CA
_IFF_TAP, _IFF_NO_PI = 0x0002, 0x1000
_SIOCGIFFLAGS, _SIOCSIFFLAGS, _IFF_UP = 0x8913, 0x8914, 0x1
_IFREQ = "16sH22x"
"""struct ifreq with its flags: the interface's name, then ifr_flags (40 bytes)."""
_CLONE_NEWNET = 0x40000000


@dataclass(frozen=True)
class LinkFaults:
    """What a degraded link does to each frame, both ways."""

    delay: float
    """One-way delay added [s]."""
    loss: float
    """Fraction of frames lost (0–1), at random (seeded: each run loses the same frames)."""


class TapRelay:
    """Moves Ethernet frames between two TAP devices on one thread until ``close``: each
    delayed by ``faults.delay`` and lost with probability ``faults.loss`` (``faults`` may be
    set from any thread; none at first). Counts what it moved and lost."""

    def __init__(self, near: str, far: str) -> None:
        self._fds = [_open_tap(near), _open_tap(far)]
        self.faults = LinkFaults(delay=0.0, loss=0.0)
        self._random = random.Random(1)
        self.frames = 0
        self.lost = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tap-relay", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        # A link must not wait for the CPU behind a browser: SCHED_FIFO for this thread alone.
        param = os.sched_param(RELAY_PRIORITY)
        os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO, param)
        due: list[tuple[float, int, int, bytes]] = []
        """(when, order, fd to write, frame), soonest first."""
        order = 0
        while not self._stop.is_set():
            wait = max(0.0, due[0][0] - time.monotonic()) if due else 0.05
            readable, _, _ = select.select(self._fds, [], [], min(wait, 0.05))
            now = time.monotonic()
            for fd in readable:
                try:
                    frame = os.read(fd, 65536)
                except OSError:
                    return  # the device went with its namespace
                self.frames += 1
                faults = self.faults
                if self._random.random() < faults.loss:
                    self.lost += 1
                    continue
                other = self._fds[1] if fd == self._fds[0] else self._fds[0]
                heapq.heappush(due, (now + faults.delay, order, other, frame))
                order += 1
            while due and due[0][0] <= time.monotonic():
                _, _, fd, frame = heapq.heappop(due)
                with contextlib.suppress(OSError):
                    os.write(fd, frame)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for fd in self._fds:
            os.close(fd)


def _open_tap(name: str) -> int:
    fd = os.open("/dev/net/tun", os.O_RDWR)
    fcntl.ioctl(fd, _TUNSETIFF, struct.pack("16sH", name.encode(), _IFF_TAP | _IFF_NO_PI))
    return fd


def _socket_in(netns: str) -> socket.socket:
    """A datagram socket of network namespace ``netns``: made on a thread of its own that enters
    the namespace and ends (setns moves only its caller), while the socket stays in it."""
    made: list[socket.socket | OSError] = []

    def enter() -> None:
        libc = ctypes.CDLL(None, use_errno=True)
        with open(f"/run/netns/{netns}", "rb") as namespace:
            if libc.setns(namespace.fileno(), _CLONE_NEWNET) != 0:
                made.append(OSError(ctypes.get_errno(), f"setns into {netns}"))
                return
        made.append(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))

    thread = threading.Thread(target=enter, name=f"enter-{netns}")
    thread.start()
    thread.join()
    if isinstance(made[0], OSError):
        raise made[0]
    return made[0]


def _flags(sock: socket.socket, interface: str) -> int:
    """The flags of ``interface`` in ``sock``'s namespace."""
    asked = fcntl.ioctl(sock, _SIOCGIFFLAGS, struct.pack(_IFREQ, interface.encode(), 0))
    flags: int = struct.unpack(_IFREQ, asked)[1]
    return flags


def _set_flags(sock: socket.socket, interface: str, flags: int) -> None:
    """Set the flags of ``interface`` in ``sock``'s namespace; done when this returns."""
    fcntl.ioctl(sock, _SIOCSIFFLAGS, struct.pack(_IFREQ, interface.encode(), flags))


def _ip(*argv: str) -> None:
    subprocess.run(["ip", *argv], check=True, capture_output=True, text=True)


@dataclass
class Machine:
    """One machine of the lab."""

    name: str
    address: str
    clock_offset: int
    """Its CLOCK_MONOTONIC minus the test's [s] (unshare takes whole seconds)."""
    netns: str
    time_ns: Path
    uts_ns: Path
    """Its hostname's namespace: ``hostname`` says the machine's name."""
    port: str
    """Its link's interface on the switch."""

    def command(self, argv: list[str]) -> list[str]:
        """``argv`` run on this machine."""
        return ["nsenter", f"--net=/run/netns/{self.netns}", f"--time={self.time_ns}",
                f"--uts={self.uts_ns}", "--", *argv]  # fmt: skip


@dataclass
class Lab:
    """The machines, the switch and every process started on them (``with`` or ``close``)."""

    folder: Path
    tag: str = field(default_factory=lambda: f"cl{os.getpid() % 100000}")
    machines: dict[str, Machine] = field(default_factory=dict)
    processes: dict[str, subprocess.Popen[str]] = field(default_factory=dict)
    relays: dict[str, TapRelay] = field(default_factory=dict)
    """The relayed machines' links, by machine."""
    _namespaces: list[str] = field(default_factory=list)
    _mounts: list[Path] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.switch = self._namespace("sw")
        _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.switch, "link", "set", "br0", "up")
        self._ports = _socket_in(self.switch)
        """The switch's ports are set up and down through this socket, with no process to start,
        so that a cut's instant is known to microseconds."""

    def _namespace(self, name: str) -> str:
        netns = f"{self.tag}-{name}"
        _ip("netns", "add", netns)
        self._namespaces.append(netns)
        _ip("-n", netns, "link", "set", "lo", "up")
        return netns

    def add(self, name: str, host: int | None, clock_offset: int,
            relayed: bool = False) -> Machine:  # fmt: skip
        """A machine at SUBNET.<host> (None: with no link) whose monotonic clock reads
        ``clock_offset`` seconds ahead of the test's; ``relayed``: its link goes through a
        ``TapRelay`` (``relay``), whose faults a test sets."""
        netns = self._namespace(name)
        port = f"{self.tag}{name}"[-13:] + "p"
        if host is None:
            pass
        elif not relayed:
            _ip("link", "add", "eth0", "netns", netns, "type", "veth", "peer", "name", port,
                "netns", self.switch)  # fmt: skip
        else:
            near = f"{self.tag}{name}"[-13:] + "n"
            self.relays[name] = TapRelay(near, port)
            _ip("link", "set", near, "netns", netns)
            _ip("-n", netns, "link", "set", near, "name", "eth0")
            _ip("link", "set", port, "netns", self.switch)
        address = "" if host is None else f"{SUBNET}.{host}"
        if host is not None:
            _ip("-n", self.switch, "link", "set", port, "master", "br0", "up")
            _ip("-n", netns, "addr", "add", f"{address}/24", "dev", "eth0")
            _ip("-n", netns, "link", "set", "eth0", "up")
        time_ns, uts_ns = self.folder / f"{name}.timens", self.folder / f"{name}.utsns"
        time_ns.touch()
        uts_ns.touch()
        subprocess.run(
            ["unshare", f"--time={time_ns}", f"--uts={uts_ns}", "--monotonic", str(clock_offset),
             "hostname", name],
            check=True,
        )  # fmt: skip
        self._mounts += [time_ns, uts_ns]
        machine = Machine(name, address, clock_offset, netns, time_ns, uts_ns, port)
        self.machines[name] = machine
        return machine

    def start(self, machine: str, name: str, argv: list[str]) -> subprocess.Popen[str]:
        """Start ``cohesive ARGV`` on ``machine`` as ``name``, output in ``log(name)``."""
        assert name not in self.processes, f"{name} is running already"
        log = (self.folder / f"{name}.log").open("w")
        process = subprocess.Popen(
            self.machines[machine].command([*CLI, *argv]),
            stdout=log, stderr=subprocess.STDOUT, text=True, start_new_session=True,
        )  # fmt: skip
        self.processes[name] = process
        return process

    def run(
        self, machine: str, argv: list[str], timeout: float
    ) -> subprocess.CompletedProcess[str]:
        """Run ``cohesive ARGV`` on ``machine`` to its end."""
        return self.execute(machine, [*CLI, *argv], timeout)

    def execute(
        self, machine: str, argv: list[str], timeout: float
    ) -> subprocess.CompletedProcess[str]:
        """Run the program ``argv`` on ``machine`` to its end."""
        return subprocess.run(
            self.machines[machine].command(argv), capture_output=True, text=True, timeout=timeout
        )

    def wrapper(self, machine: str, program: str) -> Path:
        """A script that runs ``program`` with its arguments on ``machine``, for a tool that
        starts a program by its path (as Playwright starts Chromium)."""
        script = self.folder / f"{Path(program).name}-on-{machine}"
        command = shlex.join(self.machines[machine].command([program]))
        script.write_text(f'#!/bin/sh\nexec {command} "$@"\n', encoding="utf-8")
        script.chmod(0o755)
        return script

    def log(self, name: str) -> str:
        return (self.folder / f"{name}.log").read_text(encoding="utf-8")

    def wait_for(self, name: str, line: str, timeout: float = 60.0) -> None:
        """Wait until ``name``'s output holds ``line``; fails if it exits first."""
        wait_said(name, self.processes[name], lambda: self.log(name), line, timeout)

    def stop(self, name: str) -> int:
        """End ``name`` as Ctrl-C would, killing it after STOP_WAIT; its exit code."""
        process = self.processes.pop(name)
        if process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGINT)
            try:
                process.wait(STOP_WAIT)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()
        return process.returncode

    def cut(self, *machines: str) -> dict[str, float]:
        """Pull the machines' cables, one after another within a millisecond: nothing gets
        through until ``restore``. For each machine, the Unix time [s] just before its cable
        went."""
        ports = {machine: self.machines[machine].port for machine in machines}
        flags = {machine: _flags(self._ports, port) for machine, port in ports.items()}
        pulled = {}
        with rt_priority_for_new_threads(RELAY_PRIORITY):  # nothing comes between two steps
            for machine, port in ports.items():
                pulled[machine] = time.time()
                _set_flags(self._ports, port, flags[machine] & ~_IFF_UP)
        return pulled

    def restore(self, *machines: str) -> None:
        for machine in machines:
            port = self.machines[machine].port
            _set_flags(self._ports, port, _flags(self._ports, port) | _IFF_UP)

    def close(self) -> None:
        """End every process, then remove every namespace and time namespace."""
        for name in list(self.processes):
            self.stop(name)
        for relay in self.relays.values():
            relay.close()
        self._ports.close()
        for netns in reversed(self._namespaces):
            subprocess.run(["ip", "netns", "del", netns], capture_output=True)
        for mount in self._mounts:
            subprocess.run(["umount", str(mount)], capture_output=True)

    def __enter__(self) -> Lab:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
