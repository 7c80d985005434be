"""Offline-simulator throughput against its limit, a bare sparse matrix-vector loop.

For each network size the DSR simulator (``cohesive.twin.simulate``) and the bare loop
y ← y − c L y run the same number of steps on the same Laplacian, in the same process. The bare
loop does the one sparse product per step the simulator cannot avoid, so the ratio
sim/bare (≤ 1) says how close the simulator runs to that limit, whatever the machine.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy
import scipy.sparse as sp
from _common import ALPHA, guarded_main, parse_sizes, scenario_for, stable_law

from cohesive.agent.trajectory import filtered_step
from cohesive.protocols.scenario import Law
from cohesive.twin.network import Network
from cohesive.twin.simulate import simulate

Array = npt.NDArray[np.float64]
Loop = Callable[[], None]
"""One timed run."""
Prepare = Callable[[int], Loop]
"""Sets up, untimed, a run of the given number of steps."""

DEFAULT_SIZES = (4, 100, 10_000, 100_000)
STEP = (0.0, 0.5, 0.0)
CUTOFF = 0.1
CALIBRATION_S = 0.1
"""The warm-up doubles its step count until one run takes at least this long."""


@dataclass(frozen=True)
class Case:
    """One network to measure, built outside every timed part."""

    n: int
    shape: str
    network: Network
    law: Law
    dt: float
    build_s: float


@dataclass(frozen=True)
class Row:
    """One line of the report."""

    n: int
    shape: str
    steps: int
    sim_steps_per_s: float
    bare_steps_per_s: float
    ratio: float
    sim_us_per_robot_step: float
    build_s: float


def build_case(n: int, topology: str) -> Case:
    """Build the scenario, its network and a stable law for one size, timing the build."""
    start = time.perf_counter()
    scenario, shape = scenario_for(n, topology)
    network = Network.from_scenario(scenario)
    build_s = time.perf_counter() - start
    law = stable_law(network, scenario.dt)
    return Case(network.size, shape, network, law, scenario.dt, build_s)


def sim_run(case: Case) -> Prepare:
    """The simulator on ``case``, its source y_d built untimed; raises if a result diverged."""

    def prepare(steps: int) -> Loop:
        source = filtered_step(STEP, CUTOFF, case.dt, steps)

        def run() -> None:
            result = simulate(case.network, case.law, case.dt, source)
            if not math.isfinite(result.max_deformation_m + result.max_force_n):
                raise ArithmeticError(f"n = {case.n}: the simulation diverged")

        return run

    return prepare


def bare_run(laplacian: sp.csr_array) -> Prepare:
    """The bare loop y ← y − c L y over (n, 3) float64, c = 1/bound keeping y bounded.

    y starts uniform in [0.5, 1.5], so it tends to its mean and never reaches subnormals.
    """
    n = laplacian.shape[0]
    c = 1.0 / max(1.0, float(np.max(abs(laplacian).sum(axis=1))))
    start: Array = np.random.default_rng(0).uniform(0.5, 1.5, size=(n, 3))

    def prepare(steps: int) -> Loop:
        def run() -> None:
            y = start
            for _ in range(steps):
                y = y - c * (laplacian @ y)
            if not np.isfinite(y).all():
                raise ArithmeticError(f"n = {n}: the bare loop diverged")

        return run

    return prepare


def elapsed(prepare: Prepare, steps: int) -> float:
    """Wall time [s] of one run of ``steps``, with the garbage collector held off as timeit does."""
    run = prepare(steps)
    enabled = gc.isenabled()
    gc.disable()
    try:
        start = time.perf_counter()
        run()
        return time.perf_counter() - start
    finally:
        if enabled:
            gc.enable()


def calibrate(run: Prepare, seconds: float) -> int:
    """Steps for one run of about ``seconds``, from warm-up runs doubling until ≥ CALIBRATION_S."""
    steps = 2
    while True:
        spent = elapsed(run, steps)
        if spent >= min(CALIBRATION_S, seconds):
            return max(1, round(steps * seconds / spent))
        steps *= 2


def best_of(runs: Sequence[Prepare], steps: int, repeats: int) -> list[float]:
    """The shortest of ``repeats`` runs of each [s], interleaved so that both see the same load."""
    best = [math.inf] * len(runs)
    for _ in range(repeats):
        for k, run in enumerate(runs):
            best[k] = min(best[k], elapsed(run, steps))
    return best


def measure(case: Case, seconds: float, repeats: int) -> Row:
    """Time the simulator and the bare loop over the same steps on ``case``'s Laplacian."""
    sim = sim_run(case)
    bare = bare_run(case.network.laplacian)
    steps = calibrate(sim, seconds)
    elapsed(bare, steps)
    sim_s, bare_s = best_of((sim, bare), steps, repeats)
    return Row(
        n=case.n,
        shape=case.shape,
        steps=steps,
        sim_steps_per_s=steps / sim_s,
        bare_steps_per_s=steps / bare_s,
        ratio=bare_s / sim_s,
        sim_us_per_robot_step=1e6 * sim_s / (steps * case.n),
        build_s=case.build_s,
    )


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "cpus": os.cpu_count(),
        "machine": platform.machine(),
    }


