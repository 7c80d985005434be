"""The agent loop: read the driver, apply the law, command, publish. No waiting on the network
in real time.

Real time runs on the loop's thread and ticks on the injected clock with absolute deadlines
(t0 + m·δt, no drift); an update that starts a whole period late counts as an overrun and the
loop skips to the next deadline. Lockstep updates when the twin's Tick arrives instead, on the
transport's tick thread (a step then costs no hand-off to the loop's thread), while the loop's
thread answers commands; a lock keeps the two apart. Either way commands (goal, start, stop,
set-law) are validated and answered between updates, a law target outside the workspace stops
the robot for good (``cohesive.agent.envelope``), and health goes out once a second and at once
when the fault changes.
"""

from __future__ import annotations

import math
import queue
import threading
from collections import Counter
from collections.abc import Callable
from functools import partial

import numpy as np
import numpy.typing as npt

from cohesive.agent.clock import Clock, FakeClock
from cohesive.agent.controller import Controller, SourceFilter
from cohesive.agent.drivers import Driver, HeldForce, Reading
from cohesive.agent.envelope import Envelope
from cohesive.agent.motion import Motion
from cohesive.agent.service import Notifier
from cohesive.agent.transport import Inbound, Transport
from cohesive.agent.validation import (
    goal_problem,
    law_change_problem,
    opening_problem,
    stopped_problem,
)
from cohesive.protocols.messages import (
    Command,
    CommandReply,
    Health,
    MessageError,
    RobotState,
    Tick,
    decode,
)
from cohesive.protocols.scenario import Law, Scenario

Array = npt.NDArray[np.float64]

STALE_READINGS = 2
"""Consecutive missing force readings that trigger a safe stop; a single one is bridged by
holding the last sample (network readings have rare latency outliers)."""
PAUSE_UPDATES = 5
"""A fault over in this many updates was a pause: every robot that stalled with this one
stopped too, so the law resumes with its history, as if time had stood still. After a longer
fault it starts afresh, as from rest."""
HEALTH_PERIOD = 1.0
"""Seconds between health reports."""
MIN_REMAINING = 0.25
"""A command lasts at least this fraction of δt, so a late update never asks for a burst."""


def _percentile(values: list[float], q: float) -> float:
    """np.percentile's linear percentile ``q`` [%] of ``values`` (0.0 when empty), without its
    first call's import of numpy.ma (0.1–0.2 s), which would stall the loop at its first health
    report."""
    if not values:
        return 0.0
    return float(np.interp(q / 100.0 * (len(values) - 1), np.arange(len(values)), np.sort(values)))


def _vector(value: Array) -> tuple[float, float, float]:
    return (float(value[0]), float(value[1]), float(value[2]))


