"""``cohesive up``: one trial on this machine. It hosts the Zenoh router, starts the hardware
emulator when robots are emulated, one agent process per listed robot (hardware robots with the
serial driver) and the twin, sends the goal and start, watches the network state, and computes
the trial's metrics from the snapshots it observed.

Children are started with ``subprocess`` (never fork after a Zenoh session is open), each with
its own log file; every exit path ends them: SIGTERM first, SIGKILL after a grace period.
Each child holds the launcher's lifeline (``cohesive.agent.process``), so a launcher that dies
without an exit path, by SIGKILL, still takes its children with it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

import numpy as np
import zenoh

from cohesive.agent.presence import LOOKUP_TIMEOUT, present, who
from cohesive.agent.process import lifeline_popen
from cohesive.agent.scheduling import rt_priority_argv, rt_priority_for_new_threads
from cohesive.agent.validation import STOPPED
from cohesive.cli import EXIT_USER_ERROR
from cohesive.protocols import keys
from cohesive.protocols.errors import UserError
from cohesive.protocols.messages import (
    Command,
    Health,
    Message,
    MessageError,
    Snapshot,
    TwinStatus,
    decode,
)
from cohesive.protocols.scenario import Scenario
from cohesive.protocols.session import NetworkOptions, open_session
from cohesive.protocols.snapshots import snapshot_arrays
from cohesive.twin import invitations, operator
from cohesive.twin.metrics import TrialMetrics, observed_metrics
from cohesive.twin.runtime import STOPPED_BY_OPERATOR, LostRobotsError
from cohesive.twin.security.acl import router_settings

M = TypeVar("M", bound=Message)

EMULATOR_READY = "ready"
"""The line ``cohesive emulate`` prints once its ports are up."""
RECORDER_READY = "cohesive record: recording"
"""How ``cohesive record`` starts the line it prints once subscribed."""
VIEWER_READY = "cohesive view: serving"
"""How ``cohesive view`` starts the line with its URL."""
VIEWER_MISTAKE = 2
"""The exit code of ``cohesive view`` for a user's mistake (its port taken, say)."""
STARTUP_TIMEOUT = 30.0
"""Seconds for every child to come up (16 agents importing numpy on 2 cores take a while)."""
GRACE = 5.0
"""Seconds a child gets to exit after SIGTERM before SIGKILL."""
WARMUP = 1.0
"""Real time: seconds the robots run at rest before the goal, so start-up stalls are over."""
VERDICT_WAIT = 1.0
"""Seconds to wait for the twin to say why a trial failed before saying it ourselves."""
HEALTH_SILENCE = 2.5
"""Real time: a robot whose health (sent once a second) has not come for this long [s] of the
launcher's awake time (``Observed.awake``) is lost, as when its token goes: a router does not
always see a partitioned client's lease run out (in the lab, two robots of four kept their
tokens until their cables were back)."""
AWAKE_STEP = 0.5
"""The most awake time [s] one look at the fleet adds: a longer gap since the last look (every
50 ms while a trial runs) was a stall of this process or of its host, which held back the
robots' health too, and so loses no robot."""
LOSS_GATHER = 4.0
"""The longest the launcher waits, once it sees a robot lost, for the others a partition takes
with it: until each is lost or has sent its health (once a second) since [s]; a robot that is
silent for HEALTH_SILENCE is lost."""


class LaunchError(RuntimeError):
    """The trial failed; the message says which robot or process and why."""


class RefusedError(LaunchError):
    """An agent refused the trial (it exited with code 2: its port, or its robot's firmware
    does not fit); the message is its own line."""


class TrialStoppedError(LaunchError):
    """The trial ended early, by a stop command or a signal to the twin; ``metrics`` cover the
    steps done until then (None when it stopped before its first measured step)."""

    def __init__(self, reason: str, metrics: TrialMetrics | None, planned: int) -> None:
        super().__init__(reason)
        self.reason = reason
        self.metrics = metrics
        self.planned = planned
        """The steps the trial was to run."""


class LostContactError(TrialStoppedError):
    """The network to robots that finish the trial by themselves went: the trial goes on on the
    robots, and their own logs hold it; ``metrics`` cover the steps seen until then."""

    def __init__(self, lost: list[str], metrics: TrialMetrics | None, planned: int) -> None:
        super().__init__(
            f"lost contact with {', '.join(lost)}: they finish the trial by themselves "
            "(hardware, no coupling), and their own logs hold it (cohesive report --robot-logs)",
            metrics,
            planned,
        )
        self.lost = lost


