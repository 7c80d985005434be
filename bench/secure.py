"""A secured fleet against an unsecured one, in one run: lockstep steps/s and real-time sensing age.

Every trial is what ``cohesive up scenarios/paper.toml`` runs: the router in this process (a
``Launcher``), one agent process per robot and the twin. *Unsecured* links are plain tcp on
loopback; *secured* is ``cohesive up --secure DIR``: a key folder made by ``cohesive keys init``
for this run, every link mTLS, and the router here enforcing the fleet's ACL.

Lockstep trials (bench/lockstep.py's, timed over the stepping window, twin "running" → "done")
run in rounds of one of each, back to back, the order swapped every round, so that both see
the same load. The figure is the median over the rounds of secured ÷ unsecured steps/s, with
their range as its spread. Beside it, the same ratio of the CPU time all the trial's processes
spend per step, which the machine's other load moves far less than steps/s, and the same ratio
of bench/lockstep.py's raw ping-pong between two clients through a router here (one core kept
busy), plain against mTLS without an ACL: what the TLS links alone cost. Real-time trials
(bench/realtime.py's, without bare loops) alternate likewise; their sensing age and loop jitter
p99 come from the agents' Health reports over the steady stepping phase.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import lockstep
import realtime
from _common import free_endpoint, guarded_main, machine

from cohesive.agent.loop import HEALTH_PERIOD
from cohesive.agent.scheduling import HIGHEST, LOWEST
from cohesive.protocols.credentials import FleetKeys, load_fleet_keys
from cohesive.protocols.session import NetworkOptions

PAPER = lockstep.PAPER
AIM = 0.9
"""The aim: secured lockstep steps/s ≥ AIM × unsecured, measured in the same run."""
STALL_MS = 10.0
"""A real-time trial whose agents' worst window jitter p99 exceeds this [ms] was stalled by
other load (as the real-time tests judge it), and its figures say little."""
KEYS_TIMEOUT = 60.0
"""Seconds ``cohesive keys init`` may take."""
MODES = ("unsecured", "secured")


@dataclass(frozen=True)
class Realtime:
    """One real-time trial's figures [ms], from the agents' Health reports over the steady
    stepping phase (1 s windows)."""

    sensing_age_p99_ms: float
    """Median of the windows' sensing-age p99s: the typical second."""
    sensing_age_p99_max_ms: float
    """Largest window p99."""
    jitter_p99_ms: float
    """Median of the windows' loop-jitter p99s."""
    jitter_p99_max_ms: float
    windows: int
    startup_s: float

    @property
    def stalled(self) -> bool:
        """Whether other load stalled the loops (worst window p99 > STALL_MS)."""
        return not self.jitter_p99_max_ms <= STALL_MS


def make_keys(folder: Path) -> FleetKeys:
    """A fresh key folder for paper.toml, made by ``cohesive keys init``."""
    argv = [sys.executable, "-m", "cohesive.cli", "keys", "init", str(folder)]
    done = subprocess.run(
        [*argv, "--scenario", str(PAPER)],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=KEYS_TIMEOUT,
        check=False,
    )
    if done.returncode != 0:
        raise RuntimeError(f"cohesive keys init failed: {done.stderr.strip()}")
    return load_fleet_keys(folder)


def network(keys: FleetKeys | None) -> NetworkOptions:
    """The router's options as ``cohesive up`` makes them: plain tcp on a free loopback port,
    or, with ``keys`` (--secure), the router identity on a free tls port; the launcher passes
    --secure on to every child, each proving its own identity."""
    if keys is None:
        return NetworkOptions(listen=(free_endpoint(),))
    return NetworkOptions(
        listen=(free_endpoint("tls"),),
        tls=keys.identity("router"),
        secure=str(keys.folder),
        fleet=keys.fleet,
    )


def realtime_trial(keys: FleetKeys | None, duration: float, rt_priority: int | None) -> Realtime:
    """One real-time trial of paper.toml of ``duration`` [s], secured with ``keys``."""
    result, _, _ = realtime.trial(duration, 0, network(keys), rt_priority)
    return Realtime(
        sensing_age_p99_ms=result.sensing_age_p99_typical_ms,
        sensing_age_p99_max_ms=result.sensing_age_p99_ms,
        jitter_p99_ms=result.agents.p99_typical_ms,
        jitter_p99_max_ms=result.agents.p99_ms,
        windows=result.agents.windows,
        startup_s=result.startup_s,
    )


