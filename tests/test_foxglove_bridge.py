"""`cohesive foxglove` against a live lockstep trial, seen by a Foxglove WebSocket client: the
channel list, a scene per snapshot that fits Foxglove's official foxglove.SceneUpdate schema
(from Foxglove's own @foxglove/schemas) and shows the robots where the snapshots put them, D
per snapshot, and robot states that fit their advertised schemas. The bridge only observes: no
queryable and no token of it exists before the trial, and a spy session that subscribes to
every key of the fleet, answers every query and watches every token sees nothing during the
trial that the trial itself did not send. Ctrl-C and SIGTERM end it cleanly; its mistakes are
one line with exit code 2. Every wait is on a signal, bounded; ports are free ones.
"""

from __future__ import annotations

import contextlib
import json
import queue
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
import zenoh
from websockets.sync.client import ClientConnection, connect

from cohesive.protocols import keys
from cohesive.protocols.messages import RobotState, Snapshot, decode
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions, open_session
from cohesive.twin.launcher import Launcher, Plan
from tests.conftest import Outcome
from tests.foxglove_tools import FoxgloveJs, install
from tests.runtime import free_endpoint
from tests.spying import Spy

PAPER = "scenarios/paper.toml"
FLEET = "bridged"
AGENTS = ["r1"]
"""Robots run as agent processes; the twin simulates the others."""
SUBPROTOCOL = "foxglove.sdk.v1"
"""What foxglove-sdk's server speaks: the Foxglove WebSocket protocol under the SDK's name."""
TIMEOUT = 60.0
"""Seconds any one wait may take before the test fails."""
UNKNOWN_CHANNEL = 0xFFFFFFFF
"""A channel id no server hands out: it answers a subscription to it with a status message,
after everything the client sent before (the readiness signal of a subscription)."""


@pytest.fixture(scope="module")
def foxglove_js(tmp_path_factory: pytest.TempPathFactory) -> FoxgloveJs:
    return install(tmp_path_factory.getbasetemp())


class BridgeProcess:
    """``cohesive foxglove ARGS…`` as a child process; stderr read line by line on a thread."""

    def __init__(self, *args: str) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "cohesive.cli", "foxglove", *args],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self.seen: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)  # end of output

    def wait_line(self, text: str) -> str:
        """The first stderr line holding ``text``; fails if the bridge exits or after TIMEOUT."""
        deadline = time.monotonic() + TIMEOUT
        while True:
            line = self.lines.get(timeout=max(deadline - time.monotonic(), 0.001))
            if line is None:
                raise AssertionError(f"the bridge exited: {self.seen}")
            self.seen.append(line)
            if text in line:
                return line

    def finish(self, sig: int) -> tuple[int, list[str]]:
        """Send ``sig``; the exit code (within TIMEOUT) and the stderr lines not yet seen."""
        self.process.send_signal(sig)
        code = self.process.wait(TIMEOUT)
        rest = []
        while (line := self.lines.get(timeout=TIMEOUT)) is not None:
            rest.append(line)
        return code, rest

    def end(self) -> None:
        """Kill the bridge if a failed test left it running, printing what it said."""
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        print("bridge stderr:", *self.seen, sep="\n  ")


@contextlib.contextmanager
def bridge(*args: str) -> Iterator[tuple[BridgeProcess, str]]:
    """A serving bridge and its ws:// URL; killed on the way out if still alive."""
    child = BridgeProcess(*args)
    try:
        line = child.wait_line("cohesive foxglove: serving ")
        found = re.search(r"serving (ws://\S+) ", line)
        assert found, line
        yield child, found.group(1)
    finally:
        child.end()


