"""Regenerate the paper's simulation figures and Table I from one scenario, in one command.

The scenario defaults to the shipped scenarios/paper.toml (looked for here, then in the source
tree). Both laws use the scenario's gains; the design figures use the settling time of its γ.
Writes into --out DIR (created if needed; files there of the same names are replaced):

  fig2_gains.png            designed γ, α and β against the settling time T (Fig. 2)
  ts_vs_gamma.png           Eq. 8 settling time against γ over the stable range (Fig. 2a)
  max_speed.png             largest speed on the trajectory against T, both laws (Fig. 3b)
  step_response.png         each robot after an unfiltered step of y_d, both laws (Fig. 3a)
  wc_vs_dbar.png            D̄ against the trajectory's cutoff ω_c, both laws (Fig. 4a)
  trajectory.png            the filtered step y_d (Eq. 16, Fig. 4b)
  fig5a_force_baseline.png  force on each robot without DSR (Fig. 5a)
  fig5b_force_dsr.png       force on each robot with cohesive DSR (Fig. 5b)
  fig5c_deformation.png     deformation D of both laws (Fig. 5c)
  table.md, table.json      Table I: D̄, f̄, settling time, speed and the reductions

examples:
  cohesive paper --out paper-figures
  cohesive paper --out figures --scenario scenarios/paper.toml --json
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from cohesive.cli.flags import add_json_argument
from cohesive.twin.commands.shipped import SHIPPED, scenario_path

if TYPE_CHECKING:
    from cohesive.twin.paper import Study

Target = Callable[[str], str]
"""Maps a file name to its path in --out DIR, noting it as written."""

GAIN_POINTS = 15
"""Settling times in the design sweep (Fig. 2, Fig. 3b)."""
CUTOFF_POINTS = 15
"""Cutoffs in the D̄ sweep (Fig. 4a), from 0.18× to 10× the scenario's ω_c."""
STEP_SETTLING_TIMES = 3.0
"""The step responses run for this many design settling times."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive paper``."""
    parser.add_argument("--out", required=True, metavar="DIR", help="folder for figures, table")
    parser.add_argument("--scenario", metavar="FILE", help=f"scenario (default: {SHIPPED})")
    add_json_argument(parser)


