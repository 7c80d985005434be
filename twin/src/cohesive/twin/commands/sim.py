"""Simulate a scenario offline with the centralised matrix form (paper Eq. 4 / Eq. 13).

Prints the maximum deformation D̄ [m], the maximum force f̄ [N], the 2 % settling time of the
last robot [s] and the largest commanded speed [m/s]. --compare runs both laws side by side with
the reductions, like the paper's Table I.

examples:
  cohesive sim scenarios/paper.toml --compare
  cohesive sim scenarios/paper.toml --law baseline --json
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING, Any, TextIO

from cohesive.twin.commands.flags import positive

if TYPE_CHECKING:
    from cohesive.protocols.scenario import Law, Scenario
    from cohesive.twin.simulate import Progress, SimResult

LAW_NAMES = {"baseline": "baseline (Eq. 1)", "dsr": "cohesive DSR (Eq. 14)"}
PROGRESS_WORK = 2_000_000
"""Show progress on a terminal when robots × steps exceeds this."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive sim``."""
    parser.add_argument("scenario", metavar="SCENARIO", help="scenario file (TOML)")
    parser.add_argument(
        "--law", choices=["baseline", "dsr"], help="law to run (default: the scenario's law.kind)"
    )
    parser.add_argument(
        "--duration", type=positive, metavar="S", help="seconds to simulate (default: the file's)"
    )
    parser.add_argument("--compare", action="store_true", help="run both laws, show reductions")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--alpha", type=positive, metavar="A", help="override law.alpha [1/s]")
    parser.add_argument("--beta", type=positive, metavar="B", help="override law.beta [m/N]")
    parser.add_argument("--gamma", type=positive, metavar="G", help="override law.gamma [m/N]")


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive sim``; returns the exit code."""
    import msgspec
    import numpy as np

    from cohesive.agent.gains import check_law, file_origins
    from cohesive.agent.trajectory import filtered_step
    from cohesive.twin.law_check import load_network
    from cohesive.twin.simulate import simulate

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
    duration = args.duration or scenario.trajectory.duration
    steps = max(1, round(duration / scenario.dt))
    trajectory = scenario.trajectory
    source = filtered_step(trajectory.step, trajectory.cutoff, scenario.dt, steps)
    show_progress = sys.stderr.isatty() and network.size * steps > PROGRESS_WORK
    results = []
    for chosen in laws:
        progress = _progress_printer(chosen.kind) if show_progress else None
        results.append(
            simulate(
                network,
                chosen,
                scenario.dt,
                source,
                target=np.array(trajectory.step),
                progress=progress,
            )
        )
        if show_progress:
            print(file=sys.stderr)
    if args.json:
        payload = _comparison(results) if args.compare else results[0].summary()
        json.dump(payload, out)
        out.write("\n")
    else:
        out.write(_report(scenario, laws, results, duration))
    return 0


def _progress_printer(kind: str) -> Progress:
    def show(step: int, steps: int) -> None:
        print(f"\rsimulating {kind}: {100 * step // steps:3d} %", end="", file=sys.stderr)

    return show


def _reduction(before: float, after: float) -> float | None:
    return 1.0 - after / before if before > 0.0 else None


def _comparison(results: list[SimResult]) -> dict[str, Any]:
    baseline, dsr = results
    return {
        "baseline": baseline.summary(),
        "dsr": dsr.summary(),
        "reduction": {
            "max_deformation": _reduction(baseline.max_deformation_m, dsr.max_deformation_m),
            "max_force": _reduction(baseline.max_force_n, dsr.max_force_n),
        },
    }


def _gains(law: Law) -> str:
    if law.kind == "baseline":
        return f"gamma = {law.gamma:g} m/N"
    delay = f", N = {law.delay_steps}" if law.delay_steps != 1 else ""
    return f"alpha = {law.alpha:g} 1/s, beta = {law.beta:g} m/N{delay}"


def _seconds(value: float | None) -> str:
    return "not settled" if value is None else f"{value:.2f}"


def _report(scenario: Scenario, laws: list[Law], results: list[SimResult], duration: float) -> str:
    first = results[0]
    lines = [
        f"{scenario.name}: {len(scenario.robots)} robots, {len(scenario.springs)} springs, "
        f"dt = {scenario.dt:g} s, {first.steps} steps ({duration:g} s)",
        *(f"  {LAW_NAMES[law.kind]}: {_gains(law)}" for law in laws),
        "",
    ]
    header = f"{'':26}" + "".join(f"{LAW_NAMES[r.law].split(' (')[0]:>15}" for r in results)
    rows = [
        ("max deformation D̄ [m]", [f"{r.max_deformation_m:.6f}" for r in results]),
        ("max force f̄ [N]", [f"{r.max_force_n:.6f}" for r in results]),
        ("settling time (2 %) [s]", [_seconds(r.settling_time_s) for r in results]),
        ("max speed [m/s]", [f"{r.max_speed_m_s:.5f}" for r in results]),
    ]
    if len(results) == 2:
        header += f"{'reduction':>12}"
        cut_d = _reduction(results[0].max_deformation_m, results[1].max_deformation_m)
        cut_f = _reduction(results[0].max_force_n, results[1].max_force_n)
        rows[0][1].append("—" if cut_d is None else f"{100 * cut_d:.1f} %")
        rows[1][1].append("—" if cut_f is None else f"{100 * cut_f:.1f} %")
    lines.append(header)
    for label, cells in rows:
        widths = [15] * len(results) + [12]
        lines.append(
            f"{label:26}" + "".join(f"{c:>{w}}" for c, w in zip(cells, widths, strict=False))
        )
    return "\n".join(lines) + "\n"
