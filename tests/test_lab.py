"""A fleet across machines: the lab of ``tests/lab.py``, with a router host, an operator host
(the twin, the recorder, the viewer), a laptop with a browser, and one host per robot with its
resident agent. Every link is mTLS and every machine's monotonic clock is its own, seconds to
hours apart. The robots' microcontrollers are the emulator's, in a rig of its own with no
network: their serial ports are ptys, the robots' cables, which no network cut touches. The
spring between the robots is the emulator's physics, not a network: that is the paper's point.

- The paper's trial across the lab: lockstep equals ``cohesive sim`` to 1e-9; real time comes
  within 5 % of it.
- A degraded link (5 ms each way, 1 % of frames lost) to one soft robot: the trial completes.
- Every robot host's cable pulled mid-trial: hardware robots without coupling finish the
  transport on their own, as their own logs show (D̄ within 10 % of an undisturbed trial's);
  ``up`` says it lost them (exit 3), and they come back in ``cohesive fleet`` when the cables
  are back. With soft and coupled robots, those stop within 2 δt with a fault, and ``up`` names
  them.

A real-time trial that misses its bound while the host stalled runs again (``unstalled`` of
``tests/runtime.py``); one that misses it unstalled fails at once.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from playwright.sync_api import expect, sync_playwright

from cohesive.viewer.robot_log_report import aligned_trial
from cohesive.viewer.robot_logs import AgentRun
from tests.conftest import PAPER
from tests.lab import CLI, Lab, LinkFaults
from tests.runtime import RT_FLAGS, dsr_problem, jitter_ms, unstalled
from tests.stalls import retried_on_stall
from tests.viewing import CHROMIUM_ARGS, WAIT_MS, chromium

CARRY = Path(__file__).parent / "scenarios" / "carry10.toml"
ROUTER = "tls/10.77.0.1:7447"
OFFSETS = {"r1": 3, "r2": 600, "r3": 3600, "r4": 5 * 3600}
"""Each robot host's monotonic clock ahead of the test's [s]: seconds to hours."""
IDLE = "idle, waiting for a trial"
DT = 0.03
STOP_PERIODS = 2
"""A robot that needs the network stops moving within this many δt of the cut. Its last reading
came before the cut; the next, δt later, is missed and bridged by the last one, with a command
that ends at the update after, where the second miss holds the robot."""
GOAL_TOLERANCE = 0.02
"""Each robot ends within this fraction of the step of its goal."""
CARRY_STEP = 0.1
"""How far carry10.toml carries the object along y [m]."""
COURSE_TOLERANCE = 0.005
"""After the cut, every robot's course within this of the undisturbed trial's [m] (measured:
up to 2.2 mm; D̄ is set before the cut, in the first 2 s)."""
REAL_TIME_TOLERANCE = 0.05
"""The paper's trial in real time across the lab: D̄ within this of ``cohesive sim``'s,
relative (measured: +1.8 %)."""
CUT_TOLERANCE = 0.10
"""D̄ of the trial with the cut against the undisturbed one's, relative."""
QUIET_RIG = "[hardware]\nforce_noise = 0.0\n"
"""The lab's rig: the default hardware with noiseless load cells. Under DSR the forces peak at
9 mN, so the default noise (3 mN a sample) sets D̄ itself: four undisturbed trials of
carry10.toml gave 4.0–5.0 mm (1 mN a sample: 3.6–4.0 mm), more than the cut may change it;
noiseless, 3.75–3.83 mm, against the simulator's 3.68 mm."""
DEGRADED = LinkFaults(delay=0.005, loss=0.01)
CUT_AT = 5.0
"""Seconds after the robots start running that the cables are pulled (the opening goal follows
the start by a 1 s warm-up)."""

pytestmark = [pytest.mark.slow, pytest.mark.lab]


