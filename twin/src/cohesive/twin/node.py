"""The twin's network edge: presence, robot states in, ticks, snapshots and status out, the
command queryables for itself and for the robots it simulates, and the sense queryable.

Callbacks only record (presence, the latest state per robot, a lockstep step's states) or
enqueue, except the sense queryable, which answers in place. The state callback hands a lockstep
step over whole, once its last state arrives, so the loop wakes once per step. Malformed
payloads are counted per key kind, and so are well-formed ones that lie: a state on another
robot's key ("state"), or one whose send time would pull the map of the robot's clock down by
more than ``offset_bound`` ("state_clock", ``cohesive.protocols.clock_map``).
"""

from __future__ import annotations

import queue
import threading
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import zenoh

from cohesive.protocols import keys
from cohesive.protocols.clock_map import ClockMap
from cohesive.protocols.messages import (
    Message,
    MessageError,
    RobotState,
    Snapshot,
    Tick,
    TwinStatus,
    decode,
    encode,
)
from cohesive.protocols.sequence import SNAPSHOT_CACHE_SAMPLES, declare_sequenced_publisher

Array = npt.NDArray[np.float64]
LIVELINESS_QUEUE = 100_000
"""Above any fleet size: liveliness history beyond 256 tokens deadlocks a smaller channel."""
BOUND_PERIODS = 3
"""The bound of a robot's clock map in update periods δt (``offset_bound``)."""


def offset_bound(dt: float) -> float:
    """The largest step down [s] a robot's clock map takes from one state, for update period
    δt [s]: 3 δt. A soft robot waits at most δt/2 for its force and stops after two missed
    readings, so a network whose deliveries vary by more than about δt stops the trial's robots
    anyway; a sample faster than the whole window's by 3 δt is not delivery jitter but a send
    time in the future (forged, or a robot clock that jumped)."""
    return BOUND_PERIODS * dt


@dataclass(frozen=True)
class Received:
    """A robot state, when the twin received it, and when its command went out, both on the
    twin's monotonic clock [s]."""

    state: RobotState
    at: float
    commanded: float


