"""Gain design as in the paper's "Selection of control parameters", plus a sensing-delay design.

- γ: the baseline gain whose Eq. 8 settling time is the target T (closed form on the branch
  where λ_min sets the slowest mode).
- β: 2/(λ_min + λ_max), which minimises max_j |1 − βλ_j| (paper Remark 2); with a sensing delay
  of D steps, the largest β up to that value for which the loop with D-step-old forces still
  settles within 1 % of T.
- α: the value whose DSR settling time (Eq. 8 on the Eq. 15 roots) equals T.
- The DSR's largest speed for a unit step must not exceed the baseline's; if it would, β is
  lowered in 10 % steps (α re-solved each time) until it does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import brentq

from cohesive.agent.gains import baseline_gamma_max, dsr_spectral_radius, lemma1_beta_max
from cohesive.protocols.errors import UserError
from cohesive.protocols.scenario import Law, LawKind
from cohesive.twin.network import Network, Spectrum
from cohesive.twin.simulate import simulate
from cohesive.twin.stability import (
    DELAY_ANALYSIS_MAX_ROBOTS,
    baseline_spectral_radius,
    delay_margin_steps,
    settling_time,
    stale_force_spectral_radius,
)

Array = npt.NDArray[np.float64]

DELAY_SETTLING_SLACK = 1.01
"""A delay-tolerant β may stretch the settling time by at most 1 %."""


class DesignError(UserError):
    """The requested design cannot be met (too fast a settling time, too long a delay)."""


@dataclass(frozen=True)
class Gains:
    """One design: γ [m/N] for the baseline, α [1/s] and β [m/N] for the DSR law."""

    gamma: float
    alpha: float
    beta: float

    def law(self, kind: LawKind) -> Law:
        """These gains as a scenario law of the given kind."""
        return Law(kind=kind, alpha=self.alpha, beta=self.beta, gamma=self.gamma)


def fastest_baseline_settling_time(spectrum: Spectrum, dt: float) -> float:
    """The shortest Eq. 8 settling time [s] any γ reaches: at γ = 2/(λ_min + λ_max)."""
    fastest = 2.0 / (spectrum.lambda_min + spectrum.lambda_max)
    return settling_time(baseline_spectral_radius(fastest, spectrum.modes()), dt)


def baseline_gamma_for(settling: float, spectrum: Spectrum, dt: float) -> float:
    """γ [m/N] whose Eq. 8 settling time is ``settling`` [s]: 1 − γλ_min = exp(−4δt/T)."""
    gamma = -math.expm1(-4.0 * dt / settling) / spectrum.lambda_min
    if gamma > 2.0 / (spectrum.lambda_min + spectrum.lambda_max):
        raise DesignError(
            f"--settling-time: {settling:g} s is faster than the baseline law can settle on "
            f"this network; allowed: T ≥ {fastest_baseline_settling_time(spectrum, dt):.4g} s"
        )
    return gamma


def remark_beta(spectrum: Spectrum) -> float:
    """β = 2/(λ_min + λ_max) [m/N], minimising max_j |1 − βλ_j| (paper Remark 2)."""
    return 2.0 / (spectrum.lambda_min + spectrum.lambda_max)


def dsr_settling_time(modes: Array, alpha: float, beta: float, dt: float) -> float:
    """Eq. 8 applied to the largest Eq. 15 root [s]."""
    return settling_time(dsr_spectral_radius(modes, alpha, beta, dt), dt)


def dsr_alpha_for(settling: float, beta: float, spectrum: Spectrum, dt: float) -> float:
    """α [1/s] whose DSR settling time equals ``settling`` [s] for this β (Lemma 1 respected)."""
    room = 4.0 / (beta * spectrum.lambda_max) - 2.0
    if room <= 0.0:
        raise DesignError(
            f"beta = {beta:g} m/N leaves no stable alpha (Lemma 1 needs beta < "
            f"{lemma1_beta_max(spectrum.lambda_max, 0.0, dt):.6g} m/N)"
        )
    modes = spectrum.modes()
    grid = np.geomspace(1e-6 / dt, 0.999 * room / dt, 400)
    times = np.array([dsr_settling_time(modes, a, beta, dt) for a in grid])
    fastest = int(np.argmin(times))
    if times[fastest] > settling:
        raise DesignError(
            f"--settling-time: {settling:g} s is faster than the DSR law can settle with "
            f"beta = {beta:g} m/N; allowed: T ≥ {times[fastest]:.4g} s"
        )
    slow = int(np.flatnonzero(times[: fastest + 1] > settling)[-1])
    return float(
        brentq(
            lambda a: dsr_settling_time(modes, a, beta, dt) - settling,
            grid[slow],
            grid[slow + 1],
            xtol=1e-12,
            rtol=1e-12,
        )
    )


def unit_step_speeds(
    network: Network, gains: Gains, dt: float, settling: float
) -> tuple[float, float]:
    """Largest speed [m/s] of (baseline, DSR) over 2T after a 1 m step of y_d along x."""
    steps = math.ceil(2.0 * settling / dt)
    source = np.zeros((steps, 3))
    source[:, 0] = 1.0
    return (
        simulate(network, gains.law("baseline"), dt, source).max_speed_m_s,
        simulate(network, gains.law("dsr"), dt, source).max_speed_m_s,
    )


def delay_tolerant_beta(
    network: Network, settling: float, dt: float, stale_steps: int, ceiling: float
) -> float:
    """Largest β ≤ ``ceiling`` settling within 1 % of T with forces ``stale_steps`` old."""
    if network.size > DELAY_ANALYSIS_MAX_ROBOTS:
        raise DesignError(
            f"--sensing-delay: the delay analysis is dense and supports at most "
            f"{DELAY_ANALYSIS_MAX_ROBOTS} robots; this network has {network.size}"
        )
    slowest = math.exp(-4.0 * dt / (DELAY_SETTLING_SLACK * settling))

    def keeps_settling(beta: float) -> bool:
        try:
            alpha = dsr_alpha_for(settling, beta, network.spectrum, dt)
        except DesignError:
            return False
        return stale_force_spectral_radius(network, alpha, beta, dt, stale_steps) <= slowest

    if keeps_settling(ceiling):
        return ceiling
    candidates = ceiling * np.geomspace(1.0, 1e-3, 61)
    feasible = [k for k, beta in enumerate(candidates) if keeps_settling(beta)]
    if not feasible:
        raise DesignError(
            f"--sensing-delay: no beta keeps the {settling:g} s settling time with force "
            f"readings {stale_steps} steps old; allow a longer --settling-time"
        )
    low, high = float(candidates[feasible[0]]), float(candidates[feasible[0] - 1])
    for _ in range(40):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if keeps_settling(middle) else (low, middle)
    return low


def select_gains(network: Network, dt: float, settling: float, stale_steps: int = 0) -> Gains:
    """γ, α and β for settling time ``settling`` [s] and force readings ``stale_steps`` old."""
    return _select(network, dt, settling, stale_steps)[0]


def _select(
    network: Network, dt: float, settling: float, stale_steps: int
) -> tuple[Gains, tuple[float, float]]:
    """The gains and their (baseline, DSR) unit-step speeds [m/s]."""
    spectrum = network.spectrum
    gamma = baseline_gamma_for(settling, spectrum, dt)
    beta = remark_beta(spectrum)
    if stale_steps:
        beta = delay_tolerant_beta(network, settling, dt, stale_steps, beta)
    for _ in range(60):
        gains = Gains(gamma, dsr_alpha_for(settling, beta, spectrum, dt), beta)
        baseline_speed, dsr_speed = unit_step_speeds(network, gains, dt, settling)
        if dsr_speed <= baseline_speed:
            return gains, (baseline_speed, dsr_speed)
        beta *= 0.9
    raise DesignError(
        f"--settling-time: no beta keeps the DSR unit-step speed below the baseline's "
        f"({baseline_speed:.4g} m/s) at T = {settling:g} s"
    )


@dataclass(frozen=True)
class GainSweep:
    """Designs over a range of target settling times: the data of the paper's Fig. 2."""

    settling_times: list[float]
    """Targets T [s] that a design met, ascending."""
    gains: list[Gains]
    """The design for each of ``settling_times``."""