def _stage(text: str) -> None:
    print(f"cohesive paper: {text}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive paper``; returns the exit code."""
    import json

    from cohesive.agent.gains import check_law, file_origins
    from cohesive.protocols.errors import UserError
    from cohesive.twin.law_check import load_network
    from cohesive.twin.paper import Study

    path = scenario_path(args.scenario)
    scenario, network = load_network(path)
    modes, origin = network.spectrum.modes(), file_origins(path)
    baseline, dsr = (
        check_law(scenario.law, modes, scenario.dt, origin, k) for k in ("baseline", "dsr")
    )
    study = Study(scenario, network, baseline, dsr)
    folder = Path(args.out)
    written: dict[str, str] = {}

    def target(name: str) -> str:
        written[name] = str(folder / name)
        return written[name]

    try:
        folder.mkdir(parents=True, exist_ok=True)
        _design_figures(study, target)
        _step_figure(study, target)
        _cutoff_figure(study, target)
        table = _trajectory_figures_and_table(study, target)
    except OSError as exc:
        raise UserError(f"--out: cannot write into {folder}: {exc.strerror or exc}") from None
    if args.json:
        json.dump({"table": table, "files": written}, out)
        out.write("\n")
    else:
        out.write(_report(scenario.name, table, written, folder))
    return 0


def _design_figures(study: Study, target: Target) -> None:
    """Fig. 2 (the gains), Fig. 2a's data (T against γ) and Fig. 3b (speed against T)."""
    from cohesive.twin import paper, paper_plots
    from cohesive.twin.design import gain_sweep
    from cohesive.twin.design_plot import plot_gain_sweep

    network, dt = study.network, study.scenario.dt
    settling = paper.design_settling_time(study)
    _stage(f"Fig. 2 and 3b: designs for {GAIN_POINTS} settling times around {settling:.4g} s")
    sweep = gain_sweep(network, dt, settling, GAIN_POINTS)
    plot_gain_sweep(sweep, network, dt, settling, target("fig2_gains.png"))
    gammas, times = paper.settling_over_gamma(network.spectrum, dt)
    paper_plots.settling_over_gamma_figure(
        gammas, times, study.gamma, target("ts_vs_gamma.png"), dt
    )
    speeds = paper.speeds_over_settling(study, sweep)
    paper_plots.speed_over_settling_figure(
        sweep.settling_times, speeds, settling, target("max_speed.png")
    )


def _step_figure(study: Study, target: Target) -> None:
    """Fig. 3a: both laws after an unfiltered step of y_d."""
    from cohesive.twin import figures, paper

    _stage("Fig. 3a: step responses")
    responses = paper.step_responses(study, STEP_SETTLING_TIMES * paper.design_settling_time(study))
    figures.positions_figure(
        [figures.simulated_series(r, study.network, study.step) for r in responses],
        target("step_response.png"),
        "Responses to a step of y_d (paper Fig. 3a)",
    )


def _cutoff_figure(study: Study, target: Target) -> None:
    """Fig. 4a: D̄ of both laws against the trajectory's cutoff ω_c."""
    import numpy as np

    from cohesive.twin import paper, paper_plots

    chosen = study.scenario.trajectory.cutoff
    cutoffs = [float(c) for c in chosen * 10.0 ** np.linspace(-0.75, 1.0, CUTOFF_POINTS)]
    _stage(
        f"Fig. 4a: D̄ for {CUTOFF_POINTS} cutoffs from {cutoffs[0]:.3g} to {cutoffs[-1]:.3g} rad/s"
    )
    deformations = paper.deformation_over_cutoff(study, cutoffs)
    paper_plots.deformation_over_cutoff_figure(
        cutoffs, deformations, chosen, target("wc_vs_dbar.png")
    )


def _trajectory_figures_and_table(study: Study, target: Target) -> dict[str, Any]:
    """Fig. 4b, Fig. 5a/b/c and Table I from both laws on the scenario's trajectory; returns
    the table (the JSON object of ``cohesive sim --compare --json``)."""
    import json

    import numpy as np

    from cohesive.twin import figures, paper
    from cohesive.twin.table import comparison, markdown_table

    _stage("Fig. 4b, Fig. 5 and Table I: both laws on the trajectory")
    results = paper.trajectory_runs(study)
    base, cohesive = (figures.simulated_series(r, study.network, study.step) for r in results)
    figures.trajectory_figure(
        [base],
        target("trajectory.png"),
        float(np.linalg.norm(study.step)),
        study.scenario.trajectory.cutoff,
    )
    figures.force_figure(
        [base], target("fig5a_force_baseline.png"), "Force on each robot (paper Fig. 5a)"
    )
    figures.force_figure(
        [cohesive], target("fig5b_force_dsr.png"), "Force on each robot (paper Fig. 5b)"
    )
    figures.deformation_figure([base, cohesive], target("fig5c_deformation.png"))
    table = comparison(*(r.summary() for r in results))
    Path(target("table.json")).write_text(json.dumps(table, indent=2) + "\n", encoding="utf-8")
    Path(target("table.md")).write_text(
        f"# Table I: {study.scenario.name}, simulated\n\n"
        + markdown_table(table["baseline"], table["dsr"]),
        encoding="utf-8",
    )
    return table


def _report(name: str, table: dict[str, Any], written: dict[str, str], folder: Path) -> str:
    from cohesive.twin.table import text_table

    return (
        f"{name}: Table I (simulated)\n\n"
        + text_table([table["baseline"], table["dsr"]])
        + f"\n{len(written)} files in {folder}: {', '.join(written)}\n"
    )
