"""A secured fleet, with real processes and real mTLS on loopback: ``cohesive up --secure``
computes what the simulator does, and records as an observer; clients the router refuses (no
certificate, another fleet's CA, an expired certificate) each get the reason in one line; an
observer cannot command the fleet, and nothing it sends during a running trial has any effect.

The key folders come from ``cohesive keys init``; the expired certificate is issued by the
fleet's own CA with a validity that ended yesterday."""

from __future__ import annotations

import datetime as dt
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from cohesive.protocols import keys
from cohesive.protocols.credentials import load_fleet_keys
from cohesive.protocols.messages import Command, SenseRequest, encode
from cohesive.twin.security.folder import add_identity
from tests.conftest import PAPER
from tests.security import client_config, tls_endpoint

pytestmark = pytest.mark.slow

METRICS = ("max_deformation_m", "max_force_n", "settling_time_s", "max_speed_m_s", "steps")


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


@pytest.fixture
def secured_trial(fleet_keys: Path) -> Iterator[str]:
    """A long real-time trial under ``cohesive up --secure``, running; yields its endpoint."""
    endpoint = tls_endpoint()
    up = subprocess.Popen(
        [sys.executable, "-m", "cohesive.cli", "up", str(PAPER), "--secure", str(fleet_keys),
         "--duration", "600", "--listen", endpoint],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        for _ in range(30):  # bounded: until the robots take an operator's goal
            goal = _run("goal", "0", "0.2", "0", "--secure", str(fleet_keys), "--connect", endpoint)
            if goal.returncode == 0:
                break
        assert goal.returncode == 0, goal.stdout + goal.stderr
        yield endpoint
    finally:
        up.terminate()
        up.communicate(timeout=60)


@pytest.mark.parametrize(
    ("client", "reason"),
    [
        ("no certificate", "the router requires a client certificate"),
        ("another fleet's CA", "the router's certificate is not from this CA"),
        ("an expired certificate", "this certificate has expired"),
    ],
)
def test_a_refused_client_is_told_why_in_one_line(
    client: str, reason: str, fleet_keys: Path, tmp_path: Path
) -> None:
    endpoint = tls_endpoint()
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
        else:
            flags = ["--secure", str(fleet_keys), "--identity", "lapsed"]
        refused = _run("stop", "--connect", endpoint, *flags, timeout=60)
    finally:
        router.terminate()
        router.communicate(timeout=60)
    assert refused.returncode == 2, refused.stdout + refused.stderr
    lines = refused.stderr.strip().splitlines()
    assert len(lines) == 1, refused.stderr
    assert lines[0].startswith(f"cohesive stop: error: --connect {endpoint}: refused: {reason}")


def test_an_observer_cannot_command_or_disturb_a_running_trial(
    fleet_keys: Path, secured_trial: str
) -> None:
    endpoint = secured_trial
    refused = _run("stop", "--secure", str(fleet_keys), "--identity", "observer",
                   "--connect", endpoint)  # fmt: skip
    assert refused.returncode == 2
    assert refused.stderr.strip().splitlines() == [
        "cohesive stop: error: --identity observer: only an operator may command the fleet, "
        "and the router refuses the observer role; use an operator's identity"
    ]
    table = load_fleet_keys(fleet_keys)
    fleet = table.fleet
    stop = encode(Command(kind="stop"))
    # The operator listens: a session's own puts reach its own subscribers unfiltered.
    with (
        zenoh.open(client_config(table, "observer", endpoint)) as observer,
        zenoh.open(client_config(table, "operator", endpoint)) as operator,
    ):
        watched = operator.declare_subscriber(
            keys.twin(fleet, "status"), zenoh.handlers.FifoChannel(1000)
        )
        states = operator.declare_subscriber(
            keys.robot_state(fleet, "r1"), zenoh.handlers.FifoChannel(10_000)
        )
        served = observer.declare_queryable(keys.twin_sense(fleet, "r2"), lambda q: q.drop())
        token = observer.liveliness().declare_token(keys.robot_alive(fleet, "r1"))
        for robot in table.robots:
            for kind in ("state", "health"):
                observer.put(keys.robot(fleet, robot, kind), b"forged")
            replies = observer.get(keys.robot_command(fleet, robot), payload=stop, timeout=1.0)
            assert [r for r in replies if r.ok is not None] == []
            request = SenseRequest(robot=robot, position=(0.0, 0.0, 0.0))
            answers = observer.get(keys.twin_sense(fleet, robot), payload=encode(request),
                                   timeout=1.0)  # fmt: skip
            assert [r for r in answers if r.ok is not None] == []
        for kind in ("tick", "snapshot", "status"):
            observer.put(keys.twin(fleet, kind), b"forged")
        replies = observer.get(keys.twin(fleet, "command"), payload=stop, timeout=1.0)
        assert [r for r in replies if r.ok is not None] == []
        token.undeclare()
        served.undeclare()
        still = _run("goal", "0", "0.1", "0", "--secure", str(fleet_keys), "--connect", endpoint)
        assert still.returncode == 0, still.stdout + still.stderr  # every robot still answers
        heard = []
        while (sample := states.try_recv()) is not None:
            heard.append(sample.payload.to_bytes())
        assert heard, "the observer read no state of r1"
        assert b"forged" not in heard
        phases = []
        while (sample := watched.try_recv()) is not None:
            phases.append(sample.payload.to_bytes())
        assert all(b"stopped" not in phase and b"failed" not in phase for phase in phases)
        watched.undeclare()
        states.undeclare()