@dataclass
class Observed:
    """What the launcher heard, filled by Zenoh callbacks (append only, under ``lock``)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    snapshots: dict[int, Snapshot] = field(default_factory=dict)
    health: dict[str, Health] = field(default_factory=dict)
    heard: dict[str, float] = field(default_factory=dict)
    """Robot id → when its latest health report came [s, monotonic]."""
    awake: float = 0.0
    """The launcher's awake time [s]: real time while it looks at the fleet, a gap of more
    than AWAKE_STEP between two looks counted as AWAKE_STEP (``look``)."""
    looked: float | None = None
    """When the launcher last looked [s, monotonic]."""
    heard_awake: dict[str, float] = field(default_factory=dict)
    """Robot id → the awake time when its latest health report came [s]."""
    jitter_p99_ms: float = 0.0
    sensing_age_p99_ms: float = 0.0
    status: TwinStatus | None = None
    alive: set[str] = field(default_factory=set)
    lost: list[str] = field(default_factory=list)
    dropped: int = 0
    measuring: bool = False
    """Set once the goal is out: timing figures count from then on."""
    changed: threading.Event = field(default_factory=threading.Event)


def look(observed: Observed, now: float) -> list[str]:
    """Advance ``observed``'s awake time to ``now`` [s, monotonic]; the robots whose health has
    not come for HEALTH_SILENCE of it. The caller holds ``observed.lock``."""
    if observed.looked is not None:
        observed.awake += min(now - observed.looked, AWAKE_STEP)
    observed.looked = now
    return [rid for rid, at in observed.heard_awake.items() if observed.awake - at > HEALTH_SILENCE]


@dataclass(frozen=True)
class Viewing:
    """The live viewer of a trial (``cohesive view``)."""

    port: int | None = None
    """Its HTTP port (0: any free one); None: the viewer's default (8080 or the next free)."""
    exit_with_trial: bool = False
    """End it with the trial; else ``close`` leaves it open for ``hold_viewer``."""


@dataclass(frozen=True)
class Plan:
    """What to launch."""

    scenario_path: str
    scenario: Scenario
    agents: list[str]
    clock: str
    law: str
    duration: float
    serial: dict[str, str] = field(default_factory=dict)
    """Hardware robots on real ports: robot id → port URL."""
    emulate: list[str] = field(default_factory=list)
    """Hardware robots the emulator plays."""
    seed: int | None = None
    """The emulator's noise seed."""
    rig: str | None = None
    """The emulator's rig file."""
    firmware: str = "python"
    """The emulator's MCU code: "python" (the model) or "c" (the reference firmware)."""
    record: str | None = None
    """An MCAP file to record the whole trial into."""
    robot_logs: str | None = None
    """The folder of the agents' black-box logs; None: they keep none."""
    view: Viewing | None = None
    """Watch the trial live in the browser; None: no viewer."""
    rt_priority: int | None = None
    """SCHED_FIFO priority of the agents, the twin and the emulator; None: the normal
    scheduler."""
    resident: list[str] = field(default_factory=list)
    """Robots whose resident agents (``cohesive agent --config``) are invited to the trial."""
    resident_all: bool = False
    """Invite every resident agent on the fleet whose robot the scenario names (``--resident
    all``): ``resident`` is filled when the trial starts."""
    resident_hardware: list[str] = field(default_factory=list)
    """The resident robots that say they drive hardware (found when the trial starts)."""

    @property
    def hardware(self) -> list[str]:
        """Robots with hardware (emulated, real or resident), in scenario order."""
        hardware = {*self.serial, *self.emulate, *self.resident_hardware}
        return [r for r in self.scenario.robot_ids if r in hardware]

    @property
    def spawned(self) -> list[str]:
        """Robots whose agents the launcher starts itself."""
        return [r for r in self.agents if r not in self.resident]

    def coupled(self, robot_id: str) -> bool:
        """Whether a hardware robot has a spring to a robot without hardware."""
        hardware = set(self.hardware)
        for spring in self.scenario.springs:
            if robot_id in spring.between:
                other = spring.between[1] if spring.between[0] == robot_id else spring.between[0]
                if other not in hardware:
                    return True
        return False


