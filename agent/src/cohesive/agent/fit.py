"""Whether a robot's firmware fits a trial: pure checks of the Capabilities its microcontroller
sent (docs/serial-protocol.md, rule C3) against what the trial's scenario needs.

The host makes them at the handshake and again at every trial offer, so that a firmware whose
reports are too slow for δt, which lacks an axis the motion needs, whose speed limit is below
the virtual source's speed or whose force range is below the forces the trial can bring is
refused in one line, instead of running a wrong trial. SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cohesive.protocols.scenario import Scenario, source_peak_speed
from cohesive.protocols.serial_link import Capabilities, ForceUnit

REPORT_SHARE = 0.25
"""The longest report period, as a share of δt: with the host's report timeout of 0.75 δt, one
lost report still leaves a quarter of δt for the latency and jitter of the next."""
LOOP_SHARE = 0.1
"""The longest velocity-loop period, as a share of δt: a command's ramp then starts within a
tenth of its period."""
HEARTBEATS_PER_WATCHDOG = 3
"""The watchdog must outlast this many heartbeat periods (W3: the host's longest silence is two
of them)."""
SPEED_TOLERANCE = 1e-6
"""Relative slack on the speed comparison: the limit travels as f32."""
AXIS_NAMES = "xyz"


@dataclass(frozen=True)
class TrialNeeds:
    """What one robot's firmware must offer for a trial."""

    dt: float
    """Update period δt [s]."""
    heartbeat: float
    """The host's heartbeat period [s] (Hello)."""
    axes: int
    """Capabilities axis mask the motion needs."""
    speed: float
    """The virtual source's peak speed [m/s]."""
    force: float
    """The largest force per axis the trial can bring [N]: the robot's springs' total stiffness
    times the source's whole step (no spring stretches by more when all start at rest)."""


def trial_needs(scenario: Scenario, robot: str) -> TrialNeeds:
    """What robot ``robot`` of ``scenario`` needs of its firmware."""
    step = scenario.trajectory.step
    axes = sum(1 << k for k, value in enumerate(step) if value != 0.0)
    distance = math.hypot(*step)
    stiffness = sum(s.stiffness for s in scenario.springs if robot in s.between)
    return TrialNeeds(
        dt=scenario.dt,
        heartbeat=scenario.dt,
        axes=axes,
        speed=source_peak_speed(distance, scenario.trajectory.cutoff, scenario.dt),
        force=stiffness * distance,
    )


def axis_names(mask: int) -> str:
    """ "xy" for the mask of x and y; "none" for 0."""
    return "".join(name for k, name in enumerate(AXIS_NAMES) if mask & (1 << k)) or "none"


def fit_problem(
    robot: str, capabilities: Capabilities, needs: TrialNeeds, force_sign: int, force_scale: float
) -> str:
    """Why robot ``robot``'s firmware cannot run the trial, in one line naming the robot, the
    Capabilities field, its value and what the trial needs; "" when it fits. ``force_sign`` and
    ``force_scale`` [N per raw unit] are the robot's configured ones."""
    c = capabilities
    where = f"robot {robot}: Capabilities"
    if missing := needs.axes & ~c.axes:
        return (
            f"{where} axes {axis_names(c.axes)}: the trial moves along {axis_names(needs.axes)} "
            f"and the firmware lacks {axis_names(missing)}"
        )
    period, longest = c.report_period_us * 1e-6, REPORT_SHARE * needs.dt
    if period > longest:
        return (
            f"{where} report_period {1e3 * period:g} ms: the trial's δt {1e3 * needs.dt:g} ms "
            f"needs a report every {1e3 * longest:g} ms at most (δt/4)"
        )
    if c.loop_rate_hz <= 0 or 1.0 / c.loop_rate_hz > LOOP_SHARE * needs.dt:
        return (
            f"{where} loop_rate {c.loop_rate_hz} Hz: the trial's δt {1e3 * needs.dt:g} ms needs "
            f"{1.0 / (LOOP_SHARE * needs.dt):g} Hz at least (10/δt)"
        )
    if c.watchdog_ms * 1e-3 < HEARTBEATS_PER_WATCHDOG * needs.heartbeat - 5e-4:
        least = 1e3 * HEARTBEATS_PER_WATCHDOG * needs.heartbeat
        return (
            f"{where} watchdog {c.watchdog_ms} ms: the host's heartbeat period "
            f"{1e3 * needs.heartbeat:g} ms needs {least:g} ms at least (3 heartbeats)"
        )
    if not c.max_speed >= needs.speed * (1.0 - SPEED_TOLERANCE):
        return (
            f"{where} max_speed {c.max_speed:.4g} m/s: the trial's virtual source needs "
            f"{needs.speed:.4g} m/s"
        )
    return _force_problem(where, c, needs, force_sign, force_scale)


def _force_problem(
    where: str, c: Capabilities, needs: TrialNeeds, force_sign: int, force_scale: float
) -> str:
    if c.force_unit not in (ForceUnit.NEWTON, ForceUnit.RAW):
        return f"{where} force_unit {c.force_unit}: the host knows 0 (N) and 1 (raw units)"
    if c.force_unit == ForceUnit.NEWTON and force_scale != 1.0:
        return (
            f"{where} force_unit 0 (N): the robot's force_scale {force_scale:g} N per raw unit "
            "needs raw units (1), or force_scale 1"
        )
    if c.force_sign not in (0, force_sign):
        return (
            f"{where} force_sign {c.force_sign:+d}: the robot's configured force_sign is "
            f"{force_sign:+d}"
        )
    scale = force_scale if c.force_unit == ForceUnit.RAW else 1.0
    force_range = c.force_range * scale
    if not force_range >= needs.force:
        return (
            f"{where} force_range {force_range:.4g} N: the trial's springs can bring "
            f"{needs.force:.4g} N (their stiffness × the step)"
        )
    return ""
