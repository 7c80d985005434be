"""Faults in distributed trials: a killed or frozen agent ends the trial cleanly, naming the
robot; hardware robots whose agents are killed are stopped by their MCUs' watchdogs; a launcher
killed with SIGKILL leaves no process of its trial behind, and its emulator's last word is every
robot stopped by its watchdog; malformed messages on every subscribed key are dropped and
counted, never reaching the law. Every test waits on readiness signals from the network and uses
free ports."""

from __future__ import annotations

import contextlib
import json
import math
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import msgspec
import pytest
import zenoh

from cohesive.agent.process import PARENT_FD
from cohesive.protocols import keys
from cohesive.protocols.messages import (
    Command,
    MessageError,
    RobotState,
    Snapshot,
    TwinStatus,
    decode,
    encode,
)
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions, open_session
from tests.runtime import RT_FLAGS, free_endpoint

PAPER = "scenarios/paper.toml"
ORPHANS_WITHIN = 2.0
"""Seconds after a launcher's SIGKILL within which no process of its trial may be left."""
WATCHDOG = load_scenario(PAPER).hardware.watchdog
"""The emulated MCUs' watchdog [s]."""
BRAKING = 0.25
"""Seconds a robot may take to come to rest once its watchdog tripped (from full speed it takes
about 0.1 s on the emulated rig), plus scheduling."""
STOPPED = re.compile(r"(r\d) stopped by its watchdog \((\d+\.\d+) m/s, (\d+) ms unfed\)")
"""A robot's stop by its watchdog, as the emulator says it: id, speed [m/s], time unfed [ms]."""
pytestmark = pytest.mark.slow