class FoxgloveClient:
    """A Foxglove WebSocket client: reads on a thread, keeps the advertised channels, subscribes
    to every channel as it is advertised, and keeps the messages received per topic."""

    def __init__(self, url: str) -> None:
        self.ws: ClientConnection = connect(url, subprotocols=[SUBPROTOCOL], open_timeout=TIMEOUT)
        self.server_info = json.loads(self.ws.recv(timeout=TIMEOUT))
        self.changed = threading.Condition()
        self.channels: dict[int, dict[str, Any]] = {}
        self.statuses: list[dict[str, Any]] = []
        self.messages: dict[str, list[tuple[int, bytes]]] = {}
        """Topic → (timestamp [ns], payload) in arrival order."""
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for frame in self.ws:  # ends when the connection closes
            if isinstance(frame, str):
                self._control(json.loads(frame))
                continue
            opcode, subscription, stamp = struct.unpack_from("<BIQ", frame)
            if opcode == 1:  # message data; subscription ids are the channel ids
                with self.changed:
                    topic = self.channels[subscription]["topic"]
                    self.messages.setdefault(topic, []).append((stamp, frame[13:]))
                    self.changed.notify_all()

    def _control(self, message: dict[str, Any]) -> None:
        with self.changed:
            if message["op"] == "advertise":
                new = [c for c in message["channels"] if c["id"] not in self.channels]
                self.channels.update({c["id"]: c for c in message["channels"]})
                if new:
                    subscriptions = [{"id": c["id"], "channelId": c["id"]} for c in new]
                    self.subscribe(subscriptions)
            elif message["op"] == "status":
                self.statuses.append(message)
            self.changed.notify_all()

    def subscribe(self, subscriptions: list[dict[str, int]]) -> None:
        """Send a subscribe message."""
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def wait(self, condition: Callable[[], bool], what: str) -> None:
        """Until ``condition`` holds (checked under the lock at each frame); fail after TIMEOUT."""
        with self.changed:
            assert self.changed.wait_for(condition, timeout=TIMEOUT), f"timed out: {what}"

    def topic_of(self, name: str) -> dict[str, Any]:
        """The advertised channel of topic ``name``."""
        with self.changed:
            return next(c for c in self.channels.values() if c["topic"] == name)

    def received(self, topic: str) -> list[tuple[int, bytes]]:
        """A copy of the messages received on ``topic`` so far."""
        with self.changed:
            return list(self.messages.get(topic, []))

    def close(self) -> None:
        self.ws.close()
        self._thread.join(TIMEOUT)


class SnapshotSpy(Spy):
    """A spy that also keeps D of every snapshot and each robot's last state step."""

    def __init__(self, endpoint: str) -> None:
        self.deformation: dict[int, float] = {}
        """Step → D [m] of every snapshot seen."""
        self.last_snapshot: Snapshot | None = None
        self.last_state: dict[str, int] = {}
        """Robot → step of its last state seen."""
        super().__init__(endpoint, FLEET)

    def seen(self, key: str, payload: bytes) -> None:
        if key == keys.twin(FLEET, "snapshot"):
            snapshot = decode(payload, Snapshot)
            self.deformation[snapshot.step] = snapshot.deformation
            self.last_snapshot = snapshot
        elif key.endswith("/state"):
            state = decode(payload, RobotState)
            self.last_state[state.robot] = state.step

    def snapshots_seen(self) -> int:
        with self.lock:
            return len(self.deformation)


