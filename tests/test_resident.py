"""Resident agents (``cohesive agent --config robot.toml``) on a fleet behind ``cohesive
router``: ``cohesive fleet`` lists them, ``cohesive up --resident`` runs trial after trial on
them without restarting them (lockstep equal to ``cohesive sim``), and a trial that breaks a
robot's own limits is refused with the robot's reason. Real processes on 127.0.0.1."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from cohesive.agent.offers import scenario_digest
from cohesive.protocols import keys
from cohesive.protocols.messages import OfferReply, TrialOffer, decode, encode
from cohesive.protocols.session import NetworkOptions, open_session
from tests.conftest import PAPER
from tests.runtime import RT_FLAGS, dsr_problem, free_endpoint, jitter_ms, unstalled, wait_said

GRID = PAPER.parent / "grid9.toml"
CLI = [sys.executable, "-m", "cohesive.cli"]
READY = "idle, waiting for a trial"
STARTUP = 60.0
"""Seconds every process of the fleet gets to come up (2 cores, several imports of numpy)."""


@dataclass
class Fleet:
    endpoint: str
    folder: Path
    processes: dict[str, subprocess.Popen[str]]

    def log(self, name: str) -> str:
        return (self.folder / f"{name}.log").read_text(encoding="utf-8")

    def run(self, *argv: str | Path, timeout: float = 180.0) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [*CLI, *map(str, argv), "--connect", self.endpoint],
            capture_output=True, text=True, timeout=timeout,
        )  # fmt: skip


def _start(folder: Path, name: str, argv: list[str]) -> subprocess.Popen[str]:
    log = (folder / f"{name}.log").open("w")
    return subprocess.Popen([*CLI, *argv], stdout=log, stderr=subprocess.STDOUT, text=True)


def _wait_for(fleet: Fleet, name: str, line: str) -> None:
    wait_said(name, fleet.processes[name], lambda: fleet.log(name), line, STARTUP)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    """A router, two soft resident robots r1 and r2, and a hardware resident h1 on an emulated
    serial port (the emulator plays the paper's r4 for it)."""
    folder = tmp_path_factory.mktemp("fleet")
    endpoint = free_endpoint()
    fleet = Fleet(endpoint, folder, {})
    for robot_id in ("r1", "r2"):
        (folder / f"{robot_id}.toml").write_text(f'id = "{robot_id}"\ndriver = "sim"\n')
    try:
        fleet.processes["router"] = _start(folder, "router", ["router", "--listen", endpoint])
        emulate = ["emulate", str(PAPER), "--robots", "r4", "--links", str(folder), *RT_FLAGS]
        fleet.processes["emulator"] = _start(folder, "emulator", emulate)
        _wait_for(fleet, "emulator", "ready")
        (folder / "h1.toml").write_text(
            f'id = "h1"\nport = "{folder / "r4"}"\nmax_speed = 0.05\n'
            "[envelope]\nlower = [-1.0, -1.0, -0.1]\nupper = [1.0, 1.0, 0.1]\n"
        )
        for robot_id in ("r1", "r2", "h1"):
            argv = ["agent", "--config", str(folder / f"{robot_id}.toml"), "--connect", endpoint]
            argv += RT_FLAGS
            fleet.processes[robot_id] = _start(folder, robot_id, argv)
        for robot_id in ("r1", "r2", "h1"):
            _wait_for(fleet, robot_id, READY)
        yield fleet
    finally:
        for process in reversed(fleet.processes.values()):
            process.terminate()
        for process in fleet.processes.values():
            try:
                process.wait(15)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def _offer_now(fleet: Fleet, robot_id: str) -> tuple[bool, str]:
    """Offer the paper's lockstep trial to ``robot_id`` straight over Zenoh: (accepted, reason)."""
    offer = TrialOffer(
        trial="direct", scenario=PAPER.read_text(), sha256=scenario_digest(PAPER.read_text()),
        clock="lockstep", law="dsr", duration=1.0,
    )  # fmt: skip
    with open_session(NetworkOptions(connect=(fleet.endpoint,)), "client") as session:
        replies = list(
            session.get(keys.robot_offer("default", robot_id), payload=encode(offer), timeout=5.0)
        )
    reply = decode(replies[0].ok.payload.to_bytes(), OfferReply)
    return reply.accepted, reply.reason


def _listing(fleet: Fleet) -> dict[str, dict[str, Any]]:
    done = fleet.run("fleet", "--json", timeout=60)
    assert done.returncode == 0, done.stderr
    return {row["id"]: row for row in json.loads(done.stdout)["robots"]}


def _sim(scenario: Path, duration: str) -> dict[str, Any]:
    done = subprocess.run(
        [*CLI, "sim", str(scenario), "--duration", duration, "--json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    result: dict[str, Any] = json.loads(done.stdout)
    return result


def _lockstep(fleet: Fleet, scenario: Path, duration: str) -> dict[str, Any]:
    done = fleet.run(
        "up", scenario, "--resident", "all", "--clock", "lockstep", "--duration", duration, "--json"
    )
    assert done.returncode == 0, done.stderr
    result: dict[str, Any] = json.loads(done.stdout)
    return result


def test_fleet_lists_every_resident_with_its_state(fleet: Fleet) -> None:
    robots = _listing(fleet)
    assert set(robots) == {"r1", "r2", "h1"}
    assert {robots[rid]["driver"] for rid in ("r1", "r2")} == {"sim"}
    assert robots["h1"]["driver"] == "serial"
    assert robots["h1"]["port"] == str(fleet.folder / "r4")
    for robot_id, row in robots.items():
        assert row["state"] == "idle", row
        assert row["resident"] is True
        assert row["pid"] == fleet.processes[robot_id].pid
    done = fleet.run("fleet")
    assert done.returncode == 0
    header, *rows = done.stdout.splitlines()[1:]
    assert header.split()[:3] == ["ROBOT", "HOST", "VERSION"]
    assert sorted(row.split()[0] for row in rows) == ["h1", "r1", "r2"]


def test_trials_run_on_the_same_residents_and_equal_sim(fleet: Fleet) -> None:
    before = _listing(fleet)
    for scenario, duration in ((PAPER, "10"), (GRID, "5")):
        trial = _lockstep(fleet, scenario, duration)
        expected = _sim(scenario, duration)
        assert trial["resident"] == ["r1", "r2"], trial
        assert trial["steps"] == expected["steps"]
        for field in ("max_deformation_m", "max_force_n", "max_speed_m_s"):
            assert trial[field] == pytest.approx(expected[field], rel=0, abs=1e-9), field
    after = _listing(fleet)
    for robot_id in ("r1", "r2"):
        assert after[robot_id]["pid"] == before[robot_id]["pid"]
        assert after[robot_id]["state"] == "idle"
        assert fleet.log(robot_id).count("accepted (lockstep, dsr)") >= 2


def test_an_offer_beyond_a_robots_own_limits_is_refused(fleet: Fleet, tmp_path: Path) -> None:
    wide = tmp_path / "wide.toml"  # the paper with h1 for r4 and the default 10 m workspace
    wide.write_text(PAPER.read_text().replace('"r4"', '"h1"'))
    done = fleet.run("up", wide, "--resident", "all", "--duration", "2")
    assert done.returncode == 1, done.stdout
    lines = [line for line in done.stderr.splitlines() if "error" in line]
    assert lines == [
        "cohesive up: error: robot h1 refused the trial: workspace: [-10.0, -10.0, -10.0] … "
        "[10.0, 10.0, 10.0] m leaves this robot's envelope [-1.0, -1.0, -0.1] … [1.0, 1.0, 0.1] "
        "m (robot.toml) on axis 0"
    ], done.stderr
    robots = _listing(fleet)  # r1 and r2 had accepted: the launcher's stop released them
    assert {row["state"] for row in robots.values()} == {"idle"}, robots


def test_a_second_agent_for_a_present_robot_is_refused(fleet: Fleet) -> None:
    done = fleet.run("agent", "--config", fleet.folder / "r1.toml", timeout=60)
    assert done.returncode == 2
    pid = fleet.processes["r1"].pid
    assert "robot r1: another agent for it is already on fleet 'default' (host " in done.stderr
    assert f"pid {pid}); end it first" in done.stderr


def test_a_trial_never_adopts_an_agent_it_did_not_invite(fleet: Fleet) -> None:
    done = fleet.run("up", PAPER, "--clock", "lockstep", "--duration", "1")
    assert done.returncode == 1
    assert "robot r1 is already on fleet 'default'" in done.stderr
    assert "invite it with --resident r1" in done.stderr


def test_residents_that_need_the_twin_stop_and_stay_when_the_operator_dies(fleet: Fleet) -> None:
    up = subprocess.Popen(
        [*CLI, "up", str(PAPER), "--resident", "r1,r2", "--duration", "60", "--connect",
         fleet.endpoint],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + STARTUP
        while not all(_listing(fleet)[rid]["trial"] for rid in ("r1", "r2")):  # under way
            assert up.poll() is None, "the trial ended before it ran"
            assert time.monotonic() < deadline, _listing(fleet)
            time.sleep(0.2)  # polling the fleet, bounded by the deadline
        second = fleet.run("up", PAPER, "--resident", "all", "--clock", "lockstep")
        assert second.returncode == 1
        assert "cohesive up: error: robot r1: it is " in second.stderr
        assert _offer_now(fleet, "r1") == (
            False,
            f"busy: in trial {_listing(fleet)['r1']['trial']} until it ends",
        )
    finally:
        up.kill()
        up.wait()
    deadline = time.monotonic() + 10.0
    while (robots := _listing(fleet)) and {robots[rid]["state"] for rid in ("r1", "r2")} != {
        "idle"
    }:
        assert time.monotonic() < deadline, robots
        time.sleep(0.2)  # polling the fleet, bounded by the deadline
    assert set(robots) == {"r1", "r2", "h1"}
    for robot_id in ("r1", "r2"):
        assert (
            "left (the trial ended, or the operator or network is lost)); idle"
            in (fleet.log(robot_id).splitlines()[-1])
        )


def test_a_hardware_resident_runs_a_mixed_real_time_trial(fleet: Fleet, tmp_path: Path) -> None:
    """h1 on its emulated port takes r4's place; its spring to r3 (spawned by up) is coupled."""
    narrow = tmp_path / "narrow.toml"
    narrow.write_text(
        PAPER.read_text().replace('"r4"', '"h1"')
        + "\n[workspace]\nlower = [-1.0, -1.0, -0.1]\nupper = [1.0, 1.0, 0.1]\n"
    )
    simulated = _sim(narrow, "5")

    def trial() -> dict[str, Any]:
        done = fleet.run("up", narrow, "--resident", "all", "--duration", "5", "--json", *RT_FLAGS)
        assert done.returncode == 0, done.stderr
        result: dict[str, Any] = json.loads(done.stdout)
        return result

    def tracking(result: dict[str, Any]) -> None:
        assert not dsr_problem(result["max_deformation_m"], simulated["max_deformation_m"]), result

    result = unstalled(trial, jitter_ms, tracking)
    assert result["resident"] == ["r1", "r2", "h1"]
    assert result["hardware"] == ["h1"]
    said = fleet.log("h1")
    assert "accepted (realtime, dsr)" in said
    after = said.split("accepted (realtime, dsr)", 1)[1].splitlines()
    # Back to idle once the trial ended; a stall of the idle robot may be logged after it.
    assert any(line.endswith("; idle") for line in after), after
