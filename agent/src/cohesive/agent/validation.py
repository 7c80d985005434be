"""Validation of operator commands that change what a robot does: a goal, a law change.

Shared by the agent loop and the twin (for the robots it simulates), so both refuse the same
commands with the same words. Each returns why a command is refused, or "" to accept it.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from cohesive.agent.gains import GainError, check_law, file_origins
from cohesive.protocols.messages import Command
from cohesive.protocols.scenario import Law, Scenario, source_peak_speed


def goal_problem(command: Command, scenario: Scenario, previous: npt.ArrayLike) -> str:
    """Why a goal command cannot be taken: missing, outside the workspace [m], or needing the
    virtual source faster than the robots' limit ``hardware.max_speed`` [m/s].

    What is checked is the source's speed, not the robots' (under the law a robot can move
    faster than the source; its driver clamps that): the peak of Eq. 16 on the way from
    ``previous``, the last goal accepted [m], as from rest. Every robot, leader or not, can
    check that, so all give the same answer; a goal given while the source still moves adds at
    most the speed the source has left.
    """
    if command.goal is None:
        return "goal: a goal command needs goal = [x, y, z] [m]"
    workspace = scenario.workspace
    if not workspace.contains(command.goal):
        return (
            f"goal: {list(command.goal)} m is outside the workspace "
            f"{list(workspace.lower)} … {list(workspace.upper)} m"
        )
    distance = math.dist(command.goal, np.asarray(previous, dtype=np.float64).tolist())
    speed = source_peak_speed(distance, scenario.trajectory.cutoff, scenario.dt)
    limit = scenario.hardware.max_speed
    if speed > limit:
        return (
            f"goal: {list(command.goal)} m needs the virtual source to move at {speed:.3g} m/s "
            f"(a step of {distance:.3g} m from the last goal at cutoff "
            f"{scenario.trajectory.cutoff:g} rad/s); this robot's limit is {limit:g} m/s"
        )
    return ""


def law_change_problem(
    command: Command, law: Law, lambdas: npt.NDArray[np.float64], dt: float
) -> str:
    """Why a set-law command cannot be taken: no law named, a gain missing or unstable."""
    if command.law is None:
        return 'set_law: needs law = "dsr" or "baseline"'
    try:
        check_law(law, lambdas, dt, file_origins("set_law"), command.law)
    except GainError as exc:
        return str(exc)
    return ""


NOT_STARTED = "trial not started yet: a goal is taken once the trial's own goal is out"


def opening_problem(command: Command, opened: bool) -> str:
    """Why a goal must wait: the trial's opening goal (``Command.opening``) has not arrived
    yet, so this goal would be replaced by it; "" otherwise."""
    return "" if command.opening or opened else f"goal: {NOT_STARTED}"


STOPPED = "stopped by operator: the trial is over; run a new one"


def stopped_problem(command: Command, stopped: bool) -> str:
    """Why a goal or start is refused after a stop command ended the trial; "" otherwise."""
    return f"{command.kind}: {STOPPED}" if stopped and command.kind in ("goal", "start") else ""