class BridgedLauncher(Launcher):
    """A trial whose router, once up, gets the bridge (subscribed, its client subscribed to the
    scene and D) and a spy before any robot process starts."""

    def __init__(self, plan: Plan, stack: contextlib.ExitStack) -> None:
        self.endpoint = free_endpoint()
        super().__init__(plan, NetworkOptions(listen=(self.endpoint,), fleet=FLEET), lambda _: None)
        self._stack = stack
        self.bridge: BridgeProcess | None = None
        self.client: FoxgloveClient | None = None
        self.spy: SnapshotSpy | None = None
        self.queryables_before = self.tokens_before = -1

    def _open(self) -> zenoh.Session:
        session = super()._open()
        args = ("--connect", self.endpoint, "--fleet", FLEET, "--scenario", PAPER)
        self.bridge, url = self._stack.enter_context(bridge(*args, "--port", "0"))
        self.client = client = FoxgloveClient(url)
        self._stack.callback(client.close)
        wanted = {"/foxglove/scene", "/deformation"} | {keys.robot_state(FLEET, r) for r in AGENTS}
        client.wait(lambda: wanted <= {c["topic"] for c in client.channels.values()}, "channels")
        client.subscribe([{"id": UNKNOWN_CHANNEL, "channelId": UNKNOWN_CHANNEL}])
        client.wait(lambda: bool(client.statuses), "the server's answer to the subscriptions")
        probe = session.declare_publisher(keys.twin(FLEET, "probe"))
        deadline = time.monotonic() + TIMEOUT
        while not probe.matching_status.matching:  # the bridge's subscription to the fleet
            assert time.monotonic() < deadline, "the bridge never subscribed"
            time.sleep(0.02)  # polling interval, bounded by TIMEOUT
        probe.undeclare()  # type: ignore[no-untyped-call]
        querier = session.declare_querier(keys.whole_fleet(FLEET))
        self.queryables_before = int(querier.matching_status.matching)
        querier.undeclare()  # type: ignore[no-untyped-call]
        tokens = session.liveliness().get(keys.whole_fleet(FLEET), timeout=1.0)
        self.tokens_before = sum(1 for reply in tokens if reply.ok is not None)
        self.spy = SnapshotSpy(self.endpoint)
        self._stack.callback(self.spy.close)
        return session


@pytest.mark.slow
def test_the_bridge_serves_a_lockstep_trial_to_a_foxglove_client_and_only_observes(
    foxglove_js: FoxgloveJs,
) -> None:
    scenario = load_scenario(PAPER)
    plan = Plan(PAPER, scenario, AGENTS, "lockstep", "dsr", 1.0)
    with contextlib.ExitStack() as stack:
        launcher = BridgedLauncher(plan, stack)
        try:
            steps = launcher.run().count
            bridge, client, spy = launcher.bridge, launcher.client, launcher.spy
            assert bridge is not None
            assert client is not None
            assert spy is not None
            client.wait(lambda: len(client.messages.get("/deformation", [])) >= steps, "D(t)")
            deadline = time.monotonic() + TIMEOUT
            while spy.snapshots_seen() < steps:  # the spy is a hop behind
                assert time.monotonic() < deadline, "the spy missed snapshots"
                time.sleep(0.02)  # polling interval, bounded by TIMEOUT
            with spy.lock:
                queries = Counter(spy.queries)
                samples = Counter(spy.samples)
                tokens = set(spy.tokens)
                deformation = dict(spy.deformation)
                last_snapshot = spy.last_snapshot
                last_state = dict(spy.last_state)
                states_seen = {rid: samples[keys.robot_state(FLEET, rid)] for rid in AGENTS}
            code, lines = bridge.finish(signal.SIGINT)
        finally:
            launcher.close()

    # Only observes: nothing of the bridge's before the trial, nothing but the trial's during it.
    assert (launcher.queryables_before, launcher.tokens_before) == (0, 0)
    robots = keys.every_robot(FLEET, "command")
    assert queries == {
        (robots, "goal"): 1,
        (keys.twin(FLEET, "command"), "goal"): 1,
        (robots, "start"): 1,
        (keys.twin(FLEET, "command"), "start"): 1,
    }, "only the launcher's commands"
    published = {keys.twin(FLEET, leaf) for leaf in ("tick", "snapshot", "status")}
    for rid in AGENTS:
        published |= {keys.robot_state(FLEET, rid), keys.robot_health(FLEET, rid)}
    assert set(samples) <= published, sorted(set(samples) - published)
    alive = {keys.robot_alive(FLEET, rid) for rid in AGENTS}
    assert tokens == alive | {keys.twin(FLEET, "alive")}

    # The channel list: the official scene schema, D and every agent's state and health.
    assert client.server_info["op"] == "serverInfo"
    scene_channel = client.topic_of("/foxglove/scene")
    official = foxglove_js.schema("SceneUpdate")
    assert (scene_channel["encoding"], scene_channel["schemaName"]) == (
        "json",
        "foxglove.SceneUpdate",
    )
    assert scene_channel["schemaEncoding"] == "jsonschema"
    assert json.loads(scene_channel["schema"]) == official
    topics = {c["topic"]: c for c in client.channels.values()}
    for rid in scenario.robot_ids:
        for key in (keys.robot_state(FLEET, rid), keys.robot_health(FLEET, rid)):
            assert topics[key]["encoding"] == "json", key
            assert json.loads(topics[key]["schema"])["type"] == "object", key

    # A scene per snapshot, each fitting the official schema; the last where the last snapshot
    # put the robots.
    scenes = client.received("/foxglove/scene")
    assert len(scenes) == steps
    validator = jsonschema.Draft202012Validator(official)
    for _, payload in scenes:
        validator.validate(json.loads(payload))
    assert last_snapshot is not None
    homes = np.array([robot.home for robot in scenario.robots])
    displacement = np.frombuffer(last_snapshot.positions, dtype="<f8").reshape(-1, 3)
    entities = {e["id"]: e for e in json.loads(scenes[-1][1])["entities"]}
    shown = [[s["pose"]["position"][axis] for axis in "xyz"] for s in entities["robots"]["spheres"]]
    assert np.allclose(shown, homes + displacement, rtol=0, atol=1e-12)

    # D per snapshot, as the spy saw it.
    received = [json.loads(payload) for _, payload in client.received("/deformation")]
    assert {d["step"]: d["deformation"] for d in received} == deformation
    d_schema = json.loads(client.topic_of("/deformation")["schema"])
    for point in received:
        jsonschema.validate(point, d_schema, jsonschema.Draft202012Validator)

    # Every robot's channels are listed; each agent's every state fits its advertised schema.
    for rid in AGENTS:
        key = keys.robot_state(FLEET, rid)
        state_schema = jsonschema.Draft202012Validator(json.loads(topics[key]["schema"]))
        states = [json.loads(payload) for _, payload in client.received(key)]
        assert len(states) == states_seen[rid], key
        for state in states:
            state_schema.validate(state)
            assert state["robot"] == rid
        assert states[-1]["step"] == last_state[rid]
    for rid in scenario.robot_ids:
        assert keys.robot_health(FLEET, rid) in topics
        health_schema = json.loads(topics[keys.robot_health(FLEET, rid)]["schema"])
        for _, payload in client.received(keys.robot_health(FLEET, rid)):
            jsonschema.validate(json.loads(payload), health_schema, jsonschema.Draft202012Validator)

    assert code == 0, lines
    found = re.fullmatch(
        r"cohesive foxglove: stopped; (\d+) messages received, (\d+) dropped, (\d+) scenes sent",
        lines[-1],
    )
    assert found, lines
    assert [int(n) for n in found.groups()[1:]] == [0, steps]


