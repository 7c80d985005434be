"""The MCAP recorder and its salvage: a real lockstep trial recorded whole, payloads verbatim,
SIGINT and SIGTERM finish an indexed file, kill -9 loses at most the last chunk, and bad input
is one line with exit code 2. Every wait is on a readiness signal, bounded; ports are free ones.
"""

from __future__ import annotations

import contextlib
import json
import signal
import struct
import time
from collections.abc import Callable, Iterator
from importlib import metadata
from pathlib import Path
from typing import Any

import jsonschema
import msgspec
import pytest
import zenoh
from mcap.reader import make_reader
from mcap.records import Message as McapMessage

from cohesive.protocols import keys
from cohesive.protocols.messages import (
    Health,
    RobotState,
    Snapshot,
    Tick,
    TwinStatus,
    decode,
    encode,
)
from cohesive.protocols.recording_format import schema_name, schema_of
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.sequence import CACHE_SAMPLES, declare_sequenced_publisher
from cohesive.protocols.session import NetworkOptions, open_session
from cohesive.twin.launcher import Launcher, Plan
from cohesive.viewer import foxglove_scene
from cohesive.viewer.recorder import Recorder
from cohesive.viewer.recording import CHUNK_SIZE, Recording
from cohesive.viewer.salvage import MAGIC, intact_records, salvage
from tests.conftest import Outcome
from tests.recording import (
    TIMEOUT,
    record_trial,
    recorder,
    snapshot_steps,
    wait_for,
    wait_subscribed,
)
from tests.relay import FaultRelay
from tests.runtime import free_endpoint

PAPER = "scenarios/paper.toml"


# --- helpers ----------------------------------------------------------------------------


@contextlib.contextmanager
def router(endpoint: str) -> Iterator[zenoh.Session]:
    """A Zenoh router session in this process, listening on ``endpoint``."""
    session = open_session(NetworkOptions(listen=(endpoint,)), "router")
    try:
        yield session
    finally:
        session.close()  # type: ignore[no-untyped-call]


def recorded_so_far(path: Path) -> list[McapMessage]:
    """The messages of a recording that may still be growing (its whole chunks)."""
    with intact_records(path) as reading:
        return [record for record in reading if isinstance(record, McapMessage)]


def numbered(seq: int, size: int = 100) -> bytes:
    """A payload that says its own sequence number."""
    return struct.pack("<Q", seq) + bytes(size - 8)