def alternating(runs: Sequence[Callable[[], Any]], repeats: int) -> list[list[Any]]:
    """Every result of ``repeats`` rounds of ``runs``, in order in even rounds and the other
    way round in odd ones, so that none always runs first or last."""
    results: list[list[Any]] = [[] for _ in runs]
    for round_ in range(repeats):
        order = range(len(runs)) if round_ % 2 == 0 else reversed(range(len(runs)))
        for k in order:
            results[k].append(runs[k]())
    return results


def steps_per_s(trial: lockstep.Trial) -> float:
    """Stepping throughput of one lockstep trial [steps/s]."""
    return trial.steps / trial.stepping_s


def cpu_ms_per_step(trial: lockstep.Trial) -> float:
    """CPU time of every process of one lockstep trial per step [ms]."""
    return 1e3 * trial.cpu_s / trial.steps


def pingpong_figures(
    plain: Sequence[lockstep.PingPong], tls: Sequence[lockstep.PingPong]
) -> dict[str, Any]:
    """Each mode's raw ping-pong round trips/s, and the ratio TLS ÷ plain per round and its
    median."""
    rates = {"unsecured": [p.rate for p in plain], "secured": [p.rate for p in tls]}
    rounds = [s / p for p, s in zip(rates["unsecured"], rates["secured"], strict=True)]
    return {
        "round_trips_per_s": rates,
        "ratio": statistics.median(rounds),
        "ratio_per_round": rounds,
    }


def lockstep_figures(
    plain: Sequence[lockstep.Trial], secured: Sequence[lockstep.Trial]
) -> dict[str, Any]:
    """Each mode's steps/s and CPU ms/step (every trial, and the least start-up), and the ratios
    secured ÷ unsecured per round (each pair ran back to back): their median is the figure the
    aim is judged on; the ratio of the fastest trial of each is shown beside it."""
    trials = dict(zip(MODES, (plain, secured), strict=True))
    rates = {mode: [steps_per_s(t) for t in runs] for mode, runs in trials.items()}
    cpu = {mode: [cpu_ms_per_step(t) for t in runs] for mode, runs in trials.items()}
    rounds = [s / p for p, s in zip(rates["unsecured"], rates["secured"], strict=True)]
    cpu_rounds = [s / p for p, s in zip(cpu["unsecured"], cpu["secured"], strict=True)]
    ratio = statistics.median(rounds)
    return {
        "steps_per_s": rates,
        "cpu_ms_per_step": cpu,
        "startup_s": {mode: min(t.startup_s for t in runs) for mode, runs in trials.items()},
        "ratio": ratio,
        "ratio_per_round": rounds,
        "ratio_of_fastest": max(rates["secured"]) / max(rates["unsecured"]),
        "cpu_ratio": statistics.median(cpu_rounds),
        "cpu_ratio_per_round": cpu_rounds,
        "aim": AIM,
        "aim_met": ratio >= AIM,
    }


def best_realtime(trials: Sequence[Realtime]) -> Realtime:
    """The least-disturbed trial: unstalled first, then the lowest typical sensing age."""
    return min(trials, key=lambda t: (t.stalled, t.sensing_age_p99_ms))


def realtime_ratios(plain: Realtime, secured: Realtime) -> dict[str, float]:
    """secured ÷ unsecured of each real-time figure."""
    keys = ("sensing_age_p99_ms", "sensing_age_p99_max_ms", "jitter_p99_ms", "jitter_p99_max_ms")
    return {key: ratio(getattr(secured, key), getattr(plain, key)) for key in keys}


def ratio(value: float, base: float) -> float:
    """value ÷ base; inf when the base is 0."""
    return value / base if base > 0.0 else math.inf


# --- the report -------------------------------------------------------------------------


