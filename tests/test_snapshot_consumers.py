"""Every reader of snapshots refuses the same malformed ones, through its own entry point: a
non-finite position or force, positions that are not whole 3-vectors, positions and forces of
different robots (as many bytes in all as a good snapshot), and more robots than the scenario's.

The recorder writes them as received and counts them, and makes no scene of them; a report
counts them as dropped and measures without them; a replay leaves them out of its plots; the
viewer's fleet state and the Foxglove bridge count and drop them, their layout untouched. The
arrays are packed here by hand, and every expected value is computed here from them.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path

import foxglove
import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from cohesive.protocols import keys
from cohesive.protocols.messages import Snapshot, encode
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.session import NetworkOptions, open_session
from cohesive.viewer import foxglove_scene
from cohesive.viewer.fleet import FleetState
from cohesive.viewer.foxglove_bridge import Bridge
from cohesive.viewer.recorded import read_recording
from cohesive.viewer.recorder import Recorder
from cohesive.viewer.recording import Recording
from cohesive.viewer.replay import Replay
from cohesive.viewer.report import analyse
from cohesive.viewer.scene import layout_of, row_layout
from tests.conftest import PAPER
from tests.recording import wait_for, wait_subscribed, write_snapshots
from tests.runtime import free_endpoint

FLEET = "codec"
SCENARIO = load_scenario(PAPER)
N = len(SCENARIO.robots)
DT = SCENARIO.dt
STEPS = 40
SPEEDS = 0.01 * np.arange(1, N + 1)
"""Each robot moves along y at its own constant speed [m/s]."""
SECOND = 1_000_000_000
"""[ns]"""


def pack(array: np.ndarray) -> bytes:
    """Little-endian float64, row-major: the protocol's array layout, packed by hand."""
    return struct.pack(f"<{array.size}d", *array.flat)


def positions(m: int) -> np.ndarray:
    """Displacements at step m [m], shape (N, 3)."""
    out = np.zeros((N, 3))
    out[:, 1] = SPEEDS * m * DT
    return out


def forces(m: int) -> np.ndarray:
    """Forces at step m [N], shape (N, 3)."""
    out = np.zeros((N, 3))
    out[:, 1] = 0.001 * (m + 1) * np.arange(1, N + 1)
    out[:, 0] = -0.0005 * m
    return out


def spread(y: np.ndarray) -> float:
    """max_{j,k} ‖y_j − y_k‖ [m], by brute force."""
    return max(float(np.linalg.norm(a - b)) for a in y for b in y)


def snapshot(m: int, y: bytes | None = None, f: bytes | None = None) -> Snapshot:
    """Step m's snapshot, with the given raw arrays instead of the good ones."""
    return Snapshot(
        step=m,
        time=m * DT,
        positions=pack(positions(m)) if y is None else y,
        forces=pack(forces(m)) if f is None else f,
        deformation=spread(positions(m)),
        source=(0.0, 0.5, 0.0),
    )


def malformed(m: int) -> dict[str, Snapshot]:
    """Malformed snapshots of step m, by what is wrong with them."""
    y, f = positions(m), forces(m)
    nan, inf = y.copy(), f.copy()
    nan[2, 1] = np.nan
    inf[0, 0] = np.inf
    more_y, more_f = np.vstack([y, y[:1]]), np.vstack([f, f[:1]])
    return {
        "a NaN position": snapshot(m, y=pack(nan)),
        "an infinite force": snapshot(m, f=pack(inf)),
        "positions not whole 3-vectors": snapshot(m, y=pack(y) + bytes(8)),
        "5 positions and 3 forces": snapshot(m, y=pack(more_y), f=pack(f[:3])),
        "5 robots of 4": snapshot(m, y=pack(more_y), f=pack(more_f)),
    }


BAD_AT = {5 + 7 * k: kind for k, kind in enumerate(malformed(0))}
"""Steps at which a malformed snapshot comes just before the good one, and of what kind."""


def write_trial(path: Path) -> None:
    """The trial's good snapshots, steps 0…STEPS, each of BAD_AT's steps preceded by its bad
    one (same step, same time), with the scenario in the metadata."""
    logged = []
    for m in range(STEPS + 1):
        at = SECOND + m * 30_000_000
        if m in BAD_AT:
            logged.append((at, malformed(m)[BAD_AT[m]]))
        logged.append((at, snapshot(m)))
    write_snapshots(path, FLEET, logged)


@pytest.fixture(scope="module")
def trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("codec") / "trial.mcap"
    write_trial(path)
    return path


# --- the report and the replay ----------------------------------------------------------


