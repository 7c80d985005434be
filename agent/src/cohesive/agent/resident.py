"""A resident agent (``cohesive agent --config robot.toml``): it stays on its robot between trials
and takes each trial from the operator as an offer.

Idle, it holds the robot at rest and reads its sensors every ``IDLE_PERIOD``, so a fault is
reported (on its info queryable and its log) while no trial runs. An offer (``TrialOffer``) is
checked against the robot's own limits (``cohesive.agent.offers``) and answered; an accepted one
re-homes the robot and runs the trial in an ``AgentLoop`` on this thread, with the same law code
as every agent, into a black-box log of its own (``cohesive.agent.blackbox``). The trial ends at
a stop command, once its duration from the opening goal is over, when its opening goal never
comes, or when the twin or the operator (its token of the trial, ``keys.trial_operator``) goes,
by the network or not: a robot whose law needs the twin's force, or that runs in lockstep, stops
then; a hardware robot without coupling finishes the transport unless its config says
``on_network_loss = "stop"``. Then the robot stops and the agent is idle again, still present.

Its loop pings systemd's watchdog (``cohesive.agent.service``) idle as in a trial, so a hung
loop is caught either way. Threading: ``run`` and every trial run on the caller's thread. Zenoh
callbacks only queue an offer, answer a busy one, or set events; ``describe`` only reads.
"""

from __future__ import annotations

import contextlib
import queue
import sys
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import TextIO

import zenoh

from cohesive.agent.blackbox import BlackBox
from cohesive.agent.clock import FakeClock, MonotonicClock
from cohesive.agent.drivers import Coupled, Driver, HeldForce, SimDriver
from cohesive.agent.loop import AgentLoop
from cohesive.agent.offers import Accepted, check_offer
from cohesive.agent.presence import own_info
from cohesive.agent.sensing import QueriedForce
from cohesive.agent.serial_driver import SerialDriver
from cohesive.agent.service import Notifier
from cohesive.agent.transport import Inbound, ZenohTransport
from cohesive.protocols import keys
from cohesive.protocols.errors import UserError
from cohesive.protocols.messages import (
    MessageError,
    OfferReply,
    RobotInfo,
    RobotPhase,
    TrialOffer,
    decode,
    encode,
)
from cohesive.protocols.robot_config import RobotConfig

IDLE_PERIOD = 0.03
"""Seconds between sensor readings while idle."""
SENSE_TIMEOUT = 0.5
"""A soft robot waits this fraction of δt for its force (as ``cohesive agent``)."""
OPENING_TIMEOUT = 90.0
"""Seconds after accepting an offer within which the trial's opening goal must come."""
MARGIN = 5.0
"""Seconds a trial may run past its duration before the robot ends it itself; the operator's
stop normally comes first."""
FAULT_READS = 10
"""Fresh readings, IDLE_PERIOD apart, a robot in a fault at an offer takes before it refuses the
trial: a report that came late on a loaded computer clears at the next one."""


@dataclass
class _Trial:
    """The trial under way."""

    offer: TrialOffer
    loop: AgentLoop
    needs_network: bool
    """Whether the law needs the twin's force (a soft robot, coupling, lockstep)."""
    seen: set[str] = field(default_factory=set)
    """Of "twin" and "operator", those whose tokens have been seen during the trial."""
    ended_by: str = ""
    """Why the trial ended other than by its stop or duration."""