class AgentLoop:
    """One robot's loop. Construct, then ``run_realtime`` or ``run_lockstep`` until ``stop``."""

    def __init__(
        self,
        scenario: Scenario,
        robot_id: str,
        law: Law,
        lambdas: Array,
        driver: Driver,
        clock: Clock,
        transport: Transport,
        held_force: HeldForce | None = None,
        dropped: Counter[str] | None = None,
        notifier: Notifier | None = None,
    ) -> None:
        robot = next(r for r in scenario.robots if r.id == robot_id)
        self.scenario = scenario
        self.robot_id = robot_id
        self.controller = Controller(scenario.dt, robot.leader_stiffness or 0.0, law)
        self.source = (
            SourceFilter(scenario.trajectory.cutoff, scenario.dt)
            if robot.leader_stiffness is not None
            else None
        )
        self._lambdas = lambdas
        self._goal = np.zeros(3)
        """The last goal accepted [m], leader or not: goal_problem measures steps from it."""
        self.driver = driver
        self.clock = clock
        self.transport = transport
        self._held_force = held_force
        self.notifier = notifier or Notifier()
        """Told once per update (lockstep: every wake of the loop's thread) that the loop lives."""
        self.stop_event = threading.Event()
        self.running = False
        self.opened = False
        """Whether the trial's opening goal has arrived; other goals wait for it."""
        self.stopped = False
        """Whether a stop command ended the trial; later goals and starts are refused."""
        self.end_on_stop = False
        """Whether a stop command also ends the loop (a resident agent then goes idle)."""
        self.until: int | None = None
        """Updates after the opening goal at which the loop ends; None: until ``stop``."""
        self._opened_at: int | None = None
        self.last_health: Health | None = None
        """The latest health report sent."""
        self.last_reading = 0.0
        """The clock's time of the latest reading [s]."""
        self.fault = ""
        self._envelope = Envelope(scenario.workspace)
        self.halted = ""
        """Why the robot stopped itself for the rest of the trial (its law's target would have
        left the workspace, ``cohesive.agent.envelope``), or ""."""
        self.steps = 0
        self.dropped: Counter[str] = Counter() if dropped is None else dropped
        """Malformed messages dropped, per key kind; shared with the driver's sensing."""
        self._misses = 0
        self._fault_updates = 0
        self._last_force: Array | None = None
        self._velocity = np.zeros(3)
        self._hold_after = 0.0
        self._command_end = clock.now()
        self._jitter: list[float] = []
        self._ages: list[float] = []
        self._periods: list[float] = []
        self._overruns = 0
        self._last_start: float | None = None
        self._last_health = clock.now()
        self._reported_fault = ""
        """The fault the last health report carried: a new one is reported at once."""
        self._lock = threading.Lock()
        """Lockstep: held by the tick thread during an update and by the loop's thread while
        it answers commands or reports health."""
        self._ticking = False
        """Lockstep: whether ticks may still update (cleared, under the lock, on the way out)."""
        self._tick_error: Exception | None = None
        """Lockstep: what an update on the tick thread raised; the loop's thread re-raises it."""
        self.timing: Callable[[int, float, float, bool], None] | None = None
        """Real time: called on the loop's thread before each update with (step, deadline [s],
        began [s], running), for the black-box log; None: not called."""

    def stop(self) -> None:
        """Ask the loop to end after the current update (any thread)."""
        self.stop_event.set()

    # --- commands -----------------------------------------------------------------------

    def _handle_command(self, item: Inbound) -> None:
        try:
            command = decode(item.payload, Command)
        except MessageError as exc:
            self.dropped["command"] += 1
            self.transport.reply(
                item, CommandReply(robot=self.robot_id, accepted=False, reason=str(exc))
            )
            return
        reason = self._apply(command)
        self.transport.reply(
            item, CommandReply(robot=self.robot_id, accepted=not reason, reason=reason)
        )

    def _apply(self, command: Command) -> str:
        """Apply a valid command; returns why it was refused, or "" when accepted."""
        if problem := stopped_problem(command, self.stopped):
            return problem
        if command.kind == "goal":
            problem = goal_problem(command, self.scenario, self._goal) or opening_problem(
                command, self.opened
            )
            if problem or command.goal is None:
                return problem
            if command.opening and self._opened_at is None:
                self._opened_at = self.steps
            self.opened = True
            self._goal = np.array(command.goal, dtype=np.float64)
            if self.source is not None:
                self.source.goal = self._goal
            return ""
        if command.kind == "start":
            if not self.running:
                self.controller.reset()
            self.running = True
            return ""
        if command.kind == "stop":
            self.running = False
            self.stopped = True
            self._hold()
            if self.end_on_stop:
                self.stop_event.set()
            return ""
        problem = law_change_problem(command, self.controller.law, self._lambdas, self.scenario.dt)
        if problem or command.law is None:
            return problem
        self.controller.set_law(command.law)
        return ""

    def _queued_commands(self, wait: float) -> list[Inbound]:
        """The commands in the inbox, waiting up to ``wait`` s for the first (0: not at all)."""
        inbox = self.transport.inbox
        try:
            items = [inbox.get(timeout=wait) if wait > 0.0 else inbox.get_nowait()]
        except queue.Empty:
            return []
        while True:
            try:
                items.append(inbox.get_nowait())
            except queue.Empty:
                return items

    # --- one update ---------------------------------------------------------------------

    def _update(self, step: int, reading: Reading, deadline: float | None) -> None:
        """One update from ``reading``. ``deadline`` is when the next reading is due (real
        time): the command then takes the robot from wherever it is when the command goes out
        to its target by that instant, where it holds. None in lockstep, where no time passes
        between reading and command."""
        origin = reading.position
        force = reading.force
        if reading.fault:
            if not self.fault:
                self.driver.stop()
                self._hold()
                self._fault_updates = 0
            self.fault = reading.fault
            self._fault_updates += 1
            self._publish(step, reading, np.zeros(3), origin)
            return
        if force is None:
            self._misses += 1
            if self._misses >= STALE_READINGS and not self.fault:
                self.fault = "stale force reading"
                self._hold()
                self._fault_updates = 0
            if self.fault or self._last_force is None:
                self._fault_updates += 1
                self._publish(step, reading, np.zeros(3), origin)
                return
            force = self._last_force  # one missed reading: hold the last sample
        else:
            self._misses = 0
            self._last_force = force
            if self.running:
                self._ages.append(reading.age)
        if self.fault:
            self.fault = ""
            if self._fault_updates > PAUSE_UPDATES:
                self.controller.reset()
        if not self.running or self.halted:
            self._hold()
            self._publish(step, reading, force, origin)
            return
        source = 0.0 if self.source is None else self.source.value
        velocity = self.controller.update(reading.position, force, source)
        if self.source is not None:
            self.source.advance()
        target = reading.position + velocity * self.scenario.dt
        faults = self._envelope.faults([self.robot_id], target[np.newaxis])
        if faults:
            self.halted = faults[self.robot_id]
            self._hold()
            self._publish(step, reading, force, origin)
            return
        duration = self.scenario.dt
        if deadline is not None:
            now = self.clock.now()
            rest = self._command_end - reading.time
            origin = Motion(reading.position, self._velocity, reading.time, rest).at(now)
            duration = max(deadline - now, MIN_REMAINING * self.scenario.dt)
            velocity = (target - origin) / duration
        self._velocity = self.driver.command(velocity, duration)
        self._hold_after = duration
        self._command_end = self.clock.now() + duration
        self._publish(step, reading, force, origin)

    def _hold(self) -> None:
        self._velocity = self.driver.command(np.zeros(3), 0.0)
        self._hold_after = 0.0
        self._command_end = self.clock.now()

    def _publish(self, step: int, reading: Reading, force: Array, origin: Array) -> None:
        source = None if self.source is None else _vector(self.source.value)
        self.transport.publish_state(
            RobotState(
                robot=self.robot_id,
                step=step,
                time=reading.time,
                position=_vector(reading.position),
                origin=_vector(origin),
                force=_vector(force),
                velocity=_vector(self._velocity),
                command_time=self._command_end - self._hold_after,
                hold_after=self._hold_after,
                source=source,
                law=self.controller.law.kind,
                running=self.running and not self.fault and not self.halted,
                fault=self.fault or self.halted,
            )
        )
        self.steps += 1
        self.last_reading = reading.time
        opened = self._opened_at
        if self.until is not None and opened is not None and self.steps - opened >= self.until:
            self.stop_event.set()

    def _maybe_health(self) -> None:
        """Report health once a second, and at once when the fault changes."""
        now = self.clock.now()
        fault = self.fault or self.halted
        if now - self._last_health < HEALTH_PERIOD and fault == self._reported_fault:
            return
        self._last_health = now
        self._reported_fault = fault
        self.last_health = Health(
            robot=self.robot_id,
            steps=self.steps,
            period_mean_ms=1e3 * float(np.mean(self._periods)) if self._periods else 0.0,
            jitter_p50_ms=1e3 * _percentile(self._jitter, 50),
            jitter_p99_ms=1e3 * _percentile(self._jitter, 99),
            overruns=self._overruns,
            sensing_age_p99_ms=1e3 * _percentile(self._ages, 99),
            dropped=dict(self.dropped),
            fault=fault,
        )
        self.transport.publish_health(self.last_health)
        self._jitter.clear()
        self._ages.clear()
        self._periods.clear()

    # --- the two clocks -----------------------------------------------------------------

    def run_realtime(self) -> None:
        """Tick every δt on the clock, with absolute deadlines, until ``stop``."""
        dt = self.scenario.dt
        start = self.clock.now()
        index = 0
        while not self.stop_event.is_set():
            deadline = start + index * dt
            self.clock.sleep_until(deadline)
            began = self.clock.now()
            late = began - deadline
            if late >= dt:
                skipped = math.floor(late / dt)
                self._overruns += skipped
                index += skipped
                deadline = start + index * dt
            if self.timing is not None:
                self.timing(self.steps, deadline, began, self.running)
            if self.running:
                self._jitter.append(abs(began - deadline))
                if self._last_start is not None:
                    self._periods.append(began - self._last_start)
            self._last_start = began
            for item in self._queued_commands(0.0):
                self._handle_command(item)
            self._update(self.steps, self.driver.read(), deadline + dt)
            self._maybe_health()
            self.notifier.beat()
            index += 1

    def run_lockstep(self, poll: float = 0.1) -> None:
        """Update once per Tick from the twin, until ``stop``; the tick carries the force.
        Ticks update on the transport's thread; this one answers commands, waking at least
        every ``poll`` s [s] to see ``stop`` and send health."""
        held, clock = self._held_force, self.clock
        if held is None or not isinstance(clock, FakeClock):
            raise ValueError("lockstep needs a FakeClock and the HeldForce the driver senses")
        self._ticking = True
        self.transport.serve_ticks(partial(self._on_tick, held, clock))
        try:
            while not self.stop_event.is_set():
                items = self._queued_commands(poll)
                with self._lock:
                    for item in items:
                        self._handle_command(item)
                    self._maybe_health()
                self.notifier.beat()
        finally:
            with self._lock:
                self._ticking = False
        if self._tick_error is not None:
            raise self._tick_error

    def _on_tick(self, held: HeldForce, clock: FakeClock, payload: bytes) -> None:
        """One lockstep update from a Tick's payload (on the transport's tick thread)."""
        try:
            tick = decode(payload, Tick)
        except MessageError:
            with self._lock:
                self.dropped["tick"] += 1
            return
        force = tick.forces.get(self.robot_id)
        if force is None:
            return
        with self._lock:
            if not self._ticking:
                return
            try:
                held.value = np.array(force, dtype=np.float64)
                clock.set(tick.step * self.scenario.dt)
                self._update(tick.step, self.driver.read(), None)
                self._maybe_health()
            except Exception as exc:  # ends the loop as it would on the loop's own thread
                self._tick_error = exc
                self._ticking = False
                self.stop_event.set()
