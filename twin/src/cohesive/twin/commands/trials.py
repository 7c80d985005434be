"""Repeat a trial on the hardware emulator with both laws, like the paper's experiment table.

Each repetition runs the baseline and the cohesive DSR law in real time on a fresh emulator
with its own noise seed (--seed, then +1 per repetition), and the table gives mean ± standard
deviation of D̄ and f̄ over the repetitions, and of the DSR's reduction of each (per seed).

examples:
  cohesive trials scenarios/paper.toml --emulate all --repeat 3 --duration 20
  cohesive trials scenarios/paper.toml --emulate r1,r2 --repeat 7 --json
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any, TextIO

from cohesive.agent.scheduling import add_rt_priority_argument
from cohesive.protocols.session import add_network_arguments
from cohesive.twin.commands.flags import positive, whole
from cohesive.twin.commands.lines import id_list, plural
from cohesive.twin.table import pad

LAWS = ("baseline", "dsr")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive trials``."""
    parser.add_argument("scenario", metavar="SCENARIO", help="scenario file (TOML)")
    parser.add_argument(
        "--emulate",
        default="all",
        metavar="all|ID,ID…",
        help="robots on the hardware emulator; the others are soft agents (default: all)",
    )
    parser.add_argument(
        "--repeat", type=whole, default=3, metavar="N", help="trials per law (default: 3)"
    )
    parser.add_argument(
        "--duration",
        type=positive,
        metavar="S",
        help="length of each trial [s] (default: the scenario's trajectory.duration)",
    )
    parser.add_argument(
        "--rig", metavar="RIG.toml", help="the emulator's true rig (default: the scenario's)"
    )
    parser.add_argument(
        "--seed", type=int, default=1, help="sensor-noise seed of the first repetition (default: 1)"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    add_rt_priority_argument(parser)
    add_network_arguments(parser)


def _spread(values: list[float]) -> dict[str, Any]:
    """Mean and sample standard deviation (None for a single value: no spread to measure)."""
    import numpy as np

    std = float(np.std(values, ddof=1)) if len(values) > 1 else None
    return {"mean": float(np.mean(values)), "std": std, "values": values}


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive trials``; returns the exit code."""
    from cohesive.agent.gains import check_law, file_origins
    from cohesive.agent.process import interrupt_on_sigterm
    from cohesive.protocols.errors import UserError
    from cohesive.protocols.session import network_options
    from cohesive.twin.commands.twin import parse_ids
    from cohesive.twin.commands.up import status_line
    from cohesive.twin.launcher import Launcher, LaunchError, Plan
    from cohesive.twin.law_check import load_network

    if args.repeat < 1:
        raise UserError("--repeat: give at least 1 trial per law")
    scenario, network = load_network(args.scenario)
    for kind in LAWS:
        check_law(
            scenario.law, network.spectrum.modes(), scenario.dt, file_origins(args.scenario), kind
        )
    emulate = parse_ids(args.emulate, scenario.robot_ids, "--emulate")
    options = network_options(args)
    duration = args.duration or scenario.trajectory.duration
    progress = status_line(sys.stderr.isatty())
    results: dict[str, dict[str, list[float]]] = {
        kind: {"max_deformation_m": [], "max_force_n": []} for kind in LAWS
    }
    total = args.repeat * len(LAWS)
    for repetition in range(args.repeat):
        seed = args.seed + repetition
        for kind in LAWS:
            number = repetition * len(LAWS) + LAWS.index(kind) + 1
            print(f"trial {number}/{total}: {kind}, seed {seed}", file=sys.stderr, flush=True)
            plan = Plan(
                scenario_path=args.scenario,
                scenario=scenario,
                agents=list(scenario.robot_ids),
                clock="realtime",
                law=kind,
                duration=duration,
                emulate=emulate,
                seed=seed,
                rig=args.rig,
                rt_priority=args.rt_priority,
            )
            launcher = Launcher(plan, options, progress)
            try:
                with interrupt_on_sigterm():
                    metrics = launcher.run()
            except LaunchError as exc:
                print(f"\ncohesive trials: error: trial {number} ({kind}): {exc}", file=sys.stderr)
                return 1
            finally:
                launcher.close()
            results[kind]["max_deformation_m"].append(float(metrics.deformation.max()))
            results[kind]["max_force_n"].append(float(metrics.largest_force.max()))
    summary: dict[str, Any] = {
        "scenario": scenario.name,
        "repeat": args.repeat,
        "duration_s": duration,
        "emulate": emulate,
        "seeds": [args.seed + k for k in range(args.repeat)],
    }
    for kind in LAWS:
        summary[kind] = {name: _spread(values) for name, values in results[kind].items()}
    summary["reduction_pct"] = {
        name: _spread(
            [
                100.0 * (1.0 - dsr / base)
                for base, dsr in zip(results["baseline"][name], results["dsr"][name], strict=True)
            ]
        )
        for name in ("max_deformation_m", "max_force_n")
    }
    if args.json:
        json.dump(summary, out)
        out.write("\n")
    else:
        out.write(_table(summary))
    return 0


def _table(summary: dict[str, Any]) -> str:
    def cell(entry: dict[str, Any], digits: int) -> str:
        mean = f"{entry['mean']:.{digits}f}"
        return mean if entry["std"] is None else f"{mean} ± {entry['std']:.{digits}f}"

    single = summary["repeat"] == 1
    lines = [
        f"{summary['scenario']}: {plural(summary['repeat'], 'trial')} per law on the emulator "
        f"({id_list(summary['emulate'])}), {summary['duration_s']:g} s each, "
        + ("one trial: no spread" if single else "mean ± std"),
        f"{'':10}{'baseline':>22}{'cohesive DSR':>22}{'reduction':>20}",
    ]
    for name, label, digits in (("max_force_n", "f̄ [N]", 4), ("max_deformation_m", "D̄ [m]", 5)):
        lines.append(
            f"{pad(label, 10)}{cell(summary['baseline'][name], digits):>22}"
            f"{cell(summary['dsr'][name], digits):>22}"
            f"{cell(summary['reduction_pct'][name], 1) + ' %':>20}"
        )
    return "\n".join(lines) + "\n"
