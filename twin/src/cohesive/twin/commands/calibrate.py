"""Measure the object's stiffnesses with the paper's procedure and write a calibrated scenario.

Each robot in turn, leaves first, moves a known distance while the others hold, and its own
force sensor gives the sum of its springs' stiffnesses; peeling the sums gives each spring
(k̂₁₂ = f₁/y₁, k̂₂₃ = f₂/y₂ − k̂₁₂, …). It identifies trees (chains, stars) and says so for
networks with cycles. The output scenario has the estimated stiffnesses and gains redesigned
for them, for the same settling time as the input's DSR gains (or --settling-time). Every robot
must be on hardware: --emulate plays them all (with --rig as the true rig), --serial names each
robot's port.

examples:
  cohesive calibrate scenarios/paper.toml --emulate --rig rig.toml --out calibrated.toml
  cohesive calibrate scenarios/paper.toml --serial r1=/dev/ttyACM0 … --out calibrated.toml
"""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING, Any, TextIO

from cohesive.agent.scheduling import add_rt_priority_argument
from cohesive.cli.flags import add_json_argument, add_scenario_argument, output_file, positive

if TYPE_CHECKING:
    import contextlib

    from cohesive.agent.clock import MonotonicClock
    from cohesive.agent.drivers import Driver
    from cohesive.protocols.hardware import Rig
    from cohesive.protocols.scenario import Scenario
    from cohesive.twin.calibration import Step
    from cohesive.twin.design import Gains
    from cohesive.twin.network import Network

