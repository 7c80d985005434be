"""Hardware robots measure their physical springs to each other; the twin emulates only the
springs whose other end is virtual, and answers that as a "coupling" force. On the paper's chain
and on grid9, where r5 has four neighbours: hardware r2 and virtual r4, r6 and r8."""

from __future__ import annotations

import subprocess
import sys
import time
import tomllib

import numpy as np
import pytest
import zenoh

from cohesive.protocols import keys
from cohesive.protocols.messages import SensedForce, SenseRequest, TwinStatus, decode, encode
from cohesive.protocols.session import NetworkOptions, open_session
from tests.runtime import free_endpoint

pytestmark = pytest.mark.slow

Vector = tuple[float, float, float]


def _ask(session: zenoh.Session, robot: str, kind: str, position: Vector) -> SensedForce | str:
    request = SenseRequest(robot=robot, kind=kind, position=position)  # type: ignore[arg-type]
    for reply in session.get(keys.twin_sense("hw", robot), payload=encode(request), timeout=5.0):
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes(), SensedForce)
        return reply.err.payload.to_bytes().decode()
    return "no reply"


def _by_hand(path: str, hardware: set[str], robot: str, position: Vector) -> np.ndarray:
    """The coupling force [N] on ``robot`` displaced by ``position`` [m], from the scenario
    file's springs: Σ k (y − y_j) over its springs to robots not in ``hardware``, every virtual
    robot at rest at home (the twin has not started a trial)."""
    with open(path, "rb") as handle:
        springs = tomllib.load(handle)["springs"]
    emulated = 0.0
    for spring in springs:
        a, b = spring["between"]
        if robot in (a, b) and (b if a == robot else a) not in hardware:
            emulated += spring["stiffness"]
    return emulated * np.array(position)


@pytest.mark.parametrize(
    ("path", "hardware", "asked"),
    [
        # r2 at y = 0.1 m: the spring to hardware r1 is physical and measured; the one to
        # virtual r3 is emulated. r1's only spring is to hardware r2: no coupling at all.
        ("scenarios/paper.toml", ["r1", "r2"], {"r2": (0.0, 0.1, 0.0), "r1": (0.0, 0.2, 0.0)}),
        # r5's springs to r4, r6 and r8 are emulated, its spring to r2 is physical; r2 has r3
        # virtual, r1 and r5 hardware; r1 (a leader) has r4 virtual.
        (
            "scenarios/grid9.toml",
            ["r1", "r2", "r5"],
            {"r5": (0.02, 0.1, -0.01), "r2": (-0.03, 0.05, 0.0), "r1": (0.0, 0.0, 0.04)},
        ),
    ],
)
def test_coupling_force_covers_only_springs_to_virtual_robots(
    path: str, hardware: list[str], asked: dict[str, Vector]
) -> None:
    endpoint = free_endpoint()
    with open_session(NetworkOptions(listen=(endpoint,)), "router") as session:
        ready: list[TwinStatus] = []
        session.declare_subscriber(
            keys.twin("hw", "status"),
            lambda sample: ready.append(decode(sample.payload.to_bytes(), TwinStatus)),
        )
        tokens = [session.liveliness().declare_token(keys.robot_alive("hw", r)) for r in hardware]
        robots = ",".join(hardware)
        twin = subprocess.Popen(
            [sys.executable, "-m", "cohesive.cli", "twin", path, "--agents", robots,
             "--hardware", robots, "--connect", endpoint, "--fleet", "hw"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 30.0
            while not ready and time.monotonic() < deadline and twin.poll() is None:
                time.sleep(0.02)  # readiness poll on the twin's own status, bounded
            assert ready
            assert ready[0].phase == "ready"
            for robot, position in asked.items():
                coupling = _ask(session, robot, "coupling", position)
                assert isinstance(coupling, SensedForce), coupling
                assert coupling.kind == "coupling"
                expected = _by_hand(path, set(hardware), robot, position)
                np.testing.assert_allclose(coupling.force, expected, rtol=1e-12, atol=1e-15)
            refused = _ask(session, hardware[-1], "sensor", (0.0, 0.1, 0.0))
            assert refused == f"{hardware[-1]} is not a soft robot in this trial"
        finally:
            twin.terminate()
            twin.communicate(timeout=20)
            for token in tokens:
                token.undeclare()