class ResidentAgent:
    """One robot's resident agent on an open session. ``driver`` is the hardware robot's
    connected driver (None for a soft robot, whose ideal actuator each trial makes afresh)."""

    def __init__(
        self,
        config: RobotConfig,
        session: zenoh.Session,
        fleet: str,
        driver: Driver | None,
        dropped: Counter[str],
        notifier: Notifier | None = None,
        black_box: Callable[[str], BlackBox | None] = lambda clock: None,
        axes: int = 3,
        log: TextIO = sys.stderr,
    ) -> None:
        self.config = config
        self._session = session
        self._fleet = fleet
        self._driver = driver
        self._dropped = dropped
        self._notifier = notifier or Notifier()
        self._black_box = black_box
        """Opens the black-box log of one trial for its clock (None: no log)."""
        self._axes = axes
        self._log = log
        self._clock = MonotonicClock()
        self._offers: queue.SimpleQueue[Inbound] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._trial: _Trial | None = None
        self._idle_fault = ""
        self._sensed_at = 0.0
        self.trials = 0
        """Trials run so far."""

    # --- what it says of itself (Zenoh's callback threads) --------------------------------

    def describe(self) -> RobotInfo:
        """This robot's info now; only reads."""
        trial = self._trial
        state: RobotPhase = "idle"
        fault, health, sensed = self._idle_fault, None, self._sensed_at
        if trial is not None:
            loop = trial.loop
            fault = loop.fault or loop.halted
            state = "running" if loop.running else "ready"
            health, sensed = loop.last_health, loop.last_reading
        config = self.config
        return own_info(
            robot=config.id,
            driver=config.driver,
            port=config.port,
            axes=self._axes,
            max_speed=config.max_speed,
            envelope=(config.envelope.lower, config.envelope.upper),
            resident=True,
            state="fault" if fault else state,
            trial="" if trial is None else trial.offer.trial,
            fault=fault,
            health=health,
            sensed_at=sensed,
            now=self._clock.now(),
        )

    def _on_offer(self, query: zenoh.Query) -> None:
        trial = self._trial
        if trial is None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            self._offers.put(Inbound(payload, query))
            return
        self._answer(query, f"busy: in trial {trial.offer.trial} until it ends")

    def _answer(
        self,
        query: zenoh.Query,
        reason: str,
        differences: dict[str, str] | None = None,
        carries_on: bool = False,
    ) -> None:
        reply = OfferReply(
            robot=self.config.id,
            accepted=not reason,
            reason=reason,
            differences=differences or {},
            carries_on=carries_on,
        )
        query.reply(keys.robot_offer(self._fleet, self.config.id), encode(reply))
        query.drop()  # type: ignore[no-untyped-call]

    def _on_twin(self, sample: zenoh.Sample) -> None:
        """The twin's token came or went."""
        trial = self._trial
        if trial is not None:
            self._presence(trial, "twin", sample.kind == zenoh.SampleKind.PUT)

    def _on_operator(self, trial: _Trial, sample: zenoh.Sample) -> None:
        """The token of the trial's operator came or went."""
        self._presence(trial, "operator", sample.kind == zenoh.SampleKind.PUT)

    def _presence(self, trial: _Trial, who: str, came: bool) -> None:
        """The twin or the operator came (``came``) or went: a trial whose twin or operator
        goes, once seen, has lost it or the network."""
        if came:
            trial.seen.add(who)
            return
        if who not in trial.seen or self._trial is not trial:
            return
        if trial.needs_network:
            trial.ended_by = f"the {who} left (the trial ended, or the operator or network is lost)"
        elif self.config.on_network_loss == "stop":
            trial.ended_by = f'the {who} left (operator or network lost); on_network_loss = "stop"'
        else:
            return  # finish the transport: the law needs no network
        trial.loop.stop()

    # --- the caller's thread ------------------------------------------------------------

    def stop(self) -> None:
        """End the trial under way, if any, and ``run`` (any thread)."""
        self._stop.set()
        trial = self._trial
        if trial is not None:
            trial.loop.stop()

    def run(self) -> None:
        """Idle, taking offers, until ``stop``."""
        offer_key = keys.robot_offer(self._fleet, self.config.id)
        entities: list[zenoh.Queryable[None] | zenoh.Subscriber[None]] = [
            self._session.declare_queryable(offer_key, self._on_offer),
            self._session.liveliness().declare_subscriber(
                keys.twin(self._fleet, "alive"), self._on_twin
            ),
        ]
        try:
            while not self._stop.is_set():
                self._idle_read()
                self._notifier.beat()
                try:
                    item = self._offers.get(timeout=IDLE_PERIOD)
                except queue.Empty:
                    continue
                self._take(item)
        finally:
            for entity in entities:
                entity.undeclare()  # type: ignore[no-untyped-call]

    def _idle_read(self) -> None:
        """Read the robot at rest; say when its fault changes."""
        if self._driver is None:
            return
        reading = self._driver.read()
        self._sensed_at = reading.time
        if reading.fault != self._idle_fault:
            self._say(f"fault: {reading.fault}" if reading.fault else "fault cleared")
            self._idle_fault = reading.fault

    def _take(self, item: Inbound) -> None:
        """Answer one offer, and run its trial when accepted."""
        try:
            offer = decode(item.payload, TrialOffer)
        except MessageError as exc:
            self._dropped["offer"] += 1
            self._answer(item.query, str(exc))
            return
        capabilities = self._driver.capabilities if isinstance(self._driver, SerialDriver) else None
        verdict = check_offer(offer, self.config, capabilities)
        if isinstance(verdict, str):
            self._say(f"refused trial {offer.trial}: {verdict}")
            self._answer(item.query, verdict)
            return
        for _ in range(FAULT_READS):  # a fault that clears by itself (a late report) is no fault
            self._idle_read()
            if not self._idle_fault or self._stop.wait(IDLE_PERIOD):
                break
        if self._idle_fault:
            self._answer(item.query, f"the robot is in a fault: {self._idle_fault}")
            return
        self._run_trial(offer, verdict, item.query)

    def _run_trial(self, offer: TrialOffer, accepted: Accepted, query: zenoh.Query) -> None:
        """Run one accepted trial to its end; the robot is then at rest."""
        robot_id, config = self.config.id, self.config
        lockstep = offer.clock == "lockstep"
        scenario = accepted.scenario
        clock = FakeClock() if lockstep else self._clock
        held = HeldForce() if lockstep else None
        timeout = SENSE_TIMEOUT * scenario.dt
        driver: Driver
        if self._driver is None:
            forces = held or QueriedForce(
                self._session, self._fleet, robot_id, timeout, self._dropped
            )
            driver = SimDriver(clock, forces, config.max_speed)
        else:
            try:
                self._driver.rehome()
            except Exception as exc:
                self._answer(query, f"could not re-home the robot: {exc}")
                return
            driver = self._driver
            if offer.coupling:
                coupling = QueriedForce(
                    self._session, self._fleet, robot_id, timeout, self._dropped, "coupling"
                )
                driver = Coupled(driver, coupling)
        try:
            box = self._black_box(offer.clock)
        except UserError as exc:
            self._answer(query, f"could not open its black-box log: {exc}")
            return
        with (
            box or contextlib.nullcontext(),
            ZenohTransport(self._session, self._fleet, robot_id, lockstep) as network,
        ):
            transport = box.tee(network, clock) if box else network
            if box is not None:
                box.scenario(f"trial {offer.trial}", offer.scenario)
            loop = AgentLoop(
                scenario,
                robot_id,
                accepted.law,
                accepted.lambdas,
                driver,
                clock,
                transport,
                held,
                self._dropped,
                self._notifier,
            )
            loop.timing = box.timing if box else None
            loop.end_on_stop = True
            loop.until = round((offer.duration + MARGIN) / scenario.dt)
            needs_network = lockstep or self._driver is None or offer.coupling
            trial = self._trial = _Trial(offer, loop, needs_network)
            opening = threading.Timer(OPENING_TIMEOUT, self._no_opening, args=(trial,))
            opening.daemon = True
            opening.start()
            operator = self._session.liveliness().declare_subscriber(
                keys.trial_operator(self._fleet, offer.trial),
                partial(self._on_operator, trial),
                history=True,
            )
            carries_on = not needs_network and self.config.on_network_loss == "finish"
            self._answer(query, "", accepted.differences, carries_on)
            self._say(f"trial {offer.trial} accepted ({offer.clock}, {accepted.law.kind})")
            try:
                if lockstep:
                    loop.run_lockstep()
                else:
                    loop.run_realtime()
            finally:
                opening.cancel()
                operator.undeclare()  # type: ignore[no-untyped-call]
                driver.stop()
                self._trial = None
                self.trials += 1
        ended = trial.ended_by or (
            "stopped by the operator" if loop.stopped else "its time is over"
        )
        self._say(f"trial {offer.trial} over ({ended}); idle")

    def _no_opening(self, trial: _Trial) -> None:
        """The opening goal did not come in time: the operator is gone (a timer's thread)."""
        if not trial.loop.opened:
            trial.ended_by = f"no opening goal within {OPENING_TIMEOUT:g} s"
            trial.loop.stop()

    def _say(self, line: str) -> None:
        print(f"cohesive agent: {self.config.id}: {line}", file=self._log, flush=True)
