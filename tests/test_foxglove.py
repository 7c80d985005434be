"""`cohesive up --record` writes the whole trial, whose `cohesive report` equals `cohesive sim`,
and a foxglove.SceneUpdate channel at about 10 Hz whose every message fits its JSON Schema and
shows the robots where the snapshots put them, and the object between them."""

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
from cohesive.protocols.scenario import load_scenario
from tests.runtime import free_endpoint

PAPER = load_scenario("scenarios/paper.toml")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3 s lockstep trial of the paper, recorded by `cohesive up --record`."""
    out = tmp_path_factory.mktemp("up-record") / "trial.mcap"
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "up", "scenarios/paper.toml", "--clock",
         "lockstep", "--duration", "3", "--record", str(out), "--json", "--listen",
         free_endpoint()],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "no gaps in the publishers' counts" in done.stderr
    return out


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
    schema, channel, _ = scenes[0]
    assert schema.name == "foxglove.SceneUpdate"
    assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
    validator = jsonschema.Draft202012Validator(json.loads(schema.data))
    homes = np.array([robot.home for robot in PAPER.robots])
    last_snapshot = snapshots[max(snapshots)]
    for _, _, message in scenes:
        validator.validate(json.loads(message.data))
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
