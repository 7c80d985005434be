"""What the clock map costs per sample, against the forever-rising minimum it replaced.

The serial driver maps every sensor report (one per 5 ms) on the robot's computer, a Raspberry
Pi, under its lock; the twin maps every robot's state (one per δt per robot). Both call
``ClockMap.update``. Fed here: ``--samples`` reports 5 ms apart from a clock 100 ppm fast,
delivered 0.2 to 1.2 ms late, through ``ClockMap.update`` and through the serial driver's whole
``_SampleClock.sample_time`` (unwrapping included); the baseline is the map before it, the
smallest receipt − send allowed to rise by 100 ppm, timed on the same samples in the same run.
Each is the best of ``--repeats`` passes; the ratio to the baseline and the share of a 5 ms
period are printed.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from collections.abc import Callable, Sequence

from _common import guarded_main, machine

from cohesive.agent.serial_driver import _SampleClock
from cohesive.protocols.clock_map import ClockMap

PERIOD = 0.005
"""Seconds between two sensor reports."""
DRIFT = 100e-6
"""How fast the remote clock runs [s/s]."""


def samples(count: int) -> list[tuple[float, float]]:
    """(receipt [s, host], send [s, remote]) of ``count`` reports."""
    rng = random.Random(1)
    out = []
    for k in range(count):
        host = 1000.0 + k * PERIOD
        out.append((host + 0.0002 + 0.001 * rng.random(), (host - 900.0) * (1 + DRIFT)))
    return out


def rising_minimum(pairs: list[tuple[float, float]]) -> None:
    """The map before ``ClockMap``: the smallest receipt − send, allowed to rise by DRIFT."""
    offset, last = pairs[0][0] - pairs[0][1], pairs[0][0]
    for receipt, sent in pairs:
        offset = min(offset + DRIFT * (receipt - last), receipt - sent)
        last = receipt


def clock_map(pairs: list[tuple[float, float]]) -> None:
    """``ClockMap.update`` with the serial driver's bound."""
    mapped = ClockMap(0.5)
    for receipt, sent in pairs:
        mapped.update(receipt, sent)


def sample_clock(pairs: list[tuple[float, float]]) -> None:
    """The serial driver's ``_SampleClock.sample_time`` on the µs counter."""
    clock = _SampleClock()
    for receipt, sent in pairs:
        clock.sample_time(round(sent * 1e6) % (1 << 32), receipt)


def best(run: Callable[[list[tuple[float, float]]], None], pairs: list[tuple[float, float]],
         repeats: int) -> float:  # fmt: skip
    """The best of ``repeats`` passes [s per sample]."""
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        run(pairs)
        times.append((time.perf_counter() - started) / len(pairs))
    return min(times)


def parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, default=200_000, help="reports per pass (≥ 1000)")
    p.add_argument("--repeats", type=int, default=5, help="passes; the best counts")
    p.add_argument("--json", action="store_true", help="one JSON report instead of text")
    return p


def run(args: argparse.Namespace) -> int:
    """Time the three and print them."""
    if args.samples < 1000 or args.repeats < 1:
        raise ValueError("--samples must be ≥ 1000 and --repeats ≥ 1")
    pairs = samples(args.samples)
    baseline = best(rising_minimum, pairs, args.repeats)
    rows = {
        "rising minimum (baseline)": baseline,
        "ClockMap.update": best(clock_map, pairs, args.repeats),
        "_SampleClock.sample_time": best(sample_clock, pairs, args.repeats),
    }
    if args.json:
        report = {**machine(), "samples": args.samples, "seconds_per_sample": rows}
        json.dump(report, sys.stdout, indent=2, ensure_ascii=False)
        print()
        return 0
    for name, cost in rows.items():
        print(f"{name:28s} {cost * 1e6:7.2f} µs/sample  ×{cost / baseline:5.1f}  "
              f"{100 * cost / PERIOD:6.3f} % of a 5 ms period")  # fmt: skip
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the command line and run (see ``_common.guarded_main``)."""
    return guarded_main("clock_map.py", parser(), run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
