"""Calibration: the identification order peels trees from the leaves and refuses cycles; the
peeling inverts hand-computed stiffness sums; and against an emulated rig whose stiffnesses
differ from the scenario's, `cohesive calibrate` recovers them within 5 %, on the paper's chain
and on a branched tree of seven, whose hub is moved with three of its springs already known."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from cohesive.protocols.scenario import load_scenario, parse_scenario
from cohesive.twin.calibration import CalibrationError, identification_order, stiffnesses
from tests.runtime import RT_FLAGS

PAPER = "scenarios/paper.toml"
TREE = "tests/scenarios/tree.toml"
RIGS = {
    PAPER: {("r1", "r2"): 4.0, ("r2", "r3"): 6.5, ("r3", "r4"): 5.5},
    TREE: {
        ("r1", "r2"): 4.0,
        ("r2", "r3"): 6.5,
        ("r3", "r4"): 5.5,
        ("r4", "r5"): 3.5,
        ("r4", "r6"): 7.0,
        ("r4", "r7"): 4.5,
    },
}
"""The true rig's stiffnesses [N/m] for each scenario (every file says 5 N/m)."""


def _network(
    springs: list[tuple[str, str, float]], robots: int, gains: str = "alpha = 0.3\nbeta = 0.05\n"
) -> str:
    text = f'name = "net"\ndt = 0.03\n[law]\n{gains}gamma = 0.01\n'
    for k in range(1, robots + 1):
        text += f'[[robots]]\nid = "r{k}"\n' + ("leader_stiffness = 5.0\n" if k == 1 else "")
    for a, b, stiffness in springs:
        text += f'[[springs]]\nbetween = ["{a}", "{b}"]\nstiffness = {stiffness}\n'
    return text + "[trajectory]\nstep = [0.0, 0.5, 0.0]\ncutoff = 0.1\nduration = 10.0\n"


def test_a_star_is_peeled_from_its_leaves_and_the_sums_invert() -> None:
    springs = [("r1", "r2", 3.0), ("r1", "r3", 4.0), ("r1", "r4", 7.0), ("r4", "r5", 2.0)]
    scenario = parse_scenario(_network(springs, 5))
    order = identification_order(scenario)
    assert len(order) == 4
    # Row sums Σ_j k_ij, by hand, for the robots the order moves.
    by_hand = {"r1": 14.0, "r2": 3.0, "r3": 4.0, "r4": 9.0, "r5": 2.0}
    found = stiffnesses(order, {step.robot: by_hand[step.robot] for step in order})
    assert found == {frozenset((a, b)): pytest.approx(k) for a, b, k in springs}


def test_a_branched_tree_is_peeled_from_its_leaves() -> None:
    order = identification_order(load_scenario(TREE))
    # By hand, leaves in file order and then as they appear: r1, r5, r6 and r7 have one spring
    # each; then r2 has one left (to r3), and r4 one (to r3, its three branches known). After
    # both, every spring of r3 is known, so r3 never moves.
    hand = [("r1", "r2"), ("r5", "r4"), ("r6", "r4"), ("r7", "r4"), ("r2", "r3"), ("r4", "r3")]
    assert [(step.robot, step.towards) for step in order] == hand


def test_a_cycle_is_refused_naming_its_robots() -> None:
    springs = [("r1", "r2", 1.0), ("r2", "r3", 1.0), ("r3", "r1", 1.0), ("r3", "r4", 1.0)]
    with pytest.raises(CalibrationError, match=r"r1, r2, r3 form a cycle"):
        identification_order(parse_scenario(_network(springs, 4)))


@pytest.mark.slow
@pytest.mark.parametrize(
    ("path", "distance"),
    [(PAPER, "0.05"), (TREE, "0.025")],  # the tree's six moves shorter: 32 s, not 45 s
)
def test_calibrating_an_emulated_rig_recovers_its_stiffnesses(
    tmp_path: Path, path: str, distance: str
) -> None:
    true = RIGS[path]
    rig = tmp_path / "rig.toml"
    entries = [f'between = ["{a}", "{b}"]\nstiffness = {k}\n' for (a, b), k in true.items()]
    rig.write_text("".join(f"[[springs]]\n{entry}" for entry in entries))
    out = tmp_path / "calibrated.toml"
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "calibrate", path, "--emulate", "--rig", str(rig),
         "--seed", "5", "--distance", distance, "--out", str(out), "--json", *RT_FLAGS],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    calibrated = load_scenario(out)
    assert sorted(spring.between for spring in calibrated.springs) == sorted(true)
    for spring in calibrated.springs:
        assert spring.stiffness == pytest.approx(true[spring.between], rel=0.05)
    summary = json.loads(done.stdout)
    assert all(abs(row["error_pct"]) < 5.0 for row in summary["springs"])
    # The gains were redesigned for the measured network, not copied.
    assert calibrated.law.beta != load_scenario(path).law.beta
    assert calibrated.law.alpha == pytest.approx(summary["law"]["alpha"])


def test_calibrating_a_network_with_a_cycle_is_a_one_line_error(tmp_path: Path) -> None:
    path = tmp_path / "ring.toml"
    springs = [("r1", "r2", 1.0), ("r2", "r3", 1.0), ("r3", "r1", 1.0)]
    path.write_text(_network(springs, 3))
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "calibrate", str(path), "--emulate",
         "--out", str(tmp_path / "x.toml")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1
    assert "cycle" in done.stderr
    assert not (tmp_path / "x.toml").exists()


@pytest.mark.slow
def test_a_settling_time_the_measured_springs_cannot_keep_is_a_one_line_error(
    tmp_path: Path,
) -> None:
    # DSR gains from `cohesive design --settling-time 1` for two robots on a 5 N/m spring (this
    # network settles in 0.82 s at the fastest); on a rig whose spring is 0.5 N/m the fastest is
    # 1.5 s. The 1 s comes from the file, not from a flag: the error says so.
    path = tmp_path / "pair.toml"
    path.write_text(_network([("r1", "r2", 5.0)], 2, gains="alpha = 3.975\nbeta = 0.1333\n"))
    rig = tmp_path / "rig.toml"
    rig.write_text('[[springs]]\nbetween = ["r1", "r2"]\nstiffness = 0.5\n')
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "calibrate", str(path), "--emulate", "--rig",
         str(rig), "--seed", "5", "--distance", "0.02", "--out", str(tmp_path / "x.toml"),
         *RT_FLAGS],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1, done.stderr
    assert f"{path}: the measured springs cannot keep the settling time of its DSR gains (" in (
        done.stderr
    )
    allowed = re.search(r"allowed: T ≥ ([0-9.]+) s", done.stderr)
    assert allowed is not None
    assert 1.0 < float(allowed.group(1)) < 2.0  # above the file's 1 s, near the rig's 1.5 s
    assert "give a longer --settling-time" in done.stderr
    assert not (tmp_path / "x.toml").exists()