def header(topology: str, seconds: float, repeats: int) -> str:
    """The lines above the table."""
    info = machine()
    return (
        f"cohesive offline simulator vs bare sparse mat-vec — {topology}, DSR α = {ALPHA} 1/s, "
        f"β = 1/λ̄ bound; best of {repeats}, ~{seconds:g} s per run\n"
        f"python {info['python']}, numpy {info['numpy']}, scipy {info['scipy']}, "
        f"{info['cpus']} cpus ({info['machine']})\n\n"
        f"{'n':>8}  {'steps':>7}  {'sim steps/s':>12}  {'bare steps/s':>12}  "
        f"{'sim/bare':>8}  {'sim µs/robot-step':>17}  {'build s':>7}"
    )


def format_row(row: Row) -> str:
    """One table line."""
    return (
        f"{row.n:>8}  {row.steps:>7}  {row.sim_steps_per_s:>12.1f}  {row.bare_steps_per_s:>12.1f}  "
        f"{row.ratio:>7.3f}×  {row.sim_us_per_robot_step:>17.4f}  {row.build_s:>7.2f}"
    )


def parser() -> argparse.ArgumentParser:
    """The command line."""
    ap = argparse.ArgumentParser(
        prog="bench/sim.py",
        description=(
            "Steps per second of the offline DSR simulator for several network sizes, each "
            "beside a bare sparse matrix-vector loop (y ← y − c·L·y, the one product per step "
            "the simulator cannot avoid) timed in the same run on the same Laplacian. The "
            "ratio sim/bare is the figure to compare across machines; absolute rates are not."
        ),
    )
    ap.add_argument(
        "--sizes",
        type=parse_sizes,
        default=DEFAULT_SIZES,
        help="comma-separated robot counts (default: 4,100,10000,100000)",
    )
    ap.add_argument(
        "--topology",
        choices=("chain", "grid"),
        default="chain",
        help="chain of n robots, or the square grid nearest to n (default: chain)",
    )
    ap.add_argument(
        "--seconds",
        type=float,
        default=1.0,
        help="target wall time of one simulator run; the step count per size is chosen "
        "from a short warm-up to match it (default: 1)",
    )
    ap.add_argument(
        "--repeats",
        type=int,
        default=5,
        help="runs per measurement, sim and bare interleaved; the fastest of each is "
        "reported (default: 5)",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    return ap


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print the table (or JSON)."""
    if args.seconds <= 0 or args.repeats < 1:
        parser().error("--seconds must be > 0 and --repeats ≥ 1")
    started = time.perf_counter()
    if not args.json:
        print(header(args.topology, args.seconds, args.repeats), flush=True)
    rows: list[Row] = []
    for n in args.sizes:
        row = measure(build_case(n, args.topology), args.seconds, args.repeats)
        rows.append(row)
        if not args.json:
            print(format_row(row), flush=True)
    wall_s = time.perf_counter() - started
    if args.json:
        report = {
            "topology": args.topology,
            "alpha": ALPHA,
            "seconds": args.seconds,
            "repeats": args.repeats,
            **machine(),
            "results": [asdict(row) for row in rows],
            "wall_s": wall_s,
        }
        json.dump(report, sys.stdout, indent=2, ensure_ascii=False)
        print()
    else:
        print(f"\nwhole run {wall_s:.1f} s")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the command line and run (see ``_common.guarded_main``)."""
    return guarded_main("sim.py", parser(), run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
