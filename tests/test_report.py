"""``cohesive report``: a recorded lockstep trial reports what ``cohesive sim`` computes, two
recordings give Table I, losses are counted, figures are PNG files, and bad input is one line
with exit code 2. Recordings are made from the simulator (fast, exact) and, once, from a real
distributed trial recorded by ``cohesive record``.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import tomli_w
from mcap.reader import make_reader

from cohesive.agent.trajectory import filtered_step
from cohesive.protocols import keys
from cohesive.protocols.messages import Health, Phase, RobotState, Snapshot, TwinStatus, encode
from cohesive.protocols.scenario import LawKind, load_scenario
from cohesive.twin.launcher import Plan
from cohesive.twin.law_check import load_network
from cohesive.twin.metrics import REALTIME_SPEED_SPAN, deformation
from cohesive.twin.simulate import SimResult, simulate
from cohesive.viewer.commands.report import default_folder
from cohesive.viewer.recorded import read_recording
from cohesive.viewer.recording import Recording
from cohesive.viewer.report import analyse
from tests.conftest import PAPER, Outcome
from tests.recording import record_trial, write_snapshots

FLEET = "rep"
PNG = b"\x89PNG\r\n\x1a\n"
FIGURES = {"force.png", "deformation.png", "trajectory.png", "positions.png"}
SECOND = 1_000_000_000
"""[ns]"""


@dataclass(frozen=True)
class Made:
    """A recording made from a simulation, and that simulation."""

    path: Path
    result: SimResult


def make_recording(
    path: Path,
    law: LawKind,
    steps: int,
    *,
    scenario: bool = True,
    states: bool = True,
    skip: Iterable[int] = (),
    garbage: int = 0,
    twin_end: tuple[Phase, int, str] | None = None,
    scenario_path: Path = PAPER,
    states_first: bool = False,
) -> Made:
    """Record the simulated trial of ``scenario_path`` (the paper's) as the twin and agents
    would publish it: a snapshot per step (less ``skip``), each robot's state per update and one
    health report per robot; with ``garbage`` payloads on the snapshot key that are not
    snapshots, and ``twin_end`` (phase, steps planned, reason) the twin's last status. A state
    is logged just after its step's snapshot, or with ``states_first`` just before it (the
    lockstep twin sends a step's tick first, and a state may overtake the snapshot)."""
    paper, network = load_network(scenario_path)
    chosen = msgspec.structs.replace(paper.law, kind=law)
    trajectory = paper.trajectory
    source = filtered_step(trajectory.step, trajectory.cutoff, paper.dt, steps + 1)
    target = np.array(trajectory.step)
    result = simulate(network, chosen, paper.dt, source[:steps], target=target, record=True)
    assert result.positions is not None
    info = {"cohesive": {"fleet": FLEET}}
    if scenario:
        text = scenario_path.read_text(encoding="utf-8")
        info["scenario"] = {"path": str(scenario_path), "text": text}
    skipped = set(skip)
    with path.open("xb") as output:
        recording = Recording(output, info)
        status = TwinStatus(phase="running", agents=[], virtual=[], steps=steps, dropped={"x": 2})
        recording.write(keys.twin(FLEET, "status"), encode(status), SECOND, SECOND)
        for m in range(steps + 1):
            at = 2 * SECOND + m * 30_000_000
            y = result.positions[m]
            f = network.forces(y)
            if m not in skipped:
                snapshot = Snapshot(
                    step=m,
                    time=m * paper.dt,
                    positions=y.astype("<f8").tobytes(),
                    forces=f.astype("<f8").tobytes(),
                    deformation=deformation(y),
                    source=_vector(source[m]),
                )
                recording.write(keys.twin(FLEET, "snapshot"), encode(snapshot), at, at)
            if states and m < steps:
                moved = result.positions[m + 1]
                for k, rid in enumerate(network.ids):
                    state = RobotState(
                        robot=rid,
                        step=m,
                        time=m * paper.dt,
                        position=_vector(y[k]),
                        origin=_vector(y[k]),
                        force=_vector(f[k]),
                        velocity=_vector((moved[k] - y[k]) / paper.dt),
                        command_time=m * paper.dt,
                        hold_after=paper.dt,
                        source=_vector(source[m]) if k == 0 else None,
                        law=law,
                        running=True,
                    )
                    logged = at - 1 if states_first else at + 1
                    recording.write(keys.robot_state(FLEET, rid), encode(state), logged, logged)
        for _ in range(garbage):
            recording.write(keys.twin(FLEET, "snapshot"), b"\x00not a snapshot", at, at)
        if twin_end is not None:
            phase, planned, reason = twin_end
            end = TwinStatus(
                phase=phase, agents=[], virtual=[], steps=planned, reason=reason, dropped={"x": 2}
            )
            recording.write(keys.twin(FLEET, "status"), encode(end), at + 2, at + 2)
        if states:
            for k, rid in enumerate(network.ids):
                health = Health(
                    robot=rid,
                    steps=steps,
                    period_mean_ms=30.0,
                    jitter_p50_ms=0.1,
                    jitter_p99_ms=0.5 + k,
                    overruns=k,
                    sensing_age_p99_ms=1.0 + k,
                    dropped={"tick": k},
                )
                recording.write(keys.robot_health(FLEET, rid), encode(health), at + 2, at + 2)
        recording.finish()
    return Made(path, result)


def _vector(value: Any) -> tuple[float, float, float]:
    return (float(value[0]), float(value[1]), float(value[2]))


@pytest.fixture(scope="module")
def full(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Made]:
    """The paper's whole 120 s trial, recorded for each law."""
    folder = tmp_path_factory.mktemp("full")
    return {law: make_recording(folder / f"{law}.mcap", law, 4000) for law in ("baseline", "dsr")}


def _assert_png_files(folder: Path, names: set[str]) -> None:
    assert {p.name for p in folder.iterdir()} >= names
    for name in names:
        data = (folder / name).read_bytes()
        assert data.startswith(PNG), name
        assert len(data) > 10_000, name


METRICS = ("max_deformation_m", "max_force_n", "settling_time_s", "max_speed_m_s", "steps")


def _assert_same_metrics(report: dict[str, Any], sim: dict[str, Any], rel: float) -> None:
    for key in METRICS:
        if sim[key] is None:
            assert report[key] is None, key
        else:
            assert report[key] == pytest.approx(sim[key], rel=rel), key


# --- the acceptance check: a real lockstep trial -----------------------------------------


SETTLING_DURATION = 8.0
"""[s]: 267 steps of δt = 0.03 s, in which ``settling_scenario``'s trial settles (at 4.95 s)."""


def settling_scenario(folder: Path) -> Path:
    """The paper's trial with a faster DSR law (α = 2 1/s) and a shorter step (5 cm) of a
    faster source (0.9 rad/s), under the robots' speed limit: it settles within 8 s."""
    data = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    data["law"]["alpha"] = 2.0
    data["trajectory"] |= {"cutoff": 0.9, "step": [0.0, 0.05, 0.0]}
    path = folder / "settling.toml"
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path


def recorded_positions(path: Path) -> np.ndarray:
    """The displacements [m] of every recorded snapshot, by step: shape (steps + 1, n, 3)."""
    by_step: dict[int, np.ndarray] = {}
    for logged in read_recording(path).snapshots:
        raw = np.frombuffer(logged.message.positions, dtype="<f8")
        by_step.setdefault(logged.message.step, raw.reshape(-1, 3))
    assert sorted(by_step) == list(range(len(by_step)))
    return np.stack([by_step[m] for m in range(len(by_step))])


@pytest.mark.slow
def test_a_recorded_lockstep_trial_reports_what_sim_computes(
    tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    # `cohesive up --duration 8` runs round(8 / δt) = 267 twin steps, snapshots 0…267, and
    # `cohesive sim --duration 8` simulates the same 267 updates (268 samples); the trial
    # settles within them, so the settling time is compared too, not only "not settled".
    out = tmp_path / "a.mcap"
    path = settling_scenario(tmp_path)
    scenario = load_scenario(path)
    steps = round(SETTLING_DURATION / scenario.dt)
    duration = str(SETTLING_DURATION)
    plan = Plan(str(path), scenario, scenario.robot_ids, "lockstep", "dsr", SETTLING_DURATION)
    metrics, code, lines = record_trial(plan, out, FLEET, "--scenario", str(path))
    assert code == 0, lines
    assert metrics.count == steps + 1

    outcome = cohesive("report", str(out), "--json")
    assert outcome.code == 0, outcome.err
    report = outcome.json()
    sim = cohesive("sim", str(path), "--law", "dsr", "--duration", duration, "--json").json()
    assert sim["settling_time_s"] is not None
    _assert_same_metrics(report, sim, rel=1e-9)
    # Both are what the recorded snapshots say: the 2 % band, and one step's move over δt.
    y = recorded_positions(out)
    target = np.array(scenario.trajectory.step)
    off = np.linalg.norm(y - target, axis=2).max(axis=1)
    outside = np.flatnonzero(off > 0.02 * np.linalg.norm(target))
    assert 0 < outside[-1] < steps
    assert report["settling_time_s"] == pytest.approx((outside[-1] + 1) * scenario.dt, rel=1e-12)
    moves = np.linalg.norm(np.diff(y, axis=0), axis=2).max()
    assert report["max_speed_m_s"] == pytest.approx(moves / scenario.dt, rel=1e-12)
    assert report["max_deformation_m"] == pytest.approx(metrics.deformation.max(), rel=1e-12)
    assert (report["law"], report["law_from"]) == ("dsr", "robot states")
    assert (report["first_step"], report["steps"]) == (0, steps)
    assert report["lost"]["snapshots_missing"] == 0
    assert not any(sum(c.values()) for c in report["lost"]["dropped"].values())
    assert set(report["robots"]) == set(scenario.robot_ids)
    for robot in report["robots"].values():
        assert robot["states"] == steps
        assert robot["max_force_reading_n"] == pytest.approx(robot["max_force_n"], rel=1e-9)
    assert report["complete"] is True
    assert (report["twin_phase"], report["twin_steps"], report["cut_short"]) == (
        "done",
        steps,
        False,
    )
    _assert_png_files(default_folder(out), FIGURES)

    # Against the simulated baseline over the same 8 s: the reductions of `sim --compare`.
    baseline = tmp_path / "baseline.mcap"
    make_recording(baseline, "baseline", steps, scenario_path=path)
    both = cohesive("report", str(out), str(baseline), "--json", "--out", str(tmp_path / "cmp"))
    assert both.code == 0, both.err
    compared = both.json()
    reference = cohesive("sim", str(path), "--compare", "--duration", duration, "--json").json()
    assert compared["baseline"]["file"] == str(baseline)
    for law in ("baseline", "dsr"):
        _assert_same_metrics(compared[law], reference[law], rel=1e-9)
    for key, value in reference["reduction"].items():
        assert compared["reduction"][key] == pytest.approx(value, rel=1e-9)


def test_a_lockstep_state_that_overtook_its_steps_snapshot_is_counted(
    tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    made = make_recording(tmp_path / "overtaken.mcap", "dsr", 50, states_first=True)
    report = cohesive("report", str(made.path), "--json", "--out", str(tmp_path / "fig")).json()
    assert report["first_step"] == 0
    ids = load_scenario(PAPER).robot_ids
    assert {rid: robot["states"] for rid, robot in report["robots"].items()} == dict.fromkeys(
        ids, 50
    )


def test_a_real_time_recording_reports_the_speed_the_launcher_measures(
    tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    """Snapshots like an emulated real-time trial's: robots at a steady 0.04 m/s, stamped
    30 ± 2 ms apart by the twin's clock, each position restated up to 1.2 mm off the true one.
    `cohesive up` measures speed over REALTIME_SPEED_SPAN samples and their twin times; so must
    the report of the recording, not over one period, where the restating noise dominates."""
    scenario = load_scenario(PAPER)
    rng = np.random.default_rng(3)
    steps, speed, n, span = 400, 0.04, len(scenario.robots), REALTIME_SPEED_SPAN
    times = 1.7 + np.arange(steps + 1) * scenario.dt + rng.uniform(-0.002, 0.002, steps + 1)
    true = np.zeros((steps + 1, n, 3))
    true[:, :, 1] = speed * times[:, None]
    y = true + rng.uniform(-1.2e-3, 1.2e-3, true.shape) * np.array([0.0, 1.0, 0.0])
    path = tmp_path / "realtime.mcap"
    snapshots = [
        Snapshot(
            step=m,
            time=float(times[m]),
            positions=y[m].astype("<f8").tobytes(),
            forces=bytes(24 * n),
            deformation=deformation(y[m]),
            source=(0.0, 0.0, 0.0),
        )
        for m in range(steps + 1)
    ]
    write_snapshots(path, FLEET, ((SECOND + round(s.time * 1e9), s) for s in snapshots))
    report = cohesive("report", str(path), "--json", "--out", str(tmp_path / "figures")).json()
    spanned = np.linalg.norm(y[span:] - y[:-span], axis=2).max(axis=1)
    expected = float((spanned / (times[span:] - times[:-span])).max())
    one_period = float(np.linalg.norm(np.diff(y, axis=0), axis=2).max() / scenario.dt)
    assert one_period > 1.5 * expected  # what differencing one period would report
    assert report["max_speed_m_s"] == pytest.approx(expected, rel=1e-12)
    assert report["max_speed_m_s"] == pytest.approx(speed, rel=0.25)


# --- recordings made from the simulator --------------------------------------------------


def test_two_recordings_give_table_one(
    tmp_path: Path, cohesive: Callable[..., Outcome], full: dict[str, Made]
) -> None:
    out = tmp_path / "figures"
    # Given DSR first: which is which comes from the recorded law.
    outcome = cohesive(
        "report", str(full["dsr"].path), str(full["baseline"].path), "--out", str(out), "--json"
    )
    assert outcome.code == 0, outcome.err
    values = outcome.json()
    reference = cohesive("sim", str(PAPER), "--compare", "--json").json()
    for law in ("baseline", "dsr"):
        _assert_same_metrics(values[law], reference[law], rel=1e-12)
        assert values[law]["law"] == law
    assert values["baseline"]["max_deformation_m"] == pytest.approx(0.058242, rel=1e-3)
    assert values["dsr"]["max_deformation_m"] == pytest.approx(0.0056349, rel=1e-3)
    assert values["reduction"] == pytest.approx(reference["reduction"], rel=1e-12)
    assert values["figures"] == {name: str(out / name) for name in FIGURES}
    _assert_png_files(out, FIGURES)

    table = cohesive("report", str(full["baseline"].path), str(full["dsr"].path), "--out", str(out))
    assert table.code == 0, table.err
    assert "90.3 %" in table.out
    assert "90.4 %" in table.out
    assert "law baseline (from robot states)" in table.out
    assert "42.66" in table.out
    assert "no snapshot steps missing" in table.out


def test_one_recording_reports_each_robot(
    tmp_path: Path, cohesive: Callable[..., Outcome], full: dict[str, Made]
) -> None:
    made = full["dsr"]
    values = cohesive("report", str(made.path), "--json", "--out", str(tmp_path)).json()
    assert values["max_deformation_m"] == made.result.max_deformation_m
    assert values["max_force_n"] == made.result.max_force_n
    assert values["settling_time_s"] == made.result.settling_time_s
    assert values["max_speed_m_s"] == made.result.max_speed_m_s
    assert values["scenario"] == "paper"
    assert values["dt_s"] == 0.03
    assert (values["twin_phase"], values["twin_reason"]) == ("running", "")
    r1, r4 = values["robots"]["r1"], values["robots"]["r4"]
    assert r1["states"] == 4000
    assert r1["max_force_reading_n"] == pytest.approx(r1["max_force_n"], rel=1e-12)
    assert (r4["loop_jitter_p99_ms"], r4["sensing_age_p99_ms"], r4["overruns"]) == (3.5, 4.0, 3)
    assert values["lost"]["dropped"] == {
        "recording": {},
        "twin": {"x": 2},
        **{f"r{k + 1}": {"tick": k} for k in range(4)},
    }
    text = cohesive("report", str(made.path), "--out", str(tmp_path))
    assert text.code == 0, text.err
    assert "cohesive DSR" in text.out
    assert "jitter p99 [ms]" in text.out
    assert "twin 2 (x 2)" in text.out
    assert f"figures in {tmp_path}" in text.out


def test_lost_snapshots_still_count_in_the_settling_time_and_the_speed(tmp_path: Path) -> None:
    path = settling_scenario(tmp_path)
    scenario = load_scenario(path)
    dt, target = scenario.dt, np.array(scenario.trajectory.step)
    steps, lost = round(SETTLING_DURATION / dt), (40, 41, 42, 120)
    made = make_recording(tmp_path / "lost.mcap", "dsr", steps, skip=lost, scenario_path=path)
    values = analyse(read_recording(made.path)).summary()
    assert values["lost"]["snapshots_missing"] == len(lost)
    y = made.result.positions
    assert y is not None
    outside = np.flatnonzero(
        np.linalg.norm(y - target, axis=2).max(axis=1) > 0.02 * np.linalg.norm(target)
    )
    assert max(lost) < outside[-1] < steps  # the lost steps come before it settles
    assert values["settling_time_s"] == pytest.approx((outside[-1] + 1) * dt, rel=1e-12)
    kept = [m for m in range(steps + 1) if m not in lost]
    moves = [  # over a gap: the mean speed across it
        np.linalg.norm(y[b] - y[a], axis=1).max() / ((b - a) * dt) for a, b in pairwise(kept)
    ]
    assert values["max_speed_m_s"] == pytest.approx(max(moves), rel=1e-12)


def test_missing_snapshots_and_malformed_payloads_are_counted(
    tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    path = tmp_path / "gaps.mcap"
    made = make_recording(path, "baseline", 200, skip=(50, 51, 120), garbage=3)
    values = cohesive("report", str(path), "--json").json()
    lost = values["lost"]
    assert (lost["snapshots_missing"], lost["first_missing_step"]) == (3, 50)
    assert lost["dropped"]["recording"] == {"snapshot": 3}
    present = np.delete(made.result.deformation, [50, 51, 120])
    assert values["max_deformation_m"] == float(present.max())
    assert values["steps"] == 200
    assert values["max_speed_m_s"] <= made.result.max_speed_m_s
    assert "3 snapshot steps missing (first: step 50)" in cohesive("report", str(path)).out


def test_law_falls_back_to_the_scenario_and_comparison_needs_known_laws(
    tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    stateless = tmp_path / "stateless.mcap"
    make_recording(stateless, "baseline", 50, states=False)
    values = cohesive("report", str(stateless), "--json").json()
    # paper.toml says dsr; without robot states the report can only go by the scenario.
    assert (values["law"], values["law_from"]) == ("dsr", "scenario (no robot states recorded)")
    bare = tmp_path / "bare.mcap"
    made = make_recording(bare, "baseline", 50, states=False, scenario=False)
    values = cohesive("report", str(bare), "--json").json()
    assert values["law"] is None
    assert values["scenario"] is None
    assert list(values["robots"]) == ["robot 1", "robot 2", "robot 3", "robot 4"]
    assert values["dt_s"] == pytest.approx(0.03, rel=1e-12)
    assert values["max_deformation_m"] == made.result.max_deformation_m
    _one_line_error(cohesive("report", str(bare), str(stateless)), "its law is unknown")


def test_a_cut_off_recording_reports_what_is_whole(
    tmp_path: Path, cohesive: Callable[..., Outcome], full: dict[str, Made]
) -> None:
    data = full["baseline"].path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    values = cohesive("report", str(cut), "--json").json()
    assert values["complete"] is False
    assert "cut off" in values["stopped"]
    assert 100 < values["steps"] < 4000
    text = cohesive("report", str(cut)).out
    (line,) = [line for line in text.splitlines() if "cut off" in line]
    assert line.startswith("  cut off, so this covers what was whole on disk: the last record")
    assert _deepest_parentheses(line) <= 1, line


def _deepest_parentheses(text: str) -> int:
    depth = deepest = 0
    for char in text:
        depth += {"(": 1, ")": -1}.get(char, 0)
        deepest = max(deepest, depth)
    return deepest


@pytest.mark.parametrize(
    ("phase", "reason", "said"),
    [
        ("done", "", ""),  # a twin that says done when told to stop
        ("stopped", "stopped by operator", " (stopped by operator)"),
    ],
)
def test_a_trial_stopped_early_is_reported_cut_short(
    phase: Phase, reason: str, said: str, tmp_path: Path, cohesive: Callable[..., Outcome]
) -> None:
    # Ctrl-C on `cohesive up` (or cohesive stop) after 300 of the twin's 4000 steps.
    cut = make_recording(tmp_path / "cut.mcap", "dsr", 300, twin_end=(phase, 4000, reason))
    outcome = cohesive("report", str(cut.path), "--out", str(tmp_path / "a"))
    heading = outcome.out.splitlines()[0]
    assert heading.endswith(
        "300 steps of 0.03 s from step 0; cut short: the twin was running at step 300 of 4000 "
        f"when it was stopped{said}"
    ), heading
    assert f"twin {phase}" not in outcome.out
    values = cohesive("report", str(cut.path), "--json", "--out", str(tmp_path / "a")).json()
    assert (values["twin_phase"], values["twin_steps"], values["cut_short"]) == (phase, 4000, True)

    # Ended 1 s before its planned end: within what a real-time `cohesive up` leaves its twin
    # (a lockstep twin ends at its last step, see the recorded trial above).
    whole = make_recording(tmp_path / "whole.mcap", "dsr", 300, twin_end=(phase, 333, reason))
    outcome = cohesive("report", str(whole.path), "--out", str(tmp_path / "b"))
    assert outcome.out.splitlines()[0].endswith(f"from step 0; twin {phase}{said}"), outcome.out


def test_three_recordings_are_an_error_of_report_itself(
    cohesive: Callable[..., Outcome],
) -> None:
    _one_line_error(cohesive("report", "a.mcap", "b.mcap", "c.mcap"), "FILE: 3 recordings given")


# --- mistakes ---------------------------------------------------------------------------


def _one_line_error(outcome: Outcome, text: str) -> None:
    assert outcome.code == 2
    assert outcome.out == ""
    lines = outcome.err.strip().splitlines()
    assert len(lines) == 1, outcome.err
    assert lines[0].startswith("cohesive report: error: ")
    assert text in lines[0]
    assert "Traceback" not in outcome.err


def test_two_recordings_of_one_law_are_refused(
    tmp_path: Path, cohesive: Callable[..., Outcome], full: dict[str, Made]
) -> None:
    path = str(full["dsr"].path)
    _one_line_error(cohesive("report", path, path, "--out", str(tmp_path)), "both ran the dsr law")
    assert not any(tmp_path.iterdir())


def test_bad_input_is_one_line_exit_2(tmp_path: Path, cohesive: Callable[..., Outcome]) -> None:
    _one_line_error(cohesive("report", str(tmp_path / "missing.mcap")), "cannot read")
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n", encoding="utf-8")
    _one_line_error(cohesive("report", str(text)), "is not an MCAP file")
    empty = tmp_path / "empty.mcap"
    with empty.open("xb") as output:
        Recording(output, {"cohesive": {"fleet": FLEET}}).finish()
    _one_line_error(cohesive("report", str(empty)), "holds no twin snapshots")
    small = make_recording(tmp_path / "small.mcap", "dsr", 5).path
    with small.open("rb") as handle:
        summary = make_reader(handle).get_summary()
    assert summary is not None
    (chunk,) = summary.chunk_indexes
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(small.read_bytes()[: chunk.chunk_start_offset + chunk.chunk_length // 2])
    _one_line_error(cohesive("report", str(cut)), "reading stopped early")
    one = tmp_path / "one.mcap"
    make_recording(one, "dsr", 3, skip=(1, 2, 3))
    _one_line_error(cohesive("report", str(one)), "a report needs two or more")
    assert not (tmp_path / "empty-report").exists()


def test_default_folder_is_beside_the_first_file() -> None:
    assert default_folder(Path("runs/trial.mcap")) == Path("runs/trial-report")
    assert default_folder(Path("trial")) == Path("trial-report")
