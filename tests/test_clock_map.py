"""The clock map against the true times of a simulated remote clock: one drifting by ±100 ppm
for an hour of states every δt, delivered with honest jitter and 70 ms outliers (in order, as
over one TCP link), that jumps 1 s forward and later 1 s back. From the ``CONFIRMATIONS``-th
state of each jump on (of the jump back: once its states span ``BACK_SPAN``), the mapped send
times are never later than the truth by more than a delivery's jitter, and from ``SETTLE`` on
they stay within a stated bound (EARLY, LATE) of it, however long the run; the twin's own path
(``TwinNode`` → ``Received`` → ``Twin.positions_at``) places a neighbour moving at 0.1 m/s
within 1 mm of where it is. Exact with no drift and constant delivery."""

from __future__ import annotations

import random
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest
import zenoh

from cohesive.agent.clock import FakeClock
from cohesive.protocols import keys
from cohesive.protocols.clock_map import BACK_SPAN, BUCKET, CONFIRMATIONS, ClockMap
from cohesive.protocols.messages import RobotState, encode
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions, open_session
from cohesive.twin.network import Network
from cohesive.twin.node import TwinNode, offset_bound
from cohesive.twin.runtime import Twin
from tests.runtime import free_endpoint

DT = 0.03
"""The update period [s]; the remote side sends every period."""
FASTEST = 0.0002
"""The fastest delivery [s]: the part of the latency no one-way map can see."""
JITTER = 0.002
"""Honest deliveries take FASTEST to FASTEST + JITTER [s] ..."""
OUTLIER, OUTLIERS = 0.07, 0.02
"""... but for an outlier of up to 70 ms, one delivery in 50."""
JUMP = 1.0
"""How far the remote clock jumps [s]."""
EARLY, LATE = 0.0003, 0.0004
"""The stated bound: a mapped send time is at most EARLY before, and LATE after, the truth plus
FASTEST [s] (the fitted drift's error carried over the window, and the window's fastest
delivery above FASTEST) ..."""
SETTLE = 3 * BUCKET
"""... from SETTLE seconds after the start and after each jump (the drift is fitted again once
two buckets have closed, and a bucket may close late by a delivery). Between the jump's
CONFIRMATIONS-th state and SETTLE, the new level is the fastest of the few deliveries since, so
it is late by at most JITTER."""
START = 5000.0
"""The local clock at the first send [s]: an hour after boot."""
SPEED = 0.1
"""The neighbour's speed [m/s]."""
ROBOT = "r2"


@dataclass(frozen=True)
class Sent:
    """One message: sent at ``local`` (the truth [s, local clock]), stamped ``remote`` [s], and
    received at ``receipt`` [s, local clock]."""

    local: float
    remote: float
    receipt: float


