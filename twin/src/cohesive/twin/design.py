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
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import brentq, minimize_scalar

from cohesive.agent.gains import baseline_gamma_max, dsr_spectral_radius, lemma1_beta_max
from cohesive.agent.trajectory import filtered_step_stream
from cohesive.protocols.errors import UserError
from cohesive.protocols.scenario import Law, LawKind, Trajectory
from cohesive.twin.network import Network, Spectrum
from cohesive.twin.simulate import (
    PROGRESS_AFTER_S,
    ProgressFactory,
    SimSummary,
    planned_steps,
    seconds_per_step,
    simulate_summary,
)
from cohesive.twin.stability import (
    DELAY_ANALYSIS_MAX_ROBOTS,
    baseline_decay_rate,
    baseline_spectral_radius,
    delay_margin_steps,
    dsr_decay_rate,
    settling_time,
    settling_time_from_rate,
    stale_force_spectral_radius,
)
from cohesive.twin.step_speed import baseline_peak_speed, dsr_recurrence, peak_speed

Array = npt.NDArray[np.float64]

SEARCH_RTOL = 1e-12
"""Relative tolerance of the root searches (brentq) on α and β. brentq accepts down to 4ε ≈
8.9e-16; 1e-12 costs a few more evaluations than a loose tolerance and puts the designed
settling time within ~1e-12 of the target, far below the 6 digits reported and the 1e-9 the
tests hold it to. The bounded minimisation of ``fastest_alpha`` adds √ε|α| ≈ 1.5e-8 |α| of its
own: a maximum is only ever located to about half the digits."""

BETA_SEARCH_XTOL = 1e-3
"""Tolerance, relative to the ceiling, of the search for some β that tolerates the delay: it
only has to land among the βs that work, brentq then finds the largest to ``SEARCH_RTOL``."""

SLOWEST_DECAY_PER_STEP = 1e-14
"""Smallest decay per step 1 − ρ = 4δt/T accepted: a hundred times the rounding of one step in
double precision (~1e-16), below which the simulated response no longer decays as designed
(T ≤ 1.2e13 s, about 380 000 years, at δt = 0.03 s)."""

SPEED_TIE_RTOL = 10.0 * SEARCH_RTOL
"""The DSR's unit-step speed counts as not above the baseline's within this relative margin.
Where the two laws coincide (one robot: Remark 2's β makes the DSR's fast root 0, leaving
αδt = γλ) the speeds differ only by the error of α, ``SEARCH_RTOL`` (3e-13 at most over 400
random one-robot designs); without the margin that rounding would lower β for nothing."""

SPEED_REDUCTION = 0.9
SPEED_REDUCTIONS = 60
"""If the DSR's unit-step speed is above the baseline's, β is lowered in 10 % steps, at most 60
times (to 0.9⁶⁰ ≈ 0.2 % of Remark 2's value), α re-solved each time. A scan, not a root search:
the speed is not known to be monotone in β, so nothing brackets a root, and each probe is a
unit-step simulation. It ends sooner when α can no longer reach T (too small a β leaves the
slowest mode a complex pair decaying by only βλ_min/2 per step): that DesignError names the
limit. In 976 random designs (1 to 8 robots, T from 1.02× to 100× the fastest) the first β
passed."""

DELAY_SETTLING_SLACK = 1.01
"""A delay-tolerant β may stretch the settling time by at most 1 %. Eq. 8's T is where the
envelope ρ^m falls to e⁻⁴ ≈ 1.8 %; 1 % longer leaves e^(−4/1.01) ≈ 1.9 % at the target T, still
inside the 2 % band (which allows up to 4/ln 50 ≈ 1.022)."""

SWEEP_FASTEST_MARGIN = 1.02
"""Fig. 2's sweep starts no faster than 2 % above the fastest baseline settling time, where γ
reaches Remark 2's value: a display choice that keeps the first point off that edge."""

SWEEP_SPAN = (0.3, 3.0)
"""Fig. 2's sweep covers one decade of targets, 0.3× to 3× the chosen settling time."""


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
    return settling_time_from_rate(dsr_decay_rate(modes, alpha, beta, dt), dt)


def fastest_alpha(beta: float, spectrum: Spectrum, dt: float) -> float:
    """α [1/s] of the fastest DSR settling for this β, within Lemma 1's range.

    For fixed β the slowest decay rate r(α) = −ln ρ is quasi-concave on Lemma 1's range
    0 < α < (4/(βλ_max) − 2)/δt: per mode the slower root leaves 1 as α grows, meets the faster
    one at √(1 − βλ) and then |z| grows to 1, and a minimum of quasi-concave functions is
    quasi-concave; so a bounded scalar search finds its maximum. It minimises ρ − 1 =
    expm1(−r), which stays finite where a root is 0 (r = ∞) and exact where ρ is near 1.
    """
    room = 4.0 / (beta * spectrum.lambda_max) - 2.0
    if room <= 0.0:
        raise DesignError(
            f"beta = {beta:g} m/N leaves no stable alpha (Lemma 1 needs beta < "
            f"{lemma1_beta_max(spectrum.lambda_max, 0.0, dt):.6g} m/N)"
        )
    modes = spectrum.modes()
    alpha_max = room / dt
    best = minimize_scalar(
        lambda alpha: math.expm1(-dsr_decay_rate(modes, alpha, beta, dt)),
        bounds=(0.0, alpha_max),
        method="bounded",
        options={"xatol": SEARCH_RTOL * alpha_max},
    )
    return float(best.x)


