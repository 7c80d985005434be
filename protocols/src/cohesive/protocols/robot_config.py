"""A robot's own configuration, ``robot.toml`` on its computer: which robot it is, how to reach
its microcontroller, how its force sensor reads, and its hardware limits.

Hardware facts belong to the robot, not to a trial: where a scenario gives them too, a resident
agent (``cohesive agent --config``) uses the robot's own and reports each difference when it
accepts the trial. Errors name the file and the field, in one line. SI units throughout.

    id = "r1"                      # the robot's id, as the scenarios name it
    driver = "serial"              # "serial": a microcontroller on port; "sim": a soft robot
    port = "/dev/ttyACM0"          # serial: a pyserial URL or device path
    baud = 115200                  # serial: [bit/s]
    force_sign = 1                 # +1, or -1 for a sensor mounted the other way round
    force_scale = 1.0              # [N per raw sensor unit]
    max_speed = 0.05               # the robot's speed limit [m/s]
    on_network_loss = "finish"     # "finish" the transport, or "stop", when the network goes

    [envelope]                     # where the robot may go, displacements from home [m]
    lower = [-1.0, -1.0, -0.1]
    upper = [1.0, 1.0, 0.1]
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import msgspec

from cohesive.protocols.config_file import ConfigError, read_config
from cohesive.protocols.names import RobotId, reserved_problem
from cohesive.protocols.scenario import Workspace

Positive = Annotated[float, msgspec.Meta(gt=0.0)]


class RobotConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """One robot's own facts (``robot.toml``)."""

    id: RobotId
    """The robot's id, as the scenarios name it."""
    driver: Literal["serial", "sim"] = "serial"
    """"serial": a microcontroller on ``port`` (docs/serial-protocol.md); "sim": a soft robot,
    an ideal actuator whose force sensor the twin feeds."""
    port: str = ""
    """Serial: a pyserial URL or device path (/dev/ttyACM0, socket://host:port)."""
    baud: Annotated[int, msgspec.Meta(gt=0)] = 115200
    """Serial: the link's baud rate [bit/s]."""
    force_sign: Literal[1, -1] = 1
    """+1 when the sensor reads the object's force as positive along the world axes, −1 when it
    is mounted the other way round."""
    force_scale: Positive = 1.0
    """Newtons per unit of the raw sensor reading [N] (1 when the MCU reports newtons)."""
    max_speed: Positive = 0.05
    """The robot's speed limit [m/s]; a trial whose virtual source needs more is refused."""
    envelope: Workspace = Workspace()
    """Where the robot may go, displacements from home [m]; a trial whose workspace leaves it
    is refused."""
    on_network_loss: Literal["finish", "stop"] = "finish"
    """A hardware robot whose law needs no network finishes the transport when the network goes
    ("finish", the paper's communication-free property), or stops ("stop"). A robot that needs
    the twin's force stops either way."""
    log_dir: str = ""
    """Folder of the robot's black-box log; "" for the agent's default."""


def load_robot_config(path: str | Path) -> RobotConfig:
    """Read and check ``robot.toml``. Raises ``ConfigError``."""
    config = read_config(path, RobotConfig)
    source = str(path)
    if problem := reserved_problem(config.id):
        raise ConfigError(source, "id", problem)
    if config.driver == "serial" and not config.port:
        raise ConfigError(
            source, "port", 'driver "serial" needs port = "/dev/tty…" (or any pyserial URL)'
        )
    if config.driver == "sim" and config.port:
        raise ConfigError(source, "port", 'is for driver "serial"; remove it for "sim"')
    for axis, (lower, upper) in enumerate(
        zip(config.envelope.lower, config.envelope.upper, strict=True)
    ):
        if not lower <= 0.0 <= upper or lower == upper:
            raise ConfigError(
                source,
                "envelope",
                f"axis {axis}: {lower:g} … {upper:g} m must hold home (0) with room to move",
            )
    return config
