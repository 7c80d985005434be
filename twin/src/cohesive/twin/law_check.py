"""Refuse laws that cannot run: missing gains, or gains past a stability bound.

Every way a gain enters (scenario file, command-line flag) passes through ``check_gains``;
messages name where the gain came from and give the bound.
"""

from __future__ import annotations

from pathlib import Path

import msgspec

from cohesive.agent.gains import GainError, check_baseline_gain, check_dsr_gains
from cohesive.protocols.errors import UserError
from cohesive.protocols.scenario import Law, Scenario, load_scenario
from cohesive.twin.network import Network, Spectrum
from cohesive.twin.stability import dsr_spectral_radius

NEEDS = {"dsr": ("alpha", "beta"), "baseline": ("gamma",)}
"""The gains each law kind needs."""


def check_gains(law: Law, spectrum: Spectrum, dt: float, origin: dict[str, str]) -> None:
    """Raise GainError for any gain ``law`` holds that breaks its stability bound.

    ``origin`` maps a gain name to where it came from, e.g. {"gamma": "paper.toml: law.gamma"}.
    """
    if law.gamma is not None:
        check_baseline_gain(law.gamma, spectrum.lambda_max, origin["gamma"])
    if law.alpha is None or law.beta is None:
        return
    if law.delay_steps == 1:
        check_dsr_gains(law.alpha, law.beta, spectrum.lambda_max, dt, origin["beta"])
        return
    radius = dsr_spectral_radius(spectrum.modes(), law.alpha, law.beta, dt, law.delay_steps)
    if radius >= 1.0:
        raise GainError(
            f"{origin['beta']}: alpha = {law.alpha:g} 1/s, beta = {law.beta:g} m/N with "
            f"delay_steps = {law.delay_steps} are unstable (spectral radius {radius:.4f} ≥ 1); "
            "lower beta"
        )


def checked_law(
    law: Law, spectrum: Spectrum, dt: float, origin: dict[str, str], kind: str | None = None
) -> Law:
    """``law`` with its kind set to ``kind`` (if given), holding every gain that kind needs.

    Raises UserError when a needed gain is missing and GainError when a gain is unstable.
    """
    chosen = msgspec.structs.replace(law, kind=kind) if kind else law
    for name in NEEDS[chosen.kind]:
        if getattr(chosen, name) is None:
            raise UserError(
                f"{origin[name]}: the {chosen.kind} law needs {name}; add it, or run "
                "`cohesive design SCENARIO --settling-time T` to choose it"
            )
    check_gains(chosen, spectrum, dt, origin)
    return chosen


def file_origins(path: str | Path) -> dict[str, str]:
    """Where each gain of a scenario file comes from, for error messages."""
    return {name: f"{path}: law.{name}" for name in ("alpha", "beta", "gamma")}


def load_network(path: str | Path) -> tuple[Scenario, Network]:
    """Load a scenario file, build its object model and refuse unstable gains in it."""
    scenario = load_scenario(path)
    network = Network.from_scenario(scenario)
    check_gains(scenario.law, network.spectrum, scenario.dt, file_origins(path))
    return scenario, network
