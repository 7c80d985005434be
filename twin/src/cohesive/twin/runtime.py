"""The twin's trial loop: the object model, the virtual robots, and the clock.

Lockstep: the twin is the clock. Step m goes out as a Tick with the soft robots' forces; the
twin waits for every agent's state of step m (a timeout names who is missing), so a distributed
run reproduces the centralised matrix simulation. Real time: the twin ticks its virtual robots
every δt on its own clock while every robot moves continuously at its commanded velocity; a soft
robot's force is computed when it asks (``answer_sensing``), from its own measured position and
its neighbours' positions at that instant.
"""

from __future__ import annotations

import math
import queue
import threading
from typing import Any

import numpy as np
import numpy.typing as npt

from cohesive.agent.clock import Clock
from cohesive.agent.motion import Motion
from cohesive.agent.validation import (
    goal_problem,
    law_change_problem,
    opening_problem,
    stopped_problem,
)
from cohesive.protocols import keys
from cohesive.protocols.messages import (
    Command,
    CommandReply,
    MessageError,
    Phase,
    SensedForce,
    SenseRequest,
    Tick,
    TwinStatus,
    decode,
)
from cohesive.protocols.scenario import Law, Scenario
from cohesive.twin.metrics import SAMPLE_PHASE, deformation
from cohesive.twin.network import Network
from cohesive.twin.node import TwinNode
from cohesive.twin.virtual import VirtualRobots, new_source

Array = npt.NDArray[np.float64]


STATUS_PERIOD = 1.0
"""Seconds between repeated status reports."""


class TrialError(RuntimeError):
    """The trial cannot go on (a robot vanished, a lockstep step timed out)."""

    lost: tuple[str, ...] = ()
    """Robots whose agents' tokens went (the agent or the network to it is gone)."""


class LostRobotsError(TrialError):
    """Agents' tokens went: the agents, or the network to them, are gone."""

    def __init__(self, lost: list[str]) -> None:
        if len(lost) == 1:
            super().__init__(f"robot {lost[0]} left the trial (its agent is gone)")
        else:
            super().__init__(
                f"robots {', '.join(lost)} left the trial (their agents, or the network to "
                "them, are gone)"
            )
        self.lost = tuple(lost)


STOPPED_BY_OPERATOR = "stopped by operator"