def _up(endpoint: str, fleet: str, *extra: str) -> subprocess.Popen[str]:
    argv = [sys.executable, "-m", "cohesive.cli", "up", PAPER, "--listen", endpoint]
    return subprocess.Popen(
        [*argv, "--fleet", fleet, "--json", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@contextmanager
def _client(endpoint: str, launcher: subprocess.Popen[str]) -> Iterator[zenoh.Session]:
    """A client session to the launcher's router, retried until the router is up."""
    deadline = time.monotonic() + 30.0
    while True:
        try:
            session = open_session(NetworkOptions(connect=(endpoint,)), "client")
            break
        except Exception:
            if time.monotonic() > deadline or launcher.poll() is not None:
                raise
            time.sleep(0.05)  # polling for the router to listen, bounded above
    try:
        yield session
    finally:
        session.close()  # type: ignore[no-untyped-call]


def _processes_of(fleet: str) -> list[int]:
    """PIDs whose command line carries this fleet (agents, twin, launcher)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if fleet.encode() in argv:
            found.append(int(entry.name))
    return found


def _agent_pid(fleet: str, robot: str) -> int:
    for pid in _processes_of(fleet):
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        if b"agent" in argv and robot.encode() in argv:
            return pid
    raise AssertionError(f"no agent process for {robot} in fleet {fleet}")


def _statuses(session: zenoh.Session, fleet: str) -> queue.SimpleQueue[tuple[float, TwinStatus]]:
    received: queue.SimpleQueue[tuple[float, TwinStatus]] = queue.SimpleQueue()

    def keep(sample: zenoh.Sample) -> None:
        with contextlib.suppress(MessageError):  # the garbage this module injects
            received.put((time.monotonic(), decode(sample.payload.to_bytes(), TwinStatus)))

    session.declare_subscriber(keys.twin(fleet, "status"), keep)
    return received


def _wait_phase(
    statuses: queue.SimpleQueue[tuple[float, TwinStatus]], phase: str, timeout: float
) -> tuple[float, TwinStatus]:
    deadline = time.monotonic() + timeout
    while True:
        at, status = statuses.get(timeout=max(deadline - time.monotonic(), 0.001))
        if status.phase == phase:
            return at, status


def _wait_steps(session: zenoh.Session, fleet: str, steps: int, timeout: float) -> None:
    seen: queue.SimpleQueue[int] = queue.SimpleQueue()

    def keep(sample: zenoh.Sample) -> None:
        with contextlib.suppress(MessageError):
            seen.put(decode(sample.payload.to_bytes(), Snapshot).step)

    subscriber = session.declare_subscriber(keys.twin(fleet, "snapshot"), keep)
    deadline = time.monotonic() + timeout
    while seen.get(timeout=max(deadline - time.monotonic(), 0.001)) < steps:
        pass
    subscriber.undeclare()  # type: ignore[no-untyped-call]


@pytest.mark.parametrize(
    ("sig", "notice_within"), [(signal.SIGKILL, 1.0), (signal.SIGSTOP, 2.0)], ids=["kill", "freeze"]
)
def test_lost_agent_ends_the_trial_naming_the_robot(sig: int, notice_within: float) -> None:
    endpoint, fleet = free_endpoint(), f"fault-{sig}-{os.getpid()}"
    launcher = _up(endpoint, fleet, "--clock", "realtime", "--duration", "60")
    try:
        with _client(endpoint, launcher) as session:
            statuses = _statuses(session, fleet)
            _wait_steps(session, fleet, 30, timeout=60.0)
            victim = _agent_pid(fleet, "r2")
            struck = time.monotonic()
            os.kill(victim, sig)
            noticed, status = _wait_phase(statuses, "failed", timeout=10.0)
            assert noticed - struck < notice_within
            assert "r2" in status.reason
        out, err = launcher.communicate(timeout=30.0)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.communicate()
    assert launcher.returncode == 1
    lines = err.strip().splitlines()
    assert lines[-1].startswith("cohesive up: error:")
    assert "r2" in lines[-1]
    assert "Traceback" not in err
    assert out == ""
    assert _processes_of(fleet) == []


def _lines(process: subprocess.Popen[str]) -> queue.SimpleQueue[tuple[float, str]]:
    """Each line ``process`` prints, with when it came (monotonic), from a reader thread."""
    lines: queue.SimpleQueue[tuple[float, str]] = queue.SimpleQueue()

    def read() -> None:
        assert process.stdout is not None
        for line in process.stdout:
            lines.put((time.monotonic(), line.strip()))

    threading.Thread(target=read, daemon=True).start()
    return lines


def test_hardware_robots_whose_agents_are_killed_are_stopped_by_their_watchdogs(
    tmp_path: Path,
) -> None:
    robots = ["r1", "r2"]  # hardware; the twin plays r3 and r4
    emulator = subprocess.Popen(
        [sys.executable, "-m", "cohesive.cli", "emulate", PAPER, "--robots", ",".join(robots),
         "--links", str(tmp_path), *RT_FLAGS],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    said = _lines(emulator)
    endpoint, fleet = free_endpoint(), f"watchdog-{os.getpid()}"
    serial = [f"--serial={rid}={tmp_path / rid}" for rid in robots]
    launcher = _up(endpoint, fleet, *serial, "--agents", "none", "--clock", "realtime",
                   "--duration", "20")  # fmt: skip
    try:
        while said.get(timeout=30.0)[1] != "ready":
            pass
        with _client(endpoint, launcher) as session:
            _wait_steps(session, fleet, 40, timeout=60.0)  # under way: r1 leads, r2 follows
        agents = [pid for pid, command in _trial_processes(launcher.pid, fleet).items()
                  if command == "agent"]  # fmt: skip
        assert len(agents) == len(robots)
        for pid in agents:
            os.kill(pid, signal.SIGKILL)
        killed = time.monotonic()
        stops: dict[str, tuple[float, float, int]] = {}
        while len(stops) < len(robots):
            at, line = said.get(timeout=max(killed + 5.0 - time.monotonic(), 0.001))
            if (found := STOPPED.fullmatch(line)) is not None:
                stops[found[1]] = (at - killed, float(found[2]), int(found[3]))
        launcher.communicate(timeout=30.0)
    finally:
        for process in (launcher, emulator):
            if process.poll() is None:
                process.terminate()
                process.wait(30.0)
    for robot, (after, speed, unfed_ms) in stops.items():
        assert after <= WATCHDOG + BRAKING, (robot, after)
        assert speed <= 0.001, robot  # at rest, to within the encoder's dither
        assert unfed_ms >= 1e3 * WATCHDOG, robot  # nothing fed it: the watchdog stopped it


def _running(pid: int) -> bool:
    """Whether ``pid`` exists and is not a zombie (an orphan's zombie waits for init)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _trial_processes(launcher: int, fleet: str) -> dict[int, str]:
    """PID → subcommand of each process of a trial but its launcher: the launcher's children
    (the emulator's command line names no fleet) and every process naming the fleet."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == launcher:
            continue
        try:
            parent = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if parent == launcher or fleet.encode() in argv:
            found[int(entry.name)] = argv[argv.index(b"cohesive.cli") + 1].decode()
    return found


@pytest.mark.parametrize(
    ("flags", "helper"),
    [
        (["--emulate", "all", "--clock", "realtime"], "emulate"),
        (["--clock", "lockstep", "--record"], "record"),
    ],
    ids=["realtime-emulated", "lockstep-recorded"],
)
def test_a_launcher_killed_takes_its_whole_trial_with_it(
    flags: list[str], helper: str, tmp_path: Path
) -> None:
    endpoint, fleet = free_endpoint(), f"orphans-{helper}-{os.getpid()}"
    flags = [*flags, str(tmp_path / "trial.mcap")] if helper == "record" else flags
    launcher = _up(endpoint, fleet, *flags, "--duration", "600")
    trial: dict[int, str] = {}
    logs: Path | None = None
    try:
        with _client(endpoint, launcher) as session:
            _wait_steps(session, fleet, 30, timeout=60.0)
        trial = _trial_processes(launcher.pid, fleet)
        logs = Path(os.readlink(f"/proc/{min(trial)}/fd/1")).parent  # the launcher's log folder
        launcher.kill()
        launcher.communicate(timeout=10.0)
        killed = time.monotonic()
        left = list(trial)
        while left and time.monotonic() - killed < ORPHANS_WITHIN:
            time.sleep(0.02)  # polling /proc, bounded by ORPHANS_WITHIN
            left = [pid for pid in left if _running(pid)]
        said = {log.stem: log.read_text(encoding="utf-8") for log in logs.glob("*.log")}
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.communicate()
        for pid in trial:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        if logs is not None:
            shutil.rmtree(logs)  # the launcher had no exit path to remove it
    assert sorted(trial.values()) == sorted(["agent"] * 4 + [helper, "twin"])
    assert [trial[pid] for pid in left] == [], f"left {ORPHANS_WITHIN:g} s after the SIGKILL"
    assert len(said) == len(trial)
    for name, text in said.items():  # each ended by its own SIGTERM path, not given up on
        assert "its launcher is gone; stopping" in text, name
        assert "shutting down took over" not in text, name
    if helper == "emulate":  # its last word: every robot stopped by its own watchdog
        last = said["emulator"].strip().splitlines()[-1]
        states = last.removeprefix("cohesive emulate: last state: ").split("; ")
        stopped = [STOPPED.fullmatch(state) for state in states]
        assert [found[1] for found in stopped if found] == ["r1", "r2", "r3", "r4"], last
        assert all(float(found[2]) <= 0.001 for found in stopped if found), last


def test_a_lifeline_variable_that_names_no_pipe_is_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from cohesive.cli import main

    monkeypatch.setenv(PARENT_FD, "7x")
    assert main(["design", PAPER, "--settling-time", "10"]) == 2
    assert capsys.readouterr().err == (
        f"cohesive design: error: {PARENT_FD}='7x': allowed is a launcher's pipe descriptor; "
        "unset it\n"
    )


def _malformed(kind: type[msgspec.Struct], valid: msgspec.Struct) -> list[bytes]:
    """Garbage, the wrong type, a non-finite number and a wrong version, for one key."""
    as_dict = msgspec.to_builtins(valid)
    nan_field = next((name for name, value in as_dict.items() if isinstance(value, float)), None)
    with_nan = {**as_dict, nan_field: math.nan} if nan_field else {**as_dict, "v": math.nan}
    return [
        b"",
        b"\x00\xffnot msgpack at all",
        encode(Command(kind="start")) if kind is not Command else b"\x91\x01",
        msgspec.msgpack.encode(with_nan),
        msgspec.msgpack.encode({**as_dict, "v": 99}),
    ]


STATE = RobotState(robot="r1", step=0, time=0.0, position=(0.0, 0.0, 0.0),
                   origin=(0.0, 0.0, 0.0), force=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0),
                   command_time=0.0, hold_after=0.0, law="dsr", running=True)  # fmt: skip


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_malformed_messages_on_every_key_are_dropped_and_counted(clock: str) -> None:
    from cohesive.protocols.messages import Health, SenseRequest, Tick

    endpoint, fleet = free_endpoint(), f"garbage-{clock}-{os.getpid()}"
    duration = "120" if clock == "lockstep" else "15"
    launcher = _up(endpoint, fleet, "--clock", clock, "--agents", "r1,r2", "--duration", duration)
    health = Health(robot="r1", steps=1, period_mean_ms=1.0, jitter_p50_ms=1.0,
                    jitter_p99_ms=1.0, overruns=0, sensing_age_p99_ms=1.0, dropped={})  # fmt: skip
    snapshot = Snapshot(step=1, time=0.0, positions=b"\x00" * 96, forces=b"\x00" * 96,
                        deformation=0.0, source=(0.0, 0.0, 0.0))  # fmt: skip
    nan_snapshot = msgspec.structs.replace(snapshot, positions=b"\xff" * 96)
    puts = {
        keys.robot_state(fleet, "r1"): _malformed(RobotState, STATE),  # the twin
        keys.robot_state(fleet, "r3"): _malformed(RobotState, STATE),  # the twin (wrong robot)
        keys.robot_health(fleet, "r1"): _malformed(Health, health),  # the launcher
        keys.twin(fleet, "snapshot"): [*_malformed(Snapshot, snapshot), encode(nan_snapshot)],
        keys.twin(fleet, "status"): _malformed(
            TwinStatus, TwinStatus(phase="ready", agents=[], virtual=[], steps=1)
        ),  # the launcher
        keys.twin(fleet, "tick"): _malformed(Tick, Tick(step=1, forces={"r1": (0.0, 0.0, 0.0)})),
    }
    request = SenseRequest(robot="r1", position=(0.0, 0.0, 0.0))
    queries = {
        keys.robot_command(fleet, "r1"): _malformed(Command, Command(kind="goal", goal=(0, 0, 0))),
        keys.robot_command(fleet, "r3"): _malformed(Command, Command(kind="goal", goal=(0, 0, 0))),
        keys.twin(fleet, "command"): _malformed(Command, Command(kind="stop")),
        keys.twin_sense(fleet, "r1"): _malformed(SenseRequest, request),
    }
    try:
        with _client(endpoint, launcher) as session:
            statuses = _statuses(session, fleet)
            _wait_phase(statuses, "running", timeout=60.0)
            for key, payloads in puts.items():
                for payload in payloads:
                    session.put(key, payload)
            answers = 0
            for key, payloads in queries.items():
                for payload in payloads:
                    answers += len(list(session.get(key, payload=payload, timeout=2.0)))
        out, err = launcher.communicate(timeout=120.0)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.communicate()
    assert launcher.returncode == 0, err
    assert "Traceback" not in err
    result = json.loads(out)
    assert answers == sum(len(p) for p in queries.values())  # each got a (refusing) reply
    dropped = result["dropped"]
    assert dropped["launcher"] >= len(puts[keys.twin(fleet, "snapshot")]) + 2 * 5
    assert dropped["twin"]["state"] >= 10
    assert dropped["twin"]["command"] >= 10
    if clock == "realtime":
        assert dropped["twin"]["sense"] >= 5
    assert dropped["r1"]["command"] >= 5
    if clock == "lockstep":
        assert dropped["r1"]["tick"] >= 5
        reference = subprocess.run(
            [sys.executable, "-m", "cohesive.cli", "sim", PAPER, "--json"],
            capture_output=True, text=True, check=True,
        )  # fmt: skip
        expected = json.loads(reference.stdout)
        assert result["max_deformation_m"] == pytest.approx(expected["max_deformation_m"], rel=1e-9)
    assert math.isfinite(result["max_deformation_m"])
