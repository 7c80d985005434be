"""Simulate a scenario offline with the centralised matrix form (paper Eq. 4 / Eq. 13).

Prints the maximum deformation D̄ [m], the maximum force f̄ [N], the 2 % settling time of the
last robot [s] and the largest commanded speed [m/s]. --compare runs both laws side by side with
the reductions, like the paper's Table I. The metrics are kept as the run goes, so a long run
costs time, not memory; a run that would need more than a day of computing (measured on a few
steps first) is refused before it starts.

examples:
  cohesive sim scenarios/paper.toml --compare
  cohesive sim scenarios/paper.toml --law baseline --json
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING, TextIO

from cohesive.cli.flags import (
    add_duration_argument,
    add_json_argument,
    add_law_argument,
    add_scenario_argument,
    positive,
)
from cohesive.twin.table import text_table

if TYPE_CHECKING:
    from collections.abc import Iterator

    from cohesive.protocols.scenario import Law, Scenario
    from cohesive.twin.simulate import Array, Progress, SimSummary

LAW_NAMES = {"baseline": "baseline (Eq. 1)", "dsr": "cohesive DSR (Eq. 14)"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive sim``."""
    add_scenario_argument(parser)
    add_law_argument(parser)
    add_duration_argument(
        parser, "seconds to simulate", "; runs needing more than a day of computing are refused"
    )
    parser.add_argument(
        "--compare", action="store_true", help="run both laws, show reductions (default: off)"
    )
    add_json_argument(parser)
    parser.add_argument(
        "--alpha", type=positive, metavar="A", help="α [1/s] (default: the scenario's law.alpha)"
    )
    parser.add_argument(
        "--beta", type=positive, metavar="B", help="β [m/N] (default: the scenario's law.beta)"
    )
    parser.add_argument(
        "--gamma", type=positive, metavar="G", help="γ [m/N] (default: the scenario's law.gamma)"
    )


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive sim``; returns the exit code."""
    import msgspec
    import numpy as np

    from cohesive.agent.gains import check_law, file_origins
    from cohesive.agent.trajectory import filtered_step_stream
    from cohesive.twin.law_check import load_network
    from cohesive.twin.simulate import (
        PROGRESS_AFTER_S,
        planned_steps,
        seconds_per_step,
        simulate_summary,
    )
    from cohesive.twin.table import comparison

    scenario, network = load_network(args.scenario)
    origin = file_origins(args.scenario)
    overrides = {}
    for name in ("alpha", "beta", "gamma"):
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
            origin[name] = f"--{name}"
    law = msgspec.structs.replace(scenario.law, **overrides)
    kinds = ["baseline", "dsr"] if args.compare else [args.law or law.kind]
    modes = network.spectrum.modes()
    laws = [check_law(law, modes, scenario.dt, origin, kind) for kind in kinds]
    trajectory, dt = scenario.trajectory, scenario.dt
    duration = args.duration or trajectory.duration
    asked = (
        f"--duration {duration:g} s at dt = {dt:g} s"
        if args.duration
        else f"{args.scenario}: trajectory.duration = {duration:g} s at dt = {dt:g} s"
    )

    def source() -> Iterator[Array]:
        return filtered_step_stream(trajectory.step, trajectory.cutoff, dt)

    cost = sum(seconds_per_step(network, chosen, dt, source()) for chosen in laws)
    steps = planned_steps(duration, dt, cost, asked)
    show_progress = sys.stderr.isatty() and steps * cost > PROGRESS_AFTER_S
    results = []
    for chosen in laws:
        progress = _progress_printer(chosen.kind) if show_progress else None
        results.append(
            simulate_summary(
                network,
                chosen,
                dt,
                source(),
                steps,
                np.array(trajectory.step),
                progress=progress,
            )
        )
        if show_progress:
            print(file=sys.stderr)
    if args.json:
        summaries = [r.summary() for r in results]
        payload = comparison(*summaries) if args.compare else summaries[0]
        json.dump(payload, out)
        out.write("\n")
    else:
        out.write(_report(scenario, laws, results, duration))
    return 0


def _progress_printer(kind: str) -> Progress:
    def show(step: int, steps: int) -> None:
        print(f"\rsimulating {kind}: {100 * step // steps:3d} %", end="", file=sys.stderr)

    return show


def _gains(law: Law) -> str:
    if law.kind == "baseline":
        return f"gamma = {law.gamma:g} m/N"
    delay = f", N = {law.delay_steps}" if law.delay_steps != 1 else ""
    return f"alpha = {law.alpha:g} 1/s, beta = {law.beta:g} m/N{delay}"


def _report(scenario: Scenario, laws: list[Law], results: list[SimSummary], duration: float) -> str:
    first = results[0]
    lines = [
        f"{scenario.name}: {len(scenario.robots)} robots, {len(scenario.springs)} springs, "
        f"dt = {scenario.dt:g} s, {first.steps} steps ({duration:g} s)",
        *(f"  {LAW_NAMES[law.kind]}: {_gains(law)}" for law in laws),
        "",
    ]
    return "\n".join(lines) + "\n" + text_table([r.summary() for r in results])
