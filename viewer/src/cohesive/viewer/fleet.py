"""The network state as the viewer knows it, built from the messages of one fleet.

Live and replay feed it the same way: a key, its payload and when it arrived. It decodes and
validates every payload (``messages.decode``, and a snapshot's arrays with ``snapshot_arrays``),
except robot states, which arrive from every robot every update: of those it decodes only the
fields it shows (``RobotStatus``), validated in type and version, and skips the numbers it
never uses. What is malformed, or does not match the layout, is counted and dropped (the
layout unchanged). Nothing here touches the network. Not thread-safe: the viewer's loop thread
owns it.

Live, one fleet name carries one trial after another (``cohesive up`` run again, the demo's two
laws). A new trial (``starts_trial``: the twin ready again after it ran, running again after
it ended, another set of robots; or a snapshot step going back) makes the state forget the
last one, plots included, and fit the layout to the new trial's robots.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import msgspec
import numpy as np

from cohesive.protocols import keys
from cohesive.protocols.messages import (
    VERSION,
    Health,
    MessageError,
    RobotState,
    Snapshot,
    TwinStatus,
    decode,
)
from cohesive.protocols.names import RobotId
from cohesive.protocols.snapshots import snapshot_arrays
from cohesive.viewer import scene
from cohesive.viewer.scene import Floats, Layout
from cohesive.viewer.series import Series


class RobotStatus(msgspec.Struct, frozen=True, kw_only=True):
    """The fields of a RobotState that the viewer shows (its numbers are left undecoded)."""

    v: int
    robot: RobotId
    step: int
    running: bool
    fault: str = ""


_STATUS = msgspec.msgpack.Decoder(RobotStatus)


def robot_status(payload: bytes) -> RobotStatus:
    """A RobotState payload's status fields; MessageError when they are missing, of the wrong
    type, or of another protocol version."""
    try:
        status = _STATUS.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise MessageError(f"not a RobotState: {exc}") from None
    if status.v != VERSION:
        raise MessageError(f"RobotState version {status.v}, expected {VERSION}")
    return status


LOST_AFTER = 1.0
"""An agent not heard from for this long while the twin runs is shown lost [s]: the link lease."""


def robots_of(status: TwinStatus) -> frozenset[str]:
    """Every robot of the twin's trial: its agents and its virtual robots."""
    return frozenset(status.agents) | frozenset(status.virtual)


def starts_trial(previous: TwinStatus, status: TwinStatus) -> bool:
    """Whether ``status`` begins another trial than ``previous`` did: the twin ready again
    after it ran or ended, running again after it ended, or with other agents or virtual
    robots (a twin repeats its phase once a second, and a trial goes ready → running →
    done, stopped or failed)."""
    if (set(previous.agents), set(previous.virtual)) != (set(status.agents), set(status.virtual)):
        return True
    if status.phase == "ready":
        return previous.phase != "ready"
    return status.phase == "running" and previous.phase in ("done", "stopped", "failed")


@dataclass
class Heard:
    """The latest of a message and when it arrived [s]."""

    at: float
    message: RobotStatus | Health