class Child:
    """A child process with its log file; it ends with this process (``lifeline_popen``).
    ``ready``: it says a ready line (``say_ready``) on a pipe that ``wait_for_line`` reads."""

    def __init__(self, name: str, argv: list[str], logs: Path, ready: bool = False) -> None:
        self.name = name
        self.log = logs / f"{name}.log"
        self.ready: int | None = None
        """The read end of the child's ready pipe, until ``wait_for_line`` closes it."""
        write_end = None
        if ready:
            self.ready, write_end = os.pipe()
        handle = self.log.open("wb")
        try:
            self.process = subprocess.Popen(
                argv,
                stdin=subprocess.DEVNULL,
                stdout=handle,
                stderr=subprocess.STDOUT,
                **lifeline_popen(write_end),
            )
        finally:
            handle.close()
            if write_end is not None:
                os.close(write_end)

    def tail(self, lines: int = 5) -> str:
        """The last lines the child printed."""
        text = self.log.read_text(encoding="utf-8", errors="replace").strip().splitlines()
        return " | ".join(text[-lines:])

    def end(self) -> None:
        """SIGTERM, then SIGKILL after the grace period; always reaps."""
        if self.process.poll() is None:
            self.process.terminate()
            self.process.send_signal(signal.SIGCONT)
            try:
                self.process.wait(GRACE)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


def wait_for_line(child: Child, ready: str) -> str:
    """What follows ``ready`` in the line ``child`` says it is ready with (``say_ready``), when
    the line is ``ready`` or starts with it and a space, waiting up to STARTUP_TIMEOUT on its
    ready pipe; LaunchError when the child exits, or closes the pipe, first, or the time runs
    out."""
    assert child.ready is not None, "a Child started with ready=True"
    deadline = time.monotonic() + STARTUP_TIMEOUT
    said = b""
    try:
        while b"\n" not in said:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([child.ready], [], [], left)[0]:
                raise LaunchError(
                    f"timed out after {STARTUP_TIMEOUT:g} s waiting for the {child.name}"
                )
            chunk = os.read(child.ready, 4096)
            if not chunk:
                code = child.process.wait(GRACE) if child.process.poll() is None else None
                code = child.process.returncode if code is None else code
                raise LaunchError(f"the {child.name} exited (code {code}): {child.tail()}")
            said += chunk
    finally:
        os.close(child.ready)
        child.ready = None
    line = said.decode("utf-8", errors="replace").split("\n")[0]
    if f"{line} ".startswith(f"{ready} "):
        return line.removeprefix(ready).strip()
    raise LaunchError(f"the {child.name} said {line!r}, not {ready!r}")


def start_viewer(argv: list[str], logs: Path, flag: str) -> tuple[Child, str]:
    """Start ``cohesive view`` (``argv``) and wait for its URL. A mistake the viewer reports
    (exit code VIEWER_MISTAKE: its port taken, say) is a UserError naming ``flag``; any other
    failure a LaunchError. The viewer is ended when it does not come up."""
    child = Child("viewer", argv, logs, ready=True)
    try:
        return child, wait_for_line(child, VIEWER_READY)
    except LaunchError:
        child.end()
        if child.process.returncode == VIEWER_MISTAKE:
            said = child.tail(1).removeprefix("cohesive view: error: ").removeprefix("--port: ")
            raise UserError(f"{flag}: {said}") from None
        raise


def hold_open(viewer: Child, url: str, announce: Callable[[str], None]) -> None:
    """Leave the viewer open after the trial: say so, and return once it exits or at Ctrl-C
    (SIGTERM too, inside ``interrupt_on_sigterm``). The caller ends it."""
    if viewer.process.poll() is None:
        announce(f"viewer: still open at {url} (Ctrl-C to close the viewer)")
        with contextlib.suppress(KeyboardInterrupt):
            viewer.process.wait()


def _command_argv(command: str, plan: Plan, network: list[str]) -> list[str]:
    argv = [sys.executable, "-m", "cohesive.cli", command, plan.scenario_path]
    argv += ["--clock", plan.clock, "--law", plan.law, *network]
    return [*argv, "--opening-goal", *rt_priority_argv(plan.rt_priority)]


def _offered_duration(plan: Plan) -> float:
    """How long a resident robot is asked to run from the opening goal [s]: the trial, and in
    real time the launcher's own wait for the twin's verdict and for the last snapshot."""
    return plan.duration + (VERDICT_WAIT + GRACE if plan.clock == "realtime" else 0.0)