class Twin:
    """One trial of the twin. Its loop runs on one thread; ``answer_sensing`` on the sense
    queryable's thread."""

    def __init__(
        self,
        scenario: Scenario,
        network: Network,
        law: Law,
        agents: list[str],
        node: TwinNode,
        clock: Clock,
        steps: int,
        hardware: list[str] | None = None,
    ) -> None:
        self.scenario = scenario
        self.network = network
        self.node = node
        self.clock = clock
        self.steps = steps
        self.law = law
        self.agents = list(agents)
        self.agent_index = {rid: network.ids.index(rid) for rid in agents}
        self.hardware = np.zeros(network.size, dtype=bool)
        """Robots whose physical springs to each other are measured, not emulated."""
        for rid in hardware or []:
            self.hardware[self.agent_index[rid]] = True
        virtual = [k for k, rid in enumerate(network.ids) if rid not in self.agent_index]
        self.virtual = VirtualRobots(scenario, network, law, virtual)
        self.source = new_source(scenario)
        self.robots_running = False
        self.opened = False
        """Whether the trial's opening goal has arrived (``Command.opening``)."""
        """Whether the robots run their law, so the virtual source moves: set by a start, cleared
        by a stop to the robots. The twin keeps y_d even when every leader is an agent."""
        self.positions = np.zeros((network.size, 3))
        still = np.zeros((len(virtual), 3))
        self.motion = Motion(still, still, clock.now(), 0.0)
        """The virtual block's motion since its last tick (real time)."""
        self.started = threading.Event()
        self.finished = threading.Event()
        self.stop_reason = ""
        """Why the trial ended before its last step ("" while it has not)."""
        self._lambdas = network.spectrum.modes()
        self._rows = network.laplacian.tocsr()
        self._slot = np.full(network.size, -1, dtype=np.intp)
        """Each robot's row in the virtual block, or -1 for an agent."""
        self._slot[self.virtual.indices] = np.arange(len(self.virtual.indices))
        self._phase: Phase = "ready"
        self._last_status = -math.inf
        self._faults = 0
        """How many virtual robots' faults the last status carried."""

    def status(self, phase: Phase, reason: str = "", lost: tuple[str, ...] = ()) -> None:
        """Publish the twin's phase (and remember it for the periodic reports); ``lost``: the
        robots whose agents a failure lost."""
        self._phase = phase
        self._last_status = self.clock.now()
        with self.node.lock:
            dropped = dict(self.node.dropped)
        self.node.publish_status(
            TwinStatus(
                phase=phase,
                agents=self.agents,
                virtual=self.virtual.ids,
                steps=self.steps,
                reason=reason,
                dropped=dropped,
                faults=dict(self.virtual.faults),
                lost=list(lost),
            )
        )
        self._faults = len(self.virtual.faults)

    def _report_faults(self) -> None:
        """Publish the status at once when a virtual robot has stopped itself."""
        if len(self.virtual.faults) != self._faults:
            self.status(self._phase)

    # --- presence and commands ---------------------------------------------------------

    def wait_for_agents(self, timeout: float) -> None:
        """Return once every agent's token is up; TrialError names those still missing."""
        deadline = self.clock.now() + timeout
        while True:
            with self.node.lock:
                missing = [rid for rid in self.agents if rid not in self.node.alive]
            if not missing:
                return
            if self.clock.now() >= deadline:
                raise TrialError(f"no agent appeared for {', '.join(missing)} within {timeout:g} s")
            self.node.changed.wait(0.05)
            self.node.changed.clear()

    def check_presence(self) -> None:
        """TrialError when an agent's token has gone."""
        with self.node.lock:
            lost = [rid for rid in self.node.lost if rid in self.agent_index]
        if lost:
            raise LostRobotsError(lost)

    def handle_commands(self) -> None:
        """Answer queued commands for the twin and for the virtual robots, and repeat the
        status once a second so that observers see the drop counters."""
        if self.clock.now() - self._last_status >= STATUS_PERIOD:
            self.status(self._phase)
        while True:
            try:
                target, query = self.node.commands.get_nowait()
            except queue.Empty:
                return
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                command = decode(payload, Command)
            except MessageError as exc:
                self.node.count_drop("command")
                reply = CommandReply(robot=target, accepted=False, reason=str(exc))
                self.node.reply(query, reply, self.node.command_key(target))
                continue
            reason = self._apply(command, target == "twin")
            reply = CommandReply(robot=target, accepted=not reason, reason=reason)
            self.node.reply(query, reply, self.node.command_key(target))

    def _apply(self, command: Command, to_twin: bool) -> str:
        """Apply a command for the twin itself (start and stop the trial) or for the virtual
        robots (start and stop their law); returns why it was refused, or ""."""
        if problem := stopped_problem(command, bool(self.stop_reason)):
            return problem
        if command.kind == "goal":
            problem = goal_problem(command, self.scenario, self.source.goal) or opening_problem(
                command, self.opened
            )
            if problem or command.goal is None:
                return problem
            self.opened = True
            self.source.goal = np.array(command.goal, dtype=np.float64)
        elif command.kind == "start" and to_twin:
            self.started.set()
            self.robots_running = True
        elif command.kind == "start":
            if not self.virtual.running:
                self.virtual.controller.reset()
            self.virtual.running = True
            self.robots_running = True
        elif command.kind == "stop" and to_twin:
            self.stop_reason = STOPPED_BY_OPERATOR
            self.finished.set()
        elif command.kind == "stop":
            self.virtual.running = False
            self.robots_running = False
            self.stop_reason = STOPPED_BY_OPERATOR
        else:
            problem = law_change_problem(command, self.law, self._lambdas, self.scenario.dt)
            if problem or command.law is None:
                return problem
            self.virtual.controller.set_law(command.law)
        return ""

    def interrupt(self) -> None:
        """End the trial early on a signal (any thread)."""
        self.stop_reason = self.stop_reason or "the twin was interrupted"
        self.finished.set()

    def wait_for_start(self) -> None:
        """Answer commands until a start command arrives (or a stop ends the trial early)."""
        while not self.started.is_set() and not self.finished.is_set():
            self.handle_commands()
            self.check_presence()
            self.started.wait(0.01)

    # --- physics -----------------------------------------------------------------------

    def _publish(self, step: int, time: float, positions: Array, forces: Array) -> None:
        self.node.publish_snapshot(
            step, time, positions, forces, deformation(positions), self.source.value
        )

    def positions_at(self, when: float, robots: npt.NDArray[np.intp] | None = None) -> Array:
        """Positions [m] at ``when`` of ``robots`` (scenario indices; default: all), each
        following its last command sent by then."""
        targets = np.arange(self.network.size) if robots is None else robots
        origin, velocity = np.zeros((len(targets), 3)), np.zeros((len(targets), 3))
        since, hold = np.zeros(len(targets)), np.zeros(len(targets))  # unheard agents: at home
        slots = self._slot[targets]
        virtual = slots >= 0
        with self.node.lock:
            for row in np.flatnonzero(~virtual):
                robot_id = self.network.ids[targets[row]]
                received = self.node.latest.get(robot_id)
                if received is not None and received.commanded > when:
                    received = self.node.previous.get(robot_id, received)
                if received is not None:
                    origin[row] = received.state.origin
                    velocity[row] = received.state.velocity
                    since[row] = received.commanded
                    hold[row] = received.state.hold_after
            block = self.motion
        rows = slots[virtual]
        origin[virtual] = block.origin[rows]
        velocity[virtual] = block.velocity[rows]
        since[virtual] = block.since
        hold[virtual] = block.hold
        return Motion(origin, velocity, since, hold).at(when)

    def run_lockstep(self, timeout: float) -> None:
        """Run every step in lockstep; TrialError when an agent misses a step for ``timeout`` s.

        The tick goes out as soon as the forces are known; the snapshot, the commands and the
        virtual robots' update follow while the agents compute, off the step's critical path.
        """
        dt = self.scenario.dt
        positions = self.positions
        for m in range(self.steps + 1):
            forces = self.network.forces(positions)
            last = m == self.steps or self.finished.is_set()
            if not last:
                self.node.await_step(m, self.agents)
                self.node.publish_tick(
                    Tick(
                        step=m,
                        forces={rid: _vector(forces[k]) for rid, k in self.agent_index.items()},
                    )
                )
            self._publish(m, m * dt, positions, forces)
            if last:
                return
            self.handle_commands()
            moved = positions.copy()
            velocity = self.virtual.velocities(positions, forces, self.source.value)
            self._report_faults()
            moved[self.virtual.indices] = positions[self.virtual.indices] + velocity * dt
            self._collect(m, moved, timeout)
            if self.robots_running:
                self.source.advance()
            positions = moved
        self.positions = positions

    def _collect(self, step: int, moved: Array, timeout: float) -> None:
        if not self.agents:
            return
        deadline = self.clock.now() + timeout
        while True:
            remaining = deadline - self.clock.now()
            if remaining <= 0.0:
                raise TrialError(
                    f"lockstep step {step}: no state from {', '.join(self.node.missing())} "
                    f"within {timeout:g} s"
                )
            try:
                states = self.node.step_states.get(timeout=min(remaining, 0.1))
            except queue.Empty:
                self.check_presence()
                self.handle_commands()
                continue
            rows = [self.agent_index[robot] for robot in states]
            origin = np.array([state.origin for state in states.values()])
            velocity = np.array([state.velocity for state in states.values()])
            moved[rows] = origin + velocity * self.scenario.dt
            return

    def run_realtime(self) -> None:
        """Tick the virtual robots every δt with absolute deadlines until the steps are done;
        they count from the trial's opening goal (``opened``), however late it comes, and from
        then on fall SAMPLE_PHASE·δt after the leader's readings (``_locked_grid``)."""
        dt = self.scenario.dt
        start = self.clock.now()
        grid = start  # deadlines grid + index·δt, locked to the leader at the opening goal
        last = self.steps if self.opened else None
        index = 0
        while last is None or index <= last:
            self.clock.sleep_until(grid + index * dt)
            if self.finished.is_set():
                return
            self.handle_commands()
            if last is None and self.opened:
                last = index + self.steps
                grid = self._locked_grid(grid, index + 1)
            self.check_presence()
            at = grid + index * dt  # the tick's instant, however late this wakes
            positions = self.positions_at(at)
            forces = self.network.forces(positions)
            velocity = self.virtual.velocities(positions, forces, self.source.value)
            self._report_faults()
            with self.node.lock:
                self.motion = Motion(positions[self.virtual.indices], velocity, at, dt)
            self._publish(index, at - start, positions, forces)
            if self.robots_running:
                self.source.advance()
            index += 1

    def _locked_grid(self, grid: float, index: int) -> float:
        """The deadline grid [s] moved by at most δt/2 so that deadline ``index`` falls
        SAMPLE_PHASE·δt after a reading of the first leader with an agent (its states' clock
        mapped onto this one); unchanged without one, or before its first state."""
        dt = self.scenario.dt
        leader = next(
            (
                robot.id
                for robot in self.scenario.robots
                if robot.leader_stiffness is not None and robot.id in self.agent_index
            ),
            None,
        )
        with self.node.lock:
            received = None if leader is None else self.node.latest.get(leader)
        if received is None:
            return grid
        state = received.state
        reading = state.time + received.commanded - state.command_time
        shift = (reading + SAMPLE_PHASE * dt - (grid + index * dt)) % dt
        return grid + (shift - dt if shift > dt / 2 else shift)

    def answer_sensing(self, query: Any) -> None:
        """Answer one soft robot's force reading (called on the sense queryable's thread)."""
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            request = decode(payload, SenseRequest)
        except MessageError as exc:
            self.node.refuse(query, "sense", str(exc))
            return
        keyed = keys.sensed_robot_of(str(query.key_expr))
        if request.robot != keyed:
            self.node.refuse(query, "sense", f"a request for {request.robot} on {keyed}'s key")
            return
        k = self.agent_index.get(request.robot)
        coupling = request.kind == "coupling"
        if k is None or coupling != self.hardware[k]:
            why = "an agent" if k is None else ("hardware" if coupling else "a soft robot")
            self.node.refuse(query, "sense", f"{request.robot} is not {why} in this trial")
            return
        rows = self._rows
        now = self.clock.now()
        start, end = rows.indptr[k], rows.indptr[k + 1]
        neighbours, stiffness = rows.indices[start:end], rows.data[start:end]
        own = np.array(request.position)
        if coupling:
            emulated = (neighbours != k) & ~self.hardware[neighbours]
            neighbours, stiffness = neighbours[emulated], -stiffness[emulated]
            force = stiffness @ (own - self.positions_at(now, neighbours))
        else:
            positions = self.positions_at(now, neighbours)
            positions[neighbours == k] = own
            force = stiffness @ positions
        self.node.reply(
            query,
            SensedForce(
                robot=request.robot,
                kind=request.kind,
                force=_vector(force),
                neighbour_age=self._neighbour_age(neighbours, now),
            ),
        )

    def _neighbour_age(self, neighbours: npt.NDArray[np.int32], now: float) -> float:
        oldest = 0.0
        with self.node.lock:
            for j in neighbours:
                rid = self.network.ids[j]
                received = self.node.latest.get(rid)
                if received is not None:
                    oldest = max(oldest, now - received.at)
        return oldest


def _vector(value: Array) -> tuple[float, float, float]:
    return (float(value[0]), float(value[1]), float(value[2]))