def test_sigterm_ends_the_bridge_with_a_client_connected() -> None:
    endpoint = free_endpoint()
    with (
        contextlib.closing(open_session(NetworkOptions(listen=(endpoint,)), "router")),
        bridge("--connect", endpoint, "--port", "0") as (child, url),
    ):
        client = FoxgloveClient(url)
        try:
            client.wait(lambda: len(client.channels) >= 2, "the scene and D channels")
            code, lines = child.finish(signal.SIGTERM)
        finally:
            client.close()
    assert code == 0, lines
    assert lines[-1].startswith("cohesive foxglove: stopped; "), lines


def test_bridge_mistakes_are_one_line_with_exit_2(
    tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = str(taken.getsockname()[1])
        for argv, text in [
            (("--port", port), f"--port: {port} is taken on 127.0.0.1"),
            (("--port", "70000"), "--port: 70000 is not a port"),
            (("--port", "0", "--host", "192.0.2.1"), "--host: cannot serve on 192.0.2.1:0"),
            (("--port", "0", "--scenario", str(tmp_path / "none.toml")), "none.toml"),
            (("--port", "0", "--connect", free_endpoint()), "--connect"),
        ]:
            outcome = cohesive("foxglove", *argv)
            assert outcome.code == 2, outcome
            lines = outcome.err.strip().splitlines()
            assert len(lines) == 1, outcome.err
            assert lines[0].startswith("cohesive foxglove: error: "), lines
            assert text in lines[0], lines