def _messages(seconds: float, drift: float, seed: int) -> tuple[list[Sent], list[int]]:
    """Messages every DT over ``seconds`` from a remote clock running ``drift`` [s/s] fast
    that jumps JUMP forward at a third of the run and back at two thirds; and the indices of
    the first message after the start and each jump."""
    rng = random.Random(seed)
    count = round(seconds / DT)
    jumps = [0, count // 3, 2 * count // 3]
    out: list[Sent] = []
    receipt = -np.inf
    for k in range(count):
        local = START + k * DT
        jumped = JUMP if jumps[1] <= k < jumps[2] else 0.0
        remote = local * (1 + drift) - 4321.0 + jumped
        delivery = FASTEST + JITTER * rng.random()
        if rng.random() < OUTLIERS:
            delivery += OUTLIER * rng.random()
        receipt = max(receipt, local + delivery)  # in order: a late one holds up the next
        out.append(Sent(local, remote, float(receipt)))
    return out, jumps


def _settled(messages: list[Sent], jumps: list[int], k: int, seconds: float) -> bool:
    """Whether message k came ``seconds`` after the latest of the start and the jumps, and
    not among the CONFIRMATIONS first messages since, nor for the jump back (the last) within
    BACK_SPAN and a delivery of it."""
    since = max(j for j in jumps if j <= k)
    after = messages[k].local - messages[since].local
    if since == jumps[-1] and after < BACK_SPAN + OUTLIER + JITTER:
        return False
    return k - since >= CONFIRMATIONS and after >= seconds


def _mapping_errors(drift: float, seconds: float) -> tuple[list[float], list[float], ClockMap]:
    """Mapped minus true send time [s] of each message accepted after settling, and of each
    after only its jump's confirmations."""
    messages, jumps = _messages(seconds, drift, seed=7)
    clock_map = ClockMap(offset_bound(DT))
    settled, confirmed = [], []
    for k, m in enumerate(messages):
        offset = clock_map.update(m.receipt, m.remote)
        if offset is None:
            continue
        error = m.remote + offset - m.local
        if _settled(messages, jumps, k, SETTLE):
            settled.append(error)
        elif _settled(messages, jumps, k, 0.0):
            confirmed.append(error)
    return settled, confirmed, clock_map


@pytest.mark.parametrize("drift", [100e-6, -100e-6])
def test_an_hour_of_100_ppm_drift_and_1_s_jumps_either_way_stay_within_the_bound(
    drift: float,
) -> None:
    settled, confirmed, clock_map = _mapping_errors(drift, seconds=3600.0)
    assert clock_map.jumps == 2
    assert len(settled) > 0.99 * 3600.0 / DT
    worst = min(settled) - FASTEST, max(settled) - FASTEST
    assert worst[0] >= -EARLY, worst
    assert worst[1] <= LATE, worst
    assert all(-EARLY <= e - FASTEST <= JITTER for e in confirmed), (min(confirmed), max(confirmed))


def test_no_drift_and_constant_delivery_map_exactly() -> None:
    clock_map = ClockMap(offset_bound(DT))
    for k in range(3000):
        local = START + k * DT
        offset = clock_map.update(local + FASTEST, local - 4321.0)
        assert offset is not None
        assert abs(offset - (4321.0 + FASTEST)) < 1e-9


@dataclass(frozen=True)
class _Sample:
    """What ``TwinNode._on_state`` reads of a Zenoh sample."""

    key_expr: str
    payload: zenoh.ZBytes


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    opened = open_session(NetworkOptions(listen=(free_endpoint(),), fleet="clock"), "router")
    try:
        yield opened
    finally:
        opened.close()  # type: ignore[no-untyped-call]


def _position_errors(session: zenoh.Session, drift: float, seconds: float) -> list[float]:
    """How far [m] the twin places a neighbour moving at SPEED along x from where it is, at
    instants spread over the run while the neighbour's latest delivered command is under way
    (a later one the twin cannot know of), past the first CONFIRMATIONS states of each jump."""
    scenario = load_scenario("scenarios/paper.toml")
    clock = FakeClock(START)
    messages, jumps = _messages(seconds, drift, seed=11)
    rng = random.Random(3)
    errors = []
    with TwinNode(session, "clock", [], clock, lockstep=False, dt=DT) as node:
        twin = Twin(scenario, Network.from_scenario(scenario), scenario.law, [ROBOT], node,
                    clock, steps=1)  # fmt: skip
        row = np.array([scenario.robot_ids.index(ROBOT)])
        key = keys.robot_state("clock", ROBOT)
        for k, m in enumerate(messages):
            origin = (SPEED * m.local, 0.0, 0.0)
            state = RobotState(robot=ROBOT, step=k, time=m.remote, position=origin,
                               origin=origin, force=(0.0, 0.0, 0.0), velocity=(SPEED, 0.0, 0.0),
                               command_time=m.remote, hold_after=DT, law="dsr",
                               running=True)  # fmt: skip
            clock.set(m.receipt)
            node._on_state(_Sample(key, zenoh.ZBytes(encode(state))))  # type: ignore[arg-type]
            if m.receipt < m.local + DT and _settled(messages, jumps, k, 0.0):
                when = m.receipt + rng.random() * (m.local + DT - m.receipt)
                x = twin.positions_at(when, row)[0, 0]
                errors.append(abs(x - SPEED * when))
    return errors


@pytest.mark.parametrize("drift", [100e-6, -100e-6])
def test_the_twin_places_a_moving_neighbour_within_1_mm_through_drift_and_jumps(
    session: zenoh.Session, drift: float
) -> None:
    errors = _position_errors(session, drift, seconds=600.0)
    assert len(errors) > 0.9 * 600.0 / DT
    assert max(errors) < 0.001, max(errors)
