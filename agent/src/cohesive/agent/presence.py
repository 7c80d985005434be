"""A robot's presence on its fleet: its liveliness token and its info queryable.

Before it declares its token, an agent asks the fleet whether an agent for the same robot id is
already present, and refuses to start when one is, naming it (its host and process). So a trial
never counts on, or adopts, a process it did not start or invite. The info queryable answers
what ``describe`` returns, on Zenoh's callback thread: ``describe`` must only read.
"""

from __future__ import annotations

import functools
import importlib.metadata
import os
import socket
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import zenoh

from cohesive.protocols import keys
from cohesive.protocols.errors import UserError
from cohesive.protocols.messages import VERSION, MessageError, RobotInfo, decode, encode

if TYPE_CHECKING:
    from cohesive.agent.loop import AgentLoop

LOOKUP_TIMEOUT = 1.0
"""Seconds to wait for the fleet's answer on who is present (the router answers in ms)."""
HOST = socket.gethostname()
PID = os.getpid()


@functools.cache
def agent_version() -> str:
    """The installed cohesive-agent package's version (looked up once: every info query and
    black-box file asks)."""
    try:
        return importlib.metadata.version("cohesive-agent")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def own_info(**fields: Any) -> RobotInfo:
    """This process's RobotInfo: its host, pid and versions, and ``fields``."""
    return RobotInfo(host=HOST, pid=PID, version=agent_version(), protocol=VERSION, **fields)


def robot_info(session: zenoh.Session, fleet: str, robot_id: str, timeout: float) -> RobotInfo:
    """The info of ``robot_id``'s agent; MessageError when it answers with something else,
    LookupError when no agent answers within ``timeout`` [s]."""
    for reply in session.get(keys.robot_info(fleet, robot_id), timeout=timeout):
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes(), RobotInfo)
    raise LookupError(robot_id)


def present(session: zenoh.Session, key_expr: str, timeout: float) -> list[str]:
    """Robot ids whose liveliness tokens match ``key_expr`` now."""
    replies = session.liveliness().get(
        key_expr, timeout=timeout, handler=zenoh.handlers.FifoChannel(1024)
    )
    found = (keys.robot_of(str(reply.ok.key_expr)) for reply in replies if reply.ok is not None)
    return sorted({rid for rid in found if rid is not None})


def who(session: zenoh.Session, fleet: str, robot_id: str) -> str:
    """How to name the agent present for ``robot_id``: its host and process when it says."""
    try:
        info = robot_info(session, fleet, robot_id, LOOKUP_TIMEOUT)
    except (LookupError, MessageError):
        return "an agent that does not say where it runs"
    return f"host {info.host}, pid {info.pid}"


def scenario_agent_info(loop: AgentLoop, driver: str, port: str) -> Callable[[], RobotInfo]:
    """``describe`` for the agent of one trial (``cohesive agent SCENARIO``), from its loop."""
    scenario = loop.scenario
    envelope = (scenario.workspace.lower, scenario.workspace.upper)

    def describe() -> RobotInfo:
        fault = loop.fault or loop.halted
        return own_info(
            robot=loop.robot_id,
            driver="serial" if driver == "serial" else "sim",
            port=port,
            axes=3,
            max_speed=scenario.hardware.max_speed,
            envelope=envelope,
            resident=False,
            state="fault" if fault else "running" if loop.running else "ready",
            fault=fault,
            health=loop.last_health,
            sensed_at=loop.last_reading,
            now=loop.clock.now(),
        )

    return describe


class Presence:
    """Declares, on ``announce``, the robot's token and info queryable; ``close`` (or ``with``)
    undeclares them, token last."""

    def __init__(
        self,
        session: zenoh.Session,
        fleet: str,
        robot_id: str,
        describe: Callable[[], RobotInfo],
    ) -> None:
        self._session = session
        self._fleet = fleet
        self._robot = robot_id
        self._describe = describe
        self._entities: list[zenoh.Queryable[None] | zenoh.LivelinessToken] = []

    def announce(self) -> None:
        """Refuse (UserError) when another agent for this robot is on the fleet; else declare
        the info queryable and the token: the robot is present."""
        if self._robot in present(
            self._session, keys.robot_alive(self._fleet, self._robot), LOOKUP_TIMEOUT
        ):
            raise UserError(
                f"robot {self._robot}: another agent for it is already on fleet {self._fleet!r} "
                f"({who(self._session, self._fleet, self._robot)}); end it first"
            )
        info_key = keys.robot_info(self._fleet, self._robot)
        self._entities.append(self._session.declare_queryable(info_key, self._on_info))
        alive = keys.robot_alive(self._fleet, self._robot)
        self._entities.append(self._session.liveliness().declare_token(alive))

    def _on_info(self, query: zenoh.Query) -> None:
        query.reply(keys.robot_info(self._fleet, self._robot), encode(self._describe()))
        query.drop()  # type: ignore[no-untyped-call]

    def close(self) -> None:
        """Undeclare the queryable, then the token."""
        for entity in self._entities:
            entity.undeclare()  # type: ignore[no-untyped-call]
        self._entities.clear()

    def __enter__(self) -> Presence:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