def gain_sweep(network: Network, dt: float, chosen: float, points: int = 30) -> GainSweep:
    """Designs for ``points`` targets from the fastest feasible T to 3× ``chosen`` [s]; targets
    that no design meets are left out."""
    fastest = fastest_baseline_settling_time(network.spectrum, dt)
    times, designs = [], []
    for target in np.linspace(max(1.02 * fastest, 0.3 * chosen), 3.0 * chosen, points):
        try:
            gains = select_gains(network, dt, float(target))
        except DesignError:
            continue
        times.append(float(target))
        designs.append(gains)
    return GainSweep(times, designs)


@dataclass(frozen=True)
class Design:
    """A design with everything ``cohesive design`` reports."""

    gains: Gains
    spectrum: Spectrum
    dt: float
    target_settling_time: float
    stale_steps: int
    unit_step_speed_baseline: float
    unit_step_speed_dsr: float
    delay_margin_steps: int | None
    trajectory_speed_baseline: float | None
    trajectory_speed_dsr: float | None
    max_deformation_nominal: float | None
    """D̄ [m] on the scenario's trajectory with fresh forces and the delay-free β."""
    max_deformation: float | None
    """D̄ [m] on the scenario's trajectory with this design under its sensing delay."""

    @property
    def spectral_radius_baseline(self) -> float:
        """max_j |1 − γλ_j|."""
        return baseline_spectral_radius(self.gains.gamma, self.spectrum.modes())

    @property
    def spectral_radius_dsr(self) -> float:
        """Largest Eq. 15 root magnitude."""
        g = self.gains
        return dsr_spectral_radius(self.spectrum.modes(), g.alpha, g.beta, self.dt)

    def to_json(self) -> dict[str, Any]:
        """The JSON object of ``cohesive design --json``; SI units, keys say which."""
        g, s = self.gains, self.spectrum
        rho_b, rho_d = self.spectral_radius_baseline, self.spectral_radius_dsr
        values = s.eigenvalues if s.eigenvalues is not None else [s.lambda_min, s.lambda_max]
        out: dict[str, Any] = {
            "gamma": g.gamma,
            "alpha": g.alpha,
            "beta": g.beta,
            "eigenvalues": [float(v) for v in values],
            "eigenvalues_complete": s.eigenvalues is not None,
            "gamma_max": baseline_gamma_max(s.lambda_max),
            "spectral_radius_baseline": rho_b,
            "spectral_radius_dsr": rho_d,
            "lemma1_beta_max": lemma1_beta_max(s.lambda_max, g.alpha, self.dt),
            "stable": bool(rho_b < 1.0 and rho_d < 1.0),
            "target_settling_time": self.target_settling_time,
            "settling_time_baseline": settling_time(rho_b, self.dt),
            "settling_time_dsr": settling_time(rho_d, self.dt),
            "unit_step_speed_baseline_m_s": self.unit_step_speed_baseline,
            "unit_step_speed_dsr_m_s": self.unit_step_speed_dsr,
            "delay_margin_steps": self.delay_margin_steps,
            "sensing_delay_steps": self.stale_steps,
            "trajectory_speed_baseline_m_s": self.trajectory_speed_baseline,
            "trajectory_speed_dsr_m_s": self.trajectory_speed_dsr,
        }
        if self.stale_steps:
            out["max_deformation_nominal_m"] = self.max_deformation_nominal
            out["max_deformation_m"] = self.max_deformation
            if self.max_deformation is not None and self.max_deformation_nominal:
                out["deformation_price"] = self.max_deformation / self.max_deformation_nominal
        return out