DISTANCE = 0.05
"""Default move [m]: 5 cm, about a sixth of the springs' length in the paper's rig."""
PROBE_SPEED = 0.5
"""Each move runs at this fraction of the hardware's speed limit."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive calibrate``."""
    add_scenario_argument(parser)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--emulate", action="store_true", help="calibrate the emulated rig")
    source.add_argument(
        "--serial", action="append", metavar="ID=PORT", help="a robot's port (one per robot)"
    )
    parser.add_argument(
        "--rig", metavar="RIG.toml", help="--emulate: the true rig (default: the scenario's)"
    )
    parser.add_argument(
        "--seed", type=int, help="--emulate: the sensor-noise seed (default: a fresh one)"
    )
    parser.add_argument(
        "--out",
        required=True,
        type=output_file(".toml"),
        metavar="FILE.toml",
        help="the calibrated scenario to write",
    )
    parser.add_argument(
        "--distance",
        type=positive,
        default=DISTANCE,
        metavar="M",
        help=f"how far each robot moves [m] (default: {DISTANCE:g})",
    )
    parser.add_argument(
        "--settling-time",
        type=positive,
        metavar="T",
        help="design target [s] (default: the input's law)",
    )
    add_json_argument(parser)
    add_rt_priority_argument(parser)


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive calibrate``; returns the exit code."""
    from cohesive.agent.scheduling import apply_rt_priority
    from cohesive.twin.calibration import identification_order, stiffnesses
    from cohesive.twin.law_check import load_network

    scenario, network = load_network(args.scenario)
    order = identification_order(scenario)
    rig = _rig(args, scenario)
    ports = _ports(args, scenario)
    apply_rt_priority(args.rt_priority)  # the probing loop, the drivers and the emulator
    settling = args.settling_time or _dsr_settling_time(scenario, network)
    estimated = stiffnesses(order, _measure(args, scenario, order, rig, ports, out))
    kept_from = None if args.settling_time else args.scenario
    calibrated, gains = _calibrated(scenario, estimated, settling, kept_from)
    _write(calibrated, args.out, args.scenario, settling)
    rows = _rows(scenario, estimated, rig, args.emulate)
    summary = {
        "springs": rows,
        "settling_time_s": settling,
        "law": {"alpha": gains.alpha, "beta": gains.beta, "gamma": gains.gamma},
        "out": args.out,
    }
    if args.json:
        json.dump(summary, out)
        out.write("\n")
    else:
        out.write(_table(rows, args.emulate))
        out.write(
            f"gains for T = {settling:.4g} s: alpha {gains.alpha:.6g} 1/s, beta "
            f"{gains.beta:.6g} m/N, gamma {gains.gamma:.6g} m/N\nwritten to {args.out}\n"
        )
    return 0


def _rig(args: argparse.Namespace, scenario: Scenario) -> Rig | None:
    """The true rig of --rig (None: the scenario's), refused without --emulate."""
    from cohesive.protocols.errors import UserError
    from cohesive.protocols.hardware import load_rig

    if not args.emulate and (args.rig or args.seed is not None):
        raise UserError("--rig and --seed are for --emulate")
    pairs = {frozenset(s.between) for s in scenario.springs}
    return load_rig(args.rig, pairs) if args.rig else None


def _ports(args: argparse.Namespace, scenario: Scenario) -> dict[str, str]:
    """Robot id → serial port from --serial, one for every robot ({} with --emulate)."""
    from cohesive.protocols.errors import UserError
    from cohesive.twin.commands.robot_lists import serial_ports

    if args.emulate:
        return {}
    ports = serial_ports(args.serial, scenario.robot_ids)
    missing = [rid for rid in scenario.robot_ids if rid not in ports]
    if missing:
        raise UserError(f"--serial: give a port for every robot; missing {', '.join(missing)}")
    return ports


def _measure(
    args: argparse.Namespace,
    scenario: Scenario,
    order: list[Step],
    rig: Rig | None,
    ports: dict[str, str],
    out: TextIO,
) -> dict[str, float]:
    """Move each robot of ``order`` in turn: robot id → the sum of its springs' k [N/m]."""
    import contextlib

    import numpy as np

    from cohesive.agent.clock import MonotonicClock
    from cohesive.twin.probing import Probe

    clock = MonotonicClock()
    step = np.array(scenario.trajectory.step, dtype=np.float64)
    direction = step if np.linalg.norm(step) > 0 else np.array([1.0, 0.0, 0.0])
    sums: dict[str, float] = {}
    with contextlib.ExitStack() as stack:
        drivers, max_speed = _connect(stack, args, scenario, rig, ports, clock)
        probe = Probe(drivers, clock, scenario.dt, direction)
        for number, move in enumerate(order, 1):
            if not args.json:
                out.write(f"[{number}/{len(order)}] moving {move.robot} {args.distance:g} m\n")
                out.flush()
            speed = PROBE_SPEED * max_speed
            sums[move.robot] = probe.stiffness_sum(move.robot, args.distance, speed)
    return sums


def _connect(
    stack: contextlib.ExitStack[bool | None],
    args: argparse.Namespace,
    scenario: Scenario,
    rig: Rig | None,
    ports: dict[str, str],
    clock: MonotonicClock,
) -> tuple[dict[str, Driver], float]:
    """A serial driver per robot, on ``ports`` or on a fresh emulator (closed by ``stack``),
    and the hardware's speed limit [m/s]."""
    import tempfile
    from collections import Counter
    from pathlib import Path

    from cohesive.agent.serial_driver import LinkConfig, SerialDriver
    from cohesive.twin.emulation.emulator import Emulator

    max_speed = scenario.hardware.max_speed
    if args.emulate:
        links = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="cohesive-")))
        emulator = stack.enter_context(
            Emulator(scenario, scenario.robot_ids, links, rig, args.seed)
        )
        ports = {rid: str(path) for rid, path in emulator.ports.items()}
        max_speed = (rig.hardware if rig and rig.hardware else scenario.hardware).max_speed
    drivers: dict[str, Driver] = {}
    for robot in scenario.robots:
        gain = robot.force_sign * robot.force_scale
        link = LinkConfig(ports[robot.id], force_gain=gain, report_timeout=scenario.dt)
        drivers[robot.id] = stack.enter_context(SerialDriver(link, clock, Counter()))
    return drivers, max_speed


