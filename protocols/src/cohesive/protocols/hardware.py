"""The robots' hardware as the emulator plays it, and the rig file that says how the true rig
differs from the scenario (``cohesive emulate --rig``), down to firmware that breaks the serial
protocol's rules in one chosen way (its ``[firmware]`` table).

The defaults describe a small wheeled robot like the paper's: geared DC motors under a PI plus
feed-forward velocity loop (the paper's Fig. 4), wheel encoders, and a strain-gauge load cell
between the robot and the object. Each default states its reason. SI units throughout.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import msgspec

from cohesive.protocols.config_file import ConfigError, read_config
from cohesive.protocols.serial_link import LINK_VERSION

EMULATOR_MARKER = ".cohesive-emulator"
"""A file the emulator keeps in its folder of port links: a port whose link sits beside it is
an emulator's, and ``cohesive conformance`` drives it without asking for --yes."""

Positive = Annotated[float, msgspec.Meta(gt=0.0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]


class Hardware(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Microcontroller, motor and sensor parameters of every emulated robot."""

    loop_rate: Annotated[float, msgspec.Meta(ge=1000.0, le=20000.0)] = 1000.0
    """MCU velocity loop and physics rate [Hz]; 1 kHz is a common motor-control rate."""
    report_period: Positive = 0.005
    """Time between sensor reports [s]. At 200 Hz a 38-byte report uses 7.6 kB/s, well inside
    115 200 baud (11.5 kB/s), and is at most 5 ms old when the agent reads it."""
    motor_time_constant: Positive = 0.03
    """Wheel speed follows the drive command with this first-order lag [s]; tens of ms is usual
    for small geared DC motors."""
    kp: NonNegative = 0.5
    """Proportional gain on the velocity error [1]."""
    ki: NonNegative = 30.0
    """Integral gain on the velocity error [1/s]. The integral of the velocity error is the
    position error, so 30 1/s removes a landing error within about one 30 ms period."""
    kff: NonNegative = 1.0
    """Feed-forward gain on the commanded velocity [1]; 1 when the drive is calibrated."""
    velocity_filter: Positive = 0.005
    """Time constant of the low-pass on the encoder's speed estimate [s]; differencing
    quantised counts every millisecond needs it."""
    max_speed: Positive = 0.05
    """Speed limit of the velocity loop [m/s]; the paper's v_max (5 cm/s). Soft and virtual
    robots obey the scenario's value too, and goals whose virtual source would need more are
    refused."""
    encoder_resolution: Positive = 1e-4
    """Distance per encoder count [m]: a 1440-count encoder on a 46 mm wheel."""
    force_noise: NonNegative = 0.003
    """Standard deviation of the load cell's noise per sample [N], typical of a small load cell
    on a 24-bit ADC; the paper's experiment shows forces at about this level under DSR."""
    force_bias: float = 0.02
    """Offset the load cell reads with no load [N]; the driver tares it at start."""
    back_drive: NonNegative = 0.01
    """Speed the object's pull imposes on the wheels [m/s per N]; the integral term removes the
    resulting drift."""
    watchdog: Positive = 0.09
    """The MCU stops the motors when no command or heartbeat arrives for this long [s]: three
    periods of the paper's δt."""
    force_range: Positive = 10.0
    """Largest force the sensor reads [N]; readings saturate there."""


class FirmwareVariant(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """How the emulated firmware departs from a full, current one; the defaults depart in
    nothing. Too-slow reports and a lower speed limit are the ``[hardware]`` table's
    report_period and max_speed."""

    link_version: Annotated[int, msgspec.Meta(ge=1, le=255)] = LINK_VERSION
    """The serial link version it speaks; 1 plays a version-1 firmware: it drops every frame
    of a version-2 host as bad, and its own frames carry 1."""
    axes: Annotated[str, msgspec.Meta(pattern="^(x?y?z?)$", min_length=1)] = "xyz"
    """The axes it drives and senses, in order ("x", "xy", "yz", …); the others read 0."""
    restart_after: NonNegative = 0.0
    """Its MCU restarts once, this long after its first velocity command [s]; 0: never."""


class RigSpring(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """The true stiffness of one of the scenario's springs."""

    between: tuple[str, str]
    """The two robots' ids, as in the scenario."""
    stiffness: Positive
    """The rig's k_{k,j} [N/m]."""


class Rig(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """How the true rig differs from what the scenario believes. Springs not listed keep the
    scenario's stiffness; a ``[hardware]`` table replaces the scenario's whole table."""

    springs: list[RigSpring] = msgspec.field(default_factory=list)
    hardware: Hardware | None = None
    firmware: FirmwareVariant = FirmwareVariant()
    """The emulated robots' firmware (every emulated robot runs the same)."""


def load_rig(path: str | Path, pairs: set[frozenset[str]]) -> Rig:
    """Read a rig file whose springs must be among ``pairs`` (the scenario's). Raises
    ``ConfigError``."""
    rig = read_config(path, Rig)
    for index, spring in enumerate(rig.springs):
        if frozenset(spring.between) not in pairs:
            a, b = spring.between
            raise ConfigError(
                str(path),
                f"springs[{index}].between",
                f"the scenario has no spring between {a!r} and {b!r}; a rig changes stiffnesses "
                "of the scenario's springs only",
            )
    return rig