def design(
    network: Network,
    dt: float,
    settling: float,
    *,
    stale_steps: int = 0,
    source: Array | None = None,
) -> Design:
    """Select gains and analyse them; ``source`` (y_d per step [m]) adds trajectory figures."""
    gains, (speed_b, speed_d) = _select(network, dt, settling, stale_steps)
    margin = delay_margin_steps(network, gains.alpha, gains.beta, dt)
    trajectory_b = trajectory_d = deformation_nominal = deformation_delayed = None
    if source is not None:
        trajectory_b = simulate(network, gains.law("baseline"), dt, source).max_speed_m_s
        delayed = simulate(network, gains.law("dsr"), dt, source, stale_steps=stale_steps)
        trajectory_d = delayed.max_speed_m_s
        deformation_delayed = delayed.max_deformation_m
        if stale_steps:
            nominal = select_gains(network, dt, settling)
            deformation_nominal = simulate(
                network, nominal.law("dsr"), dt, source
            ).max_deformation_m
        else:
            deformation_nominal = deformation_delayed
    return Design(
        gains=gains,
        spectrum=network.spectrum,
        dt=dt,
        target_settling_time=settling,
        stale_steps=stale_steps,
        unit_step_speed_baseline=speed_b,
        unit_step_speed_dsr=speed_d,
        delay_margin_steps=margin,
        trajectory_speed_baseline=trajectory_b,
        trajectory_speed_dsr=trajectory_d,
        max_deformation_nominal=deformation_nominal,
        max_deformation=deformation_delayed,
    )
