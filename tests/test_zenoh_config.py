"""``--zenoh-config FILE`` is applied: its connect endpoint and credentials take an operator
command to a router that demands them (and wrong credentials are refused in one line), a router
started with it demands the credentials it gives, and a router listens where it says. The file
is laid over the embedded defaults: what it sets wins, and scouting off and the 1 s lease stay
where it says nothing.

The test's own router and clients are configured here with zenoh's API, not with the code under
test. Loopback and free ports only; every file turns multicast scouting off."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from cohesive.protocols import keys
from cohesive.protocols.messages import CommandReply, encode
from cohesive.protocols.session import NetworkOptions, session_config
from tests.conftest import Outcome
from tests.runtime import free_endpoint

FLEET = "configured"
USER, PASSWORD = "operator", "s3cret"
QUIET = {"scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
"""Isolation spelled out in a file, as a user who does not rely on the defaults writes it."""


def _config(settings: dict[str, Any]) -> zenoh.Config:
    config = zenoh.Config()
    for key, value in settings.items():
        config.insert_json5(key, json.dumps(value))
    return config


def _dictionary(tmp_path: Path) -> Path:
    path = tmp_path / "users.txt"
    path.write_text(f"{USER}:{PASSWORD}\n", encoding="utf-8")
    return path


def _client_file(tmp_path: Path, name: str, endpoint: str, password: str | None) -> Path:
    settings: dict[str, Any] = {**QUIET, "connect": {"endpoints": [endpoint]}}
    if password is not None:
        settings["transport"] = {"auth": {"usrpwd": {"user": USER, "password": password}}}
    path = tmp_path / name
    path.write_text(json.dumps(settings), encoding="utf-8")
    return path


def _client(endpoint: str, password: str | None) -> zenoh.Session:
    settings: dict[str, Any] = {
        "mode": "client",
        "connect/endpoints": [endpoint],
        "scouting/multicast/enabled": False,
    }
    if password is not None:
        settings["transport/auth/usrpwd"] = {"user": USER, "password": password}
    return zenoh.open(_config(settings))


@pytest.fixture
def guarded_router(tmp_path: Path) -> Iterator[str]:
    """A router that admits only USER with PASSWORD, where r1 and the twin accept commands."""
    endpoint = free_endpoint()
    router = zenoh.open(
        _config(
            {
                "mode": "router",
                "listen/endpoints": [endpoint],
                "scouting/multicast/enabled": False,
                "transport/auth/usrpwd": {"dictionary_file": str(_dictionary(tmp_path))},
            }
        )
    )

    def accept(robot: str, key: str) -> Callable[[zenoh.Query], None]:
        def answer(query: zenoh.Query) -> None:
            query.reply(key, encode(CommandReply(robot=robot, accepted=True)))
            query.drop()  # type: ignore[no-untyped-call]

        return answer

    r1, twin = keys.robot_command(FLEET, "r1"), keys.twin(FLEET, "command")
    entities = [
        router.declare_queryable(r1, accept("r1", r1)),
        router.declare_queryable(twin, accept("twin", twin)),
    ]
    try:
        yield endpoint
    finally:
        for entity in entities:
            entity.undeclare()  # type: ignore[no-untyped-call]
        router.close()  # type: ignore[no-untyped-call]


def test_a_config_file_gives_a_command_its_router_and_credentials(
    tmp_path: Path, guarded_router: str, cohesive: Callable[..., Outcome]
) -> None:
    good = _client_file(tmp_path, "good.json5", guarded_router, PASSWORD)
    sent = cohesive("stop", "--zenoh-config", str(good), "--fleet", FLEET)
    assert sent.code == 0, sent.err
    assert sent.out.splitlines() == ["r1: accepted", "twin: accepted"]
    for name, password in (("wrong.json5", "guess"), ("none.json5", None)):
        refused = _client_file(tmp_path, name, guarded_router, password)
        outcome = cohesive("stop", "--zenoh-config", str(refused), "--fleet", FLEET)
        assert outcome.code == 2, outcome
        lines = outcome.err.strip().splitlines()
        assert len(lines) == 1, outcome.err
        assert lines[0].startswith(f"cohesive stop: error: --zenoh-config {refused}: "), lines


def test_a_router_started_with_a_config_file_demands_its_credentials(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    users = {"dictionary_file": str(_dictionary(tmp_path))}
    settings = {**QUIET, "transport": {"auth": {"usrpwd": users}}}
    config = tmp_path / "router.json5"
    config.write_text(json.dumps(settings), encoding="utf-8")
    router = subprocess.Popen(
        [sys.executable, "-m", "cohesive.cli", "router", "--listen", endpoint,
         "--zenoh-config", str(config)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert router.stdout is not None
        assert router.stdout.readline() == f"router listening on {endpoint}\n"
        _client(endpoint, PASSWORD).close()  # type: ignore[no-untyped-call]
        for password in ("guess", None):
            with pytest.raises(zenoh.ZError, match="Unable to connect"):
                _client(endpoint, password)
    finally:
        router.terminate()
        router.communicate(timeout=30.0)
    assert router.returncode == 0


def test_a_router_listens_where_its_config_file_says(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    config = tmp_path / "router.json5"
    config.write_text(json.dumps({**QUIET, "listen": {"endpoints": [endpoint]}}), encoding="utf-8")
    options = NetworkOptions(config_file=str(config)).for_router()  # cohesive router, up, demo
    listens = json.loads(session_config(options, "router").get_json("listen/endpoints"))
    assert listens == [endpoint]


def test_a_config_file_overlays_the_defaults_where_it_says_nothing(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    config = tmp_path / "client.json5"
    config.write_text(
        "// only where the router is, and a slower lease\n"
        f"{{connect: {{endpoints: ['{endpoint}']}},\n"
        " transport: {link: {tx: {lease: 3000}}}}\n",
        encoding="utf-8",
    )
    built = session_config(NetworkOptions(config_file=str(config)), "client")
    zenohs_default = zenoh.Config()
    for key in ("scouting/multicast/enabled", "scouting/gossip/enabled"):
        assert json.loads(zenohs_default.get_json(key)) is not False  # Zenoh: on
        assert json.loads(built.get_json(key)) is False, key
    assert json.loads(built.get_json("transport/link/tx/keep_alive")) == 4
    assert json.loads(built.get_json("transport/link/tx/lease")) == 3000
    assert json.loads(built.get_json("connect/endpoints")) == [endpoint]
