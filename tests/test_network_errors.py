"""A session that cannot open names the flag that caused it: --listen when the port is taken,
--connect when no router answers, --zenoh-config when the file is bad or its endpoint fails;
on one line, with exit code 2, and none of Zenoh's Rust source paths."""

from __future__ import annotations

import dataclasses
import json
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from cohesive.protocols.errors import UserError
from cohesive.protocols.session import NetworkOptions, session_config
from tests.conftest import PAPER
from tests.runtime import free_endpoint

CLOSED = free_endpoint()
"""An endpoint nothing listens on."""
SCENARIO = str(PAPER)
GOAL = ["goal", "0", "0.5", "0"]
IN_USE = "address in use (another trial?); use --listen tcp/127.0.0.1:PORT"
NO_ROUTER = "cannot open a Zenoh session, no router answers"

CASES: dict[str, tuple[list[str], str, str]] = {
    # name: (argv, the --zenoh-config file's text ("" for none), how stderr's line starts);
    # {taken}, {closed}, {port}, {config} and {tmp} stand for the held endpoint, CLOSED, its port,
    # the file and the test's folder.
    "up listens on a taken port": (
        ["up", SCENARIO, "--clock", "lockstep", "--listen", "{taken}"],
        "",
        f"--listen {{taken}}: {IN_USE}",
    ),
    "router listens on a taken port": (
        ["router", "--listen", "{taken}"],
        "",
        f"--listen {{taken}}: {IN_USE}",
    ),
    "twin listens on a taken port": (
        ["twin", SCENARIO, "--agents", "none", "--listen", "{taken}"],
        "",
        f"--listen {{taken}}: {IN_USE}",
    ),
    "agent listens on a taken port": (
        ["agent", SCENARIO, "--robot", "r1", "--listen", "{taken}"],
        "",
        f"--listen {{taken}}: {IN_USE}",
    ),
    "client connects where no router is": (
        [*GOAL, "--connect", "{closed}"],
        "",
        f"--connect {{closed}}: {NO_ROUTER}",
    ),
    "agent connects where no router is": (
        ["agent", SCENARIO, "--robot", "r2", "--connect", "{closed}"],
        "",
        f"--connect {{closed}}: {NO_ROUTER}",
    ),
    "zenoh config that is not JSON5": (
        [*GOAL, "--zenoh-config", "{config}"],
        "{{mode: ",
        "--zenoh-config {config}: line 1, column 8: expected array",
    ),
    "zenoh config with an unknown key": (
        ["router", "--zenoh-config", "{config}"],
        "{{moed: 'peer'}}",
        "--zenoh-config {config}: line 1, column 2: unknown field `moed`",
    ),
    "zenoh config connecting where no router is": (
        [*GOAL, "--zenoh-config", "{config}"],
        "{{connect: {{endpoints: ['{closed}']}}}}",
        f"--zenoh-config {{config}}: connect {{closed}}: {NO_ROUTER}",
    ),
    "zenoh config listening on a taken port": (
        ["router", "--zenoh-config", "{config}"],
        "{{listen: {{endpoints: ['{taken}']}}}}",
        "--zenoh-config {config}: listen endpoint {taken}: address in use",
    ),
    **{
        f"{command} off loopback without --secure": (
            [*argv, "--listen", "tcp/0.0.0.0:{port}"],
            "",
            "--listen tcp/0.0.0.0:{port}: not a loopback address; secure the fleet with --secure",
        )
        for command, argv in (
            ("router", ["router"]),
            ("up", ["up", SCENARIO, "--clock", "lockstep"]),
            ("demo", ["demo", "--duration", "1", "--out", "{tmp}/demo"]),
        )
    },
    "a config file off loopback without --secure": (
        ["router", "--zenoh-config", "{config}"],
        "{{listen: {{endpoints: ['tcp/0.0.0.0:{port}']}}}}",
        "--listen tcp/0.0.0.0:{port}: not a loopback address",
    ),
    "an identity without --secure": (
        [*GOAL, "--identity", "observer"],
        "",
        "--identity: needs --secure DIR",
    ),
    "a key folder that is not there": (
        [*GOAL, "--secure", "{tmp}/nowhere"],
        "",
        "--secure {tmp}/nowhere: no such folder; make one with cohesive keys init",
    ),
}


@pytest.fixture
def taken() -> Iterator[str]:
    """A loopback endpoint whose port this test holds open."""
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        yield f"tcp/127.0.0.1:{holder.getsockname()[1]}"


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(CASES))
def test_session_errors_name_the_flag(case: str, taken: str, tmp_path: Path) -> None:
    argv, config_text, expected = CASES[case]
    config = tmp_path / "zenoh.json5"
    port = CLOSED.rpartition(":")[2]
    names = {"taken": taken, "closed": CLOSED, "config": str(config), "port": port, "tmp": tmp_path}
    config.write_text(config_text.format(**names), encoding="utf-8")
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", *(arg.format(**names) for arg in argv)],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith(f"cohesive {argv[0]}: error: {expected.format(**names)}"), lines[0]
    assert ".rs:" not in done.stderr
    assert "Traceback" not in done.stderr
    assert done.returncode == 2


def test_insecure_lets_a_router_listen_off_loopback_and_tls_needs_no_flag() -> None:
    exposed = NetworkOptions(listen=("tcp/0.0.0.0:7447",))
    with pytest.raises(UserError, match="not a loopback address"):
        exposed.for_router()
    for allowed in (
        dataclasses.replace(exposed, insecure=True),
        NetworkOptions(listen=("tls/0.0.0.0:7447",)),  # TLS from a --zenoh-config file
        NetworkOptions(listen=("tcp/[::1]:7447", "tcp/localhost:7448")),
    ):
        listens = session_config(allowed.for_router(), "router").get_json("listen/endpoints")
        assert json.loads(listens) == list(allowed.listen)