def dsr_alpha_for(settling: float, beta: float, spectrum: Spectrum, dt: float) -> float:
    """α [1/s] whose DSR settling time equals ``settling`` [s] for this β (Lemma 1 respected).

    The decay rate r(α) rises with α up to the fastest α (``fastest_alpha``), so brentq between
    it and a slower α where r is below the needed x = 4δt/T. That slower α, with u = αδt: a
    mode with real roots has its root nearest 1 at w = 2p/(q + √(q² − 4p)) < 2u
    (``dsr_decay_rate``), so its rate is below −ln(1 − 2u); a complex pair needs βλ < 4u and
    decays by −½ ln(1 − βλ) < −½ ln(1 − 4u), the larger bound. u = −expm1(−x)/4 makes that
    bound x/2: r is half the needed rate, a margin no rounding closes, for every T.
    """
    modes = spectrum.modes()
    needed = 4.0 * dt / settling

    def surplus(alpha: float) -> float:
        return dsr_decay_rate(modes, alpha, beta, dt) - needed

    fastest = fastest_alpha(beta, spectrum, dt)
    if surplus(fastest) < 0.0:
        raise DesignError(
            f"--settling-time: {settling:g} s is faster than the DSR law can settle with "
            f"beta = {beta:g} m/N; allowed: T ≥ "
            f"{dsr_settling_time(modes, fastest, beta, dt):.4g} s"
        )
    slow = -math.expm1(-needed) / (4.0 * dt)
    return float(brentq(surplus, slow, fastest, xtol=SEARCH_RTOL * slow, rtol=SEARCH_RTOL))


def unit_step_speeds(
    network: Network,
    gains: Gains,
    dt: float,
    settling: float,
    progress: ProgressFactory | None = None,
) -> tuple[float, float]:
    """Largest speed [m/s] of (baseline, DSR) over 2T after a 1 m step of y_d along x.

    Equal to simulating the 2T/δt steps (``cohesive.twin.step_speed`` says why it stops early).
    """
    steps = math.ceil(2.0 * settling / dt)
    what = f"--settling-time: the unit-step speed check at T = {settling:g} s"
    dsr = dsr_recurrence(gains.alpha, gains.beta, dt)
    return (
        baseline_peak_speed(network, gains.gamma, dt, steps, what=what, progress=progress),
        peak_speed(network, dsr, dt, steps, what=what, label="DSR", progress=progress),
    )


def delay_tolerant_beta(
    network: Network, settling: float, dt: float, stale_steps: int, ceiling: float
) -> float:
    """Largest β ≤ ``ceiling`` settling within 1 % of T with forces ``stale_steps`` old.

    excess(β) is the stale-force spectral radius minus the 1 % slower ρ where α(β) exists, and
    the DSR's shortfall in decay rate where it does not. It falls as β falls from the ceiling
    (less reinforcement tolerates stale forces) until α(β) no longer reaches T: a bounded scalar
    search finds a β that works, then brentq the largest one. A coarse search suffices
    (``BETA_SEARCH_XTOL``): it only has to land among the βs that work.
    """
    if network.size > DELAY_ANALYSIS_MAX_ROBOTS:
        raise DesignError(
            f"--sensing-delay: the delay analysis is dense and supports at most "
            f"{DELAY_ANALYSIS_MAX_ROBOTS} robots; this network has {network.size}"
        )
    slowest = math.exp(-4.0 * dt / (DELAY_SETTLING_SLACK * settling))
    spectrum = network.spectrum

    def excess(beta: float) -> float:
        try:
            alpha = dsr_alpha_for(settling, beta, spectrum, dt)
        except DesignError:
            best = fastest_alpha(beta, spectrum, dt)
            return 4.0 * dt / settling - dsr_decay_rate(spectrum.modes(), best, beta, dt)
        return stale_force_spectral_radius(network, alpha, beta, dt, stale_steps) - slowest

    if excess(ceiling) <= 0.0:
        return ceiling
    found = minimize_scalar(
        excess,
        bounds=(0.0, ceiling),
        method="bounded",
        options={"xatol": BETA_SEARCH_XTOL * ceiling},
    )
    if found.fun > 0.0:
        raise DesignError(
            f"--sensing-delay: no beta keeps the {settling:g} s settling time with force "
            f"readings {stale_steps} steps old; allow a longer --settling-time"
        )
    return float(brentq(excess, float(found.x), ceiling, rtol=SEARCH_RTOL))


