"""The host's checks of a firmware's Capabilities against a trial (docs/serial-protocol.md, rule
C3), pure: what the paper's trial needs, against hand computation, and one line per misfit,
naming the robot, the field, its value and what the trial needs; at a trial offer too."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import msgspec
import pytest

from cohesive.agent.fit import fit_problem, trial_needs
from cohesive.agent.offers import Accepted, check_offer, scenario_digest
from cohesive.protocols.messages import TrialOffer
from cohesive.protocols.robot_config import RobotConfig
from cohesive.protocols.scenario import load_scenario
from cohesive.protocols.serial_link import Axes, Capabilities, ForceUnit

PAPER = load_scenario("scenarios/paper.toml")
FULL = Capabilities(
    version=2, axes=Axes.ALL, watchdog_ms=90, report_period_us=5000, loop_rate_hz=1000,
    max_speed=0.05, encoder_resolution=1e-4, force_range=10.0, force_unit=ForceUnit.NEWTON,
    force_sign=0, boot_id=1,
)  # fmt: skip


def test_what_the_papers_trial_needs_by_hand() -> None:
    needs = trial_needs(PAPER, "r2")
    # Eq. 16 from rest: b = ω_c δt / (2 + ω_c δt); the second update's step 2b(1 − b)·d is the
    # larger, over δt: 0.5 m at 0.1 rad/s and 30 ms.
    b = 0.1 * 0.03 / (2 + 0.1 * 0.03)
    assert needs.speed == pytest.approx(2 * b * (1 - b) * 0.5 / 0.03, rel=1e-12)
    assert needs.axes == Axes.Y  # the step is along y only
    assert needs.force == pytest.approx((5.0 + 5.0) * 0.5)  # r2 has two 5 N/m springs
    assert trial_needs(PAPER, "r1").force == pytest.approx(5.0 * 0.5)
    assert (needs.dt, needs.heartbeat) == (0.03, 0.03)
    assert fit_problem("r2", FULL, needs, 1, 1.0) == ""


@pytest.mark.parametrize(
    ("change", "line"),
    [
        ({"axes": Axes.X}, "robot r2: Capabilities axes x: the trial moves along y and the "
         "firmware lacks y"),
        ({"report_period_us": 29_900}, "robot r2: Capabilities report_period 29.9 ms: the "
         "trial's δt 30 ms needs a report every 7.5 ms at most (δt/4)"),
        ({"loop_rate_hz": 300}, "robot r2: Capabilities loop_rate 300 Hz: the trial's δt 30 ms "
         "needs 333.333 Hz at least (10/δt)"),
        ({"watchdog_ms": 60}, "robot r2: Capabilities watchdog 60 ms: the host's heartbeat "
         "period 30 ms needs 90 ms at least (3 heartbeats)"),
        ({"max_speed": 0.03}, "robot r2: Capabilities max_speed 0.03 m/s: the trial's virtual "
         "source needs 0.04985 m/s"),
        ({"force_range": 4.0}, "robot r2: Capabilities force_range 4 N: the trial's springs can "
         "bring 5 N (their stiffness × the step)"),
        ({"force_sign": -1}, "robot r2: Capabilities force_sign -1: the robot's configured "
         "force_sign is +1"),
        ({"force_unit": 7}, "robot r2: Capabilities force_unit 7: the host knows 0 (N) and 1 "
         "(raw units)"),
    ],
    ids=["axes", "report", "loop", "watchdog", "speed", "force", "sign", "unit"],
)  # fmt: skip
def test_each_misfit_is_one_line_naming_field_value_and_need(
    change: dict[str, float], line: str
) -> None:
    changed = dataclasses.replace(FULL, **change)  # type: ignore[arg-type]
    assert fit_problem("r2", changed, trial_needs(PAPER, "r2"), 1, 1.0) == line


def test_limits_just_inside_fit_and_raw_units_take_the_configured_scale() -> None:
    needs = trial_needs(PAPER, "r2")
    edge = dataclasses.replace(
        FULL, report_period_us=7500, loop_rate_hz=334, watchdog_ms=90, max_speed=needs.speed
    )
    assert fit_problem("r2", edge, needs, 1, 1.0) == ""
    raw = dataclasses.replace(FULL, force_unit=ForceUnit.RAW, force_range=2.0)
    assert fit_problem("r2", raw, needs, 1, 2.5) == ""  # 2 units × 2.5 N per unit = 5 N
    assert "force_range 4.8 N" in fit_problem("r2", raw, needs, 1, 2.4)
    assert "needs raw units (1)" in fit_problem("r2", FULL, needs, 1, 2.0)


def test_a_trial_offer_is_checked_against_the_firmware() -> None:
    text = Path("scenarios/paper.toml").read_text(encoding="utf-8")
    offer = TrialOffer(
        trial="t1", scenario=text, sha256=scenario_digest(text), clock="realtime", law="dsr",
        duration=5.0,
    )  # fmt: skip
    config = RobotConfig(id="r1", port="/dev/ttyACM0")
    assert isinstance(check_offer(offer, config, FULL), Accepted)
    slow = dataclasses.replace(FULL, report_period_us=29_900)
    assert check_offer(offer, config, slow) == (
        "robot r1: Capabilities report_period 29.9 ms: the trial's δt 30 ms needs a report "
        "every 7.5 ms at most (δt/4)"
    )
    slower = msgspec.structs.replace(PAPER, dt=0.2)  # δt/4 = 50 ms: the 29.9 ms reports fit
    assert not fit_problem("r1", slow, trial_needs(slower, "r1"), 1, 1.0).startswith(
        "robot r1: Capabilities report_period"
    )
