"""The paper's Fig. 2: the designed γ (left) and α, β (right) against the settling time T."""

from __future__ import annotations

from cohesive.twin.design import GainSweep, baseline_gamma_for, gain_sweep
from cohesive.twin.network import Network


def plot_gains_against_settling_time(
    network: Network, dt: float, chosen: float, path: str, points: int = 30
) -> None:
    """Write a PNG to ``path``: the design over T from the fastest feasible to 3× ``chosen`` [s]."""
    plot_gain_sweep(gain_sweep(network, dt, chosen, points), network, dt, chosen, path)


def plot_gain_sweep(
    sweep: GainSweep, network: Network, dt: float, chosen: float, path: str
) -> None:
    """Write a PNG to ``path``: the gains of ``sweep``, with ``chosen`` T [s] marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    times = sweep.settling_times
    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 4), layout="constrained")
    left.plot(times, [g.gamma for g in sweep.gains], color="tab:red")
    left.axvline(chosen, color="grey", linestyle=":")
    left.plot([chosen], [baseline_gamma_for(chosen, network.spectrum, dt)], "o", color="tab:red")
    left.set(xlabel="settling time T [s]", ylabel="γ [m/N]", title="without DSR")
    right.plot(times, [g.alpha for g in sweep.gains], color="tab:blue", label="α [1/s]")
    right.set(xlabel="settling time T [s]", ylabel="α [1/s]", title="cohesive DSR")
    right.axvline(chosen, color="grey", linestyle=":")
    beta_axis = right.twinx()
    beta_axis.plot(times, [g.beta for g in sweep.gains], color="tab:green", label="β [m/N]")
    beta_axis.set_ylabel("β [m/N]")
    right.legend(
        handles=[*right.get_lines()[:1], *beta_axis.get_lines()], loc="upper right", frameon=False
    )
    figure.suptitle("Gains against settling time (paper Fig. 2)")
    figure.savefig(path, dpi=120)
    plt.close(figure)