def select_gains(network: Network, dt: float, settling: float, stale_steps: int = 0) -> Gains:
    """γ, α and β for settling time ``settling`` [s] and force readings ``stale_steps`` old."""
    return _select(network, dt, settling, stale_steps, None)[0]


def _select(
    network: Network,
    dt: float,
    settling: float,
    stale_steps: int,
    progress: ProgressFactory | None,
) -> tuple[Gains, tuple[float, float]]:
    """The gains and their (baseline, DSR) unit-step speeds [m/s]."""
    if settling > 4.0 * dt / SLOWEST_DECAY_PER_STEP:
        raise DesignError(
            f"--settling-time: {settling:g} s is so slow that the decay per step, 4δt/T, is "
            f"lost to rounding in double precision; allowed: T ≤ "
            f"{4.0 * dt / SLOWEST_DECAY_PER_STEP:.3g} s at dt = {dt:g} s"
        )
    spectrum = network.spectrum
    gamma = baseline_gamma_for(settling, spectrum, dt)
    beta = remark_beta(spectrum)
    if stale_steps:
        beta = delay_tolerant_beta(network, settling, dt, stale_steps, beta)
    for _ in range(SPEED_REDUCTIONS):
        gains = Gains(gamma, dsr_alpha_for(settling, beta, spectrum, dt), beta)
        baseline_speed, dsr_speed = unit_step_speeds(network, gains, dt, settling, progress)
        if dsr_speed <= baseline_speed * (1.0 + SPEED_TIE_RTOL):
            return gains, (baseline_speed, dsr_speed)
        beta *= SPEED_REDUCTION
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
    low, high = SWEEP_SPAN
    start = max(SWEEP_FASTEST_MARGIN * fastest, low * chosen)
    for target in np.linspace(start, high * chosen, points):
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
            "settling_time_baseline": settling_time_from_rate(
                baseline_decay_rate(g.gamma, s.modes()), self.dt
            ),
            "settling_time_dsr": dsr_settling_time(s.modes(), g.alpha, g.beta, self.dt),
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
    trajectory: TrajectoryRun | None = None,
    progress: ProgressFactory | None = None,
) -> Design:
    """Select gains and analyse them; ``trajectory`` adds the speeds and D̄ on a trajectory.

    Steps expected to take more than a few seconds report to ``progress``.
    """
    gains, (speed_b, speed_d) = _select(network, dt, settling, stale_steps, progress)
    margin = delay_margin_steps(network, gains.alpha, gains.beta, dt)
    trajectory_b = trajectory_d = deformation_nominal = deformation_delayed = None
    if trajectory is not None:
        nominal = select_gains(network, dt, settling) if stale_steps else gains
        runs = [(gains.law("baseline"), 0), (gains.law("dsr"), stale_steps)]
        if stale_steps:
            runs.append((nominal.law("dsr"), 0))
        found = trajectory.run(network, dt, runs, progress)
        trajectory_b, trajectory_d = found[0].max_speed_m_s, found[1].max_speed_m_s
        deformation_delayed = found[1].max_deformation_m
        deformation_nominal = found[-1].max_deformation_m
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


def _label(law: Law, stale_steps: int) -> str:
    return f"{law.kind}, forces {stale_steps} steps old" if stale_steps else law.kind


@dataclass(frozen=True)
class TrajectoryRun:
    """A scenario's trajectory (Eq. 16) to try designs on, streamed one step at a time."""

    trajectory: Trajectory
    duration: str
    """Where the run's length comes from, for a refusal (e.g. "paper.toml: trajectory.duration
    = 120 s at dt = 0.03 s")."""

    def run(
        self,
        network: Network,
        dt: float,
        runs: list[tuple[Law, int]],
        progress: ProgressFactory | None = None,
    ) -> list[SimSummary]:
        """Simulate each (law, stale force steps), refused when all would need more than
        ``SIMULATION_LIMIT_S`` of computing; reports to ``progress`` when they need more than
        ``PROGRESS_AFTER_S``."""
        t = self.trajectory

        def source() -> Iterator[Array]:
            return filtered_step_stream(t.step, t.cutoff, dt)

        cost = sum(seconds_per_step(network, law, dt, source()) for law, _ in runs)
        steps = planned_steps(t.duration, dt, cost, self.duration)
        target = np.asarray(t.step, dtype=np.float64)
        if steps * cost <= PROGRESS_AFTER_S:
            progress = None
        return [
            simulate_summary(
                network,
                law,
                dt,
                source(),
                steps,
                target,
                stale_steps=stale,
                progress=None if progress is None else progress(_label(law, stale)),
            )
            for law, stale in runs
        ]
