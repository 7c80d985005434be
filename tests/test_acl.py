"""The fleet ACL, enforced for real: a ``cohesive router`` process with mTLS and the access
control generated from the key table, and clients proving each identity with its certificate.

Each role's allowed operations work, through the same entities the programs declare (advanced
publishers and the recorder's recovering subscriber, queryables, tokens); a sample of denied
ones has no effect at the receiver (the sender of a denied put gets no signal). A negative check
waits until a legitimate message on the same path has arrived, and a little longer, so a
forgery that the router let through would have arrived too.
"""

from __future__ import annotations

import datetime as dt
import queue
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
import zenoh

from cohesive.protocols import keys
from cohesive.protocols.credentials import FleetKeys, load_fleet_keys
from cohesive.protocols.messages import Command, CommandReply, encode
from cohesive.protocols.sequence import declare_recovering_subscriber, declare_sequenced_publisher
from cohesive.twin.operator import send
from cohesive.twin.security.certificates import issue, load_issued
from tests.conftest import PAPER
from tests.security import client_config, secured_router

FLEET = "default"
WAIT = 5.0
"""Seconds an allowed message may take to arrive."""
SETTLE = 0.3
"""Seconds more that a negative check waits after its legitimate marker arrived."""
QUERY_TIMEOUT = 1.0
IDENTITIES = ("r1", "r2", "twin", "operator", "observer", "observer-2")
"""observer-2 records while observer forges: a session's own puts reach its own subscribers
unfiltered, so a forger is never the receiver."""


class Fleet:
    """One open session per identity, all clients of one secured router."""

    def __init__(self, endpoint: str, sessions: dict[str, zenoh.Session]) -> None:
        self.endpoint = endpoint
        self.sessions = sessions
        self._entities: list[Any] = []

    def __getitem__(self, name: str) -> zenoh.Session:
        return self.sessions[name]

    def keep(self, entity: Any) -> Any:
        """Undeclare ``entity`` at the end of the test."""
        self._entities.append(entity)
        return entity

    def undeclare(self) -> None:
        for entity in reversed(self._entities):
            entity.undeclare()
        self._entities.clear()


@pytest.fixture(scope="module")
def table(tmp_path_factory: pytest.TempPathFactory) -> FleetKeys:
    from cohesive.cli import main

    folder = tmp_path_factory.mktemp("keys") / "fleet"
    assert main(["keys", "init", str(folder), "--scenario", str(PAPER), "--observers", "2"]) == 0
    return load_fleet_keys(folder)


@pytest.fixture(scope="module")
def sessions(table: FleetKeys) -> Iterator[tuple[str, dict[str, zenoh.Session]]]:
    with secured_router(table, table.folder.parent) as endpoint:
        opened = {name: zenoh.open(client_config(table, name, endpoint)) for name in IDENTITIES}
        try:
            yield endpoint, opened
        finally:
            for session in opened.values():
                session.close()


@pytest.fixture
def fleet(sessions: tuple[str, dict[str, zenoh.Session]]) -> Iterator[Fleet]:
    fleet = Fleet(*sessions)
    yield fleet
    fleet.undeclare()


def subscribe(fleet: Fleet, name: str, key: str) -> queue.SimpleQueue[bytes]:
    """Payloads that ``name`` receives on ``key`` (after the declaration has propagated)."""
    received: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    fleet.keep(fleet[name].declare_subscriber(key, lambda s: received.put(s.payload.to_bytes())))
    return received


def publish_until(put: Callable[[bytes], None], received: queue.SimpleQueue[bytes]) -> bytes:
    """Put numbered payloads until one arrives (the subscription takes a moment to reach the
    publisher); the payload that arrived."""
    deadline = time.monotonic() + WAIT
    n = 0
    while time.monotonic() < deadline:
        n += 1
        put(b"legit-%d" % n)
        try:
            return received.get(timeout=0.1)
        except queue.Empty:
            continue
    raise AssertionError("an allowed put never arrived")


def drained(received: queue.SimpleQueue[bytes]) -> list[bytes]:
    """What ``received`` holds after SETTLE more seconds."""
    time.sleep(SETTLE)
    found = []
    while not received.empty():
        found.append(received.get())
    return found


def tokens(fleet: Fleet, name: str, key: str) -> set[str]:
    """The liveliness tokens on ``key`` that ``name`` sees now."""
    replies = fleet[name].liveliness().get(key, timeout=QUERY_TIMEOUT)
    return {str(reply.ok.key_expr) for reply in replies if reply.ok is not None}


def wait_for_tokens(fleet: Fleet, name: str, key: str, expected: set[str]) -> set[str]:
    deadline = time.monotonic() + WAIT
    while (seen := tokens(fleet, name, key)) != expected and time.monotonic() < deadline:
        time.sleep(0.05)
    return seen


