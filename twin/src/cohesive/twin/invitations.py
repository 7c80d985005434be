"""Inviting resident agents (``cohesive agent --config``) to a trial, for ``cohesive up
--resident``: find each listed robot on the fleet, then offer it the trial.

A robot that does not answer, is busy, or refuses the offer stops the trial before it starts,
with one line naming the robot and the reason (``InvitationError``). Robots that accepted before
another refused are released by the launcher's closing stop. Called from the launcher's thread.
"""

from __future__ import annotations

import dataclasses
import re
import secrets
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import msgspec
import zenoh

from cohesive.agent.offers import scenario_digest
from cohesive.agent.presence import robot_info
from cohesive.protocols import keys
from cohesive.protocols.messages import MessageError, OfferReply, TrialOffer, decode, encode

if TYPE_CHECKING:
    from cohesive.twin.launcher import Plan

FIND_TIMEOUT = 2.0
"""Seconds a listed robot has to answer on its info queryable."""
OFFER_TIMEOUT = 10.0
"""Seconds a robot has to answer an offer (a hardware robot re-homes and tares first)."""


class InvitationError(RuntimeError):
    """A resident robot cannot take the trial: the message names it and says why."""


def discover(
    session: zenoh.Session, fleet: str, plan: Plan, progress: Callable[[str], None]
) -> Plan:
    """The plan with the resident robots' hardware filled in; InvitationError when one is
    missing, not resident or in a trial."""
    progress(f"finding resident agents {', '.join(plan.resident)}")
    hardware = []
    for robot_id in plan.resident:
        try:
            info = robot_info(session, fleet, robot_id, FIND_TIMEOUT)
        except LookupError:
            raise InvitationError(
                f"robot {robot_id}: no resident agent answered on the fleet within "
                f"{FIND_TIMEOUT:g} s (is `cohesive agent --config` running, on this fleet?)"
            ) from None
        except MessageError as exc:
            raise InvitationError(f"robot {robot_id}: its info is not understood ({exc})") from None
        if not info.resident:
            raise InvitationError(
                f"robot {robot_id}: its agent on host {info.host} (pid {info.pid}) runs one "
                "scenario, not resident (--config); it cannot be invited"
            )
        if info.trial:  # a robot idle in a fault answers the offer itself, reading it afresh
            raise InvitationError(
                f"robot {robot_id}: it is {info.state} in trial {info.trial}: "
                f"{info.fault or 'busy'}"
            )
        if info.driver == "serial":
            hardware.append(robot_id)
    return dataclasses.replace(plan, resident_hardware=hardware)


def trial_offer(plan: Plan, duration: float) -> TrialOffer:
    """The offer of ``plan``'s trial; ``duration`` [s] from the opening goal."""
    text = Path(plan.scenario_path).read_text(encoding="utf-8")
    name = re.sub(r"[^A-Za-z0-9_-]", "-", plan.scenario.name)[:32]
    trial = f"{name}-{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(3)}"
    return TrialOffer(
        trial=trial,
        scenario=text,
        sha256=scenario_digest(text),
        clock="lockstep" if plan.clock == "lockstep" else "realtime",
        law=plan.law,  # type: ignore[arg-type]
        duration=duration,
    )


def invite(
    session: zenoh.Session,
    fleet: str,
    plan: Plan,
    offer: TrialOffer,
    progress: Callable[[str], None],
    announce: Callable[[str], None],
) -> list[str]:
    """Offer the trial to every resident robot; InvitationError at the first that refuses or does
    not answer. Each difference a robot reports between its config and the scenario is
    announced. Returns the robots that finish the trial by themselves if the network goes."""
    progress(f"offering trial {offer.trial} to {', '.join(plan.resident)}")
    carry_on = []
    for robot_id in plan.resident:
        coupling = robot_id in plan.hardware and plan.coupled(robot_id)
        robot_offer = msgspec.structs.replace(offer, coupling=coupling)
        reply = _offer(session, fleet, robot_id, robot_offer)
        if not reply.accepted:
            raise InvitationError(f"robot {robot_id} refused the trial: {reply.reason}")
        for field, difference in reply.differences.items():
            announce(f"{robot_id}: {field}: {difference}")
        if reply.carries_on:
            carry_on.append(robot_id)
    return carry_on


def _offer(session: zenoh.Session, fleet: str, robot_id: str, offer: TrialOffer) -> OfferReply:
    """The robot's reply to ``offer``; InvitationError when none comes or it is not a reply."""
    replies = session.get(
        keys.robot_offer(fleet, robot_id), payload=encode(offer), timeout=OFFER_TIMEOUT
    )
    for reply in replies:
        if reply.ok is None:
            continue
        try:
            return decode(reply.ok.payload.to_bytes(), OfferReply)
        except MessageError as exc:
            raise InvitationError(
                f"robot {robot_id}: its answer to the offer is not understood ({exc})"
            ) from None
    raise InvitationError(
        f"robot {robot_id}: no answer to the trial's offer within {OFFER_TIMEOUT:g} s "
        "(under --secure only an operator's identity may make offers)"
    )