def test_a_report_counts_malformed_snapshots_as_dropped_and_measures_the_good_ones(
    trial: Path,
) -> None:
    values = analyse(read_recording(trial)).summary()
    assert values["lost"]["dropped"]["recording"] == {"snapshot": len(BAD_AT)}
    assert values["lost"]["snapshots_missing"] == 0
    assert (values["first_step"], values["steps"]) == (0, STEPS)
    expected_spread = max(spread(positions(m)) for m in range(STEPS + 1))
    expected_force = max(float(np.linalg.norm(f)) for m in range(STEPS + 1) for f in forces(m))
    assert values["max_deformation_m"] == pytest.approx(expected_spread, rel=1e-12)
    assert values["max_force_n"] == pytest.approx(expected_force, rel=1e-12)
    assert values["max_speed_m_s"] == pytest.approx(float(SPEEDS.max()), rel=1e-9)


def test_a_replay_plots_only_the_good_snapshots(trial: Path) -> None:
    with Replay(trial) as replay:
        assert replay.layout.size == N
        rows = replay.series.until(float("inf"), 10 * STEPS)
    expected = []
    for m in range(STEPS + 1):
        norms = np.linalg.norm(forces(m), axis=1)
        expected.append([m * DT, spread(positions(m)), norms.max(), norms.mean()])
    np.testing.assert_allclose(rows, expected, rtol=1e-12, atol=0.0)


# --- the viewer's fleet state and the Foxglove bridge --------------------------------------


@pytest.mark.parametrize("known", [True, False], ids=["scenario", "no scenario"])
def test_the_fleet_state_drops_malformed_snapshots_and_keeps_its_layout(known: bool) -> None:
    fleet = FleetState(layout_of(SCENARIO) if known else row_layout(0))
    key = keys.twin(FLEET, "snapshot")
    fleet.receive(key, encode(snapshot(1)), 1.0)
    bad = malformed(2)
    if not known:
        del bad["5 robots of 4"]  # without a scenario, any whole number of robots will do
    for message in bad.values():
        fleet.receive(key, encode(message), 2.0)
    assert (fleet.received, fleet.dropped) == (1 + len(bad), len(bad))
    assert fleet.layout.size == N
    assert fleet.snapshot is not None
    assert fleet.snapshot.step == 1
    assert fleet.displacements is not None
    assert fleet.forces is not None
    assert fleet.displacements.tolist() == positions(1).tolist()
    assert fleet.forces.tolist() == forces(1).tolist()
    assert fleet.series.count == 1


@pytest.mark.parametrize("known", [True, False], ids=["scenario", "no scenario"])
def test_the_foxglove_bridge_drops_malformed_snapshots_and_keeps_its_layout(known: bool) -> None:
    bridge = Bridge(foxglove.Context(), FLEET, layout_of(SCENARIO) if known else None)
    key = keys.twin(FLEET, "snapshot")
    bridge.receive(key, encode(snapshot(1)), SECOND, SECOND)
    bad = malformed(2)
    if not known:
        del bad["5 robots of 4"]
    for message in bad.values():
        bridge.receive(key, encode(message), 2 * SECOND, 2 * SECOND)
    assert (bridge.received, bridge.dropped) == (1 + len(bad), len(bad))
    assert bridge.layout.size == N


# --- the recorder ---------------------------------------------------------------------------


@pytest.fixture
def router() -> Iterator[zenoh.Session]:
    session = open_session(NetworkOptions(listen=(free_endpoint(),)), "router")
    try:
        yield session
    finally:
        session.close()  # type: ignore[no-untyped-call]


def test_the_recorder_writes_malformed_snapshots_as_received_counts_them_and_makes_no_scene(
    router: zenoh.Session, tmp_path: Path
) -> None:
    path = tmp_path / "recorded.mcap"
    kinds = list(malformed(0))
    sent = []
    for k, kind in enumerate(kinds):  # good ones 4 steps (0.12 s) apart: each is a scene
        sent += [encode(malformed(4 * k)[kind]), encode(snapshot(4 * k))]
    sent.append(encode(snapshot(4 * len(kinds))))
    with path.open("xb") as output:
        recording = Recording(output, {"cohesive": {"fleet": FLEET}})
        recorder = Recorder(router, FLEET, recording, scenario=SCENARIO)
        recorder.start()
        publisher = router.declare_publisher(
            keys.twin(FLEET, "snapshot"), congestion_control=zenoh.CongestionControl.BLOCK
        )
        try:
            wait_subscribed(publisher)
            for payload in sent:
                publisher.put(payload)
            wait_for(lambda: recorder.written == len(sent), "every snapshot written")
        finally:
            publisher.undeclare()  # type: ignore[no-untyped-call]
            recorder.stop()
        recording.finish()
    assert recorder.malformed == len(kinds)
    with path.open("rb") as handle:
        reader = make_reader(handle)
        by_topic: dict[str, list[bytes]] = {}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            by_topic.setdefault(channel.topic, []).append(message.data)
    assert by_topic[keys.twin(FLEET, "snapshot")] == sent  # verbatim, malformed ones too
    assert len(by_topic[foxglove_scene.TOPIC]) == len(kinds) + 1  # one per good snapshot
