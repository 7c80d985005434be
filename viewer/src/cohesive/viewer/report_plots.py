"""The figures of ``cohesive report``, drawn in the paper's style (``cohesive.twin.figures``)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from cohesive.twin import figures
from cohesive.viewer.report import TrialReport

FIGURES = ("force.png", "deformation.png", "trajectory.png", "positions.png")


def write_figures(reports: Sequence[TrialReport], folder: Path) -> dict[str, str]:
    """Write every figure of ``reports`` (one, or baseline then DSR) into ``folder``; returns
    file name → path. Force and positions get a panel per recording; D and y_d one axes."""
    trials = [report.series for report in reports]
    names = ", ".join(Path(report.file).name for report in reports)
    paths = {name: str(folder / name) for name in FIGURES}
    figures.force_figure(trials, paths["force.png"], f"Force on each robot: {names}")
    figures.deformation_figure(trials, paths["deformation.png"], f"Deformation D: {names}")
    figures.trajectory_figure(trials, paths["trajectory.png"], title=f"Trajectory y_d: {names}")
    figures.positions_figure(trials, paths["positions.png"], f"Position responses: {names}")
    return paths
