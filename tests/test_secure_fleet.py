"""A secured fleet, with real processes and real mTLS on loopback: ``cohesive up --secure``
computes what the simulator does (lockstep to 1e-9, real time within 5 %) and records as an
observer; the viewer follows it as an observer; clients the router refuses (no certificate,
another fleet's CA, an expired certificate, a host its certificate does not name) each get the
reason in one line; an observer cannot
command the fleet, and nothing the observer or another robot sends during a trial changes it.

The key folders come from ``cohesive keys init``; the expired certificate is issued by the
fleet's own CA with a validity that ended yesterday."""

from __future__ import annotations

import datetime as dt
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from cohesive.protocols import keys
from cohesive.protocols.credentials import FleetKeys, load_fleet_keys
from cohesive.protocols.messages import Command, RobotState, SenseRequest, encode
from cohesive.twin.security.folder import add_identity
from tests.conftest import PAPER
from tests.runtime import RT_FLAGS, unstalled
from tests.security import client_config, tls_endpoint
from tests.viewing import ViewerProcess

pytestmark = pytest.mark.slow

METRICS = ("max_deformation_m", "max_force_n", "settling_time_s", "max_speed_m_s", "steps")
REALTIME_TOLERANCE = 0.05
"""A secured real-time trial's D̄ against the simulator's, relative (the issue's bound; the
unsecured paper trial measures +1 to +4 % on a quiet machine, tests/test_runtime_realtime.py)."""


def _run(*argv: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cohesive.cli", *argv],
        capture_output=True, text=True, check=False, timeout=timeout,
    )  # fmt: skip


def _key_folder(folder: Path) -> Path:
    made = _run("keys", "init", str(folder), "--scenario", str(PAPER))
    assert made.returncode == 0, made.stderr
    return folder