def format_lockstep(figures: dict[str, Any], pings: dict[str, Any], steps: int) -> list[str]:
    """The lockstep table, the ping-pong baseline and the verdict."""
    rounds, cpu_rounds = figures["ratio_per_round"], figures["cpu_ratio_per_round"]
    lines = [
        f"lockstep, {steps} steps per trial, {len(rounds)} round{'s' * (len(rounds) > 1)} "
        "(order alternates); stepping window only",
        f"{'':<10}  {'steps/s median':>14}  {'fastest':>7}  {'CPU ms/step':>11}  "
        f"{'start-up s':>10}  steps/s of every trial",
    ]
    for mode in MODES:
        rates = figures["steps_per_s"][mode]
        lines.append(
            f"{mode:<10}  {statistics.median(rates):>14.1f}  {max(rates):>7.1f}  "
            f"{statistics.median(figures['cpu_ms_per_step'][mode]):>11.2f}  "
            f"{figures['startup_s'][mode]:>10.1f}  {', '.join(f'{r:.0f}' for r in rates)}"
        )
    met = "met" if figures["aim_met"] else "NOT met"
    lines += [
        f"secured ÷ unsecured steps/s: {figures['ratio']:.3f} (median of the rounds; "
        f"{min(rounds):.3f}–{max(rounds):.3f}); fastest ÷ fastest "
        f"{figures['ratio_of_fastest']:.3f}",
        f"secured ÷ unsecured CPU per step: {figures['cpu_ratio']:.3f} (median of the rounds; "
        f"{min(cpu_rounds):.3f}–{max(cpu_rounds):.3f})",
        f"raw ping-pong, one core kept busy: unsecured "
        f"{statistics.median(pings['round_trips_per_s']['unsecured']):.0f}, mTLS "
        f"{statistics.median(pings['round_trips_per_s']['secured']):.0f} round trips/s (medians)",
        f"mTLS ÷ unsecured ping-pong: {pings['ratio']:.3f} (median of the rounds; "
        f"{min(pings['ratio_per_round']):.3f}–{max(pings['ratio_per_round']):.3f})",
        f"aim ≥ {AIM:g} of the unsecured steps/s: {met}",
    ]
    return lines


def format_realtime(
    best: dict[str, Realtime], every: dict[str, list[Realtime]], duration: float, rt: int | None
) -> list[str]:
    """The real-time table and ratios."""
    scheduler = f"SCHED_FIFO {rt}" if rt is not None else "normal scheduler"
    repeats = len(every["unsecured"])
    lines = [
        f"real time, {duration:g} s per trial, {repeats} round{'s' * (repeats > 1)} (order "
        f"alternates), {scheduler}; p99s of 1 s windows, median / max [ms]",
        f"{'':<10}  {'sensing age p99':>15}  {'loop jitter p99':>15}  {'windows':>7}  "
        f"{'start-up s':>10}  stalled trials",
    ]
    for mode in MODES:
        t = best[mode]
        stalled = sum(trial.stalled for trial in every[mode])
        lines.append(
            f"{mode:<10}  {t.sensing_age_p99_ms:>7.3f} / {t.sensing_age_p99_max_ms:<5.3f}  "
            f"{t.jitter_p99_ms:>7.3f} / {t.jitter_p99_max_ms:<5.3f}  {t.windows:>7}  "
            f"{t.startup_s:>10.1f}  {stalled} of {repeats}"
        )
    r = realtime_ratios(best["unsecured"], best["secured"])
    lines.append(
        f"secured ÷ unsecured: sensing age p99 {r['sensing_age_p99_ms']:.2f}× "
        f"(max {r['sensing_age_p99_max_ms']:.2f}×), loop jitter p99 {r['jitter_p99_ms']:.2f}× "
        f"(max {r['jitter_p99_max_ms']:.2f}×)"
    )
    return lines


def parser() -> argparse.ArgumentParser:
    """The command line."""
    ap = argparse.ArgumentParser(
        prog="bench/secure.py",
        description=(
            "A secured fleet (cohesive up --secure: mTLS on every link, the router enforcing "
            "the fleet ACL) against an unsecured one, in one run, on scenarios/paper.toml "
            "(router here, 4 agent processes, the twin): lockstep steps/s over the stepping "
            "window, and the sensing age and loop jitter p99 of a short real-time trial. Trials "
            "of the two alternate, so both see the same load; secured ÷ unsecured is the "
            f"figure to compare across machines (aim: steps/s ratio ≥ {AIM:g})."
        ),
    )
    ap.add_argument(
        "--steps",
        type=int,
        default=2000,
        help="lockstep steps per trial (default: 2000, 60 s of trial time at δt = 0.03 s)",
    )
    ap.add_argument(
        "--repeats",
        type=int,
        default=5,
        help="lockstep rounds, each one unsecured and one secured trial and a raw ping-pong "
        "of each (default: 5)",
    )
    ap.add_argument(
        "--round-trips",
        type=int,
        default=1000,
        help=f"raw ping-pong round trips per batch, {lockstep.PING_BATCHES} batches per "
        "ping-pong (default: 1000)",
    )
    ap.add_argument(
        "--duration",
        type=float,
        default=8.0,
        help="seconds of stepping per real-time trial (default: 8; 0 skips them)",
    )
    ap.add_argument(
        "--rt-repeats",
        type=int,
        default=2,
        help="real-time rounds, each one unsecured and one secured trial; the least disturbed "
        "trial of each counts (default: 2)",
    )
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=10,
        metavar="N",
        help=f"SCHED_FIFO priority of the real-time trials' processes ({LOWEST}–{HIGHEST}, "
        "needs root or CAP_SYS_NICE; 0: the normal scheduler) (default: 10, as the tests)",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    return ap


