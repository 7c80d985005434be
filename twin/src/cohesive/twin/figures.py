"""Paper-style figures of trials over time, as PNG files (matplotlib, Agg backend, no display).

Fig. 3a (step responses), Fig. 4b (the trajectory y_d), Fig. 5a/b (force per robot) and
Fig. 5c (deformation D). Each draws ``Series``: one trial's vectors projected on the direction
of motion, so a trial along one axis plots exactly the paper's signed y_k and f_k. The baseline
is red and the cohesive DSR law blue, as in the paper. matplotlib is imported when drawing.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from cohesive.twin.network import Network
    from cohesive.twin.simulate import SimResult

Array = npt.NDArray[np.float64]

LAW_COLOURS = {"baseline": "tab:red", "dsr": "tab:blue"}
LAW_TITLES = {"baseline": "without DSR", "dsr": "with cohesive DSR"}
DPI = 120


@dataclass(frozen=True)
class Series:
    """One trial over time, along the direction of motion."""

    law: str
    """"baseline", "dsr", or another label (a recording whose law is not known)."""
    robots: list[str]
    time: Array
    """Sample instants [s], shape (S,)."""
    positions: Array
    """Displacement y_k of each robot [m], shape (S, n)."""
    forces: Array
    """Spring force f_k on each robot [N], shape (S, n)."""
    deformation: Array
    """D [m] (Eq. 9, Euclidean), shape (S,)."""
    source: Array
    """Virtual source y_d [m], shape (S,)."""

    @property
    def title(self) -> str:
        """How a panel names this trial's law."""
        return LAW_TITLES.get(self.law, self.law)

    @property
    def colour(self) -> str:
        """The law's colour (grey for an unknown law)."""
        return LAW_COLOURS.get(self.law, "tab:grey")


def direction_of(step: Array, positions: Array) -> Array:
    """Unit vector along ``step`` [m]; for a zero step, the axis the positions (…, 3) spread on."""
    step = np.asarray(step, dtype=np.float64)
    norm = float(np.linalg.norm(step))
    if norm > 0.0:
        return step / norm
    flat = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    unit = np.zeros(3)
    unit[int(np.argmax(flat.max(axis=0) - flat.min(axis=0))) if len(flat) else 0] = 1.0
    return unit


def simulated_series(result: SimResult, network: Network, step: Array) -> Series:
    """A simulation run with ``record=True`` as a Series along ``step`` [m] (the last sample,
    after the last update, repeats the source of the step before)."""
    if result.positions is None:
        raise ValueError("simulate(..., record=True) is needed for a figure")
    direction = direction_of(step, result.positions)
    along = result.positions @ direction
    source = result.source @ direction
    return Series(
        law=result.law,
        robots=list(network.ids),
        time=result.dt * np.arange(result.steps + 1, dtype=np.float64),
        positions=along,
        forces=np.asarray(network.laplacian @ along.T).T,
        deformation=result.deformation,
        source=np.append(source, source[-1]),
    )


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def panels(count: int) -> tuple[Any, list[Any]]:
    """A figure with ``count`` side-by-side axes (4 in high, 5.5 in wide each)."""
    plt = _pyplot()
    figure, axes = plt.subplots(
        1, count, figsize=(5.5 * count, 4), layout="constrained", sharey=True, squeeze=False
    )
    return figure, list(axes[0])


def save(figure: Any, path: str) -> None:
    """Write ``figure`` to ``path`` as PNG and free it."""
    figure.savefig(path, dpi=DPI)
    _pyplot().close(figure)


def _robot_colours(count: int) -> list[Any]:
    cmap = _pyplot().get_cmap("viridis")
    return [cmap(k / max(count - 1, 1) * 0.9) for k in range(count)]


def force_figure(trials: Sequence[Series], path: str, title: str = "") -> None:
    """Fig. 5a/5b: force f_k on each robot against time, one panel per trial."""
    figure, axes = panels(len(trials))
    for axis, trial in zip(axes, trials, strict=True):
        for k, colour in enumerate(_robot_colours(len(trial.robots))):
            axis.plot(trial.time, trial.forces[:, k], color=colour, label=trial.robots[k])
        axis.axhline(0.0, color="grey", linewidth=0.5)
        axis.set(xlabel="time t [s]", ylabel="force f_k [N]", title=trial.title)
        axis.legend(frameon=False, fontsize="small")
    figure.suptitle(title or "Force on each robot (paper Fig. 5a/b)")
    save(figure, path)


def deformation_figure(trials: Sequence[Series], path: str, title: str = "") -> None:
    """Fig. 5c: the deformation D against time, every trial on one axes."""
    figure, (axis,) = panels(1)
    for trial in trials:
        axis.plot(trial.time, trial.deformation, color=trial.colour, label=trial.title)
    axis.set(xlabel="time t [s]", ylabel="deformation D [m]")
    axis.legend(frameon=False)
    figure.suptitle(title or "Deformation (paper Fig. 5c)")
    save(figure, path)


def positions_figure(trials: Sequence[Series], path: str, title: str = "") -> None:
    """Fig. 3a: each robot's displacement y_k and the source y_d against time, a panel per trial."""
    figure, axes = panels(len(trials))
    for axis, trial in zip(axes, trials, strict=True):
        axis.plot(trial.time, trial.source, color="black", linestyle="--", label="y_d")
        for k, colour in enumerate(_robot_colours(len(trial.robots))):
            axis.plot(trial.time, trial.positions[:, k], color=colour, label=trial.robots[k])
        axis.set(xlabel="time t [s]", ylabel="displacement y_k [m]", title=trial.title)
        axis.legend(frameon=False, fontsize="small")
    figure.suptitle(title or "Position responses (paper Fig. 3a)")
    save(figure, path)


def trajectory_figure(
    trials: Sequence[Series],
    path: str,
    step: float | None = None,
    cutoff: float | None = None,
    title: str = "",
) -> None:
    """Fig. 4b: the source y_d [m] of each trial against time; with the step size ``step`` [m]
    the unfiltered step y_ds, and with ``cutoff`` ω_c [rad/s] the time 4/ω_c it takes."""
    figure, (axis,) = panels(1)
    for trial, style in zip(trials, itertools.cycle(("-", "--", ":", "-.")), strict=False):
        label = "y_d (Eq. 16)" if len(trials) == 1 else f"y_d, {trial.title}"
        axis.plot(trial.time, trial.source, color="tab:purple", linestyle=style, label=label)
    if step is not None:
        time = trials[0].time
        steps = np.where(np.arange(len(time)) > 0, step, 0.0)
        axis.step(time, steps, where="post", color="grey", linestyle="--", label="y_ds")
    if cutoff is not None:
        axis.axvline(4.0 / cutoff, color="grey", linestyle=":", label="4/ω_c")
    axis.set(xlabel="time t [s]", ylabel="virtual source y_d [m]")
    axis.legend(frameon=False)
    figure.suptitle(title or "Desired trajectory (paper Fig. 4b)")
    save(figure, path)