@dataclass
class Fleet:
    """The lab with its router, and the commands a test runs on it."""

    lab: Lab
    keys: Path
    folder: Path

    def secure(self) -> list[str]:
        return ["--secure", str(self.keys), "--connect", ROUTER]

    def residents(self, drivers: dict[str, str], tag: str) -> Path:
        """Start a resident agent on each robot's host (driver "sim" or "serial": the rig's
        port under ports-TAG); returns the folder of their black-box logs."""
        logs = self.folder / f"logs-{tag}"
        self._clear(*OFFSETS)
        for rid, driver in drivers.items():
            config = self.folder / f"{rid}-{tag}.toml"
            port = f'port = "{self.folder / f"ports-{tag}" / rid}"\n' if driver == "serial" else ""
            config.write_text(
                f'id = "{rid}"\ndriver = "{driver}"\n{port}log_dir = "{logs / rid}"\n',
                encoding="utf-8",
            )
            self.lab.start(rid, rid, ["agent", "--config", str(config), *self.secure(), *RT_FLAGS])
        for rid in drivers:
            self.lab.wait_for(rid, IDLE)
        return logs

    def _clear(self, *names: str) -> None:
        """End what an earlier test left running, had it failed before ending it."""
        for name in names:
            if name in self.lab.processes:
                self.lab.stop(name)

    def end(self, *names: str) -> None:
        for name in names:
            assert self.lab.stop(name) == 0, self.lab.log(name)

    def emulate(self, robots: str, tag: str) -> None:
        """Start the rig's emulator for ``robots``, its ports under ports-TAG. Its load cells
        have no noise (QUIET_RIG), so that two trials differ by what the test did."""
        rig = self.folder / "quiet-rig.toml"
        rig.write_text(QUIET_RIG, encoding="utf-8")
        ports = self.folder / f"ports-{tag}"
        argv = ["emulate", str(CARRY), "--robots", robots, "--links", str(ports), "--rig", str(rig)]
        self._clear(*(name for name in self.lab.processes if name.startswith("emulator-")))
        self.lab.start("rig", f"emulator-{tag}", [*argv, *RT_FLAGS])
        self.lab.wait_for(f"emulator-{tag}", "ready")

    def up(self, *argv: str | Path) -> list[str]:
        return ["up", *map(str, argv), "--resident", "all", "--json", *self.secure(), *RT_FLAGS]

    def run(self, *argv: str | Path, timeout: float = 180.0) -> subprocess.CompletedProcess[str]:
        return self.lab.run("op", [*map(str, argv)], timeout)

    def fleet(self) -> dict[str, str]:
        """Robot → state, as ``cohesive fleet`` on the operator's host lists them."""
        listed = self.run("fleet", "--json", *self.secure(), timeout=60)
        return {robot["id"]: robot["state"] for robot in json.loads(listed.stdout)["robots"]}


def sim(scenario: Path, *argv: str) -> dict[str, Any]:
    done = subprocess.run(
        [*CLI, "sim", str(scenario), "--json", *argv], capture_output=True, text=True, check=True
    )
    result: dict[str, Any] = json.loads(done.stdout)
    return result


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    if os.geteuid() != 0:
        pytest.fail(
            "the lab's network and time namespaces need root: run the suite as root, as CI does"
        )
    folder = tmp_path_factory.mktemp("lab")
    keys = folder / "keys"
    subprocess.run(
        [*CLI, "keys", "init", str(keys), "--scenario", str(PAPER), "--host", "10.77.0.1"],
        check=True, capture_output=True,
    )  # fmt: skip
    with Lab(folder) as lab:
        lab.add("router", 1, clock_offset=7)
        lab.add("op", 2, clock_offset=0)
        lab.add("laptop", 3, clock_offset=40)
        lab.add("rig", None, clock_offset=0)
        for k, (rid, offset) in enumerate(OFFSETS.items()):
            lab.add(rid, 11 + k, offset, relayed=rid == "r2")
        router = ["router", "--secure", str(keys), "--listen", ROUTER, *RT_FLAGS]
        lab.start("router", "router", router)
        lab.wait_for("router", "listening")
        yield Fleet(lab, keys, folder)


