"""`cohesive up --record` writes the whole trial, whose `cohesive report` equals `cohesive sim`,
and a foxglove.SceneUpdate channel at about 10 Hz that shows the robots where the snapshots put
them, and the object between them. Every foxglove.* channel of a recorded paper trial and of a
recorded grid9 trial (9 robots, 2 leaders) carries Foxglove's official JSON Schema, taken from
Foxglove's own @foxglove/schemas package, and every message fits it; Foxglove's own MCAP reader
(@mcap/core, run with node) reads the files whole."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from cohesive.protocols import keys
from cohesive.protocols.messages import Snapshot, decode
from cohesive.protocols.scenario import Scenario, load_scenario
from tests.foxglove_tools import FoxgloveJs, install
from tests.runtime import free_endpoint

PAPER = load_scenario("scenarios/paper.toml")
GRID9 = load_scenario("scenarios/grid9.toml")


def _record(out: Path, scenario: str, *flags: str) -> Path:
    """A lockstep trial recorded by `cohesive up --record` to ``out``."""
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "up", scenario, "--clock", "lockstep",
         "--record", str(out), "--json", "--listen", free_endpoint(), *flags],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "no gaps in the publishers' counts" in done.stderr
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3 s lockstep trial of the paper, every robot an agent."""
    out = tmp_path_factory.mktemp("up-record") / "trial.mcap"
    return _record(out, "scenarios/paper.toml", "--duration", "3")


@pytest.fixture(scope="module")
def recorded_grid9(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1 s lockstep trial of grid9, its 9 robots simulated by the twin."""
    out = tmp_path_factory.mktemp("up-record-grid9") / "grid9.mcap"
    return _record(out, "scenarios/grid9.toml", "--duration", "1", "--agents", "none")


@pytest.fixture(scope="module")
def foxglove_js(tmp_path_factory: pytest.TempPathFactory) -> FoxgloveJs:
    return install(tmp_path_factory.getbasetemp())


def _cohesive_json(*args: str) -> dict[str, float]:
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", *args, "--json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    result: dict[str, float] = json.loads(done.stdout)
    return result


def test_the_report_of_a_recorded_lockstep_trial_equals_the_simulator(
    recorded: Path, tmp_path: Path
) -> None:
    report = _cohesive_json("report", str(recorded), "--out", str(tmp_path))
    sim = _cohesive_json("sim", "scenarios/paper.toml", "--duration", "3")
    for key in ("max_deformation_m", "max_force_n"):
        assert report[key] == pytest.approx(sim[key], rel=1e-9), key


def test_a_recorded_trial_opens_in_foxglove_with_robots_and_object(recorded: Path) -> None:
    out = recorded
    with out.open("rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        assert summary is not None
        scenes = list(reader.iter_messages(topics=["/foxglove/scene"]))
        snapshots = {
            decode(message.data, Snapshot).step: decode(message.data, Snapshot)
            for _, _, message in reader.iter_messages(topics=[keys.twin("default", "snapshot")])
        }
    assert len(snapshots) == 101  # steps 0 … 100 of the 3 s trial
    assert len(scenes) == pytest.approx(3.0 / 0.1, abs=2)
    homes = np.array([robot.home for robot in PAPER.robots])
    last_snapshot = snapshots[max(snapshots)]
    scene = json.loads(scenes[-1][2].data)
    entities = {entity["id"]: entity for entity in scene["entities"]}
    robots = [s["pose"]["position"] for s in entities["robots"]["spheres"]]
    shown = np.array([[p["x"], p["y"], p["z"]] for p in robots])
    displacement = np.frombuffer(last_snapshot.positions, dtype="<f8").reshape(4, 3)
    # The last scene is at most 0.1 s older than the last snapshot: close to its positions.
    assert np.allclose(shown, homes + displacement, atol=0.03 * 0.1 + 1e-9)
    (line,) = entities["object"]["lines"]
    assert len(line["points"]) == 2 * len(PAPER.springs)
    assert entities["robots"]["spheres"][0]["color"] != entities["robots"]["spheres"][1]["color"]


def _foxglove_channels(path: Path) -> dict[str, tuple[str, str, str, bytes, list[bytes]]]:
    """Topic → (schema name, schema encoding, message encoding, schema, payloads) of every
    channel whose schema is a foxglove.* one, read with the mcap package."""
    found: dict[str, tuple[str, str, str, bytes, list[bytes]]] = {}
    with path.open("rb") as handle:
        for schema, channel, message in make_reader(handle).iter_messages():
            if schema is None or not schema.name.startswith("foxglove."):
                continue
            entry = (schema.name, schema.encoding, channel.message_encoding, schema.data, [])
            found.setdefault(channel.topic, entry)[4].append(message.data)
    return found


@pytest.mark.slow
@pytest.mark.parametrize(
    ("recording", "scenario"), [("recorded", PAPER), ("recorded_grid9", GRID9)]
)
def test_every_foxglove_message_of_a_recording_fits_foxglove_official_schema(
    recording: str, scenario: Scenario, foxglove_js: FoxgloveJs, request: pytest.FixtureRequest
) -> None:
    path: Path = request.getfixturevalue(recording)
    channels = _foxglove_channels(path)
    assert set(channels) == {"/foxglove/scene"}
    for topic, (name, schema_encoding, encoding, schema, payloads) in channels.items():
        official = foxglove_js.schema(name.removeprefix("foxglove."))
        assert (schema_encoding, encoding) == ("jsonschema", "json"), topic
        assert json.loads(schema) == official, f"{topic}: not the official {name} schema"
        validator = jsonschema.Draft202012Validator(official)
        for payload in payloads:
            validator.validate(json.loads(payload))
    payloads = channels["/foxglove/scene"][4]
    assert payloads, "no scenes"
    entities = {e["id"]: e for e in json.loads(payloads[-1])["entities"]}
    leaders = [robot.id for robot in scenario.robots if robot.leader_stiffness is not None]
    assert [text["text"] for text in entities["robots"]["texts"]] == scenario.robot_ids
    assert len(entities["robots"]["spheres"]) == len(scenario.robots)
    assert len(entities["source"]["spheres"]) == len(leaders)
    assert len(entities["object"]["lines"][0]["points"]) == 2 * len(scenario.springs)

    # Foxglove's own reader opens the file: every message of every channel, CRCs checked.
    read = foxglove_js.read(path)
    with path.open("rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics is not None
        counts = {
            summary.channels[cid].topic: count
            for cid, count in summary.statistics.channel_message_counts.items()
        }
    assert read["counts"] == counts
    assert sum(counts.values()) == summary.statistics.message_count
    scene_channel = next(c for c in read["channels"] if c["topic"] == "/foxglove/scene")
    assert scene_channel["schemaName"] == "foxglove.SceneUpdate"
    assert json.loads(scene_channel["schema"]) == foxglove_js.schema("SceneUpdate")
    assert [p.encode() for p in read["payloads"]["/foxglove/scene"]] == payloads
