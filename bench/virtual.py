"""How many virtual robots the twin keeps in real time on one core, against a bare sparse step.

One real-time tick of the twin (``Twin.run_realtime`` without the network and the sleep) for a
network of n virtual robots:

1. positions: every robot where its last command took it (``Twin.positions_at``);
2. forces: f = L y (``Network.forces``);
3. law: the DSR velocities of the whole block (``VirtualRobots.velocities``), and the motion
   the next positions follow;
4. D: the deformation of the snapshot (``cohesive.twin.metrics.deformation``);
5. snapshot: positions and forces as little-endian bytes, msgpack-encoded into a ``Snapshot``
   (the put itself, a network send of 48·n bytes, is not timed);

then the virtual source advances. Each tick is a real step of the trial (the source moving to
the scenario's goal), so the law and D see the displacements a trial has. The bare step
y ← y − c·L·y over the same (n, 3) array and Laplacian, timed in the same run, is the least
work a tick could do; tick ÷ bare says how far the twin is from it. The process is pinned to
one core where the OS allows it.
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
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy
import scipy.sparse as sp
from _common import ALPHA, guarded_main, parse_sizes, scenario_for, stable_law

from cohesive.protocols.messages import Snapshot, encode
from cohesive.protocols.scenario import Law, Scenario
from cohesive.twin.metrics import deformation
from cohesive.twin.network import Network
from cohesive.twin.virtual import VirtualRobots, new_source

Array = npt.NDArray[np.float64]

DT = 0.03
"""δt [s]: the tick must fit in it (the topologies' default and the paper's)."""
DEFAULT_SIZES = (1_000, 10_000, 100_000, 300_000)
PHASES = ("positions", "forces", "law", "D", "snapshot")
WARMUP_TICKS = 3
MIN_TICKS = 10
MAX_TICKS = 5000
MAX_ROBOTS = 3_000_000
"""The search for the largest n stops here (memory: about 1.7 kB per robot while building)."""


@dataclass(frozen=True)
class Case:
    """One network of virtual robots, built outside every timed part."""

    n: int
    shape: str
    scenario: Scenario
    network: Network
    law: Law
    build_s: float


@dataclass(frozen=True)
class Row:
    """One line of the report [ms per tick unless said]."""

    n: int
    shape: str
    ticks: int
    tick_ms: float
    """Mean tick of the fastest run."""
    tick_p99_ms: float
    """p99 of every tick of every run."""
    bare_ms: float
    ratio: float
    """tick_ms ÷ bare_ms."""
    phases_ms: dict[str, float]
    """Mean time per phase in the fastest run."""
    fits: bool
    """tick_ms ≤ δt."""
    build_s: float


def build_case(n: int, topology: str) -> Case:
    """Build the scenario, its network and a stable law, timing the build [s]."""
    start = time.perf_counter()
    scenario, shape = scenario_for(n, topology)
    network = Network.from_scenario(scenario)
    build_s = time.perf_counter() - start
    if scenario.dt != DT:
        raise ValueError(f"{shape}: δt = {scenario.dt} s, expected {DT} s")
    return Case(network.size, shape, scenario, network, stable_law(network, DT), build_s)


class TwinTicks:
    """The twin's real-time work for a block of n virtual robots, tick after tick."""

    def __init__(self, case: Case) -> None:
        n = case.n
        self.network = case.network
        self.virtual = VirtualRobots(case.scenario, case.network, case.law, list(range(n)))
        self.virtual.running = True
        self.source = new_source(case.scenario)
        self.source.goal = np.array(case.scenario.trajectory.step, dtype=np.float64)
        self.origin: Array = np.zeros((n, 3))
        self.velocity: Array = np.zeros((n, 3))
        self.step = 0

    def tick(self, spent: Array) -> None:
        """One tick; adds each phase's wall time [s] to ``spent`` (shape (len(PHASES),))."""
        t0 = time.perf_counter()
        virtual = self.virtual
        positions = np.empty((self.network.size, 3))
        positions[virtual.indices] = self.origin + self.velocity * DT
        t1 = time.perf_counter()
        forces = self.network.forces(positions)
        t2 = time.perf_counter()
        velocity = virtual.velocities(positions, forces, self.source.value)
        self.origin, self.velocity = positions[virtual.indices], velocity
        t3 = time.perf_counter()
        d = deformation(positions)
        t4 = time.perf_counter()
        value = self.source.value
        encode(
            Snapshot(
                step=self.step,
                time=self.step * DT,
                positions=np.ascontiguousarray(positions, dtype="<f8").tobytes(),
                forces=np.ascontiguousarray(forces, dtype="<f8").tobytes(),
                deformation=d,
                source=(float(value[0]), float(value[1]), float(value[2])),
            )
        )
        self.source.advance()
        self.step += 1
        t5 = time.perf_counter()
        spent += (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)

    def check(self) -> None:
        """ArithmeticError if the state has diverged."""
        if not (np.isfinite(self.origin).all() and np.isfinite(self.velocity).all()):
            raise ArithmeticError(f"n = {self.network.size}: the virtual robots diverged")


