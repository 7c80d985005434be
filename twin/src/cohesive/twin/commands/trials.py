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
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TextIO

from cohesive.agent.scheduling import add_rt_priority_argument
from cohesive.cli.flags import (
    LAW_KINDS,
    add_duration_argument,
    add_json_argument,
    add_scenario_argument,
    whole,
)
from cohesive.protocols.session import add_network_arguments
from cohesive.twin.commands.lines import id_list, plural
from cohesive.twin.commands.robot_lists import add_robot_list_argument, robot_ids
from cohesive.twin.commands.terminal import status_line
from cohesive.twin.table import pad

if TYPE_CHECKING:
    from cohesive.protocols.scenario import Scenario
    from cohesive.protocols.session import NetworkOptions

METRICS = ("max_deformation_m", "max_force_n")
"""What each trial contributes to the table: D̄ [m] and f̄ [N]."""
Results = dict[str, dict[str, list[float]]]
"""law kind → metric → one value per repetition."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive trials``."""
    add_scenario_argument(parser)
    add_robot_list_argument(
        parser, "--emulate", "robots on the hardware emulator; the others are soft agents", "all"
    )
    parser.add_argument(
        "--repeat", type=whole, default=3, metavar="N", help="trials per law (default: 3)"
    )
    add_duration_argument(parser, "length of each trial")
    parser.add_argument(
        "--rig", metavar="RIG.toml", help="the emulator's true rig (default: the scenario's)"
    )
    parser.add_argument(
        "--seed", type=int, default=1, help="sensor-noise seed of the first repetition (default: 1)"
    )
    add_json_argument(parser)
    add_rt_priority_argument(parser)
    add_network_arguments(parser, "router, the router it hosts")


@dataclass(frozen=True)
class _Series:
    """The trials to run: every law on the same emulated robots, one seed per repetition."""

    args: argparse.Namespace
    scenario: Scenario
    emulate: list[str]
    duration: float
    """Each trial's length [s]."""

    @property
    def seeds(self) -> list[int]:
        """The noise seed of each repetition."""
        return [self.args.seed + k for k in range(self.args.repeat)]


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive trials``; returns the exit code."""
    from cohesive.protocols.session import network_options

    series = _series(args)
    results = _run_all(series, network_options(args, "router"), status_line(sys.stderr.isatty()))
    if results is None:
        return 1
    summary = _summary(series, results)
    if args.json:
        json.dump(summary, out)
        out.write("\n")
    else:
        out.write(_table(summary))
    return 0


def _series(args: argparse.Namespace) -> _Series:
    """The trials the flags ask for, checked: both laws must be valid for the scenario."""
    from cohesive.agent.gains import check_law, file_origins
    from cohesive.protocols.errors import UserError
    from cohesive.twin.law_check import load_network

    if args.repeat < 1:
        raise UserError("--repeat: give at least 1 trial per law")
    scenario, network = load_network(args.scenario)
    for kind in LAW_KINDS:
        check_law(
            scenario.law, network.spectrum.modes(), scenario.dt, file_origins(args.scenario), kind
        )
    emulate = robot_ids(args.emulate, scenario.robot_ids, "--emulate")
    return _Series(args, scenario, emulate, args.duration or scenario.trajectory.duration)


def _run_all(
    series: _Series, options: NetworkOptions, progress: Callable[[str], None]
) -> Results | None:
    """Every trial in turn, D̄ and f̄ of each; None when one fails (after saying why)."""
    from cohesive.twin.launcher import LaunchError

    results: Results = {kind: {name: [] for name in METRICS} for kind in LAW_KINDS}
    total = len(series.seeds) * len(LAW_KINDS)
    for repetition, seed in enumerate(series.seeds):
        for index, kind in enumerate(LAW_KINDS):
            number = repetition * len(LAW_KINDS) + index + 1
            print(f"trial {number}/{total}: {kind}, seed {seed}", file=sys.stderr, flush=True)
            try:
                found = _one_trial(series, kind, seed, options, progress)
            except LaunchError as exc:
                print(f"\ncohesive trials: error: trial {number} ({kind}): {exc}", file=sys.stderr)
                return None
            for name, value in zip(METRICS, found, strict=True):
                results[kind][name].append(value)
    return results


def _one_trial(
    series: _Series,
    kind: str,
    seed: int,
    options: NetworkOptions,
    progress: Callable[[str], None],
) -> tuple[float, float]:
    """(D̄ [m], f̄ [N]) of one real-time trial on a fresh emulator; LaunchError says why not."""
    from cohesive.agent.process import interrupt_on_sigterm
    from cohesive.twin.launcher import Launcher, Plan

    plan = Plan(
        scenario_path=series.args.scenario,
        scenario=series.scenario,
        agents=list(series.scenario.robot_ids),
        clock="realtime",
        law=kind,
        duration=series.duration,
        emulate=series.emulate,
        seed=seed,
        rig=series.args.rig,
        rt_priority=series.args.rt_priority,
    )
    launcher = Launcher(plan, options, progress)
    try:
        with interrupt_on_sigterm():
            metrics = launcher.run()
    finally:
        launcher.close()
    return float(metrics.deformation.max()), float(metrics.largest_force.max())


def _summary(series: _Series, results: Results) -> dict[str, Any]:
    """The JSON object of ``cohesive trials --json``: spreads per law and of the reductions."""
    summary: dict[str, Any] = {
        "scenario": series.scenario.name,
        "repeat": series.args.repeat,
        "duration_s": series.duration,
        "emulate": series.emulate,
        "seeds": series.seeds,
    }
    for kind in LAW_KINDS:
        summary[kind] = {name: _spread(values) for name, values in results[kind].items()}
    summary["reduction_pct"] = {
        name: _spread(
            [
                100.0 * (1.0 - dsr / base)
                for base, dsr in zip(results["baseline"][name], results["dsr"][name], strict=True)
            ]
        )
        for name in METRICS
    }
    return summary


def _spread(values: list[float]) -> dict[str, Any]:
    """Mean and sample standard deviation (None for a single value: no spread to measure)."""
    import numpy as np

    std = float(np.std(values, ddof=1)) if len(values) > 1 else None
    return {"mean": float(np.mean(values)), "std": std, "values": values}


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
