"""robot.toml (``cohesive.protocols.robot_config``) and the checks of a trial offer against it
(``cohesive.agent.offers``): one-line errors naming the file and field; refusals that say why."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import msgspec
import pytest

from cohesive.agent.offers import check_offer, scenario_digest
from cohesive.protocols.config_file import ConfigError
from cohesive.protocols.messages import TrialOffer
from cohesive.protocols.robot_config import RobotConfig, load_robot_config
from cohesive.protocols.scenario import Workspace
from tests.conftest import PAPER, Outcome

TEXT = PAPER.read_text(encoding="utf-8")


def _offer(text: str = TEXT, **changes: object) -> TrialOffer:
    offer = TrialOffer(
        trial="t1", scenario=text, sha256=scenario_digest(text), clock="realtime", law="dsr",
        duration=10.0,
    )  # fmt: skip
    return msgspec.structs.replace(offer, **changes)


@pytest.mark.parametrize(
    ("text", "field", "words"),
    [
        ('id = "r1"\n', "port", 'driver "serial" needs port'),
        ('id = "r1"\ndriver = "sim"\nport = "/dev/ttyACM0"\n', "port", 'is for driver "serial"'),
        ('id = "twin"\ndriver = "sim"\n', "id", "'twin' is reserved"),
        ('id = "r1"\ndriver = "sim"\nmax_speed = 0\n', "max_speed", "expected float > 0.0"),
        ('id = "r1"\ndriver = "sim"\nspeed = 1\n', "speed", "unknown key"),
        (
            'id = "r1"\ndriver = "sim"\n[envelope]\nlower = [0.1, -1, -1]\n',
            "envelope",
            "axis 0: 0.1 … 10 m must hold home (0)",
        ),
    ],
)
def test_a_bad_robot_config_names_its_file_and_field(
    scenario_file: Callable[[str], Path], text: str, field: str, words: str
) -> None:
    path = scenario_file(text)
    with pytest.raises(ConfigError) as caught:
        load_robot_config(path)
    assert caught.value.field == field
    assert str(caught.value).startswith(f"{path}: {field}: ")
    assert words in str(caught.value)
    assert "\n" not in str(caught.value)


def test_a_bad_config_is_one_line_and_exit_2(
    cohesive: Callable[..., Outcome], scenario_file: Callable[[str], Path]
) -> None:
    path = scenario_file('id = "r1"\ndriver = "serial"\n')
    outcome = cohesive("agent", "--config", str(path))
    assert outcome.code == 2
    assert outcome.err.strip().splitlines() == [
        f'cohesive agent: error: {path}: port: driver "serial" needs port = "/dev/tty…" (or any '
        "pyserial URL)"
    ]


def test_config_flags_that_offers_carry_are_refused(
    cohesive: Callable[..., Outcome], scenario_file: Callable[[str], Path]
) -> None:
    path = scenario_file('id = "r1"\ndriver = "sim"\n')
    outcome = cohesive("agent", str(PAPER), "--config", str(path), "--clock", "lockstep")
    assert outcome.code == 2
    assert "SCENARIO, --clock come from the robot's config or each trial's offer" in outcome.err


SOFT = RobotConfig(id="r2", driver="sim")
HARD = RobotConfig(id="r1", port="/dev/ttyACM0", force_scale=0.5, max_speed=0.06)


def test_an_offer_the_robot_can_run_is_accepted_with_its_own_facts() -> None:
    accepted = check_offer(_offer(), HARD)
    assert not isinstance(accepted, str), accepted
    assert accepted.scenario.hardware.max_speed == 0.06
    assert accepted.law.kind == "dsr"
    assert accepted.differences == {
        "max_speed": "robot.toml 0.06, scenario 0.05: the robot's own is used",
        "force_scale": "robot.toml 0.5, scenario 1: the robot's own is used",
    }
    soft = check_offer(_offer(), SOFT)
    assert not isinstance(soft, str)
    assert soft.differences == {}


@pytest.mark.parametrize(
    ("offer", "config", "reason"),
    [
        (_offer(sha256="0" * 64), SOFT, "scenario: its SHA-256 does not match"),
        (_offer(), RobotConfig(id="r7", driver="sim"), "trial t1: robots: r7 is not in it"),
        (_offer(clock="lockstep"), HARD, "clock: a hardware robot runs in real time"),
        (_offer(coupling=True), SOFT, "coupling: is for hardware robots"),
        (
            _offer(),
            RobotConfig(id="r2", driver="sim", max_speed=0.04),
            "trajectory: its virtual source needs 0.0499 m/s; this robot's max_speed is 0.04 m/s",
        ),
        (
            _offer(),
            RobotConfig(id="r2", driver="sim", envelope=Workspace(upper=(10.0, 10.0, 9.0))),
            "leaves this robot's envelope [-10.0, -10.0, -10.0] … [10.0, 10.0, 9.0] m "
            "(robot.toml) on axis 2",
        ),
        (_offer(TEXT.replace("beta = 0.1092", "beta = 50.0")), SOFT, "beta"),
        (_offer("name = 1\n"), SOFT, "trial t1: "),
    ],
)
def test_an_offer_beyond_the_robot_is_refused_with_the_reason(
    offer: TrialOffer, config: RobotConfig, reason: str
) -> None:
    verdict = check_offer(offer, config)
    assert isinstance(verdict, str)
    assert reason in verdict


def test_the_shipped_robot_config_loads_and_states_every_fields_unit() -> None:
    path = Path(__file__).resolve().parent.parent / "deploy" / "robot.toml"
    config = load_robot_config(path)
    assert config.id == "r1"
    assert config.driver == "serial"
    lines = [line for line in path.read_text().splitlines() if "=" in line.split("#")[0]]
    fields = {line.split("=")[0].strip() for line in lines}
    assert fields == set(RobotConfig.__struct_fields__) - {"envelope"} | {"lower", "upper"}
    for line in lines:
        comment = line.partition("#")[2]
        assert re.search(r"\[[^\]]+\]", comment), f"no [unit] in the comment of: {line}"