def _result(done: subprocess.CompletedProcess[str]) -> dict[str, Any]:
    assert done.returncode == 0, done.stderr
    result: dict[str, Any] = json.loads(done.stdout)
    return result


def test_the_machines_have_their_own_names_and_clocks_seconds_to_hours_apart(fleet: Fleet) -> None:
    probe = "import socket, time; print(socket.gethostname(), time.monotonic())"
    for rid, offset in OFFSETS.items():
        here = time.monotonic()
        host, there = fleet.lab.execute(rid, [sys.executable, "-c", probe], 30).stdout.split()
        assert host == rid
        assert abs(float(there) - here - offset) < 5.0, (rid, there, here)


def test_the_paper_across_the_lab_lockstep_equals_sim_and_real_time_is_close(
    fleet: Fleet,
) -> None:
    """Lockstep is watched live from the laptop's browser: the viewer runs on the operator's
    host, as the observer (real time is not: software WebGL would take both cores)."""
    fleet.residents(dict.fromkeys(OFFSETS, "sim"), "soft")
    listed = json.loads(fleet.run("fleet", "--json", *fleet.secure()).stdout)["robots"]
    assert {robot["id"]: robot["host"] for robot in listed} == {rid: rid for rid in OFFSETS}

    viewer = ["view", "--scenario", str(PAPER), "--host", "10.77.0.2", "--port", "8080"]
    fleet.lab.start("op", "viewer", [*viewer, *fleet.secure()])
    fleet.lab.wait_for("viewer", "serving")
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=fleet.lab.wrapper("laptop", chromium()), args=CHROMIUM_ARGS
        )
        try:
            page = browser.new_page(viewport={"width": 900, "height": 700})
            page.goto("http://10.77.0.2:8080")
            status = page.get_by_text("phase ", exact=False).first
            expect(status).to_contain_text("4 robots", timeout=WAIT_MS)
            lockstep = _result(fleet.run(*fleet.up(PAPER, "--clock", "lockstep")))
            expect(status).to_contain_text("phase done · step 4000", timeout=WAIT_MS)
        finally:
            browser.close()
    fleet.end("viewer")
    reference = sim(PAPER)
    for name in ("max_deformation_m", "max_force_n", "max_speed_m_s"):
        assert abs(lockstep[name] - reference[name]) <= 1e-9, name
    assert lockstep["steps"] == reference["steps"]

    duration = "8"
    simulated = sim(PAPER, "--duration", duration)["max_deformation_m"]
    recording = fleet.folder / "paper.mcap"

    def trial() -> dict[str, Any]:
        recording.unlink(missing_ok=True)
        argv = fleet.up(PAPER, "--clock", "realtime", "--duration", duration, "--record", recording)
        return _result(fleet.run(*argv))

    def close(result: dict[str, Any]) -> None:
        ratio = result["max_deformation_m"] / simulated
        print(f"real time across the lab: D̄ {result['max_deformation_m']:.6f} m against sim "
              f"{simulated:.6f} m ({ratio:.3f}); sensing age p99 "
              f"{result['sensing_age_p99_ms']:.1f} ms; loop jitter p99 "
              f"{result['loop_jitter_p99_ms']:.1f} ms")  # fmt: skip
        assert abs(ratio - 1.0) <= REAL_TIME_TOLERANCE, ratio

    realtime = unstalled(trial, jitter_ms, close)
    recorded = _result(subprocess.run([*CLI, "report", str(recording), "--json"],
                                      capture_output=True, text=True))  # fmt: skip
    assert recorded["max_deformation_m"] == pytest.approx(realtime["max_deformation_m"], rel=0.01)


