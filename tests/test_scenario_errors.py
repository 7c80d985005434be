"""Every broken-scenario class gives one line naming the file, the field and what is allowed,
with exit code 2 and no traceback."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from cohesive.protocols.scenario import ScenarioError, load_scenario
from tests.conftest import PAPER, Outcome
from tests.reference import filtered_step_closed_form

TEXT = PAPER.read_text(encoding="utf-8")


def _edit(old: str, new: str) -> str:
    assert old in TEXT, old
    return TEXT.replace(old, new, 1)


def _source_speed(step: float, cutoff: float) -> str:
    """The virtual source's peak speed [m/s] on the paper's step, from Eq. 16's closed form."""
    y_d = filtered_step_closed_form(np.array([0.0, step, 0.0]), cutoff, 0.03, 2000)
    return f"{np.abs(np.diff(y_d[:, 1])).max() / 0.03:.3g}"


BROKEN = {
    "spring names an unknown robot": (
        _edit('between = ["r3", "r4"]', 'between = ["r3", "r9"]'),
        "springs[2].between",
        "unknown robot 'r9'",
    ),
    "duplicate ids": (_edit('id = "r3"', 'id = "r2"'), "robots[2].id", "duplicate id 'r2'"),
    **{
        f"the reserved id {name}": (
            _edit('id = "r3"', f'id = "{name}"').replace('"r3"', f'"{name}"'),
            "robots[2].id",
            f"{name!r} is reserved",
        )
        for name in ("twin", "all", "none", "ca", "operator-2", "observer")
    },
    "negative stiffness": (
        _edit("stiffness = 5.0                # k̂_{1,2}", "stiffness = -5.0  #"),
        "springs[0].stiffness",
        "> 0",
    ),
    "zero stiffness": (
        _edit("stiffness = 5.0                # k̂_{1,2}", "stiffness = 0.0  #"),
        "springs[0].stiffness",
        "> 0",
    ),
    "zero leader stiffness": (
        _edit("leader_stiffness = 5.0", "leader_stiffness = 0.0"),
        "robots[0].leader_stiffness",
        "> 0",
    ),
    "no leader": (_edit("leader_stiffness = 5.0", ""), "robots", "no leader"),
    "robots connected to no leader": (
        _edit('[[springs]]\nbetween = ["r2", "r3"]\nstiffness = 5.0\n', ""),
        "springs",
        "robots r3, r4 are connected to no leader",
    ),
    "one robot connected to no leader": (
        _edit('[[springs]]\nbetween = ["r3", "r4"]\nstiffness = 5.0\n', ""),
        "springs",
        "robot r4 is connected to no leader",
    ),
    "infinite number": (_edit("cutoff = 0.1", "cutoff = inf"), "trajectory.cutoff", "finite"),
    "nan in a vector": (
        _edit("home = [0.6, 0.0, 0.0]", "home = [0.6, nan, 0.0]"),
        "robots[2].home[1]",
        "finite",
    ),
    "dt zero": (_edit("dt = 0.03 ", "dt = 0.0 "), "dt", "> 0"),
    "dt negative": (_edit("dt = 0.03 ", "dt = -0.03 "), "dt", "> 0"),
    "unknown top-level key": (
        _edit('name = "paper"', 'name = "paper"\nsteps = 4'),
        "steps",
        "unknown key",
    ),
    "unknown law key": (
        _edit("alpha = 0.39", "alhpa = 0.39"),
        "law.alhpa",
        "allowed here: kind, alpha",
    ),
    "unknown robot key": (
        _edit('id = "r4"', 'id = "r4"\nmass = 2.0'),
        "robots[3].mass",
        "unknown key",
    ),
    "not TOML": ("name = 'paper\n[law", "", "not valid TOML"),
    "wrong type": (_edit("dt = 0.03 ", 'dt = "fast" '), "dt", "expected float"),
    "self spring": (
        _edit('between = ["r3", "r4"]', 'between = ["r4", "r4"]'),
        "springs[2].between",
        "itself",
    ),
    "force sign not ±1": (
        _edit('id = "r2"', 'id = "r2"\nforce_sign = 2'),
        "robots[1].force_sign",
        "invalid enum value 2; allowed: 1, -1",
    ),
    "unknown hardware key": (
        TEXT + "\n[hardware]\nmotor_lag = 0.1\n",
        "hardware.motor_lag",
        "allowed here: loop_rate",
    ),
    "loop rate under 1 kHz": (
        TEXT + "\n[hardware]\nloop_rate = 500.0\n",
        "hardware.loop_rate",
        ">= 1000",
    ),
    "workspace lower above upper": (
        TEXT + "\n[workspace]\nlower = [-1.0, 2.0, -1.0]\nupper = [1.0, 1.0, 1.0]\n",
        "workspace",
        "lower[1] = 2 m is above upper[1] = 1 m (y axis); each lower bound must be at most",
    ),
    "workspace without home": (
        TEXT + "\n[workspace]\nlower = [-1.0, 0.1, -1.0]\nupper = [1.0, 1.0, 1.0]\n",
        "workspace",
        "[-1.0, 0.1, -1.0] … [1.0, 1.0, 1.0] m leaves out home, where every robot starts",
    ),
    "trajectory step outside the workspace": (
        TEXT + "\n[workspace]\nlower = [-1.0, -1.0, -1.0]\nupper = [1.0, 0.4, 1.0]\n",
        "trajectory.step",
        "[0.0, 0.5, 0.0] m is outside the workspace [-1.0, -1.0, -1.0] … [1.0, 0.4, 1.0] m",
    ),
    "trajectory too fast for the robots": (
        _edit("cutoff = 0.1", "cutoff = 0.2"),
        "trajectory",
        f"needs the virtual source to move at {_source_speed(0.5, 0.2)} m/s; the robots' limit "
        "hardware.max_speed is 0.05 m/s",
    ),
    "speed limit below the trajectory's": (
        TEXT + "\n[hardware]\nmax_speed = 0.04\n",
        "trajectory",
        f"move at {_source_speed(0.5, 0.1)} m/s; the robots' limit hardware.max_speed is 0.04 m/s",
    ),
    "watchdog within one period": (
        TEXT + "\n[hardware]\nwatchdog = 0.03\n",
        "hardware.watchdog",
        "0.03 s would stop the motors before the next command; give more than dt = 0.03 s",
    ),
    "unstable gamma": (_edit("gamma = 0.0193", "gamma = 0.5"), "law.gamma", "2/λ_max = 0.113247"),
    "unstable beta": (
        _edit("beta = 0.1092", "beta = 0.2"),
        "law.beta",
        "4/(λ_max (alpha dt + 2)) = 0.1125",
    ),
}


