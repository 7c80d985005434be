"""The paper's simulation studies on one scenario: the numbers behind its figures and Table I.

Pure numerics (the design, the stability analysis and the simulator); nothing is drawn or
written here. Times in s, gains in SI (γ, β [m/N], α [1/s]), cutoffs in rad/s, speeds in m/s.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cohesive.agent.trajectory import filtered_step
from cohesive.protocols.scenario import Law, LawKind, Scenario
from cohesive.twin.design import GainSweep
from cohesive.twin.network import Network, Spectrum
from cohesive.twin.simulate import SimResult, simulate
from cohesive.twin.stability import baseline_spectral_radius, settling_time

Array = npt.NDArray[np.float64]
Progress = Callable[[int, int], None]
"""Called as progress(done, total) during a sweep."""


@dataclass(frozen=True)
class Study:
    """What every study needs: the scenario, its object model and its two checked laws."""

    scenario: Scenario
    network: Network
    baseline: Law
    dsr: Law

    @property
    def laws(self) -> tuple[Law, Law]:
        """(baseline, DSR)."""
        return self.baseline, self.dsr

    @property
    def gamma(self) -> float:
        """The baseline's update gain γ [m/N]."""
        if self.baseline.gamma is None:
            raise ValueError("the baseline law needs gamma")
        return self.baseline.gamma

    @property
    def step(self) -> Array:
        """The displacement the source heads for [m]."""
        return np.array(self.scenario.trajectory.step, dtype=np.float64)

    def source(self, cutoff: float | None = None, steps: int | None = None) -> Array:
        """y_d per step [m] (Eq. 16) for ``cutoff`` [rad/s] (default: the scenario's)."""
        trajectory = self.scenario.trajectory
        return filtered_step(
            trajectory.step,
            trajectory.cutoff if cutoff is None else cutoff,
            self.scenario.dt,
            self.scenario.steps if steps is None else steps,
        )

    def run(self, law: Law, source: Array, record: bool = False) -> SimResult:
        """Simulate ``law`` on ``source``, settling measured against the scenario's step."""
        return simulate(
            self.network, law, self.scenario.dt, source, target=self.step, record=record
        )


def design_settling_time(study: Study) -> float:
    """Eq. 8 settling time [s] of the scenario's γ: the T both laws are designed for."""
    modes = study.network.spectrum.modes()
    return settling_time(baseline_spectral_radius(study.gamma, modes), study.scenario.dt)


def settling_over_gamma(spectrum: Spectrum, dt: float, points: int = 300) -> tuple[Array, Array]:
    """(γ [m/N], Eq. 8 settling time [s]) over the stable range 0 < γ < 2/λ_max (Eq. 7)."""
    gammas = np.linspace(0.0, 2.0 / spectrum.lambda_max, points + 2)[1:-1]
    modes = spectrum.modes()
    times = [settling_time(baseline_spectral_radius(float(g), modes), dt) for g in gammas]
    return gammas, np.array(times)


def speeds_over_settling(study: Study, sweep: GainSweep) -> dict[str, Array]:
    """Largest speed [m/s] on the scenario's trajectory for each design of ``sweep``, per law."""
    source = study.source()
    kinds: tuple[LawKind, LawKind] = ("baseline", "dsr")
    return {
        kind: np.array([study.run(gains.law(kind), source).max_speed_m_s for gains in sweep.gains])
        for kind in kinds
    }


def deformation_over_cutoff(
    study: Study, cutoffs: Sequence[float], progress: Progress | None = None
) -> dict[str, Array]:
    """D̄ [m] (Eq. 9) for the scenario's step filtered at each cutoff ω_c [rad/s], per law."""
    found: dict[str, list[float]] = {"baseline": [], "dsr": []}
    for done, cutoff in enumerate(cutoffs):
        source = study.source(cutoff)
        for law in study.laws:
            found[law.kind].append(study.run(law, source).max_deformation_m)
        if progress is not None:
            progress(done + 1, len(cutoffs))
    return {kind: np.array(values) for kind, values in found.items()}


def step_responses(study: Study, duration: float) -> list[SimResult]:
    """Both laws' responses [m] to an unfiltered step of y_d to the scenario's step, recorded."""
    steps = max(1, round(duration / study.scenario.dt))
    source = np.tile(study.step, (steps, 1))
    return [study.run(law, source, record=True) for law in study.laws]


def trajectory_runs(study: Study) -> list[SimResult]:
    """Both laws on the scenario's filtered trajectory, recorded (Fig. 5 and Table I)."""
    source = study.source()
    return [study.run(law, source, record=True) for law in study.laws]