class TwinNode:
    """Zenoh entities of a twin. ``close`` (or ``with``) on every exit path."""

    def __init__(
        self,
        session: zenoh.Session,
        fleet: str,
        virtual: list[str],
        clock: Any,
        lockstep: bool,
        dt: float,
    ) -> None:
        """``dt``: the update period δt [s], which sets the bound of the robots' clock maps
        (``offset_bound``)."""
        self._session = session
        self._clock = clock
        self._offset_bound = offset_bound(dt)
        self.fleet = fleet
        self.lock = threading.Lock()
        self.alive: set[str] = set()
        self.lost: list[str] = []
        """Robots whose token went away, in order."""
        self.latest: dict[str, Received] = {}
        self.previous: dict[str, Received] = {}
        """Real time: each robot's state before its latest, for an instant before that one's
        command went out."""
        self._clock_maps: dict[str, ClockMap] = {}
        """Real time: each robot's clock mapped onto the twin's."""
        self.step_states: queue.SimpleQueue[dict[str, RobotState]] = queue.SimpleQueue()
        """Lockstep: each awaited step's states (robot id → state), once all have arrived; real
        time reads only ``latest`` and ``previous``."""
        self._awaited_step = -1
        self._awaited: set[str] = set()
        """Robots whose state of ``_awaited_step`` has not arrived yet."""
        self._gathered: dict[str, RobotState] = {}
        self._lockstep = lockstep
        self.commands: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        """(robot id or "twin", query) for the loop to answer."""
        self._twin_command = keys.twin(fleet, "command")
        self.dropped: Counter[str] = Counter()
        self.changed = threading.Event()
        block = zenoh.CongestionControl.BLOCK
        self._tick = declare_sequenced_publisher(session, keys.twin(fleet, "tick"), block)
        # Lockstep observers need every step, and the loop waits on the agents anyway; real time
        # must never wait, so there a congested observer loses snapshots instead.
        self._snapshot = declare_sequenced_publisher(
            session,
            keys.twin(fleet, "snapshot"),
            block if lockstep else zenoh.CongestionControl.DROP,
            SNAPSHOT_CACHE_SAMPLES,
        )
        self._status = declare_sequenced_publisher(session, keys.twin(fleet, "status"), block)
        # The virtual robots' command keys first: once the twin answers, so do they.
        self._entities: list[Any] = [
            session.declare_queryable(keys.robot_command(fleet, rid), self._command_handler(rid))
            for rid in virtual
        ]
        self._entities += [
            session.declare_subscriber(keys.every_robot(fleet, "state"), self._on_state),
            session.liveliness().declare_subscriber(
                keys.every_robot(fleet, "alive"), self._on_alive, history=True
            ),
            session.declare_queryable(self._twin_command, self._on_twin_command),
        ]
        self._token = session.liveliness().declare_token(keys.twin(fleet, "alive"))

    def serve_sensing(self, answer: Callable[[zenoh.Query], None]) -> None:
        """Answer soft robots' force readings with ``answer``, on the queryable's own thread.

        The work is a few vector operations, and this callback's thread serves nothing else,
        so answering in place saves a thread hop on every reading without blocking others.
        """
        self._entities.append(
            self._session.declare_queryable(keys.twin_sense(self.fleet, "*"), answer)
        )

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            state = decode(sample.payload.to_bytes(), RobotState)
        except MessageError:
            with self.lock:
                self.dropped["state"] += 1
            return
        if keys.robot_of(str(sample.key_expr)) != state.robot:
            with self.lock:
                self.dropped["state"] += 1
            return
        now = self._clock.now()
        with self.lock:
            if self._lockstep:  # the agents' clock is the step clock: no offset to follow
                commanded = now
            else:
                # Mapped with the clock offset plus the fastest delivery, a late delivery does
                # not shift the robot's motion in the twin's model.
                clock_map = self._clock_maps.get(state.robot)
                if clock_map is None:
                    clock_map = self._clock_maps[state.robot] = ClockMap(self._offset_bound)
                offset = clock_map.update(now, state.command_time)
                if offset is None:
                    self.dropped["state_clock"] += 1
                    return
                commanded = state.command_time + offset
            if (last := self.latest.get(state.robot)) is not None:
                self.previous[state.robot] = last
            self.latest[state.robot] = Received(state, now, commanded)
            step = self._gather(state) if self._lockstep else None
        if step is not None:
            self.step_states.put(step)

    def _gather(self, state: RobotState) -> dict[str, RobotState] | None:
        """Note a lockstep state (under ``lock``); the step's states once it completes them."""
        if state.step != self._awaited_step or state.robot not in self._awaited:
            return None
        self._awaited.discard(state.robot)
        self._gathered[state.robot] = state
        return None if self._awaited else self._gathered

    def await_step(self, step: int, robots: Iterable[str]) -> None:
        """Lockstep: gather the states of ``step`` from ``robots`` into one ``step_states`` item.
        Call before the step's tick goes out, and only once the previous step is complete."""
        with self.lock:
            self._awaited_step = step
            self._awaited = set(robots)
            self._gathered = {}

    def missing(self) -> list[str]:
        """Robots whose state of the awaited step has not arrived, sorted."""
        with self.lock:
            return sorted(self._awaited)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        robot_id = keys.robot_of(str(sample.key_expr))
        if robot_id is None:
            return
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(robot_id)
            else:
                self.alive.discard(robot_id)
                self.lost.append(robot_id)
        self.changed.set()

    def _on_twin_command(self, query: zenoh.Query) -> None:
        self.commands.put(("twin", query))

    def _command_handler(self, robot_id: str) -> Any:
        def enqueue(query: zenoh.Query) -> None:
            self.commands.put((robot_id, query))

        return enqueue

    def count_drop(self, kind: str) -> None:
        """Count a malformed message of ``kind`` (any thread)."""
        with self.lock:
            self.dropped[kind] += 1

    def publish_tick(self, tick: Tick) -> None:
        """Send a lockstep tick (reliable, from the twin's loop thread)."""
        self._tick.put(encode(tick))

    def publish_snapshot(self, step: int, time: float, positions: Array, forces: Array,
                         deformation: float, source: Array) -> None:  # fmt: skip
        """Send the network at this step."""
        self._snapshot.put(
            encode(
                Snapshot(
                    step=step,
                    time=time,
                    positions=np.ascontiguousarray(positions, dtype="<f8").tobytes(),
                    forces=np.ascontiguousarray(forces, dtype="<f8").tobytes(),
                    deformation=deformation,
                    source=(float(source[0]), float(source[1]), float(source[2])),
                )
            )
        )

    def publish_status(self, status: TwinStatus) -> None:
        """Send the twin's phase."""
        self._status.put(encode(status))

    def command_key(self, target: str) -> str:
        """The concrete key a command for ``target`` (a robot id or "twin") is answered on."""
        return self._twin_command if target == "twin" else keys.robot_command(self.fleet, target)

    def refuse(self, query: Any, kind: str, reason: str) -> None:
        """Count a malformed or misdirected query of ``kind``, answer an error, finish it."""
        self.count_drop(kind)
        query.reply_err(reason.encode())
        query.drop()

    @staticmethod
    def reply(query: Any, reply: Message, key: str | None = None) -> None:
        """Answer on ``key`` (default: the query's own key; a wildcard query needs each
        replier's concrete key) and finish the query, which otherwise holds its caller."""
        query.reply(key or query.key_expr, encode(reply))
        query.drop()

    def close(self) -> None:
        """Undeclare everything; the token last."""
        for entity in [*self._entities, self._tick, self._snapshot, self._status, self._token]:
            entity.undeclare()

    def __enter__(self) -> TwinNode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