def read_indexed(path: Path) -> tuple[Any, list[tuple[Any, Any, McapMessage]], dict[str, Any]]:
    """(summary, [(schema, channel, message)], {metadata name: pairs}) of a finished file."""
    with path.open("rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        assert summary is not None, f"{path} has no summary"
        messages = list(reader.iter_messages())
        info = {record.name: record.metadata for record in reader.iter_metadata()}
    return summary, messages, info


# --- keys and schemas -------------------------------------------------------------------


def test_each_published_key_maps_to_its_message_type() -> None:
    fleet = "f"
    assert keys.message_type(keys.robot_state(fleet, "r1")) is RobotState
    assert keys.message_type(keys.twin(fleet, "snapshot")) is Snapshot
    assert keys.message_type(keys.twin(fleet, "tick")) is Tick
    assert keys.message_type(keys.twin(fleet, "status")) is TwinStatus
    assert keys.message_type(keys.robot_health(fleet, "r1")) is Health
    for unknown in (keys.robot_command(fleet, "r1"), keys.twin_sense(fleet, "r1"), "other/x"):
        assert keys.message_type(unknown) is None
    assert keys.whole_fleet(fleet) == "cohesive/f/**"


@pytest.mark.parametrize("kind", [RobotState, Snapshot, Tick, TwinStatus])
def test_schemas_are_valid_json_schema_that_accepts_real_messages(kind: type[Any]) -> None:
    schema = json.loads(schema_of(kind))
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["$ref"] == f"#/$defs/{kind.__name__}"
    assert schema_name(kind) == f"cohesive.protocols.messages.{kind.__name__}"


# --- a real trial -----------------------------------------------------------------------


@pytest.mark.slow
def test_a_lockstep_trial_is_recorded_whole(tmp_path: Path) -> None:
    out = tmp_path / "trial.mcap"
    scenario = load_scenario(PAPER)
    plan = Plan(PAPER, scenario, scenario.robot_ids, "lockstep", "dsr", 3.0)
    metrics, code, lines = record_trial(plan, out, "rec", "--scenario", PAPER)
    steps = metrics.count - 1
    assert code == 0, lines
    assert len(lines) == 1, lines
    assert " messages on " in lines[0]
    assert str(out) in lines[0]

    summary, messages, info = read_indexed(out)
    topics = [channel.topic for channel in summary.channels.values()]
    assert len(topics) == len(set(topics)), "one channel per key"
    expected = {keys.robot_state("rec", rid) for rid in scenario.robot_ids}
    expected |= {keys.twin("rec", leaf) for leaf in ("tick", "snapshot", "status")}
    assert expected <= set(topics), sorted(set(topics))
    assert {m.channel_id for _, _, m in messages} == set(summary.channels)

    validators = {}
    for channel in summary.channels.values():
        if channel.topic == foxglove_scene.TOPIC:
            continue  # the derived view for Foxglove, checked in test_foxglove.py
        kind = keys.message_type(channel.topic)
        assert kind is not None, channel.topic
        schema = summary.schemas[channel.schema_id]
        assert (schema.name, schema.encoding) == (schema_name(kind), "jsonschema")
        assert json.loads(schema.data) == msgspec.json.schema(kind)
        assert channel.message_encoding == "msgpack"
        validators[channel.id] = (kind, jsonschema.Draft202012Validator(json.loads(schema.data)))
    for _, channel, message in messages:
        if channel.topic == foxglove_scene.TOPIC:
            continue
        kind, validator = validators[channel.id]
        decoded = decode(message.data, kind)  # the payload as it crossed the network
        validator.validate(json.loads(msgspec.json.encode(decoded)))
        assert 0 <= message.log_time - message.publish_time < 5_000_000_000  # router stamps

    snapshots = [m for _, c, m in messages if c.topic == keys.twin("rec", "snapshot")]
    assert steps == 100
    assert [decode(m.data, Snapshot).step for m in snapshots] == list(range(steps + 1))
    assert summary.statistics.message_count == len(messages)
    assert summary.chunk_indexes
    assert all(index.compression == "zstd" for index in summary.chunk_indexes)
    assert info["scenario"] == {"path": PAPER, "text": Path(PAPER).read_text(encoding="utf-8")}
    assert info["cohesive"]["cohesive-viewer version"] == metadata.version("cohesive-viewer")
    assert info["cohesive"]["cohesive-protocols version"] == metadata.version("cohesive-protocols")
    assert info["cohesive"]["fleet"] == "rec"
    assert info["cohesive"]["link"] == "plain"


# --- payloads, signals, kill -9 ---------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_payloads_are_written_verbatim_and_a_signal_finishes_an_indexed_file(
    tmp_path: Path, sig: int
) -> None:
    out = tmp_path / "verbatim.mcap"
    endpoint = free_endpoint()
    state = RobotState(
        robot="r1",
        step=7,
        time=0.21,
        position=(0.1, 0.2, 0.3),
        origin=(0.1, 0.2, 0.3),
        force=(-1.5, 0.0, 2.25),
        velocity=(0.0, 0.01, 0.0),
        command_time=0.21,
        hold_after=0.03,
        law="dsr",
        running=True,
    )
    published = [
        (keys.robot_state("vb", "r1"), encode(state)),
        (keys.twin("vb", "probe"), b"\x00\xffnot msgpack\x80"),
        (keys.twin("vb", "probe"), b""),
    ]
    with router(endpoint) as session, recorder(endpoint, out, "vb") as child:
        publishers = {
            key: session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            for key, _ in published
        }
        for publisher in publishers.values():
            wait_subscribed(publisher)
        for key, payload in published:
            publishers[key].put(payload)
        wait_for(lambda: len(recorded_so_far(out)) == len(published), "the messages on disk")
        code, lines = child.stop(sig)
        for publisher in publishers.values():
            publisher.undeclare()  # type: ignore[no-untyped-call]
    assert code == 0, lines
    assert len(lines) == 1, lines
    assert lines[0].startswith("cohesive record: 3 messages on 2 channels")

    summary, messages, _ = read_indexed(out)
    assert [(c.topic, m.data) for _, c, m in messages] == published
    assert decode(messages[0][2].data, RobotState) == state
    probe = next(c for c in summary.channels.values() if c.topic == keys.twin("vb", "probe"))
    assert probe.schema_id == 0, "a key outside the protocol has no schema"
    assert summary.statistics.message_count == 3
    assert out.read_bytes().endswith(MAGIC)