def timed_ticks(ticks: TwinTicks, count: int) -> tuple[Array, Array]:
    """Run ``count`` ticks with the garbage collector off: each tick's wall time [s], shape
    (count,), and the time per phase summed over them [s]."""
    each = np.empty(count)
    spent = np.zeros(len(PHASES))
    enabled = gc.isenabled()
    gc.disable()
    try:
        for k in range(count):
            began = time.perf_counter()
            ticks.tick(spent)
            each[k] = time.perf_counter() - began
    finally:
        if enabled:
            gc.enable()
    ticks.check()
    return each, spent


def bare_steps(laplacian: sp.csr_array, count: int) -> float:
    """Wall time [s] of ``count`` steps y ← y − c L y over (n, 3), c = 1/bound, gc off."""
    n = laplacian.shape[0]
    c = 1.0 / max(1.0, float(np.max(abs(laplacian).sum(axis=1))))
    y: Array = np.random.default_rng(0).uniform(0.5, 1.5, size=(n, 3))
    enabled = gc.isenabled()
    gc.disable()
    try:
        start = time.perf_counter()
        for _ in range(count):
            y = y - c * (laplacian @ y)
        spent = time.perf_counter() - start
    finally:
        if enabled:
            gc.enable()
    if not np.isfinite(y).all():
        raise ArithmeticError(f"n = {n}: the bare loop diverged")
    return spent


def measure(case: Case, seconds: float, repeats: int) -> Row:
    """Time the twin's ticks and the bare step on ``case``, interleaved, best of ``repeats``."""
    ticks = TwinTicks(case)
    warm, _ = timed_ticks(ticks, WARMUP_TICKS)
    count = int(min(MAX_TICKS, max(MIN_TICKS, seconds / max(float(warm.min()), 1e-6))))
    bare_steps(case.network.laplacian, min(count, WARMUP_TICKS))
    best_tick = math.inf
    best_phases = np.zeros(len(PHASES))
    best_bare = math.inf
    every: list[Array] = []
    for _ in range(repeats):
        each, spent = timed_ticks(ticks, count)
        every.append(each)
        if each.sum() < best_tick:
            best_tick, best_phases = float(each.sum()), spent
        best_bare = min(best_bare, bare_steps(case.network.laplacian, count))
    tick_ms = 1e3 * best_tick / count
    bare_ms = 1e3 * best_bare / count
    return Row(
        n=case.n,
        shape=case.shape,
        ticks=count,
        tick_ms=tick_ms,
        tick_p99_ms=1e3 * float(np.percentile(np.concatenate(every), 99)),
        bare_ms=bare_ms,
        ratio=tick_ms / bare_ms,
        phases_ms={p: 1e3 * float(t) / count for p, t in zip(PHASES, best_phases, strict=True)},
        fits=tick_ms <= 1e3 * DT,
        build_s=case.build_s,
    )