def test_a_degraded_link_to_one_soft_robot_still_completes_the_trial(fleet: Fleet) -> None:
    """5 ms each way and 1 % of frames lost on r2's link. A lost frame stalls TCP until it is
    sent again, and a reading that misses its δt/2 is bridged by the last one, one step old; two
    missed in a row hold the robot for a step ("stale force reading"). So the trial runs gains
    that ``cohesive design`` makes for readings one step old (delay margin ≥ 1 step; the
    paper's own gains have none), and design's price for that delay is printed. The holds are
    beyond that model, so what the test accepts is that the cohesive law keeps at least half
    its lead: D̄ below half the baseline law's on the same gains (``cohesive sim``)."""
    design = ["design", PAPER, "--settling-time", "10.25", "--sensing-delay", "1", "--json"]
    designed = json.loads(fleet.run(*design).stdout)
    assert designed["delay_margin_steps"] >= 1
    text = PAPER.read_text(encoding="utf-8")
    text = re.sub(r"(?m)^alpha = \S+", f"alpha = {designed['alpha']}", text)
    text = re.sub(r"(?m)^beta = \S+", f"beta = {designed['beta']}", text)
    scenario = fleet.folder / "paper-delay1.toml"
    scenario.write_text(text, encoding="utf-8")
    relay = fleet.lab.relays["r2"]
    argv = fleet.up(scenario, "--clock", "realtime", "--duration", "8")
    baseline = sim(scenario, "--law", "baseline", "--duration", "8")["max_deformation_m"]
    accepted = baseline / 2

    def degraded() -> None:
        relay.faults = DEGRADED
        frames, lost = relay.frames, relay.lost
        try:
            result = _result(fleet.run(*argv))
        finally:
            relay.faults = LinkFaults(delay=0.0, loss=0.0)
        print(f"degraded link (5 ms each way, 1 % lost: {relay.lost - lost} of "
              f"{relay.frames - frames} frames): D̄ {result['max_deformation_m']:.6f} m, accepted "
              f"below {accepted:.6f} m (half the baseline's); design's price for readings 1 step "
              f"old {designed['max_deformation_m']:.6f} m; sensing age p99 "
              f"{result['sensing_age_p99_ms']:.1f} ms; faults {result['faults']}")  # fmt: skip
        assert result["steps"] == round(8 / DT)
        assert relay.lost - lost > 0
        assert result["max_deformation_m"] < accepted

    # The link's delays and losses are the test's, and stall no host: only a stall of the host
    # (tests/stalls.py) runs it again.
    retried_on_stall(degraded)
    fleet.end(*OFFSETS)


def _all_running(fleet: Fleet, robots: list[str]) -> bool:
    """Whether the watcher's latest line has every one of ``robots`` running."""
    for line in reversed(fleet.lab.log("watch").split("\n")[:-1]):  # whole lines only
        if line.startswith("{"):
            states = {robot["id"]: robot["state"] for robot in json.loads(line)["robots"]}
            return all(states.get(rid) == "running" for rid in robots)
    return False


def _cut_mid_trial(fleet: Fleet, argv: list[str], name: str) -> tuple[dict[str, float], int]:
    """Run ``up ARGV`` and pull every robot host's cable CUT_AT s after the robots run; for each
    robot, the Unix time just before its cable went, and up's exit code. The cables are back
    before this returns."""
    robots = list(OFFSETS)
    fleet.lab.start("op", "watch", ["fleet", "--watch", "--json", *fleet.secure()])
    fleet.lab.start("op", name, argv)
    deadline = time.monotonic() + 60
    while not _all_running(fleet, robots):
        assert time.monotonic() < deadline, fleet.lab.log(name)
        time.sleep(0.05)  # the watcher redraws every second; bounded by the deadline
    time.sleep(CUT_AT)
    cuts = fleet.lab.cut(*robots)
    try:
        fleet.lab.processes[name].wait(60)
    finally:
        fleet.lab.restore(*robots)
    return cuts, fleet.lab.stop(name)


def _back_in_the_fleet(fleet: Fleet) -> None:
    deadline = time.monotonic() + 30
    while set(fleet.fleet()) != set(OFFSETS):
        assert time.monotonic() < deadline, fleet.lab.log("watch")[-2000:]
    fleet.end("watch")


