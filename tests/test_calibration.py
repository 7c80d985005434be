"""Calibration: the identification order peels trees from the leaves and refuses cycles; the
peeling inverts hand-computed stiffness sums; and against an emulated rig whose stiffnesses
differ from the scenario's, `cohesive calibrate` recovers them within 5 %."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cohesive.protocols.scenario import load_scenario, parse_scenario
from cohesive.twin.calibration import CalibrationError, identification_order, stiffnesses
from tests.runtime import RT_FLAGS

TRUE = {("r1", "r2"): 4.0, ("r2", "r3"): 6.5, ("r3", "r4"): 5.5}


def _network(springs: list[tuple[str, str, float]], robots: int) -> str:
    text = 'name = "net"\ndt = 0.03\n[law]\nalpha = 0.3\nbeta = 0.05\ngamma = 0.01\n'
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


def test_a_cycle_is_refused_naming_its_robots() -> None:
    springs = [("r1", "r2", 1.0), ("r2", "r3", 1.0), ("r3", "r1", 1.0), ("r3", "r4", 1.0)]
    with pytest.raises(CalibrationError, match=r"r1, r2, r3 form a cycle"):
        identification_order(parse_scenario(_network(springs, 4)))


@pytest.mark.slow
def test_calibrating_an_emulated_rig_recovers_its_stiffnesses(tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    entries = [f'between = ["{a}", "{b}"]\nstiffness = {k}\n' for (a, b), k in TRUE.items()]
    rig.write_text("".join(f"[[springs]]\n{entry}" for entry in entries))
    out = tmp_path / "calibrated.toml"
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "calibrate", "scenarios/paper.toml", "--emulate",
         "--rig", str(rig), "--seed", "5", "--out", str(out), "--json", *RT_FLAGS],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    calibrated = load_scenario(out)
    for spring in calibrated.springs:
        assert spring.stiffness == pytest.approx(TRUE[spring.between], rel=0.05)
    summary = json.loads(done.stdout)
    assert all(abs(row["error_pct"]) < 5.0 for row in summary["springs"])
    # The gains were redesigned for the measured network, not copied.
    assert calibrated.law.beta != load_scenario("scenarios/paper.toml").law.beta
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