@pytest.fixture(scope="module")
def fleet_keys(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The paper's key folder, with an operator whose certificate expired yesterday."""
    folder = _key_folder(tmp_path_factory.mktemp("keys") / "fleet")
    add_identity(folder, "lapsed", "operator", 1, dt.datetime.now(dt.UTC) - dt.timedelta(days=2))
    return folder


def _simulated(duration: float) -> dict[str, Any]:
    done = _run("sim", str(PAPER), "--duration", f"{duration:g}", "--json")
    assert done.returncode == 0, done.stderr
    result: dict[str, Any] = json.loads(done.stdout)
    return result


def test_a_secured_lockstep_trial_equals_the_simulator_and_is_recorded(
    fleet_keys: Path, tmp_path: Path
) -> None:
    recording = tmp_path / "secured.mcap"
    endpoint = tls_endpoint()
    done = _run(
        "up", str(PAPER), "--secure", str(fleet_keys), "--clock", "lockstep", "--duration", "5",
        "--json", "--listen", endpoint, "--record", str(recording),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    trial, simulated = json.loads(done.stdout), _simulated(5.0)
    for metric in METRICS:
        expected = simulated[metric]  # None: not settled within the trial
        assert trial[metric] == (expected and pytest.approx(expected, rel=1e-9)), metric
    report = _run("report", str(recording), "--json")
    assert report.returncode == 0, report.stderr
    recorded = json.loads(report.stdout)
    assert recorded["max_deformation_m"] == pytest.approx(simulated["max_deformation_m"], 1e-9)


def test_a_secured_realtime_trial_tracks_the_simulator(fleet_keys: Path) -> None:
    simulated = _simulated(5.0)["max_deformation_m"]

    def trial() -> dict[str, Any]:
        done = _run(
            "up", str(PAPER), "--secure", str(fleet_keys), "--clock", "realtime", "--duration",
            "5", "--json", *RT_FLAGS, "--listen", tls_endpoint(),
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        result: dict[str, Any] = json.loads(done.stdout)
        return result

    def tracking(result: dict[str, Any]) -> None:
        assert result["max_deformation_m"] == pytest.approx(simulated, rel=REALTIME_TOLERANCE)

    unstalled(trial, lambda result: float(result["loop_jitter_p99_ms"]), tracking)


@pytest.mark.parametrize(
    ("client", "reason"),
    [
        ("no certificate", "the router requires a client certificate"),
        ("another fleet's CA", "the router's certificate is not from this CA"),
        ("an expired certificate", "this certificate has expired"),
        ("the wrong host", "the router's certificate does not name 127.0.0.2"),
    ],
)
def test_a_refused_client_is_told_why_in_one_line(
    client: str, reason: str, fleet_keys: Path, tmp_path: Path
) -> None:
    endpoint = tls_endpoint()
    if client == "the wrong host":  # also loopback, but not named by the router's certificate
        endpoint = endpoint.replace("127.0.0.1", "127.0.0.2")
    router = subprocess.Popen(
        [sys.executable, "-m", "cohesive.cli", "router", "--secure", str(fleet_keys), "--listen",
         endpoint],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert router.stdout is not None
        assert router.stdout.readline() == f"router listening on {endpoint}\n"
        if client == "no certificate":
            config = tmp_path / "ca-only.json5"
            tls = {"root_ca_certificate": str(fleet_keys / "ca.pem"), "enable_mtls": True}
            config.write_text(json.dumps({"transport": {"link": {"tls": tls}}}))
            flags = ["--zenoh-config", str(config)]
        elif client == "another fleet's CA":
            flags = ["--secure", str(_key_folder(tmp_path / "other"))]
        elif client == "an expired certificate":
            flags = ["--secure", str(fleet_keys), "--identity", "lapsed"]
        else:
            flags = ["--secure", str(fleet_keys)]
        refused = _run("stop", "--connect", endpoint, *flags, timeout=60)
    finally:
        router.terminate()
        router.communicate(timeout=60)
    assert refused.returncode == 2, refused.stdout + refused.stderr
    lines = refused.stderr.strip().splitlines()
    assert len(lines) == 1, refused.stderr
    assert lines[0].startswith(f"cohesive stop: error: --connect {endpoint}: refused: {reason}")


def test_an_operators_goal_and_stop_reach_every_robot_of_a_secured_trial(fleet_keys: Path) -> None:
    endpoint = tls_endpoint()
    secure = ["--secure", str(fleet_keys), "--connect", endpoint]
    up = subprocess.Popen(
        [sys.executable, "-m", "cohesive.cli", "up", str(PAPER), "--secure", str(fleet_keys),
         "--duration", "600", "--listen", endpoint],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        for _ in range(40):  # bounded: until the trial has started and its own goal is out
            goal = _run("goal", "0", "0.2", "0", *secure)
            if goal.returncode == 0:
                break
        assert goal.stdout.splitlines() == [
            f"{r}: accepted" for r in ("r1", "r2", "r3", "r4", "twin")
        ]
        stopped = _run("stop", *secure)
        assert stopped.returncode == 0, stopped.stdout + stopped.stderr
        _, err = up.communicate(timeout=60)
    finally:
        if up.poll() is None:
            up.kill()
            up.communicate()
    assert up.returncode == 4, err  # ended by the operator's stop
    assert "stopped by operator" in err


def test_an_observer_cannot_command_the_fleet(fleet_keys: Path) -> None:
    refused = _run("stop", "--secure", str(fleet_keys), "--identity", "observer")
    assert refused.returncode == 2
    assert refused.stderr.strip().splitlines() == [
        "cohesive stop: error: --identity observer: only an operator may command the fleet, "
        "and the router refuses the observer role; use an operator's identity"
    ]


def _when_listening(table: FleetKeys, name: str, endpoint: str) -> zenoh.Session:
    """A session as ``name`` once the router at ``endpoint`` listens (bounded: 60 s)."""
    deadline = time.monotonic() + 60.0
    while True:
        try:
            return zenoh.open(client_config(table, name, endpoint))
        except zenoh.ZError:
            assert time.monotonic() < deadline, f"no router at {endpoint}"
            time.sleep(0.1)


def _attack(table: FleetKeys, endpoint: str, until: subprocess.Popen[str]) -> int:
    """As the observer and as r2, send everything the ACL denies them, over and over while
    ``until`` runs (bounded); returns the rounds sent."""
    fleet = table.fleet
    stop = encode(Command(kind="stop"))
    forged = encode(
        RobotState(robot="r1", step=1, time=0.0, position=(0.0, 0.3, 0.0), origin=(0.0, 0.3, 0.0),
                   force=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0), command_time=0.0,
                   hold_after=0.0, law="dsr", running=True)
    )  # fmt: skip
    with (
        zenoh.open(client_config(table, "observer", endpoint)) as observer,
        zenoh.open(client_config(table, "r2", endpoint)) as r2,
    ):
        held = [
            observer.declare_queryable(keys.twin_sense(fleet, "r2"), lambda q: q.drop()),
            observer.liveliness().declare_token(keys.robot_alive(fleet, "r1")),
            r2.liveliness().declare_token(keys.robot_alive(fleet, "r1")),
        ]
        rounds = 0
        while until.poll() is None and rounds < 200:
            rounds += 1
            for robot in table.robots:
                for leaf in ("state", "health", "command", "alive"):
                    observer.put(keys.robot(fleet, robot, leaf), forged)
                observer.put(keys.twin_sense(fleet, robot), forged)
                observer.get(keys.robot_command(fleet, robot), payload=stop, timeout=0.2)
                request = encode(SenseRequest(robot=robot, position=(0.0, 0.0, 0.0)))
                observer.get(keys.twin_sense(fleet, robot), payload=request, timeout=0.2)
            for leaf in ("tick", "snapshot", "status", "command", "alive"):
                observer.put(keys.twin(fleet, leaf), b"forged")
            observer.get(keys.twin(fleet, "command"), payload=stop, timeout=0.2)
            r2.put(keys.robot_state(fleet, "r1"), forged)
        for entity in held:
            entity.undeclare()
    return rounds


def test_nothing_an_observer_or_another_robot_sends_changes_a_secured_trial(
    fleet_keys: Path, tmp_path: Path
) -> None:
    """A lockstep trial equals the simulator, so any forged state, tick, command, sense answer
    or token that got through would show in its numbers, or in its dropped counts."""
    duration, recording, endpoint = 60.0, tmp_path / "attacked.mcap", tls_endpoint()
    simulated = _simulated(duration)
    up = subprocess.Popen(
        [sys.executable, "-m", "cohesive.cli", "up", str(PAPER), "--secure", str(fleet_keys),
         "--clock", "lockstep", "--duration", f"{duration:g}", "--json", "--listen", endpoint,
         "--record", str(recording)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    table = load_fleet_keys(fleet_keys)
    try:
        with _when_listening(table, "operator", endpoint) as operator:
            statuses = operator.declare_subscriber(
                keys.twin(table.fleet, "status"), zenoh.handlers.FifoChannel(100)
            )
            for _ in range(600):  # until the trial runs, bounded (60 s)
                sample = statuses.recv() if up.poll() is None else None
                if sample is None or b"running" in sample.payload.to_bytes():
                    break
            statuses.undeclare()
        rounds = _attack(table, endpoint, up)
        out, err = up.communicate(timeout=120)
    finally:
        if up.poll() is None:
            up.kill()
            up.communicate()
    assert up.returncode == 0, err
    assert rounds >= 2, "the trial ended before the attack began"
    trial = json.loads(out)
    for metric in METRICS:
        expected = simulated[metric]
        assert trial[metric] == (expected and pytest.approx(expected, rel=1e-9)), metric
    assert trial["dropped"] == {"launcher": 0, "twin": {}, **{r: {} for r in table.robots}}
    report = _run("report", str(recording), "--json")
    assert report.returncode == 0, report.stderr
    recorded = json.loads(report.stdout)
    assert recorded["max_deformation_m"] == pytest.approx(simulated["max_deformation_m"], 1e-9)


def test_the_viewer_follows_a_secured_trial_as_an_observer(fleet_keys: Path) -> None:
    endpoint = tls_endpoint()
    viewer = ViewerProcess("--secure", str(fleet_keys), "--connect", endpoint, "--scenario",
                           str(PAPER))  # fmt: skip
    try:
        viewer.wait_said("waiting")
        done = _run("up", str(PAPER), "--secure", str(fleet_keys), "--clock", "lockstep",
                    "--duration", "3", "--json", "--listen", endpoint)  # fmt: skip
        assert done.returncode == 0, done.stderr
        steps = json.loads(done.stdout)["steps"]
        viewer.wait_said("trial 1")
        code = viewer.finish(signal.SIGINT)
    finally:
        viewer.stop()
    assert code == 0, viewer.errors
    pattern = r"cohesive view: stopped after (\d+) frames; (\d+) messages received, (\d+) dropped"
    found = re.fullmatch(pattern, viewer.errors[-1])
    assert found, viewer.errors
    frames, received, dropped = map(int, found.groups())
    assert (frames > 0, dropped) == (True, 0)
    assert received >= steps + 1, "every snapshot"


def test_up_passes_its_zenoh_config_to_every_process_it_starts(
    fleet_keys: Path, tmp_path: Path
) -> None:
    """A TLS-only router configured by file alone: its processes reach it only if they get
    the file (its CA) too."""
    router = load_fleet_keys(fleet_keys).identity("router")
    tls = {
        "root_ca_certificate": str(router.ca),
        "listen_certificate": str(router.certificate),
        "listen_private_key": str(router.key),
    }
    config = tmp_path / "tls-router.json5"
    endpoint = tls_endpoint()
    settings = {"listen": {"endpoints": [endpoint]},
                "transport": {"link": {"protocols": ["tls"], "tls": tls}}}  # fmt: skip
    config.write_text(json.dumps(settings))
    done = _run("up", str(PAPER), "--zenoh-config", str(config), "--clock", "lockstep",
                "--duration", "3", "--json")  # fmt: skip
    assert done.returncode == 0, done.stderr
    trial, simulated = json.loads(done.stdout), _simulated(3.0)
    assert trial["max_deformation_m"] == pytest.approx(simulated["max_deformation_m"], rel=1e-9)