def check(args: argparse.Namespace) -> None:
    """Exit 2 with a usage line for values out of range."""
    least = realtime.SETTLE + 2 * HEALTH_PERIOD
    if args.steps < 10 or args.round_trips < 10 or args.repeats < 1 or args.rt_repeats < 1:
        parser().error("--steps and --round-trips must be ≥ 10, --repeats and --rt-repeats ≥ 1")
    if args.duration != 0 and not args.duration >= least:
        parser().error(
            f"--duration must be 0 or at least {least:g} s (the first {realtime.SETTLE:g} s "
            "of stepping are left out)"
        )
    if args.rt_priority != 0 and not LOWEST <= args.rt_priority <= HIGHEST:
        parser().error(f"--rt-priority must be 0 or {LOWEST}–{HIGHEST}")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print the table (or JSON)."""
    check(args)
    rt_priority = args.rt_priority or None
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench-secure-") as folder:
        keys = make_keys(Path(folder) / "keys")
        ping_plain, ping_tls, plain, secured = alternating(
            [
                lambda: lockstep.ping_pong(args.round_trips, True),
                lambda: lockstep.ping_pong(args.round_trips, True, keys),
                lambda: lockstep.trial(PAPER, args.steps, network(None)),
                lambda: lockstep.trial(PAPER, args.steps, network(keys)),
            ],
            args.repeats,
        )
        figures = lockstep_figures(plain, secured)
        pings = pingpong_figures(ping_plain, ping_tls)
        every: dict[str, list[Realtime]] = {}
        if args.duration:
            every = dict(
                zip(
                    MODES,
                    alternating(
                        [
                            lambda: realtime_trial(None, args.duration, rt_priority),
                            lambda: realtime_trial(keys, args.duration, rt_priority),
                        ],
                        args.rt_repeats,
                    ),
                    strict=True,
                )
            )
    best = {mode: best_realtime(trials) for mode, trials in every.items()}
    wall_s = time.perf_counter() - started
    info = machine(zenoh="eclipse-zenoh")
    if args.json:
        report = {
            "steps": args.steps,
            "repeats": args.repeats,
            **info,
            "lockstep": figures,
            "ping_pong": pings,
            "lockstep_trials": {
                mode: [asdict(t) for t in trials]
                for mode, trials in zip(MODES, (plain, secured), strict=True)
            },
            "realtime": (
                {
                    "duration": args.duration,
                    "rt_priority": rt_priority,
                    "best": {mode: asdict(t) for mode, t in best.items()},
                    "ratio": realtime_ratios(best["unsecured"], best["secured"]),
                    "trials": {
                        mode: [{**asdict(t), "stalled": t.stalled} for t in trials]
                        for mode, trials in every.items()
                    },
                }
                if best
                else None
            ),
            "wall_s": wall_s,
        }
        json.dump(
            realtime.json_safe(report), sys.stdout, indent=2, ensure_ascii=False, allow_nan=False
        )
        print()
        return 0
    lines = [
        "cohesive secured fleet (--secure: mTLS, router ACL) vs unsecured — paper.toml, "
        "4 agents + twin",
        f"python {info['python']}, zenoh {info['zenoh']}, {info['cpus']} cpus ({info['machine']})",
        "",
        *format_lockstep(figures, pings, args.steps),
    ]
    if best:
        lines += ["", *format_realtime(best, every, args.duration, rt_priority)]
    lines += ["", f"whole run {wall_s:.1f} s"]
    print("\n".join(lines))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the command line and run (see ``_common.guarded_main``)."""
    return guarded_main("secure.py", parser(), run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
