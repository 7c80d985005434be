"""`cohesive report --robot-logs`: a trial's metrics from the robots' own black-box logs, which
`cohesive up --robot-logs DIR` has its agents write. Two lockstep trials into one folder give
`cohesive sim`'s numbers for each law (the latest by default, the other by --trial). An
emulated real-time trial's logs give the D̄ and f̄ of its recording within the spread that
sampling at other instants than the twin's causes, and the same when each robot's clock is
moved as if it ran on a machine of its own; judged on an unstalled trial (``unstalled`` of
tests/runtime.py)."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from cohesive.protocols.messages import RobotState, UpdateTiming, decode, encode
from cohesive.protocols.recording_format import schema_name
from tests.conftest import Outcome
from tests.runtime import RT_FLAGS, cohesive_json, free_endpoint, unstalled

PAPER = "scenarios/paper.toml"
METRICS = ("max_deformation_m", "max_force_n", "max_speed_m_s")
ALIGNED = 1e-3
"""Robots on machines of their own: D̄ and f̄ within this fraction of the one-machine report's
(each clock is mapped onto the Unix clock by a median of the two clocks' differences, which the
log reads microseconds apart: 1e-6 measured)."""
PHASE_SPREAD = {"max_deformation_m": 0.01, "max_force_n": 0.01}
"""Real time: the logs' D̄ and f̄ within these fractions of the recording's (the issue's bound).
The twin samples SAMPLE_PHASE·δt after the leader's readings and the logs' report at the same
instants (``cohesive.twin.metrics.SAMPLE_PHASE``); 6 emulated paper trials (/tmp/rl.sh 6) gave
D̄ −0.15 to +0.13 % and f̄ −0.43 to +0.30 % off. At another phase D̄ moved by −2.7 to +4.1 %."""


def _in_process(cohesive: Callable[..., Outcome], *args: str) -> dict[str, Any]:
    """``cohesive ARGS… --json`` run in this process (no start-up of its own): its JSON."""
    outcome = cohesive(*args, "--json")
    assert outcome.code == 0, outcome.err
    result: dict[str, Any] = outcome.json()
    return result


def test_lockstep_trials_logs_give_the_simulators_metrics(
    tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    logs = tmp_path / "logs"
    for law in ("dsr", "baseline"):
        cohesive_json(
            "up", PAPER, "--clock", "lockstep", "--duration", "1", "--law", law, "--json",
            "--robot-logs", str(logs), "--listen", free_endpoint(),
        )  # fmt: skip
    latest = _in_process(cohesive, "report", "--robot-logs", str(logs))
    assert len(latest["trials"]) == 2
    assert latest["trial"] == latest["trials"][1]
    earlier = latest["trials"][0]
    first = _in_process(cohesive, "report", "--robot-logs", str(logs), "--trial", earlier)
    for report, law in ((first, "dsr"), (latest, "baseline")):
        simulated = _in_process(cohesive, "sim", PAPER, "--duration", "1", "--law", law)
        assert report["law"] == law
        assert report["steps"] == simulated["steps"]
        for name in METRICS:
            assert math.isclose(report[name], simulated[name], rel_tol=1e-9), (name, law)
        assert report["alignment"].startswith("lockstep")
        assert report["missing"] == []
        assert set(report["robots"]) == {"r1", "r2", "r3", "r4"}
        assert all(robot["refused"] == [] for robot in report["robots"].values())


@pytest.mark.slow
def test_an_emulated_realtime_trials_logs_agree_with_its_recording(
    tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    def trial() -> tuple[dict[str, Any], Path]:
        folder = Path(tmp_path / f"trial{len(list(tmp_path.iterdir()))}")
        folder.mkdir()
        result = cohesive_json(
            "up", PAPER, "--emulate", "all", "--clock", "realtime", "--duration", "5",
            "--record", str(folder / "trial.mcap"), "--robot-logs", str(folder / "logs"),
            "--json", *RT_FLAGS, "--listen", free_endpoint(),
        )  # fmt: skip
        return result, folder

    def agreeing(done: tuple[dict[str, Any], Path]) -> None:
        result, folder = done
        assert result["hardware"] == ["r1", "r2", "r3", "r4"]
        recorded = _in_process(cohesive, "report", str(folder / "trial.mcap"))
        logged = _logged(cohesive, folder, recorded)
        assert logged["alignment"].startswith("one machine")
        assert logged["law"] == recorded["law"] == "dsr"
        for name, spread in PHASE_SPREAD.items():
            off = logged[name] / recorded[name] - 1.0
            assert abs(off) <= spread, f"{name}: logs {logged[name]}, recording {recorded[name]}"
        for robot in logged["robots"].values():
            assert robot["loop_jitter_p99_ms"] is not None
            assert robot["log_dropped"] == 0
            assert robot["states"] > 0

    _, folder = unstalled(trial, lambda done: float(done[0]["loop_jitter_p99_ms"]), agreeing)
    recorded = _in_process(cohesive, "report", str(folder / "trial.mcap"))
    logged = _logged(cohesive, folder, recorded)
    window = f"{recorded['steps'] * recorded['dt_s']:.6f}"
    logs = str(folder / "logs")

    # The same logs as if each robot ran on a machine of its own, its clock seconds apart.
    apart = tmp_path / "apart"
    apart.mkdir()
    for k, path in enumerate(sorted(Path(logs).iterdir())):
        _on_another_machine(path, apart / path.name, shift=100.0 * (k + 1))
    moved = _in_process(cohesive, "report", "--robot-logs", str(apart), "--duration", window)
    assert moved["alignment"].startswith("several machines")
    for name in PHASE_SPREAD:
        assert math.isclose(moved[name], logged[name], rel_tol=ALIGNED), name


def _logged(
    cohesive: Callable[..., Outcome], folder: Path, recorded: dict[str, Any]
) -> dict[str, Any]:
    """The report of the robot logs in ``folder`` over the window of its ``recorded`` trial."""
    window = f"{recorded['steps'] * recorded['dt_s']:.6f}"
    logs = str(folder / "logs")
    return _in_process(cohesive, "report", "--robot-logs", logs, "--duration", window)


def _on_another_machine(source: Path, target: Path, shift: float) -> None:
    """Rewrite a black-box log as if its robot's clock read ``shift`` [s] more and it ran on a
    machine of its own (another monotonic clock); the Unix times stay."""
    shifted = {
        RobotState: ("time", "command_time"),
        UpdateTiming: ("deadline", "began"),
    }
    with source.open("rb") as handle, target.open("xb") as output:
        reader = make_reader(handle)
        writer = Writer(output)
        writer.start()
        for record in reader.iter_metadata():
            pairs = dict(record.metadata)
            if record.name == "black box":
                pairs["monotonic clock"] = f"another machine {shift}"
            writer.add_metadata(record.name, pairs)
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages():
            assert schema is not None
            if channel.id not in channels:
                if schema.id not in schemas:
                    schemas[schema.id] = writer.register_schema(
                        schema.name, schema.encoding, schema.data
                    )
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id]
                )
            kind = next((k for k in shifted if schema_name(k) == schema.name), None)
            data = message.data
            if kind is not None:
                decoded = decode(data, kind)
                changes = {field: getattr(decoded, field) + shift for field in shifted[kind]}
                data = encode(msgspec.structs.replace(decoded, **changes))
            writer.add_message(
                channels[channel.id], message.log_time, data,
                message.publish_time + round(shift * 1e9),
            )  # fmt: skip
        writer.finish()  # type: ignore[no-untyped-call]
