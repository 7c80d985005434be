"""Zenoh key expressions: every key is built here, under ``cohesive/<fleet>/…``.

The fleet name is in every key, so several trials share one network without crosstalk. A sense
query answers a soft robot's simulated sensor, or a hardware robot's coupling force (emulated
physics for springs whose other end is virtual, not robot-to-robot communication).

| key | publisher → subscriber | message |
| --- | --- | --- |
| robot/<id>/state | agent → twin, recorder, viewer | RobotState, every update |
| robot/<id>/health | agent → launcher, recorder | Health, once a second |
| robot/<id>/command | operator → agent (query) | Command → CommandReply |
| robot/<id>/alive | agent (liveliness token) | presence |
| robot/<id>/info | anyone → agent (query) | RobotInfo |
| robot/<id>/offer | operator → resident agent (query) | TrialOffer → OfferReply |
| twin/sense/<id> | agent → twin (query) | SenseRequest → SensedForce (sensor or coupling) |
| twin/tick | twin → agents (lockstep) | Tick |
| twin/snapshot | twin → launcher, recorder, viewer | Snapshot, every step |
| twin/status | twin → launcher | TwinStatus |
| twin/command | launcher → twin (query) | Command → CommandReply |
| twin/alive | twin (liveliness token) | presence |
| trial/<trial>/operator | launcher (liveliness token) | a resident trial's operator |

``whole_fleet`` matches every key of a fleet (what a recorder subscribes to), and
``message_type`` says which struct a published key carries, as in the table.
"""

from __future__ import annotations

import re

from cohesive.protocols.errors import UserError
from cohesive.protocols.messages import Health, Message, RobotState, Snapshot, Tick, TwinStatus
from cohesive.protocols.names import KEY_NAME

ROOT = "cohesive"
DEFAULT_FLEET = "default"
_NAME = re.compile(KEY_NAME)


def check_fleet(fleet: str) -> str:
    """The fleet name if it can stand in a key; UserError otherwise."""
    if not _NAME.match(fleet):
        raise UserError(f"--fleet: {fleet!r} is not allowed; use 1–64 letters, digits, '-' or '_'")
    return fleet


def robot(fleet: str, robot_id: str, leaf: str) -> str:
    """``cohesive/<fleet>/robot/<id>/<leaf>``; leaf is state, health, command, alive, info or
    offer."""
    return f"{ROOT}/{fleet}/robot/{robot_id}/{leaf}"


def robot_state(fleet: str, robot_id: str) -> str:
    """Where an agent publishes its state every update."""
    return robot(fleet, robot_id, "state")


def robot_health(fleet: str, robot_id: str) -> str:
    """Where an agent publishes its timing and counters once a second."""
    return robot(fleet, robot_id, "health")


def robot_command(fleet: str, robot_id: str) -> str:
    """The queryable through which a robot takes operator commands."""
    return robot(fleet, robot_id, "command")


def robot_alive(fleet: str, robot_id: str) -> str:
    """A robot's liveliness token."""
    return robot(fleet, robot_id, "alive")


def robot_info(fleet: str, robot_id: str) -> str:
    """The queryable through which an agent says what it is (``cohesive fleet``)."""
    return robot(fleet, robot_id, "info")


def robot_offer(fleet: str, robot_id: str) -> str:
    """The queryable through which a resident agent takes trial offers."""
    return robot(fleet, robot_id, "offer")


def every_robot(fleet: str, leaf: str) -> str:
    """``cohesive/<fleet>/robot/*/<leaf>``: the same leaf of every robot."""
    return robot(fleet, "*", leaf)


def robot_of(key: str) -> str | None:
    """The robot id in a ``cohesive/<fleet>/robot/<id>/…`` key, else None."""
    parts = key.split("/")
    if len(parts) >= 5 and parts[0] == ROOT and parts[2] == "robot":
        return parts[3]
    return None


def twin(fleet: str, leaf: str) -> str:
    """``cohesive/<fleet>/twin/<leaf>``; leaf is tick, snapshot, status, command, alive."""
    return f"{ROOT}/{fleet}/twin/{leaf}"


def twin_sense(fleet: str, robot_id: str) -> str:
    """The twin's queryable that senses a soft robot's force at the instant of the reading."""
    return f"{ROOT}/{fleet}/twin/sense/{robot_id}"


def sensed_robot_of(key: str) -> str | None:
    """The robot id in a ``cohesive/<fleet>/twin/sense/<id>`` key, else None."""
    parts = key.split("/")
    if len(parts) == 5 and parts[0] == ROOT and parts[2:4] == ["twin", "sense"]:
        return parts[4]
    return None


def trial_operator(fleet: str, trial: str) -> str:
    """The liveliness token a launcher holds while it runs ``trial`` with resident robots."""
    return f"{ROOT}/{fleet}/trial/{trial}/operator"


def whole_fleet(fleet: str) -> str:
    """``cohesive/<fleet>/**``: every key of one fleet."""
    return f"{ROOT}/{fleet}/**"


_ROBOT_MESSAGES: dict[str, type[Message]] = {"state": RobotState, "health": Health}
_TWIN_MESSAGES: dict[str, type[Message]] = {
    "tick": Tick,
    "snapshot": Snapshot,
    "status": TwinStatus,
}


def message_type(key: str) -> type[Message] | None:
    """The message struct published on a concrete key of any fleet; None for a key that no
    publisher of the table above uses (queryables, liveliness tokens, unknown keys)."""
    parts = key.split("/")
    if parts[0] != ROOT:
        return None
    if len(parts) == 5 and parts[2] == "robot":
        return _ROBOT_MESSAGES.get(parts[4])
    if len(parts) == 4 and parts[2] == "twin":
        return _TWIN_MESSAGES.get(parts[3])
    return None