def test_a_sample_on_its_way_when_the_recorder_stops_is_written(tmp_path: Path) -> None:
    """A trial's last states may still be on their way (behind a stalled router or process)
    when the recorder is told to stop: ``stop`` waits for the fleet to go quiet first."""
    endpoint, out, fleet = free_endpoint(), tmp_path / "late.mcap", "late"
    with router(endpoint) as session, out.open("xb") as output:
        relay = FaultRelay(int(endpoint.rsplit(":", 1)[1]))
        robot = open_session(NetworkOptions(connect=(relay.endpoint,)), "client")
        try:
            publisher = robot.declare_publisher(keys.robot_state(fleet, "r1"))
            recording = Recording(output, {"cohesive": {"fleet": fleet}})
            recorder = Recorder(session, fleet, recording)
            recorder.start()
            wait_subscribed(publisher)
            relay.stall(0.1)  # the sample waits in the kernel's buffers for 0.1 s (DRAIN_QUIET / 2)
            publisher.put(b"the last state")
            recorder.stop()
            recording.finish()
        finally:
            robot.close()  # type: ignore[no-untyped-call]
            relay.close()
    assert (recorder.received, recorder.written) == (1, 1)


@pytest.mark.slow
def test_kill_9_loses_at_most_the_last_chunk_and_salvage_recovers_the_rest(
    tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    out = tmp_path / "killed.mcap"
    endpoint = free_endpoint()
    first, last = 5000, 200  # 5000 × ~130 B spans several 256 KiB chunks; 200 fit in one
    key = keys.robot_state("k9", "r1")
    with router(endpoint) as session, recorder(endpoint, out, "k9") as child:
        publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        wait_subscribed(publisher)
        for seq in range(first):
            publisher.put(numbered(seq))
        # Closed chunks reach the disk without the recorder finishing: all of the first batch.
        wait_for(lambda: len(recorded_so_far(out)) == first, "the first batch on disk")
        for seq in range(first, first + last):
            publisher.put(numbered(seq))
        child.process.kill()
        child.process.wait(TIMEOUT)
        publisher.undeclare()  # type: ignore[no-untyped-call]
    assert not out.read_bytes().endswith(MAGIC), "the killed recorder did not finish its file"

    outcome = cohesive("record", "--salvage", str(out))
    assert outcome.code == 0, outcome.err
    salvaged = tmp_path / "killed.salvaged.mcap"
    summary, messages, info = read_indexed(salvaged)
    recovered = len(messages)
    assert outcome.out.startswith(f"recovered {recovered} messages on 1 channels from {out}")
    assert first <= recovered <= first + last
    assert [m.data for _, _, m in messages] == [numbered(seq) for seq in range(recovered)]
    assert summary.statistics.message_count == recovered
    assert [c.topic for c in summary.channels.values()] == [key]
    assert info["cohesive"]["fleet"] == "k9"


def test_salvage_keeps_every_chunk_whole_before_the_cut(tmp_path: Path) -> None:
    whole = tmp_path / "whole.mcap"
    count, size = 3000, 300
    with whole.open("xb") as output:
        recording = Recording(output, {"test": {"note": "cut"}})
        for seq in range(count):
            recording.write(keys.robot_state("t", f"r{seq % 3}"), numbered(seq, size), seq + 1, 7)
        recording.finish()
    summary, _, _ = read_indexed(whole)
    chunks = summary.chunk_indexes
    assert len(chunks) >= 3
    assert all(c.uncompressed_size <= CHUNK_SIZE + size + 100 for c in chunks)
    data = whole.read_bytes()
    cuts = {len(data)}
    for chunk in chunks:
        start, end = chunk.chunk_start_offset, chunk.chunk_start_offset + chunk.chunk_length
        cuts |= {start, start + 1, (start + end) // 2, end - 1, end}
    for cut in sorted(cuts):
        part = tmp_path / f"cut-{cut}.mcap"
        part.write_bytes(data[:cut])
        result = salvage(part, tmp_path / f"cut-{cut}.out.mcap")
        kept = sum(
            c.message_end_time - c.message_start_time + 1
            for c in chunks
            if c.chunk_start_offset + c.chunk_length <= cut
        )
        assert result.messages == kept, cut
        assert result.complete == (cut == len(data))
        _, messages, info = read_indexed(tmp_path / f"cut-{cut}.out.mcap")
        assert [m.log_time for _, _, m in messages] == list(range(1, kept + 1))
        assert [m.data for _, _, m in messages] == [numbered(s, size) for s in range(kept)]
        assert all(m.publish_time == 7 for _, _, m in messages)
        assert info["test"] == {"note": "cut"}


# --- mistakes ---------------------------------------------------------------------------


def _one_line_error(outcome: Outcome, text: str) -> None:
    assert outcome.code == 2
    assert outcome.out == ""
    lines = outcome.err.strip().splitlines()
    assert len(lines) == 1, outcome.err
    assert lines[0].startswith("cohesive record: error: ")
    assert text in lines[0]
    assert "Traceback" not in outcome.err


def test_salvage_of_a_file_that_is_not_mcap_or_holds_nothing_is_one_line_exit_2(
    tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n", encoding="utf-8")
    _one_line_error(cohesive("record", "--salvage", str(text)), "is not an MCAP file")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    _one_line_error(cohesive("record", "--salvage", str(empty)), "is not an MCAP file")
    missing = tmp_path / "missing.mcap"
    _one_line_error(cohesive("record", "--salvage", str(missing)), "cannot read")
    assert not (tmp_path / "notes.salvaged.mcap").exists()
    magic = tmp_path / "magic.mcap"
    magic.write_bytes(MAGIC)  # `head -c 8 good.mcap`: nothing to recover
    _one_line_error(
        cohesive("record", "--salvage", str(magic)),
        f"--salvage: {magic} holds no whole record after its MCAP magic, nothing to recover",
    )
    assert not (tmp_path / "magic.salvaged.mcap").exists()


def test_salvage_never_overwrites(tmp_path: Path, cohesive: Callable[..., Outcome]) -> None:
    source = tmp_path / "a.mcap"
    with source.open("xb") as output:
        Recording(output, {}).finish()
    taken = tmp_path / "taken.mcap"
    taken.write_bytes(b"keep")
    _one_line_error(cohesive("record", "--salvage", str(source), "--out", str(taken)), "exists")
    assert taken.read_bytes() == b"keep"
    _one_line_error(cohesive("record", "--salvage", str(source), "--out", str(source)), "--out")


def test_record_without_a_router_is_one_line_exit_2(
    tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    out = tmp_path / "none.mcap"
    outcome = cohesive("record", "--connect", free_endpoint(), "--out", str(out))
    _one_line_error(outcome, "--connect")
    assert not out.exists()


RATE = 33.0
"""The robots' state rate [Hz]."""
CUT = 1.0
"""How long the robot's link is cut [s]: the 1 s lease, so the router drops the robot."""


def step_of(payload: bytes) -> int:
    """The number a ``numbered`` payload says."""
    return int(struct.unpack_from("<Q", payload)[0])


def steps_on_disk(path: Path) -> set[int]:
    """The numbers of the payloads in a recording's whole chunks so far."""
    return {step_of(record.data) for record in recorded_so_far(path)}


def record_through_a_cut(out: Path, fleet: str, cache: int) -> tuple[int, list[int], list[str]]:
    """A robot (a client reaching the router through a relay) puts numbered states at RATE on
    a sequenced publisher keeping ``cache`` samples; its link is cut for CUT s mid-way, and
    ``cohesive record`` records. Returns (samples put, numbers a plain subscriber got live,
    the recorder's last lines), once the last number put is on disk."""
    endpoint = free_endpoint()
    key = keys.robot_state(fleet, "r1")
    live: list[int] = []
    with router(endpoint) as session, recorder(endpoint, out, fleet) as child:
        relay = FaultRelay(int(endpoint.rsplit(":", 1)[1]))
        witness = session.declare_subscriber(
            key, lambda sample: live.append(step_of(sample.payload.to_bytes()))
        )
        robot = open_session(NetworkOptions(connect=(relay.endpoint,)), "client")
        publisher = declare_sequenced_publisher(robot, key, zenoh.CongestionControl.DROP, cache)
        put = 0

        def put_until(done: Callable[[], bool], what: str) -> None:
            nonlocal put
            start, deadline = time.monotonic(), time.monotonic() + TIMEOUT
            while not done():
                assert time.monotonic() < deadline, f"timed out waiting for {what}"
                publisher.put(numbered(put))
                put += 1
                time.sleep(max(start + put / RATE - time.monotonic(), 0.0))  # the robot's rate

        try:
            put_until(lambda: len(live) >= 10, "live samples before the cut")
            relay.cut(CUT)
            cut_ends = put + round(CUT * RATE)
            put_until(lambda: put >= cut_ends, "the cut's end")
            put_until(lambda: bool(live) and live[-1] >= cut_ends, "live samples after the cut")
            last = put - 1
            wait_for(lambda: last in steps_on_disk(out), "the last sample on disk")
            code, lines = child.stop(signal.SIGINT)
        finally:
            publisher.undeclare()
            robot.close()  # type: ignore[no-untyped-call]
            witness.undeclare()  # type: ignore[no-untyped-call]
            relay.close()
    assert code == 0, lines
    return put, live, lines


def test_samples_lost_on_a_cut_link_are_recovered_from_the_publishers_cache(
    tmp_path: Path,
) -> None:
    out = tmp_path / "recovered.mcap"
    put, live, lines = record_through_a_cut(out, "rc", CACHE_SAMPLES)
    assert len(set(live)) < put - 10, "the cut lost nothing live"
    _, messages, info = read_indexed(out)
    assert {step_of(message.data) for _, _, message in messages} == set(range(put))
    assert info["gaps"] == {}
    assert lines[0].endswith("; no gaps in the publishers' counts")


def test_samples_beyond_the_publishers_cache_are_reported_and_kept_in_the_file(
    tmp_path: Path,
) -> None:
    out = tmp_path / "gaps.mcap"
    put, _, lines = record_through_a_cut(out, "gp", 3)
    _, messages, info = read_indexed(out)
    missing = put - len({step_of(message.data) for _, _, message in messages})
    assert missing > 0
    key = keys.robot_state("gp", "r1")
    assert info["gaps"] == {key: str(missing)}
    assert lines[0].endswith(f"; {missing} messages lost in transit on 1 keys")


# --- one trial per file -----------------------------------------------------------------


def test_a_recorder_writes_one_trial_and_ends_when_the_next_begins(tmp_path: Path) -> None:
    """Two lockstep trials on one router, a real recorder on it from before the first: the
    file holds the first trial's snapshots once each and its statuses up to its end, and the
    recorder finishes it and exits by itself when the second trial's twin reports."""
    endpoint, fleet, out = free_endpoint(), "two", tmp_path / "first.mcap"
    scenario = load_scenario(PAPER)
    plan = Plan(PAPER, scenario, [], "lockstep", "dsr", 1.0)
    options = NetworkOptions(connect=(endpoint,), fleet=fleet)
    with router(endpoint), recorder(endpoint, out, fleet) as child:
        counts = []
        for _ in range(2):
            launcher = Launcher(plan, options, lambda _: None, router=endpoint)
            try:
                counts.append(launcher.run().count)
            finally:
                launcher.close()
        code = child.process.wait(TIMEOUT)
        rest = []
        while (line := child.lines.get(timeout=TIMEOUT)) != "":
            rest.append(line)
    assert code == 0, rest
    assert "a later trial began on the fleet" in rest[-1], rest
    assert snapshot_steps(out, fleet) == list(range(counts[0]))
    _, messages, _ = read_indexed(out)
    phases = [
        decode(m.data, TwinStatus).phase
        for _, c, m in messages
        if c.topic == keys.twin(fleet, "status")
    ]
    assert phases[0] == "ready"
    assert phases[-1] == "done"
    assert "ready" not in phases[phases.index("running") :], phases