def test_robot_state_reaches_twin_and_recorder_and_no_one_else_can_forge_it(fleet: Fleet) -> None:
    state = keys.robot_state(FLEET, "r1")
    at_twin = subscribe(fleet, "twin", keys.every_robot(FLEET, "state"))
    recorded: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    fleet.keep(
        declare_recovering_subscriber(
            fleet["observer-2"],
            keys.whole_fleet(FLEET),
            lambda s: recorded.put(s.payload.to_bytes()),
        )
    )
    publisher = fleet.keep(
        declare_sequenced_publisher(fleet["r1"], state, zenoh.CongestionControl.BLOCK)
    )
    for forger in ("r2", "observer", "operator"):
        fleet[forger].put(state, b"forged by " + forger.encode())
    assert publish_until(publisher.put, at_twin).startswith(b"legit")
    assert all(p.startswith(b"legit") for p in drained(at_twin))
    got = drained(recorded)
    assert got, "the recorder got no state"
    assert all(p.startswith(b"legit") for p in got), got


def test_an_observer_records_every_role_s_publications(fleet: Fleet) -> None:
    recorded: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    fleet.keep(
        declare_recovering_subscriber(
            fleet["observer"],
            keys.whole_fleet(FLEET),
            lambda s: recorded.put(s.payload.to_bytes()),
        )
    )
    sources = {
        "r1": keys.robot_health(FLEET, "r1"),
        "twin": keys.twin(FLEET, "snapshot"),
    }
    for name, key in sources.items():
        publisher = fleet.keep(
            declare_sequenced_publisher(fleet[name], key, zenoh.CongestionControl.BLOCK)
        )
        assert publish_until(publisher.put, recorded).startswith(b"legit")


def test_ticks_reach_robots_from_the_twin_only(fleet: Fleet) -> None:
    tick = keys.twin(FLEET, "tick")
    at_r1 = subscribe(fleet, "r1", tick)
    for forger in ("r2", "observer", "operator"):
        fleet[forger].put(tick, b"forged")
    assert publish_until(lambda p: fleet["twin"].put(tick, p), at_r1).startswith(b"legit")
    assert all(p.startswith(b"legit") for p in drained(at_r1))


def test_a_robot_cannot_subscribe_to_another_robot(fleet: Fleet) -> None:
    at_r2 = subscribe(fleet, "r2", keys.robot_state(FLEET, "r1"))
    at_twin = subscribe(fleet, "twin", keys.robot_state(FLEET, "r1"))
    publish_until(lambda p: fleet["r1"].put(keys.robot_state(FLEET, "r1"), p), at_twin)
    assert drained(at_r2) == []


class Queryable:
    """A queryable that answers every query with ``answer`` and counts what reached it."""

    def __init__(self, fleet: Fleet, name: str, key: str, answer: bytes) -> None:
        self.calls = 0
        self._lock = threading.Lock()

        def on_query(query: zenoh.Query) -> None:
            with self._lock:
                self.calls += 1
            query.reply(key if "*" not in key else str(query.key_expr), answer)

        fleet.keep(fleet[name].declare_queryable(key, on_query))


def ask(fleet: Fleet, name: str, key: str, payload: bytes = b"") -> list[bytes]:
    replies = fleet[name].get(key, payload=payload, timeout=QUERY_TIMEOUT)
    return [reply.ok.payload.to_bytes() for reply in replies if reply.ok is not None]


def ask_until(fleet: Fleet, name: str, key: str) -> list[bytes]:
    """``ask`` until some reply comes (a queryable takes a moment to reach the router)."""
    deadline = time.monotonic() + WAIT
    while not (answers := ask(fleet, name, key)) and time.monotonic() < deadline:
        time.sleep(0.05)
    return answers


def test_operator_commands_reach_robots_and_twin_and_an_observer_s_do_not(fleet: Fleet) -> None:
    replied = {name: encode(CommandReply(robot=name, accepted=True)) for name in ("r1", "twin")}
    served = {
        name: Queryable(
            fleet,
            name,
            keys.twin(FLEET, "command") if name == "twin" else keys.robot_command(FLEET, name),
            replied[name],
        )
        for name in replied
    }
    deadline = time.monotonic() + WAIT
    command = Command(kind="stop")
    while len(answers := send(fleet["operator"], FLEET, command)) < 2:
        assert time.monotonic() < deadline, f"operator's command reached only {answers}"
    assert sorted(reply.robot for reply in answers) == ["r1", "twin"]
    calls = {name: queryable.calls for name, queryable in served.items()}
    for intruder in ("observer", "r2"):
        assert send(fleet[intruder], FLEET, command) == []
    assert {name: queryable.calls for name, queryable in served.items()} == calls


def test_sense_queries_reach_the_twin_for_the_robot_s_own_id_only(fleet: Fleet) -> None:
    twin = Queryable(fleet, "twin", keys.twin_sense(FLEET, "*"), b"force")
    assert ask_until(fleet, "r1", keys.twin_sense(FLEET, "r1")) == [b"force"]
    calls = twin.calls
    assert ask(fleet, "r2", keys.twin_sense(FLEET, "r1")) == []
    assert ask(fleet, "observer", keys.twin_sense(FLEET, "r1")) == []
    assert twin.calls == calls