@dataclass
class FleetState:
    """Latest snapshot, twin status, and each robot's latest state and health.

    ``at`` times are receipt times in seconds on one clock (live: the Unix clock; replay: the
    recording's log time). ``series`` gets a row per snapshot when ``record_series`` is set
    (live); a replay fills it once from the whole file.
    """

    layout: Layout
    """Without a scenario, a row that grows to the size of the snapshots."""
    record_series: bool = True
    follow_trials: bool = True
    """Forget the last trial when a new one begins (live); a replay shows one file."""
    snapshot: Snapshot | None = None
    displacements: Floats | None = None
    """n × 3 from the latest snapshot [m; world frame]."""
    forces: Floats | None = None
    """n × 3 from the latest snapshot [N; world frame]."""
    status: TwinStatus | None = None
    states: dict[str, Heard] = field(default_factory=dict)
    health: dict[str, Heard] = field(default_factory=dict)
    gone: set[str] = field(default_factory=set)
    """Robots whose liveliness token went away (live only)."""
    series: Series = field(default_factory=Series)
    received: int = 0
    dropped: int = 0
    latest: float = 0.0
    """Newest receipt time seen [s]."""
    trial: int = 0
    """Trials heard so far (``follow_trials``), counting from 1; 0 before the twin is heard."""
    mismatch: str = ""
    """Why the scenario's layout is not shown, when the trial's robots are not its robots."""
    waiting: str = ""
    """What the live feed waits for while no router answers, "" when linked (live only)."""
    _given: Layout = field(init=False)
    """The layout given at the start (the scenario's), to fit each trial's robots against."""
    _fitted: frozenset[str] = field(init=False, default=frozenset())
    """The robots the layout was last fitted to."""

    def __post_init__(self) -> None:
        self._given = self.layout

    def receive(self, key: str, payload: bytes, at: float) -> None:
        """Take one sample of the fleet: decode it by its key's message type and keep it."""
        self.received += 1
        self.latest = max(self.latest, at)
        kind = keys.message_type(key)
        try:
            if kind is Snapshot:
                self._snapshot(decode(payload, Snapshot))
            elif kind is TwinStatus:
                self._status(decode(payload, TwinStatus))
            elif kind is RobotState:
                self._robot(self.states, key, robot_status(payload), at)
            elif kind is Health:
                self._robot(self.health, key, decode(payload, Health), at)
        except MessageError:
            self.dropped += 1

    @staticmethod
    def _robot(
        latest: dict[str, Heard], key: str, message: RobotStatus | Health, at: float
    ) -> None:
        if keys.robot_of(key) != message.robot:
            raise MessageError(f"{key} carries robot {message.robot}")
        latest[message.robot] = Heard(at, message)

    def presence(self, robot_id: str, up: bool) -> None:
        """A liveliness token of ``robot_id`` appeared (up) or went away."""
        if up:
            self.gone.discard(robot_id)
        else:
            self.gone.add(robot_id)

    def reset(self) -> None:
        """Forget everything heard (a replay seeking); the layout and series stay."""
        self.snapshot = self.displacements = self.forces = self.status = None
        self.states.clear()
        self.health.clear()
        self.gone.clear()

    def _new_trial(self) -> None:
        """Forget the last trial, its plots too, and count a new one."""
        self.reset()
        self.series.clear()
        self.trial += 1

    def _status(self, status: TwinStatus) -> None:
        if self.follow_trials:
            if self.status is not None and starts_trial(self.status, status):
                self._new_trial()
            self.trial = max(self.trial, 1)
            if robots_of(status) != self._fitted:
                self._fit(robots_of(status))
        self.status = status

    def _fit(self, robots: frozenset[str]) -> None:
        """Show ``robots``: the given scenario's layout when they are its robots, else a row
        of as many (ids unknown) that the snapshots can grow."""
        self._fitted = robots
        given = self._given
        if given.known and set(given.ids) == robots:
            layout, self.mismatch = given, ""
        elif given.known:
            layout = scene.row_layout(len(robots))
            self.mismatch = f"this trial's robots are not those of scenario {given.name}"
        elif self.layout.size == len(robots):
            layout = self.layout
        else:
            layout = scene.row_layout(len(robots))
        if layout is not self.layout:
            self.layout = layout
            self.snapshot = self.displacements = self.forces = None
            self.series.clear()

    def _snapshot(self, snapshot: Snapshot) -> None:
        if self.follow_trials:
            if self.snapshot is not None and snapshot.step < self.snapshot.step:
                self._new_trial()  # the twin's steps went back: a trial whose status was missed
            self.trial = max(self.trial, 1)
        arrays = snapshot_arrays(snapshot, self.layout.size if self.layout.known else None)
        if arrays.robots != self.layout.size:
            self.layout = scene.row_layout(arrays.robots)  # a row as long as the snapshot
        if self.record_series:
            self.series.add(snapshot.time, snapshot.deformation, arrays.forces)
        self.snapshot, self.displacements, self.forces = snapshot, arrays.positions, arrays.forces

    def robot_modes(self, now: float) -> np.ndarray:
        """Mode per robot (``scene.Mode``) at ``now`` [s, the receipt clock]."""
        layout = self.layout
        n = layout.size
        running = np.zeros(n, bool)
        faulted = np.zeros(n, bool)
        lost = np.zeros(n, bool)
        reported = np.zeros(n, bool)
        phase = self.status.phase if self.status is not None else None
        index = layout.index if layout.known else {}
        for robot_id, heard in self.states.items():
            k = index.get(robot_id)
            if k is None:
                continue
            state = heard.message
            assert isinstance(state, RobotStatus)
            reported[k] = True
            running[k] = state.running
            faulted[k] = bool(state.fault)
            silent = now - heard.at > LOST_AFTER
            lost[k] = robot_id in self.gone or (silent and phase == "running")
            if silent and not lost[k]:
                running[k] = False
        for robot_id in self.gone:
            if (k := index.get(robot_id)) is not None:
                lost[k] = reported[k] = True
        return scene.modes(running, faulted, lost, reported, phase)
