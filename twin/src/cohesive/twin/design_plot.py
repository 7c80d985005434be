"""The paper's Fig. 2: the designed γ (left) and α, β (right) against the settling time T."""

from __future__ import annotations

import numpy as np

from cohesive.twin.design import (
    DesignError,
    baseline_gamma_for,
    fastest_baseline_settling_time,
    select_gains,
)
from cohesive.twin.network import Network


def plot_gains_against_settling_time(
    network: Network, dt: float, chosen: float, path: str, points: int = 30
) -> None:
    """Write a PNG to ``path``: the design over T from the fastest feasible to 3× ``chosen`` [s]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spectrum = network.spectrum
    fastest = fastest_baseline_settling_time(spectrum, dt)
    times, gammas, alphas, betas = [], [], [], []
    for target in np.linspace(max(1.02 * fastest, 0.3 * chosen), 3.0 * chosen, points):
        try:
            gains = select_gains(network, dt, float(target))
        except DesignError:
            continue
        times.append(target)
        gammas.append(gains.gamma)
        alphas.append(gains.alpha)
        betas.append(gains.beta)
    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 4), layout="constrained")
    left.plot(times, gammas, color="tab:red")
    left.axvline(chosen, color="grey", linestyle=":")
    left.plot([chosen], [baseline_gamma_for(chosen, spectrum, dt)], "o", color="tab:red")
    left.set(xlabel="settling time T [s]", ylabel="γ [m/N]", title="without DSR")
    right.plot(times, alphas, color="tab:blue", label="α [1/s]")
    right.set(xlabel="settling time T [s]", ylabel="α [1/s]", title="cohesive DSR")
    right.axvline(chosen, color="grey", linestyle=":")
    beta_axis = right.twinx()
    beta_axis.plot(times, betas, color="tab:green", label="β [m/N]")
    beta_axis.set_ylabel("β [m/N]")
    right.legend(
        handles=[*right.get_lines()[:1], *beta_axis.get_lines()], loc="upper right", frameon=False
    )
    figure.suptitle("Gains against settling time (paper Fig. 2)")
    figure.savefig(path, dpi=120)
    plt.close(figure)