def _trials_over(fleet: Fleet) -> dict[str, int]:
    """How many trials each robot's agent has said are over."""
    return {rid: fleet.lab.log(rid).count(" over (") for rid in OFFSETS}


def _over(fleet: Fleet, before: dict[str, int]) -> None:
    """Wait until each robot's agent says one more trial is over than ``before``."""
    deadline = time.monotonic() + 60
    while any(count <= before[rid] for rid, count in _trials_over(fleet).items()):
        assert time.monotonic() < deadline, {rid: fleet.lab.log(rid) for rid in OFFSETS}
        time.sleep(0.2)  # bounded by the deadline


def _report(logs: Path, *argv: str) -> dict[str, Any]:
    return _result(subprocess.run([*CLI, "report", "--robot-logs", str(logs), "--json", *argv],
                                  capture_output=True, text=True))  # fmt: skip


def _robot_jitter(*reports: dict[str, Any]) -> float:
    """The largest loop jitter p99 [ms] any robot's log shows in ``reports``."""
    return max(
        robot["loop_jitter_p99_ms"] or 0.0
        for report in reports
        for robot in report["robots"].values()
    )


def _course(logs: Path, trial: str, since: float, until: float) -> Any:
    """Every robot's position [m] from its own log at each 0.1 s from ``since`` to ``until``
    seconds after the trial's opening goal, shape (instants, robots, 3)."""
    aligned, _ = aligned_trial(logs, trial)
    opening = min(part.opening.at.log_time for part in aligned.parts) / 1e9
    times = opening + np.arange(since, until, 0.1)
    return aligned.positions(times), opening


def test_hardware_robots_finish_the_transport_when_every_cable_is_pulled(fleet: Fleet) -> None:
    """The robots' own logs: D̄ of the trial within CUT_TOLERANCE of an undisturbed one's, the
    same course after the cut, and every robot at its goal; the undisturbed D̄ in the real-time
    range of the simulator's."""
    fleet.emulate("all", "hw")
    logs = fleet.residents(dict.fromkeys(OFFSETS, "serial"), "hw")
    argv = fleet.up(CARRY, "--clock", "realtime", "--duration", "20")

    def pair() -> dict[str, Any]:
        _result(fleet.run(*argv))
        undisturbed = _report(logs, "--duration", "20")
        before = _trials_over(fleet)
        cuts, code = _cut_mid_trial(fleet, argv, "up-cut")
        said = fleet.lab.log("up-cut")
        assert code == 3, said
        assert "lost contact with r1, r2, r3, r4: they finish the trial by themselves" in said
        assert json.loads(said.splitlines()[-1])["lost"] == list(OFFSETS)
        _back_in_the_fleet(fleet)
        _over(fleet, before)
        return {"undisturbed": undisturbed, "disturbed": _report(logs, "--duration", "20"),
                "cut": min(cuts.values())}  # fmt: skip

    def transported(runs: dict[str, Any]) -> None:
        undisturbed, disturbed = runs["undisturbed"], runs["disturbed"]
        assert disturbed["alignment"].startswith("several machines")
        ratio = disturbed["max_deformation_m"] / undisturbed["max_deformation_m"]
        after, opening = _course(logs, disturbed["trial"], CUT_AT + 2.0, 20.0)
        alone, _ = _course(logs, undisturbed["trial"], CUT_AT + 2.0, 20.0)
        apart = float(np.abs(after - alone).max())
        into = runs["cut"] - opening
        print(
            f"every cable pulled {into:.2f} s into the trial: D̄ from the robots' logs "
            f"{disturbed['max_deformation_m']:.6f} m against "
            f"{undisturbed['max_deformation_m']:.6f} m undisturbed ({ratio:.3f}); their courses "
            f"after it {apart * 1e3:.2f} mm apart; loop jitter p99 up to "
            f"{_robot_jitter(undisturbed, disturbed):.1f} ms"
        )
        assert 3.0 <= into <= 8.0
        assert abs(ratio - 1.0) <= CUT_TOLERANCE, ratio
        assert apart <= COURSE_TOLERANCE
        for rid, y in zip(OFFSETS, after[-1, :, 1], strict=True):
            assert abs(y - CARRY_STEP) <= GOAL_TOLERANCE * CARRY_STEP, (rid, y)
        for rid, robot in disturbed["robots"].items():
            assert robot["faults"] == [], rid

    runs = unstalled(
        pair, lambda runs: _robot_jitter(runs["undisturbed"], runs["disturbed"]), transported
    )
    simulated = sim(CARRY, "--duration", "20")["max_deformation_m"]
    assert not dsr_problem(runs["undisturbed"]["max_deformation_m"], simulated)
    fleet.end(*OFFSETS, "emulator-hw")