GAINS_ONLY = {"unstable gamma", "unstable beta"}
"""Files broken only in their gains: `design` ignores those (it chooses new ones)."""


@pytest.mark.parametrize(
    ("command", "case"),
    [("sim", case) for case in sorted(BROKEN)]
    + [("design", case) for case in sorted(BROKEN) if case not in GAINS_ONLY],
)
def test_broken_scenario_is_one_line_exit_2(
    case: str,
    command: str,
    cohesive: Callable[..., Outcome],
    scenario_file: Callable[[str], Path],
) -> None:
    text, field, allowed = BROKEN[case]
    path = scenario_file(text)
    extra = ["--settling-time", "10"] if command == "design" else []
    result = cohesive(command, str(path), *extra)
    assert result.code == 2
    lines = result.err.strip().splitlines()
    assert len(lines) == 1, result.err
    assert f"{path}: {field}" in lines[0] if field else f"{path}: " in lines[0]
    assert allowed in lines[0]
    assert "Traceback" not in result.err
    assert result.out == ""


def test_missing_file(cohesive: Callable[..., Outcome], tmp_path: Path) -> None:
    result = cohesive("sim", str(tmp_path / "nowhere.toml"))
    assert result.code == 2
    assert "nowhere.toml: cannot read the file" in result.err


def test_missing_gain_for_the_chosen_law(
    cohesive: Callable[..., Outcome], scenario_file: Callable[[str], Path]
) -> None:
    path = scenario_file(_edit("gamma = 0.0193", ""))
    result = cohesive("sim", str(path), "--law", "baseline")
    assert result.code == 2
    assert f"{path}: law.gamma: the baseline law needs gamma" in result.err
    assert cohesive("sim", str(path), "--law", "dsr", "--json").code == 0


def test_bad_flag_values_are_refused(cohesive: Callable[..., Outcome]) -> None:
    result = cohesive("sim", str(PAPER), "--duration", "-3")
    assert result.code == 2
    assert "--duration" in result.err
    assert "allowed is a finite number > 0" in result.err
    result = cohesive("sim", str(PAPER), "--beta", "0.5")
    assert result.code == 2
    assert "--beta: beta = 0.5 m/N breaks the stability bound" in result.err


def test_real_entry_point_prints_no_traceback(scenario_file: Callable[[str], Path]) -> None:
    path = scenario_file(_edit('between = ["r3", "r4"]', 'between = ["r3", "r9"]'))
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "sim", str(path)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 2
    assert done.stderr.strip() == (
        f"cohesive sim: error: {path}: springs[2].between: unknown robot 'r9'; "
        "known robots: r1, r2, r3, r4"
    )


def test_error_carries_file_field_and_problem(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(_edit("dt = 0.03 ", "dt = -1.0 "), encoding="utf-8")
    with pytest.raises(ScenarioError) as caught:
        load_scenario(path)
    assert (caught.value.source, caught.value.field) == (str(path), "dt")


def test_rig_spring_must_be_one_of_the_scenarios(tmp_path: Path) -> None:
    from cohesive.protocols.config_file import ConfigError
    from cohesive.protocols.hardware import load_rig

    rig = tmp_path / "rig.toml"
    rig.write_text('[[springs]]\nbetween = ["r1", "r3"]\nstiffness = 4.0\n')
    pairs = {frozenset(s.between) for s in load_scenario(PAPER).springs}
    with pytest.raises(ConfigError) as caught:
        load_rig(rig, pairs)
    assert str(caught.value).startswith(f"{rig}: springs[0].between: the scenario has no spring")
    rig.write_text("[hardware]\nforce_noise = -1.0\n")
    with pytest.raises(ConfigError, match=r"hardware.force_noise: expected float >= 0"):
        load_rig(rig, pairs)