def test_only_the_twin_can_answer_a_robot_s_force_reading(fleet: Fleet) -> None:
    for forger in ("observer", "r2", "operator"):
        Queryable(fleet, forger, keys.twin_sense(FLEET, "r1"), b"forged force")
    twin = Queryable(fleet, "twin", keys.twin_sense(FLEET, "*"), b"force")
    assert ask_until(fleet, "r1", keys.twin_sense(FLEET, "r1")) == [b"force"]
    assert twin.calls >= 1


def test_presence_tokens_only_for_one_s_own_key(fleet: Fleet) -> None:
    alive = keys.every_robot(FLEET, "alive")
    fleet.keep(fleet["r1"].liveliness().declare_token(keys.robot_alive(FLEET, "r1")))
    for forger in ("r2", "observer"):
        fleet.keep(fleet[forger].liveliness().declare_token(keys.robot_alive(FLEET, "r3")))
    expected = {keys.robot_alive(FLEET, "r1")}
    assert wait_for_tokens(fleet, "twin", alive, expected) == expected
    time.sleep(SETTLE)
    for watcher in ("twin", "operator", "observer-2"):
        assert tokens(fleet, watcher, alive) == expected


def test_an_observer_cannot_hold_a_command_queryable(fleet: Fleet) -> None:
    forged = Queryable(fleet, "observer", keys.robot_command(FLEET, "r4"), b"forged")
    Queryable(
        fleet,
        "twin",
        keys.robot_command(FLEET, "r3"),
        encode(CommandReply(robot="r3", accepted=True)),
    )
    deadline = time.monotonic() + WAIT
    while not (answers := send(fleet["operator"], FLEET, Command(kind="stop"), twin=False)):
        assert time.monotonic() < deadline, "the twin's virtual robot never answered"
    time.sleep(SETTLE)
    answers = send(fleet["operator"], FLEET, Command(kind="stop"), twin=False)
    assert [reply.robot for reply in answers] == ["r3"]
    assert forged.calls == 0


def test_an_identity_outside_the_key_table_may_do_nothing(table: FleetKeys, fleet: Fleet) -> None:
    """A certificate of the fleet's CA whose name is not in the table passes TLS, then meets
    the default deny."""
    ca = load_issued((table.folder / "ca.pem").read_bytes(), (table.folder / "ca.key").read_bytes())
    now = dt.datetime.now(dt.UTC)
    stranger = issue(ca, "stranger", now, now + dt.timedelta(days=1))
    folder = table.folder.parent / "stranger"
    folder.mkdir(exist_ok=True)
    (folder / "stranger.pem").write_bytes(stranger.certificate_pem())
    (folder / "stranger.key").write_bytes(stranger.key_pem())
    (folder / "stranger.key").chmod(0o600)
    (folder / "ca.pem").write_bytes((table.folder / "ca.pem").read_bytes())
    (folder / "fleet.toml").write_text(
        f'fleet = "{FLEET}"\nscenario = "x"\n[identities]\nstranger = "observer"\n'
    )
    stranger_keys = load_fleet_keys(folder)
    with zenoh.open(client_config(stranger_keys, "stranger", fleet.endpoint)) as session:
        at_twin = subscribe(fleet, "twin", keys.every_robot(FLEET, "state"))
        watched = session.declare_subscriber(
            keys.whole_fleet(FLEET), zenoh.handlers.FifoChannel(64)
        )
        session.put(keys.robot_state(FLEET, "r1"), b"forged")
        publish_until(lambda p: fleet["r1"].put(keys.robot_state(FLEET, "r1"), p), at_twin)
        assert all(p.startswith(b"legit") for p in drained(at_twin))
        heard = []
        while (sample := watched.try_recv()) is not None:
            heard.append(sample.payload.to_bytes())
        assert heard == [b"forged"]  # its own put, delivered inside its session only
        watched.undeclare()


def test_only_an_operator_makes_trial_offers_and_anyone_reads_a_robot_s_info(
    fleet: Fleet,
) -> None:
    offers = Queryable(fleet, "r1", keys.robot_offer(FLEET, "r1"), b"accepted")
    info = Queryable(fleet, "r1", keys.robot_info(FLEET, "r1"), b"info")
    assert ask_until(fleet, "operator", keys.robot_offer(FLEET, "r1")) == [b"accepted"]
    calls = offers.calls
    for intruder in ("observer", "r2", "twin"):
        assert ask(fleet, intruder, keys.robot_offer(FLEET, "r1")) == []
    assert offers.calls == calls
    for reader in ("observer", "operator"):
        assert ask_until(fleet, reader, keys.robot_info(FLEET, "r1")) == [b"info"]
    calls = info.calls
    assert ask(fleet, "r2", keys.robot_info(FLEET, "r1")) == []
    assert info.calls == calls
    forged = Queryable(fleet, "r2", keys.robot_offer(FLEET, "r1"), b"forged")
    assert ask_until(fleet, "operator", keys.robot_offer(FLEET, "r1")) == [b"accepted"]
    assert forged.calls == 0