def robots_in(n: int, topology: str) -> int:
    """How many robots ``scenario_for(n, topology)`` builds."""
    return max(2, round(math.sqrt(n))) ** 2 if topology == "grid" else n


def next_size(rows: Sequence[Row], topology: str) -> int | None:
    """The n where the tick takes δt, interpolated linearly between the largest fitting size
    and the smallest larger one that does not (extrapolated from the two largest when all fit,
    up to 4× the largest); None once the bracket is within 2 % or nothing fits."""
    ordered = sorted(rows, key=lambda r: r.n)
    lo = max((r for r in ordered if r.fits), key=lambda r: r.n, default=None)
    if lo is None:
        return None
    hi = next((r for r in ordered if r.n > lo.n and not r.fits), None)
    below = [r for r in ordered if r.n < lo.n]
    if hi is not None:
        if hi.n - lo.n <= max(1, lo.n // 50):
            return None
        a, b, low, high = lo, hi, lo.n + 1, hi.n - 1
    elif below and lo.n < MAX_ROBOTS:
        a, b, low, high = below[-1], lo, lo.n + 1, min(4 * lo.n, MAX_ROBOTS)
    else:
        return None
    target = 1e3 * DT
    if b.tick_ms > a.tick_ms:
        guess = round(a.n + (target - a.tick_ms) * (b.n - a.n) / (b.tick_ms - a.tick_ms))
    else:
        guess = high
    n = robots_in(min(max(guess, low), high), topology)
    return None if n in {r.n for r in rows} else n


def largest_fitting(rows: Sequence[Row]) -> Row | None:
    """The largest measured network whose tick fits in δt."""
    return max((r for r in rows if r.fits), key=lambda r: r.n, default=None)


def pin_to_one_core() -> int | None:
    """Pin this process to its last allowed CPU; the CPU, or None if the OS has no affinity."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    cpu = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "cpus": os.cpu_count(),
        "machine": platform.machine(),
    }


def header(topology: str, repeats: int, seconds: float, cpu: int | None) -> str:
    """The lines above the table."""
    info = machine()
    pinned = f"pinned to cpu {cpu}" if cpu is not None else "not pinned (no sched_setaffinity)"
    phases = "  ".join(f"{p:>9}" for p in PHASES)
    return (
        f"cohesive twin real-time tick vs bare sparse step — {topology}, δt = {1e3 * DT:g} ms, "
        f"DSR α = {ALPHA} 1/s; best of {repeats}, ~{seconds:g} s per run; {pinned}\n"
        f"python {info['python']}, numpy {info['numpy']}, scipy {info['scipy']}, "
        f"{info['cpus']} cpus ({info['machine']})\n\n"
        f"{'n':>8}  {'ticks':>5}  {'tick ms':>8}  {'p99 ms':>7}  {'bare ms':>7}  "
        f"{'tick/bare':>9}  {'fits':>4}  {phases}  {'build s':>7}\n"
        f"{'':>8}  {'':>5}  {'':>8}  {'':>7}  {'':>7}  {'':>9}  {'':>4}  "
        f"{'(ms per tick in each phase)':^{len(phases)}}"
    )


def format_row(row: Row) -> str:
    """One table line."""
    phases = "  ".join(f"{row.phases_ms[p]:>9.3f}" for p in PHASES)
    return (
        f"{row.n:>8}  {row.ticks:>5}  {row.tick_ms:>8.3f}  {row.tick_p99_ms:>7.3f}  "
        f"{row.bare_ms:>7.3f}  {row.ratio:>8.2f}×  {'yes' if row.fits else 'no':>4}  {phases}  "
        f"{row.build_s:>7.2f}"
    )


def parser() -> argparse.ArgumentParser:
    """The command line."""
    ap = argparse.ArgumentParser(
        prog="bench/virtual.py",
        description=(
            "Milliseconds per real-time tick of the twin for n virtual robots on one core, "
            "without the network (positions, f = L·y, the DSR law for the whole block, the "
            "snapshot's D and its encoding), beside a bare sparse step y ← y − c·L·y on the "
            "same arrays timed in the same run; tick ÷ bare is the figure to compare across "
            "machines. Then it searches, by interpolating and measuring, for the largest n "
            "whose tick fits in δt = 30 ms."
        ),
    )
    ap.add_argument(
        "--sizes",
        type=parse_sizes,
        default=DEFAULT_SIZES,
        help="comma-separated robot counts (default: 1e3,1e4,1e5,3e5)",
    )
    ap.add_argument(
        "--topology",
        choices=("grid", "chain"),
        default="grid",
        help="the square grid nearest to n (a sheet of robots), or a chain (default: grid)",
    )
    ap.add_argument(
        "--seconds",
        type=float,
        default=1.0,
        help="target wall time of one timed run per size; ticks per run are chosen from a "
        f"short warm-up, {MIN_TICKS}–{MAX_TICKS} (default: 1)",
    )
    ap.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="runs per size, twin and bare interleaved; the fastest of each is reported "
        "(default: 3)",
    )
    ap.add_argument(
        "--search",
        type=int,
        default=3,
        help="extra sizes measured, each at the n interpolated from the two nearest the "
        "crossing of δt, to find the largest n that fits (default: 3; 0 skips the search)",
    )
    ap.add_argument("--no-pin", action="store_true", help="do not pin the process to one core")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    return ap


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print the table (or JSON)."""
    if args.seconds <= 0 or args.repeats < 1 or args.search < 0:
        parser().error("--seconds must be > 0, --repeats ≥ 1 and --search ≥ 0")
    cpu = None if args.no_pin else pin_to_one_core()
    started = time.perf_counter()
    if not args.json:
        print(header(args.topology, args.repeats, args.seconds, cpu), flush=True)
    rows: list[Row] = []
    for n in args.sizes:
        rows.append(measure(build_case(n, args.topology), args.seconds, args.repeats))
        if not args.json:
            print(format_row(rows[-1]), flush=True)
    searched: list[Row] = []
    for _ in range(args.search):
        n = next_size([*rows, *searched], args.topology)
        if n is None:
            break
        searched.append(measure(build_case(n, args.topology), args.seconds, args.repeats))
        if not args.json:
            if len(searched) == 1:
                print("search for the largest n that fits:")
            print(format_row(searched[-1]), flush=True)
    best = largest_fitting([*rows, *searched])
    wall_s = time.perf_counter() - started
    if args.json:
        report = {
            "topology": args.topology,
            "dt": DT,
            "alpha": ALPHA,
            "seconds": args.seconds,
            "repeats": args.repeats,
            "pinned_cpu": cpu,
            **machine(),
            "results": [asdict(row) for row in rows],
            "search": [asdict(row) for row in searched],
            "largest_fitting_n": best.n if best is not None else None,
            "wall_s": wall_s,
        }
        json.dump(report, sys.stdout, indent=2, ensure_ascii=False)
        print()
        return 0
    if best is None:
        print(f"\nno measured n has a tick within δt = {1e3 * DT:g} ms")
    else:
        print(
            f"\nlargest measured n whose tick fits in δt = {1e3 * DT:g} ms: {best.n} "
            f"({best.shape}, {best.tick_ms:.2f} ms per tick, p99 {best.tick_p99_ms:.2f} ms, "
            f"{100 * best.tick_ms / (1e3 * DT):.0f} % of one core)"
        )
    print(f"whole run {wall_s:.1f} s")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the command line and run (see ``_common.guarded_main``)."""
    return guarded_main("virtual.py", parser(), run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