def _rows(
    scenario: Scenario, estimated: dict[frozenset[str], float], rig: Rig | None, emulated: bool
) -> list[dict[str, Any]]:
    """One row per spring: estimated and believed k [N/m]; emulated, the rig's and the error."""
    true = {frozenset(s.between): s.stiffness for s in (rig.springs if rig else [])}
    rows: list[dict[str, Any]] = []
    for spring in scenario.springs:
        pair = frozenset(spring.between)
        row: dict[str, Any] = {
            "between": list(spring.between),
            "estimated_n_m": estimated[pair],
            "scenario_n_m": spring.stiffness,
        }
        if emulated:
            actual = true.get(pair, spring.stiffness)
            row["rig_n_m"] = actual
            row["error_pct"] = 100.0 * (estimated[pair] - actual) / actual
        rows.append(row)
    return rows


def _dsr_settling_time(scenario: Scenario, network: Network) -> float:
    """The settling time [s] of the scenario's own DSR gains, the target to keep."""
    from cohesive.protocols.errors import UserError
    from cohesive.twin.design import dsr_settling_time

    law = scenario.law
    if law.alpha is None or law.beta is None:
        raise UserError("--settling-time: the scenario has no DSR gains to keep; give T [s]")
    return float(dsr_settling_time(network.spectrum.modes(), law.alpha, law.beta, scenario.dt))


def _calibrated(
    scenario: Scenario,
    estimated: dict[frozenset[str], float],
    settling: float,
    kept_from: str | None,
) -> tuple[Scenario, Gains]:
    """The scenario with the estimated stiffnesses and gains designed for them. ``kept_from``
    names the file whose DSR gains set ``settling`` (None: --settling-time did)."""
    import msgspec

    from cohesive.protocols.scenario import Spring
    from cohesive.twin.design import DesignError, select_gains
    from cohesive.twin.network import Network

    springs = [
        Spring(between=s.between, stiffness=estimated[frozenset(s.between)])
        for s in scenario.springs
    ]
    updated = msgspec.structs.replace(scenario, springs=springs)
    try:
        gains = select_gains(Network.from_scenario(updated), scenario.dt, settling)
    except DesignError as exc:
        if kept_from is None:
            raise
        reason = str(exc).removeprefix("--settling-time: ")
        raise DesignError(
            f"{kept_from}: the measured springs cannot keep the settling time of its DSR gains "
            f"({reason}); give a longer --settling-time"
        ) from None
    law = msgspec.structs.replace(
        scenario.law, alpha=gains.alpha, beta=gains.beta, gamma=gains.gamma
    )
    return msgspec.structs.replace(updated, law=law), gains


def _write(scenario: Scenario, path: str, source: str, settling: float) -> None:
    """The calibrated scenario file, with a header saying where it comes from."""
    from cohesive.protocols.errors import UserError
    from cohesive.twin.scenario_toml import scenario_toml

    header = (
        f"# Calibrated by `cohesive calibrate` from {source}: spring stiffnesses measured [N/m],\n"
        f"# gains designed for a settling time of {settling:.4g} s. SI units.\n"
    )
    try:
        with open(path, "w", encoding="utf-8") as handle:
            handle.write(header + scenario_toml(scenario))
    except OSError as exc:
        raise UserError(f"--out {path}: cannot write ({exc.strerror})") from None


def _table(rows: list[dict[str, Any]], emulated: bool) -> str:
    head = "spring        estimated   scenario" + ("   rig     error" if emulated else "")
    lines = [head]
    for row in rows:
        a, b = row["between"]
        line = f"{a}–{b:<10} {row['estimated_n_m']:8.4f}   {row['scenario_n_m']:8.4f}"
        if emulated:
            line += f"   {row['rig_n_m']:6.3f}  {row['error_pct']:+6.2f} %"
        lines.append(line + "  N/m")
    return "\n".join(lines) + "\n"
