"""Hardware robots measure their physical springs to each other; the twin emulates only the
springs whose other end is virtual, and answers that as a "coupling" force."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
import zenoh

from cohesive.protocols import keys
from cohesive.protocols.messages import SensedForce, SenseRequest, TwinStatus, decode, encode
from cohesive.protocols.session import NetworkOptions, open_session
from tests.runtime import free_endpoint

pytestmark = pytest.mark.slow


def _ask(session: zenoh.Session, robot: str, kind: str, y: float) -> SensedForce | str:
    request = SenseRequest(robot=robot, kind=kind, position=(0.0, y, 0.0))  # type: ignore[arg-type]
    for reply in session.get(keys.twin_sense("hw", robot), payload=encode(request), timeout=5.0):
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes(), SensedForce)
        return reply.err.payload.to_bytes().decode()
    return "no reply"


def test_coupling_force_covers_only_springs_to_virtual_robots() -> None:
    endpoint = free_endpoint()
    with open_session(NetworkOptions(listen=(endpoint,)), "router") as session:
        ready: list[TwinStatus] = []
        session.declare_subscriber(
            keys.twin("hw", "status"),
            lambda sample: ready.append(decode(sample.payload.to_bytes(), TwinStatus)),
        )
        tokens = [
            session.liveliness().declare_token(keys.robot_alive("hw", r)) for r in ("r1", "r2")
        ]
        twin = subprocess.Popen(
            [sys.executable, "-m", "cohesive.cli", "twin", "scenarios/paper.toml",
             "--agents", "r1,r2", "--hardware", "r1,r2", "--connect", endpoint, "--fleet", "hw"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 30.0
            while not ready and time.monotonic() < deadline and twin.poll() is None:
                time.sleep(0.02)  # readiness poll on the twin's own status, bounded
            assert ready
            assert ready[0].phase == "ready"
            # r2 at y = 0.1 m: the spring to hardware r1 (5 N/m) is physical and measured; the
            # spring to virtual r3 (at rest, 5 N/m) is emulated: 5 × 0.1 = 0.5 N along y.
            coupling = _ask(session, "r2", "coupling", 0.1)
            assert isinstance(coupling, SensedForce)
            assert coupling.kind == "coupling"
            assert coupling.force == pytest.approx((0.0, 0.5, 0.0))
            only_physical = _ask(session, "r1", "coupling", 0.2)
            assert isinstance(only_physical, SensedForce)
            assert only_physical.force == pytest.approx((0.0, 0.0, 0.0))
            refused = _ask(session, "r2", "sensor", 0.1)
            assert refused == "r2 is not a soft robot in this trial"
        finally:
            twin.terminate()
            twin.communicate(timeout=20)
            for token in tokens:
                token.undeclare()