class Launcher:
    """Runs one trial. ``run`` returns the metrics; ``close`` ends everything."""

    def __init__(
        self,
        plan: Plan,
        options: NetworkOptions,
        progress: Callable[[str], None],
        router: str | None = None,
        announce: Callable[[str], None] = lambda line: None,
    ) -> None:
        """``router``: the endpoint of a router to join as a client (a demo hosts one for
        several trials); by default the launcher hosts the router itself. ``announce`` gets
        lines the user must see at once, such as the viewer's URL."""
        self.plan = plan
        self.fleet = options.fleet
        self.announce = announce
        self._mode: Literal["router", "client"] = "router" if router is None else "client"
        if router is None:
            self.options = options.for_router()
            self.endpoint = self.options.listening[0]
        else:
            self.options = options.joining(router, "operator")
            self.endpoint = router
        self._network = options.child_argv(self.endpoint)
        """The network flags of every process the launcher starts."""
        self.progress = progress
        self.observed = Observed()
        self.children: list[Child] = []
        self._logs = tempfile.TemporaryDirectory(prefix="cohesive-up-")
        self._session: zenoh.Session | None = None
        self._entities: list[Any] = []
        self._recorder_summary = ""
        self._planned = 0
        """Steps the trial is to run, once ``run`` has begun."""
        self._began = False
        """Whether a robot may run this trial (an offer went out, or an agent started): only
        then does ``close`` stop the fleet, never a trial it found running."""
        self._viewer: Child | None = None
        self._viewer_url = ""
        self._carry_on: list[str] = []
        """Invited robots that finish the trial by themselves if the network goes."""
        self._left_alone = False
        """Whether the trial went on without the launcher on robots it lost: ``close`` then
        sends them no stop."""

    # --- network observation ------------------------------------------------------------

    def _open(self) -> zenoh.Session:
        settings = router_settings(self.options) if self._mode == "router" else {}
        with rt_priority_for_new_threads(self.plan.rt_priority):  # the router's threads
            session = open_session(self.options, self._mode, settings)
        self._session = session
        # Before the presence subscriber: with it declared, a liveliness query right after
        # opening is answered from the session's own, still empty, view of the tokens.
        self._refuse_uninvited(session)
        fleet = self.fleet
        self._entities = [
            session.declare_subscriber(keys.twin(fleet, "snapshot"), self._on_snapshot),
            session.declare_subscriber(keys.twin(fleet, "status"), self._on_status),
            session.declare_subscriber(keys.every_robot(fleet, "health"), self._on_health),
            session.liveliness().declare_subscriber(
                keys.every_robot(fleet, "alive"), self._on_alive, history=True
            ),
        ]
        return session

    def _decoded(self, sample: zenoh.Sample, kind: type[M]) -> M | None:
        """The sample as ``kind``, or None after counting it as dropped."""
        try:
            message = decode(sample.payload.to_bytes(), kind)
            if isinstance(message, Snapshot):
                snapshot_arrays(message, len(self.plan.scenario.robots))
        except MessageError:
            with self.observed.lock:
                self.observed.dropped += 1
            return None
        return message

    def _on_snapshot(self, sample: zenoh.Sample) -> None:
        if (snapshot := self._decoded(sample, Snapshot)) is not None:
            with self.observed.lock:
                self.observed.snapshots[snapshot.step] = snapshot

    def _on_status(self, sample: zenoh.Sample) -> None:
        if (status := self._decoded(sample, TwinStatus)) is not None:
            with self.observed.lock:
                self.observed.status = status
            self.observed.changed.set()

    def _on_health(self, sample: zenoh.Sample) -> None:
        if (health := self._decoded(sample, Health)) is None:
            return
        with self.observed.lock:
            self.observed.heard[health.robot] = time.monotonic()
            self.observed.heard_awake[health.robot] = self.observed.awake
            self.observed.health[health.robot] = health
            if self.observed.measuring:
                self.observed.jitter_p99_ms = max(self.observed.jitter_p99_ms, health.jitter_p99_ms)
                self.observed.sensing_age_p99_ms = max(
                    self.observed.sensing_age_p99_ms, health.sensing_age_p99_ms
                )

    def _on_alive(self, sample: zenoh.Sample) -> None:
        robot_id = keys.robot_of(str(sample.key_expr))
        if robot_id is None:
            return
        with self.observed.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.observed.alive.add(robot_id)
            else:
                self.observed.alive.discard(robot_id)
                self.observed.lost.append(robot_id)
        self.observed.changed.set()

    # --- the trial ----------------------------------------------------------------------

    def _agent_said(self, timeout: float) -> LaunchError | None:
        """The error of an agent that ended itself saying why (its firmware does not fit: a
        RefusedError; its microcontroller restarted mid-trial), waiting up to ``timeout`` s for
        one that is leaving; None if none. It says why the robot left, which the twin cannot."""
        deadline = time.monotonic() + timeout
        agents = [c for c in self.children if c.name in self.plan.agents]
        while True:
            for child in agents:
                code = child.process.poll()
                if code and (said := child.tail(1)).startswith("cohesive agent: error: "):
                    line = f"robot {child.name}: its agent process exited (code {code}): {said}"
                    return RefusedError(line) if code == EXIT_USER_ERROR else LaunchError(line)
            with self.observed.lock:
                leaving = any(rid in self.observed.lost for rid in self.plan.agents)
            if not leaving or time.monotonic() >= deadline:
                return None
            time.sleep(0.02)  # polling the exit, bounded by the deadline

    def _exited_child(self) -> str:
        """What a child but the twin that exited said, or "" while they all run."""
        for child in self.children:
            code = child.process.poll()
            if code is not None and child.name in ("emulator", "recorder", "viewer"):
                return f"the {child.name} exited (code {code}): {child.tail()}"
            if code is not None and child.name != "twin":
                said = child.tail(1)
                return f"robot {child.name}: its agent process exited (code {code})" + (
                    f": {said}" if said else ""
                )
        return ""

    def _check_children(self) -> None:
        """LaunchError when an agent died or vanished; the twin's own verdict is preferred."""
        problem = self._exited_child()
        with self.observed.lock:
            lost = [rid for rid in self.observed.lost if rid in self.plan.agents]
        if lost and not problem:
            problem = str(LostRobotsError(lost))
        if problem:
            if own := self._agent_said(VERDICT_WAIT):
                raise own
            raise LaunchError(self._twin_verdict(VERDICT_WAIT) or problem)

    def _twin_verdict(self, timeout: float) -> str:
        """The twin's reason for failing, waiting up to ``timeout`` s for it; "" if none."""
        status = self._status_reaching(("failed",), timeout, while_running=True)
        return "" if status is None else f"the twin stopped the trial: {status.reason}"

    def _status_reaching(
        self, phases: tuple[str, ...], timeout: float, while_running: bool = False
    ) -> TwinStatus | None:
        """The twin's status once it reaches one of ``phases`` within ``timeout`` [s] (a twin
        that exited may have said it last, on its way still); None if it does not, or, with
        ``while_running``, once the twin exited without it."""
        deadline = time.monotonic() + timeout
        while True:
            with self.observed.lock:
                status = self.observed.status
            if status is not None and status.phase in phases:
                return status
            exited = while_running and self.children[-1].process.poll() is not None
            if time.monotonic() >= deadline or exited:
                return None
            self.observed.changed.wait(0.02)
            self.observed.changed.clear()

    def _wait(self, ready: Callable[[], str | None], what: str, timeout: float) -> None:
        """Wait for ``ready`` to return "" (done); a string is a failure to raise."""
        deadline = time.monotonic() + timeout
        while True:
            problem = ready()
            if problem == "":
                return
            if problem:
                raise LaunchError(problem)
            self._raise_if_stopped(0, 0)
            self._check_children()
            if time.monotonic() > deadline:
                raise LaunchError(f"timed out after {timeout:g} s waiting for {what}")
            self.observed.changed.wait(0.05)
            self.observed.changed.clear()

    def _agents_up(self) -> str | None:
        with self.observed.lock:
            return "" if set(self.plan.agents) <= self.observed.alive else None

    def _twin_phase(self, *phases: str) -> Callable[[], str | None]:
        def check() -> str | None:
            twin = self.children[-1]
            with self.observed.lock:
                status = self.observed.status
            if status is not None and status.phase == "failed":
                return f"the twin failed: {status.reason}"
            if status is not None and status.phase in phases:
                return ""
            code = twin.process.poll()
            if code is None:
                return None
            if code == 0 and self._status_reaching(phases, VERDICT_WAIT) is not None:
                return ""
            return f"the twin exited (code {code}): {twin.tail()}"

        return check

    def _command(self, session: zenoh.Session, command: Command) -> None:
        replies = operator.send(session, self.fleet, command)
        refused = [r for r in replies if not r.accepted]
        if any(STOPPED in r.reason for r in refused):
            raise TrialStoppedError(STOPPED_BY_OPERATOR, None, self._planned)
        if refused:
            raise LaunchError(f"{refused[0].robot} refused {command.kind}: {refused[0].reason}")
        answered = {r.robot for r in replies}
        missing = [rid for rid in self.plan.scenario.robot_ids if rid not in answered]
        if missing or "twin" not in answered:
            raise LaunchError(f"no reply to {command.kind} from {', '.join(missing) or 'the twin'}")

    def run(self) -> TrialMetrics:
        """Launch, run and observe the trial; LaunchError names what went wrong.

        Lockstep sends the goal before the first step, as the simulator starts. Real time
        starts every robot at rest, lets the processes settle for ``WARMUP`` seconds, then sends
        the goal; the metrics cover ``duration`` from the goal on.
        """
        session = self._open()
        if self.plan.resident:
            try:
                self.plan = invitations.discover(session, self.fleet, self.plan, self.progress)
            except invitations.InvitationError as exc:
                raise LaunchError(str(exc)) from None
        logs = Path(self._logs.name)
        plan = self.plan
        dt = plan.scenario.dt
        steps = self._planned = max(1, round(plan.duration / dt))
        realtime = plan.clock == "realtime"
        if plan.record:
            self._start_recorder(logs, plan.record)
        if plan.view is not None:
            self._start_viewer(logs, plan.view.port)
        ports = dict(plan.serial)
        if plan.emulate:
            ports.update(self._start_emulator(logs))
        self._began = True
        if plan.resident:
            offer = invitations.trial_offer(plan, _offered_duration(plan))
            operator_key = keys.trial_operator(self.fleet, offer.trial)
            self._entities.append(session.liveliness().declare_token(operator_key))
            try:
                self._carry_on = invitations.invite(
                    session, self.fleet, plan, offer, self.progress, self.announce
                )
            except invitations.InvitationError as exc:
                raise LaunchError(str(exc)) from None
        for robot_id in plan.spawned:
            argv = [*_command_argv("agent", plan, self._network), "--robot", robot_id]
            argv += ["--log-dir", plan.robot_logs or "none"]
            if robot_id in ports:
                argv += ["--driver", "serial", "--port", ports[robot_id]]
                argv += ["--coupling"] if plan.coupled(robot_id) else []
            self.children.append(Child(robot_id, argv, logs))
        self.progress(f"starting {len(plan.spawned)} agents")
        self._wait(self._agents_up, "the agents' liveliness tokens", STARTUP_TIMEOUT)
        twin_duration = plan.duration + (VERDICT_WAIT if realtime else 0.0)  # from the goal
        twin_argv = _command_argv("twin", plan, self._network)
        twin_argv += ["--agents", ",".join(plan.agents) or "none", "--duration", str(twin_duration)]
        twin_argv += ["--hardware", ",".join(plan.hardware) or "none"]
        self.children.append(Child("twin", twin_argv, logs))
        self._wait(self._twin_phase("ready"), "the twin", STARTUP_TIMEOUT)
        goal = Command(kind="goal", goal=plan.scenario.trajectory.step, opening=True)
        first = 0
        if not realtime:
            self._command(session, goal)
        self._command(session, Command(kind="start"))
        if realtime:
            self.progress(f"warming up for {WARMUP:g} s")
            self._wait(
                self._snapshots_from(round(WARMUP / dt)),
                "the twin's snapshots",
                WARMUP + STARTUP_TIMEOUT,
            )
            with self.observed.lock:
                first = max(self.observed.snapshots) + 1
            self._command(session, goal)
        with self.observed.lock:
            self.observed.measuring = True
        self.progress(f"running {steps} steps ({plan.clock})")
        last = first + steps
        next_report = time.monotonic() + 1.0
        while True:
            if realtime and self._snapshots_from(last)() == "":
                break
            self._raise_if_stopped(first, steps)
            self._raise_if_lost(first, steps)
            status = self._twin_phase("done")()
            if status == "":
                break
            if status:
                raise self._agent_said(VERDICT_WAIT) or LaunchError(status)
            self._check_children()
            if time.monotonic() >= next_report:
                with self.observed.lock:
                    seen = max(self.observed.snapshots, default=0) - first
                self.progress(f"step {max(seen, 0)}/{steps}")
                next_report += 1.0
            self.observed.changed.wait(0.05)
            self.observed.changed.clear()
        # "done" and the last snapshot travel on different keys, in no guaranteed order.
        self._wait(self._snapshots_from(last), "the last snapshot", GRACE)
        if realtime:  # the twin runs out its margin and says "done": no stop ends a whole trial
            self._wait(self._twin_phase("done"), "the twin to finish", VERDICT_WAIT + GRACE)
        return self._metrics(first, steps)

    def _refuse_uninvited(self, session: zenoh.Session) -> None:
        """Invite, for ``--resident all``, every robot of the scenario present on the fleet;
        LaunchError when an agent of one of the scenario's robots is on the fleet and the
        trial did not invite it: the trial never adopts it."""
        plan = self.plan
        alive = keys.every_robot(self.fleet, "alive")
        found = [
            rid for rid in present(session, alive, LOOKUP_TIMEOUT) if rid in plan.scenario.robot_ids
        ]
        if plan.resident_all:
            if not found:
                raise LaunchError(
                    f"--resident all: no agent of the scenario's robots is on fleet {self.fleet!r}"
                )
            if both := [rid for rid in found if rid in plan.serial or rid in plan.emulate]:
                raise LaunchError(
                    f"--resident all: {', '.join(both)} is on the fleet and named by --serial "
                    "or --emulate too; a resident robot drives its own hardware"
                )
            resident = [rid for rid in plan.scenario.robot_ids if rid in found]
            agents = [rid for rid in plan.scenario.robot_ids if rid in plan.agents or rid in found]
            self.plan = dataclasses.replace(plan, resident=resident, agents=agents)
        for robot_id in found:
            if robot_id not in self.plan.resident:
                raise LaunchError(
                    f"robot {robot_id} is already on fleet {self.fleet!r} "
                    f"({who(session, self.fleet, robot_id)}), an agent this trial did not "
                    f"start: end it, or invite it with --resident {robot_id}"
                )

    def _raise_if_stopped(self, first: int, steps: int) -> None:
        """TrialStoppedError, with the metrics of the steps done, once the twin says "stopped"."""
        with self.observed.lock:
            status = self.observed.status
        if status is None or status.phase != "stopped":
            return
        raise TrialStoppedError(status.reason, self._metrics_so_far(first, steps), self._planned)

    def _metrics_so_far(self, first: int, steps: int) -> TrialMetrics | None:
        """The metrics of the steps from ``first`` seen without a gap, None before the first."""
        with self.observed.lock:
            seen = set(self.observed.snapshots)
        done = first
        while done + 1 in seen and done + 1 <= first + steps:
            done += 1
        return self._metrics(first, done - first) if done > first else None

    def _lost(self) -> list[str]:
        """The agents' robots lost so far, by their tokens, by the twin's failure or, in real
        time once the goal is out, by their silence (HEALTH_SILENCE), in scenario order."""
        now = time.monotonic()
        with self.observed.lock:
            lost = set(self.observed.lost)
            status = self.observed.status
            if self.observed.measuring and self.plan.clock == "realtime":
                lost.update(look(self.observed, now))
        if status is not None and status.phase == "failed":
            lost.update(status.lost)
        agents = set(self.plan.agents)
        return [rid for rid in self.plan.scenario.robot_ids if rid in lost and rid in agents]

    def _loss_known(self, since: float) -> bool:
        """Whether each of the trial's robots is lost or has sent its health since ``since``."""
        lost = set(self._lost())
        with self.observed.lock:
            heard = dict(self.observed.heard)
        return all(rid in lost or heard.get(rid, -math.inf) > since for rid in self.plan.agents)

    def _raise_if_lost(self, first: int, steps: int) -> None:
        """Once robots are lost, and each other robot is lost too or has been heard from since
        (at most LOSS_GATHER later): LostContactError when each lost robot finishes the trial
        by itself, else LaunchError naming those that stop for want of the network."""
        if not self._lost():
            return
        since = time.monotonic()
        while not self._loss_known(since) and time.monotonic() < since + LOSS_GATHER:
            self.observed.changed.wait(0.05)
            self.observed.changed.clear()
        if own := self._agent_said(0.0):
            raise own
        if exited := self._exited_child():
            raise LaunchError(exited)
        lost = self._lost()
        stopping = [rid for rid in lost if rid not in self._carry_on]
        if not stopping:
            self._left_alone = True
            raise LostContactError(lost, self._metrics_so_far(first, steps), self._planned)
        line = (
            f"lost contact with {', '.join(lost)}: {', '.join(stopping)} "
            + ("needs" if len(stopping) == 1 else "need")
            + " the network (the twin's force, coupling or the lockstep clock) and "
            + ("stops" if len(stopping) == 1 else "stop")
        )
        carrying = [rid for rid in lost if rid in self._carry_on]
        if carrying:
            line += f"; {', '.join(carrying)} " + (
                "finishes the trial by itself" if len(carrying) == 1 else "finish the trial"
            )
        raise LaunchError(line)

    def _start_emulator(self, logs: Path) -> dict[str, str]:
        """Start ``cohesive emulate`` for the emulated robots; their ports once it is ready."""
        plan = self.plan
        links = logs / "ports"
        argv = [sys.executable, "-m", "cohesive.cli", "emulate", plan.scenario_path]
        argv += ["--robots", ",".join(plan.emulate), "--links", str(links)]
        argv += [] if plan.seed is None else ["--seed", str(plan.seed)]
        argv += [] if plan.rig is None else ["--rig", plan.rig]
        argv += ["--firmware", plan.firmware]
        argv += rt_priority_argv(plan.rt_priority)
        self.progress(f"starting the emulator for {', '.join(plan.emulate)}")
        self._start_until("emulator", argv, logs, EMULATOR_READY)
        return {robot_id: str(links / robot_id) for robot_id in plan.emulate}

    def _start_recorder(self, logs: Path, path: str) -> None:
        """Start ``cohesive record`` into ``path``; returns once it is subscribed."""
        argv = [sys.executable, "-m", "cohesive.cli", "record", "--out", path]
        argv += ["--scenario", self.plan.scenario_path]
        argv += self._network
        self.progress(f"starting the recorder ({path})")
        self._start_until("recorder", argv, logs, RECORDER_READY)

    def _start_viewer(self, logs: Path, port: int | None) -> None:
        """Start ``cohesive view`` on the trial and announce its URL once it serves."""
        argv = [sys.executable, "-m", "cohesive.cli", "view"]
        argv += [] if port is None else ["--port", str(port)]
        argv += ["--scenario", self.plan.scenario_path]
        argv += self._network
        self.progress("starting the viewer")
        self._viewer, self._viewer_url = start_viewer(argv, logs, "--view")
        self.children.append(self._viewer)
        self.announce(f"viewer: {self._viewer_url}")

    def _keeps_viewer(self) -> bool:
        view = self.plan.view
        return self._viewer is not None and view is not None and not view.exit_with_trial

    def hold_viewer(self) -> None:
        """After ``close``: a viewer left open stays until it exits or Ctrl-C (``hold_open``);
        returns at once without one. ``end_viewer`` ends it."""
        if self._viewer is not None and self._keeps_viewer():
            hold_open(self._viewer, self._viewer_url, self.announce)

    def end_viewer(self) -> None:
        """End the viewer if it runs (every exit path)."""
        if self._viewer is not None:
            self._viewer.end()

    def _start_until(self, name: str, argv: list[str], logs: Path, ready: str) -> str:
        """Start a helper process, wait for its ``ready`` line, and return the rest of it."""
        child = Child(name, argv, logs, ready=True)
        self.children.append(child)
        return wait_for_line(child, ready)

    def recorder_summary(self) -> str:
        """What the recorder said when it finished ("" without a recorder); after ``close``."""
        return self._recorder_summary

    def _snapshots_from(self, step: int) -> Callable[[], str | None]:
        def seen() -> str | None:
            with self.observed.lock:
                return "" if step in self.observed.snapshots else None

        return seen

    def _metrics(self, first: int, steps: int) -> TrialMetrics:
        with self.observed.lock:
            snapshots = dict(self.observed.snapshots)
        window = range(first, first + steps + 1)
        missing = [m for m in window if m not in snapshots]
        if missing:
            raise LaunchError(
                f"{len(missing)} of {steps + 1} network snapshots were not received "
                f"(first missing: step {missing[0]})"
            )
        scenario = self.plan.scenario
        samples = []
        for m in window:
            arrays = snapshot_arrays(snapshots[m], len(scenario.robots))
            samples.append((m, snapshots[m].time, arrays.positions, arrays.forces))
        target = np.array(scenario.trajectory.step)
        return observed_metrics(target, scenario.dt, samples, self.plan.clock == "realtime")

    def dropped(self) -> dict[str, Any]:
        """Malformed messages dropped, by the launcher, the twin and each agent."""
        with self.observed.lock:
            counts: dict[str, Any] = {"launcher": self.observed.dropped}
            if self.observed.status is not None:
                counts["twin"] = dict(self.observed.status.dropped)
            for robot_id, health in self.observed.health.items():
                counts[robot_id] = dict(health.dropped)
        return counts

    def faults(self) -> dict[str, str]:
        """Robot id → the fault it last reported, for robots in a fault (an agent's in its
        health, a virtual robot's in the twin's status: one stopped by its position envelope
        stays so), in scenario order."""
        with self.observed.lock:
            faults = {
                rid: health.fault for rid, health in self.observed.health.items() if health.fault
            }
            if self.observed.status is not None:
                faults.update(self.observed.status.faults)
        return {rid: faults[rid] for rid in self.plan.scenario.robot_ids if rid in faults}

    def close(self) -> None:
        """Stop the robots, end every child but a viewer left open (``Viewing``) and close the
        router (every exit path)."""
        if self._session is not None and self._began and not self._left_alone:
            with contextlib.suppress(zenoh.ZError):
                operator.send(self._session, self.fleet, Command(kind="stop"))
        for child in reversed(self.children):
            if child is self._viewer and self._keeps_viewer():
                continue
            was_running = child.process.poll() is None
            child.end()
            if child.name == "recorder" and was_running:
                self._recorder_summary = child.tail(1)
        for entity in self._entities:
            entity.undeclare()
        if self._session is not None:
            self._session.close()  # type: ignore[no-untyped-call]
        self._logs.cleanup()
