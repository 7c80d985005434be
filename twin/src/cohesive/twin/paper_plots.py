"""The paper's parameter-study figures as PNG files: settling time against γ (Fig. 2a's data),
the largest speed against the settling time (Fig. 3b) and D̄ against the cutoff ω_c (Fig. 4a).

Inputs are the arrays of ``cohesive.twin.paper``; baseline red, cohesive DSR blue.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt

from cohesive.twin.figures import LAW_COLOURS, LAW_TITLES, panels, save

Array = npt.NDArray[np.float64]

PAPER_V_MAX = 0.05
"""The paper's speed limit v_max = 5 cm/s [m/s]."""


def settling_over_gamma_figure(
    gammas: Array, times: Array, chosen: float, path: str, dt: float
) -> None:
    """Eq. 8 settling time T [s] over the stable γ [m/N], the scenario's γ ``chosen`` marked."""
    figure, (axis,) = panels(1)
    finite = np.isfinite(times)
    axis.plot(gammas[finite], times[finite], color=LAW_COLOURS["baseline"])
    axis.axvline(chosen, color="grey", linestyle=":", label=f"γ = {chosen:g} m/N")
    axis.set(
        xlabel="update gain γ [m/N]",
        ylabel="settling time T [s]",
        yscale="log",
        title=f"without DSR, Eq. 8 with δt = {dt:g} s",
    )
    axis.legend(frameon=False)
    figure.suptitle("Settling time against the update gain (paper Fig. 2a)")
    save(figure, path)


def speed_over_settling_figure(
    settling_times: Sequence[float], speeds: Mapping[str, Array], chosen: float, path: str
) -> None:
    """Largest speed [m/s] on the trajectory against the design's settling time T [s]."""
    figure, (axis,) = panels(1)
    for kind, values in speeds.items():
        axis.plot(settling_times, values, "o-", color=LAW_COLOURS[kind], label=LAW_TITLES[kind])
    axis.axhline(PAPER_V_MAX, color="black", linestyle="--", label="v_max (paper)")
    axis.axvline(chosen, color="grey", linestyle=":", label=f"T = {chosen:.4g} s")
    axis.set(xlabel="settling time T [s]", ylabel="largest speed v_d,k [m/s]")
    axis.legend(frameon=False)
    figure.suptitle("Largest speed against settling time (paper Fig. 3b)")
    save(figure, path)


def deformation_over_cutoff_figure(
    cutoffs: Sequence[float], deformations: Mapping[str, Array], chosen: float, path: str
) -> None:
    """D̄ [m] against the cutoff ω_c [rad/s] of the trajectory filter, ``chosen`` marked."""
    figure, (axis,) = panels(1)
    for kind, values in deformations.items():
        axis.plot(cutoffs, values, "o-", color=LAW_COLOURS[kind], label=LAW_TITLES[kind])
    axis.axvline(chosen, color="grey", linestyle=":", label=f"ω_c = {chosen:g} rad/s")
    axis.set(xlabel="cutoff frequency ω_c [rad/s]", ylabel="max deformation D̄ [m]", xscale="log")
    axis.legend(frameon=False)
    figure.suptitle("Max deformation against the cutoff (paper Fig. 4a)")
    save(figure, path)
