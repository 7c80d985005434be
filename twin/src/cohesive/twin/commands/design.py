"""Choose gains for a target settling time and check their stability (paper Sec. IV-B, Fig. 2).

γ is the baseline gain whose Eq. 8 settling time is T. β = 2/(λ_min + λ_max) (Remark 2) and α is
chosen so that the DSR settling time equals T; β is lowered if the DSR's unit-step speed would
exceed the baseline's. --sensing-delay D designs β for force readings D steps old and reports the
price in D̄ on the scenario's trajectory. --v-max refuses a design whose trajectory speed exceeds V.
The scenario's own gains are ignored (this is the tool for choosing new ones); the rest of the
file is checked as usual.

examples:
  cohesive design scenarios/paper.toml --settling-time 10.25
  cohesive design scenarios/paper.toml --settling-time 10.25 --sensing-delay 1 --json
  cohesive design scenarios/paper.toml --settling-time 10.25 --plot fig2.png
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from cohesive.cli.flags import add_json_argument, add_scenario_argument, positive, whole

if TYPE_CHECKING:
    from cohesive.protocols.scenario import Scenario
    from cohesive.twin.design import Design
    from cohesive.twin.network import Network
    from cohesive.twin.simulate import Progress


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive design``."""
    add_scenario_argument(parser)
    parser.add_argument(
        "--settling-time",
        type=positive,
        required=True,
        metavar="T",
        help="target 2 %% settling time T_s [s] (required)",
    )
    parser.add_argument(
        "--v-max",
        type=positive,
        metavar="V",
        help="speed limit on the scenario trajectory [m/s] (default: no limit)",
    )
    parser.add_argument(
        "--sensing-delay",
        type=whole,
        default=0,
        metavar="D",
        help="steps by which force readings lag the positions [steps] (default: 0)",
    )
    add_json_argument(parser)
    parser.add_argument(
        "--plot",
        metavar="FILE",
        help="draw γ, α and β against T (Fig. 2) into FILE, a .png, .pdf, .svg or other "
        "matplotlib image (default: no plot)",
    )


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive design``; returns the exit code."""
    from cohesive.protocols.scenario import load_scenario
    from cohesive.twin.network import Network

    if args.plot:
        _check_plot_path(args.plot)
    scenario = load_scenario(args.scenario)
    network = Network.from_scenario(scenario)
    result = _design(args, scenario, network)
    _check_speed_limit(result, args)
    if args.plot:
        from cohesive.twin.design_plot import plot_gains_against_settling_time

        plot_gains_against_settling_time(network, scenario.dt, args.settling_time, args.plot)
    if args.json:
        json.dump(result.to_json(), out)
        out.write("\n")
    else:
        out.write(_report(result.to_json(), scenario.name, network.size))
        if args.plot:
            out.write(f"plot written to {args.plot}\n")
    return 0


def _design(args: argparse.Namespace, scenario: Scenario, network: Network) -> Design:
    """The design for --settling-time and --sensing-delay, tried on the scenario's trajectory;
    a status line on a terminal while it simulates."""
    from cohesive.twin.design import TrajectoryRun, design

    trajectory, dt = scenario.trajectory, scenario.dt
    where = f"{args.scenario}: trajectory.duration = {trajectory.duration:g} s at dt = {dt:g} s"
    progress = _ProgressLine() if sys.stderr.isatty() else None
    try:
        return design(
            network,
            dt,
            args.settling_time,
            stale_steps=args.sensing_delay,
            trajectory=TrajectoryRun(trajectory, where),
            progress=progress,
        )
    finally:
        if progress is not None:
            progress.finish()


def _check_speed_limit(result: Design, args: argparse.Namespace) -> None:
    """Refuse a design whose trajectory speed exceeds --v-max."""
    from cohesive.twin.design import DesignError

    if args.v_max is None:
        return
    for law, speed in (
        ("baseline", result.trajectory_speed_baseline),
        ("DSR", result.trajectory_speed_dsr),
    ):
        if speed is not None and speed > args.v_max:
            raise DesignError(
                f"--v-max: the {law} law reaches {speed:.4g} m/s on {args.scenario}'s "
                f"trajectory, above {args.v_max:g} m/s; allow a longer --settling-time"
            )


def _check_plot_path(path: str) -> None:
    """Refuse, before any work, a --plot file that matplotlib could not write."""
    from matplotlib.backend_bases import FigureCanvasBase

    from cohesive.protocols.errors import UserError

    target = Path(path)
    formats = FigureCanvasBase.get_supported_filetypes()
    suffix = target.suffix.lower().lstrip(".")
    if suffix not in formats:
        allowed = ", ".join(f".{name}" for name in sorted(formats))
        raise UserError(f"--plot {path}: allowed are files ending in {allowed}")
    folder = target.parent
    if not folder.is_dir():
        raise UserError(f"--plot {path}: the folder {folder} does not exist")
    writable = os.access(target if target.exists() else folder, os.W_OK)
    if target.is_dir() or not writable:
        raise UserError(f"--plot {path}: cannot write there (a folder, or no write permission)")


class _ProgressLine:
    """One line on stderr, rewritten in place, for the runs that take a while."""

    def __init__(self) -> None:
        self.used = False

    def __call__(self, label: str) -> Progress:
        def show(step: int, steps: int) -> None:
            self.used = True
            text = f"simulating {label}: {100 * step // steps:3d} %"
            print(f"\r{text:<64}", end="", file=sys.stderr)

        return show

    def finish(self) -> None:
        """End the line if anything was shown."""
        if self.used:
            print(file=sys.stderr)


def _report(values: dict[str, Any], name: str, robots: int) -> str:
    margin = values["delay_margin_steps"]
    shown = values["eigenvalues"]
    listed = ", ".join(f"{v:.4g}" for v in shown)
    lines = [
        f"{name}: {robots} robots; target settling time T = {values['target_settling_time']:g} s",
        f"pinned Laplacian eigenvalues [N/m]: {listed}"
        + ("" if values["eigenvalues_complete"] else " (extremes only)"),
        "",
        "baseline (Eq. 1)",
        f"  gamma = {values['gamma']:.6g} m/N   (stable below 2/λ_max = {values['gamma_max']:.6g})",
        f"  spectral radius {values['spectral_radius_baseline']:.6f}, "
        f"settling time {values['settling_time_baseline']:.4g} s",
        "cohesive DSR (Eq. 14)",
        f"  alpha = {values['alpha']:.6g} 1/s, beta = {values['beta']:.6g} m/N   "
        f"(Lemma 1: beta < {values['lemma1_beta_max']:.6g})",
        f"  spectral radius {values['spectral_radius_dsr']:.6f}, "
        f"settling time {values['settling_time_dsr']:.4g} s",
        f"unit-step speed [m/s]: baseline {values['unit_step_speed_baseline_m_s']:.4g}, "
        f"DSR {values['unit_step_speed_dsr_m_s']:.4g}",
        f"trajectory speed [m/s]: baseline {values['trajectory_speed_baseline_m_s']:.4g}, "
        f"DSR {values['trajectory_speed_dsr_m_s']:.4g}",
        "delay margin: "
        + ("not computed for this many robots" if margin is None else f"{margin} steps")
        + " of stale force readings",
        f"stable: {'yes' if values['stable'] else 'NO'}",
    ]
    if values["sensing_delay_steps"]:
        lines.append(
            f"designed for force readings {values['sensing_delay_steps']} steps old: D̄ "
            f"{values['max_deformation_m']:.6f} m against {values['max_deformation_nominal_m']:.6f}"
            f" m without delay (×{values.get('deformation_price', float('nan')):.2f})"
        )
    return "\n".join(lines) + "\n"
