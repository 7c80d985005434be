"""``cohesive view`` against a live lockstep trial: it follows the whole trial, and it only
observes. A spy session subscribes to every key of the fleet, answers (by dropping) every
query on it and watches every liveliness token: all it sees must come from the trial itself
(the launcher's goal and start, the robots' and twin's messages and tokens), never from the
viewer. Every wait is on a readiness signal, bounded; ports are free ones.
"""

from __future__ import annotations

import contextlib
import re
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from cohesive.protocols import keys
from cohesive.protocols.messages import Command, decode
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions, open_session
from cohesive.twin.launcher import Launcher, Plan
from tests.conftest import Outcome
from tests.runtime import free_endpoint
from tests.viewing import TIMEOUT, ViewerProcess

PAPER = "scenarios/paper.toml"
FLEET = "watched"


class Spy:
    """A client session that sees everything others do on a fleet's keys."""

    def __init__(self, endpoint: str) -> None:
        self.session = open_session(NetworkOptions(connect=(endpoint,)), "client")
        self.lock = threading.Lock()
        self.samples: Counter[str] = Counter()
        self.queries: list[tuple[str, str]] = []
        self.tokens: set[str] = set()
        everything = keys.whole_fleet(FLEET)
        self._entities = [
            self.session.declare_subscriber(everything, self._on_sample),
            self.session.declare_queryable(everything, self._on_query),
            self.session.liveliness().declare_subscriber(everything, self._on_token, history=True),
        ]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.samples[str(sample.key_expr)] += 1

    def count(self, key: str) -> int:
        """Samples seen on ``key`` so far."""
        with self.lock:
            return self.samples[key]

    def _on_query(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        kind = decode(payload, Command).kind if payload else "(no payload)"
        with self.lock:
            self.queries.append((str(query.key_expr), kind))
        query.drop()  # answered with nothing: the query ends here

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.tokens.add(str(sample.key_expr))

    def close(self) -> None:
        for entity in self._entities:
            entity.undeclare()
        self.session.close()  # type: ignore[no-untyped-call]


class WatchedLauncher(Launcher):
    """A trial whose router, once up, gets a viewer (subscribed) and a spy before any robot."""

    def __init__(self, plan: Plan, endpoint: str, stack: contextlib.ExitStack) -> None:
        super().__init__(plan, NetworkOptions(listen=(endpoint,), fleet=FLEET), lambda _: None)
        self.endpoint = endpoint
        self._stack = stack
        self.viewer: ViewerProcess | None = None
        self.spy: Spy | None = None

    def _open(self) -> zenoh.Session:
        session = super()._open()
        self.viewer = ViewerProcess(
            "--connect", self.endpoint, "--fleet", FLEET, "--scenario", PAPER
        )
        self._stack.callback(self.viewer.stop)
        probe = session.declare_publisher(keys.twin(FLEET, "probe"))
        deadline = time.monotonic() + TIMEOUT
        while not probe.matching_status.matching:  # the viewer's subscription to the fleet
            assert time.monotonic() < deadline, "the viewer never subscribed"
            time.sleep(0.02)  # polling interval, bounded by TIMEOUT
        probe.undeclare()  # type: ignore[no-untyped-call]
        self.spy = Spy(self.endpoint)
        self._stack.callback(self.spy.close)
        return session


@pytest.mark.slow
def test_the_viewer_follows_a_lockstep_trial_and_never_publishes_or_queries() -> None:
    scenario = load_scenario(PAPER)
    plan = Plan(PAPER, scenario, scenario.robot_ids, "lockstep", "dsr", 3.0)
    with contextlib.ExitStack() as stack:
        launcher = WatchedLauncher(plan, free_endpoint(), stack)
        try:
            steps = launcher.run().count - 1
            spy, viewer = launcher.spy, launcher.viewer
            assert spy is not None
            assert viewer is not None
            deadline = time.monotonic() + TIMEOUT
            while spy.count(keys.twin(FLEET, "snapshot")) < steps + 1:  # the spy is a hop behind
                assert time.monotonic() < deadline, "the spy missed snapshots"
                time.sleep(0.02)  # polling interval, bounded by TIMEOUT
            with spy.lock:
                queries = Counter(spy.queries)
                samples = dict(spy.samples)
                tokens = set(spy.tokens)
            code = viewer.finish(signal.SIGINT)
        finally:
            launcher.close()
    robots = keys.every_robot(FLEET, "command")
    assert queries == {
        (robots, "goal"): 1,
        (keys.twin(FLEET, "command"), "goal"): 1,
        (robots, "start"): 1,
        (keys.twin(FLEET, "command"), "start"): 1,
    }, "only the launcher's commands"
    published = {keys.twin(FLEET, leaf) for leaf in ("tick", "snapshot", "status")}
    for rid in scenario.robot_ids:
        published |= {keys.robot_state(FLEET, rid), keys.robot_health(FLEET, rid)}
    assert set(samples) <= published, sorted(set(samples) - published)
    assert samples[keys.twin(FLEET, "snapshot")] == steps + 1
    alive = {keys.robot_alive(FLEET, rid) for rid in scenario.robot_ids}
    assert tokens == alive | {keys.twin(FLEET, "alive")}

    assert code == 0, viewer.errors
    last = viewer.errors[-1]
    pattern = r"cohesive view: stopped after (\d+) frames; (\d+) messages received, (\d+) dropped"
    found = re.fullmatch(pattern, last)
    assert found, viewer.errors
    frames, received, dropped = map(int, found.groups())
    assert frames > 0
    assert dropped == 0
    assert received >= steps + 1 + len(scenario.robots), "every snapshot and some states"


def test_view_mistakes_are_one_line_with_exit_2(
    tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    for argv, text in [
        (("--replay", str(tmp_path / "missing.mcap")), "--replay: cannot read"),
        (("--connect", free_endpoint()), "--connect"),
        (("--port", "70000"), "--port"),
    ]:
        outcome = cohesive("view", "--port", "0", *argv)
        assert outcome.code == 2, outcome
        lines = outcome.err.strip().splitlines()
        assert len(lines) == 1, outcome.err
        assert lines[0].startswith("cohesive view: error: ")
        assert text in lines[0]