def test_robots_that_need_the_network_stop_within_two_periods_when_it_goes(fleet: Fleet) -> None:
    """r1 and r2 are hardware on one physical spring; r3 and r4 are soft, so r2 needs the
    coupling force of its spring to r3, and r3 and r4 need the twin's force. Only r1 needs no
    network."""
    fleet.emulate("r1,r2", "mixed")
    logs = fleet.residents({"r1": "serial", "r2": "serial", "r3": "sim", "r4": "sim"}, "mixed")
    argv = fleet.up(CARRY, "--clock", "realtime", "--duration", "10")

    def trial() -> tuple[dict[str, tuple[float, list[str]]], float]:
        before = _trials_over(fleet)
        cuts, code = _cut_mid_trial(fleet, argv, "up-mixed")
        said = fleet.lab.log("up-mixed")
        assert code == 1, said
        assert said.splitlines()[-1] == (
            "cohesive up: error: lost contact with r1, r2, r3, r4: r2, r3, r4 need the network "
            "(the twin's force, coupling or the lockstep clock) and stop; r1 finishes the trial "
            "by itself"
        )
        _back_in_the_fleet(fleet)
        _over(fleet, before)
        return _stops(logs, cuts), _robot_jitter(_report(logs))

    def safe(run: tuple[dict[str, tuple[float, list[str]]], float]) -> None:
        stops, _ = run
        moving, faults = stops["r1"]
        assert moving > 1.0, ("r1", moving)
        assert not faults, ("r1", faults)
        stopping = {rid: stop for rid, stop in stops.items() if rid != "r1"}
        for rid, (moving, faults) in stopping.items():
            print(f"{rid} stopped moving {moving * 1e3:.0f} ms after the cut: {faults[:1]}")
        for rid, (moving, faults) in stopping.items():
            assert faults, rid
            assert moving <= STOP_PERIODS * DT, (rid, moving)

    unstalled(trial, lambda run: run[1], safe)
    fleet.end(*OFFSETS, "emulator-mixed")


def _stops(logs: Path, cuts: dict[str, float]) -> dict[str, tuple[float, list[str]]]:
    """From each robot's own log of its latest trial: how long after its cable was pulled (at
    Unix time ``cuts[robot]`` [s]) its last motion command ended [s], and the faults it logged
    after that."""
    aligned, _ = aligned_trial(logs)
    stops = {}
    for rid, part in zip(aligned.ids, aligned.parts, strict=True):
        offset = _unix_offset(part.run)
        ends = [
            offset + state.command_time + state.hold_after
            for stamp, state in part.run.states
            if part.covers(stamp) and any(state.velocity)
        ]
        faults = [
            state.fault
            for stamp, state in part.run.states
            if part.covers(stamp) and state.fault and stamp.log_time / 1e9 > cuts[rid]
        ]
        stops[rid] = (max(ends) - cuts[rid], faults)
    return stops


def _unix_offset(run: AgentRun) -> float:
    """The robot's Unix clock minus its agent's clock [s], from its health reports: each is
    logged with the agent's clock read at that instant (a state carries its reading's time,
    which on a missed reading is the wait for it earlier)."""
    return float(np.median([(stamp.log_time - stamp.agent_time) / 1e9 for stamp, _ in run.health]))
