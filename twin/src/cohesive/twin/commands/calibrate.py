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

from cohesive.twin.commands.flags import output_file, positive

if TYPE_CHECKING:
    from cohesive.protocols.scenario import Scenario
    from cohesive.twin.design import Gains
    from cohesive.twin.network import Network

DISTANCE = 0.05
"""Default move [m]: 5 cm, about a sixth of the springs' length in the paper's rig."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive calibrate``."""
    parser.add_argument("scenario", metavar="SCENARIO", help="scenario file (TOML)")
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
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive calibrate``; returns the exit code."""
    import contextlib
    import tempfile
    from collections import Counter
    from pathlib import Path

    import numpy as np

    from cohesive.agent.clock import MonotonicClock
    from cohesive.agent.drivers import Driver
    from cohesive.agent.serial_driver import LinkConfig, SerialDriver
    from cohesive.protocols.errors import UserError
    from cohesive.protocols.hardware import load_rig
    from cohesive.twin.calibration import identification_order, stiffnesses
    from cohesive.twin.commands.up import parse_serial
    from cohesive.twin.emulation.emulator import Emulator
    from cohesive.twin.law_check import load_network
    from cohesive.twin.probing import Probe

    scenario, network = load_network(args.scenario)
    order = identification_order(scenario)
    pairs = {frozenset(s.between) for s in scenario.springs}
    if not args.emulate and (args.rig or args.seed is not None):
        raise UserError("--rig and --seed are for --emulate")
    rig = load_rig(args.rig, pairs) if args.rig else None
    ports = {} if args.emulate else parse_serial(args.serial, scenario.robot_ids)
    missing = [rid for rid in scenario.robot_ids if not args.emulate and rid not in ports]
    if missing:
        raise UserError(f"--serial: give a port for every robot; missing {', '.join(missing)}")
    settling = args.settling_time or _dsr_settling_time(scenario, network)
    clock = MonotonicClock()
    step = np.array(scenario.trajectory.step, dtype=np.float64)
    direction = step if np.linalg.norm(step) > 0 else np.array([1.0, 0.0, 0.0])
    config = {robot.id: robot for robot in scenario.robots}
    sums: dict[str, float] = {}
    with contextlib.ExitStack() as stack:
        if args.emulate:
            links = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="cohesive-")))
            emulator = stack.enter_context(
                Emulator(scenario, scenario.robot_ids, links, rig, args.seed)
            )
            ports = {rid: str(path) for rid, path in emulator.ports.items()}
            max_speed = (rig.hardware if rig and rig.hardware else scenario.hardware).max_speed
        else:
            max_speed = scenario.hardware.max_speed
        drivers: dict[str, Driver] = {}
        for rid in scenario.robot_ids:
            gain = config[rid].force_sign * config[rid].force_scale
            link = LinkConfig(ports[rid], force_gain=gain, report_timeout=scenario.dt)
            drivers[rid] = stack.enter_context(SerialDriver(link, clock, Counter()))
        probe = Probe(drivers, clock, scenario.dt, direction)
        for number, step_ in enumerate(order, 1):
            if not args.json:
                out.write(f"[{number}/{len(order)}] moving {step_.robot} {args.distance:g} m\n")
                out.flush()
            sums[step_.robot] = probe.stiffness_sum(step_.robot, args.distance, 0.5 * max_speed)
    estimated = stiffnesses(order, sums)
    calibrated, gains = _calibrated(scenario, estimated, settling)
    _write(calibrated, args.out, args.scenario, settling)
    true = {frozenset(s.between): s.stiffness for s in (rig.springs if rig else [])}
    rows: list[dict[str, Any]] = []
    for spring in scenario.springs:
        pair = frozenset(spring.between)
        row: dict[str, Any] = {
            "between": list(spring.between),
            "estimated_n_m": estimated[pair],
            "scenario_n_m": spring.stiffness,
        }
        if args.emulate:
            actual = true.get(pair, spring.stiffness)
            row["rig_n_m"] = actual
            row["error_pct"] = 100.0 * (estimated[pair] - actual) / actual
        rows.append(row)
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


def _dsr_settling_time(scenario: Scenario, network: Network) -> float:
    from cohesive.protocols.errors import UserError
    from cohesive.twin.design import dsr_settling_time

    law = scenario.law
    if law.alpha is None or law.beta is None:
        raise UserError("--settling-time: the scenario has no DSR gains to keep; give T [s]")
    return float(dsr_settling_time(network.spectrum.modes(), law.alpha, law.beta, scenario.dt))


def _calibrated(
    scenario: Scenario, estimated: dict[frozenset[str], float], settling: float
) -> tuple[Scenario, Gains]:
    import msgspec

    from cohesive.protocols.scenario import Spring
    from cohesive.twin.design import select_gains
    from cohesive.twin.network import Network

    springs = [
        Spring(between=s.between, stiffness=estimated[frozenset(s.between)])
        for s in scenario.springs
    ]
    updated = msgspec.structs.replace(scenario, springs=springs)
    gains = select_gains(Network.from_scenario(updated), scenario.dt, settling)
    law = msgspec.structs.replace(
        scenario.law, alpha=gains.alpha, beta=gains.beta, gamma=gains.gamma
    )
    return msgspec.structs.replace(updated, law=law), gains


def _write(scenario: Scenario, path: str, source: str, settling: float) -> None:
    import msgspec
    import tomli_w

    from cohesive.protocols.errors import UserError
    from cohesive.protocols.hardware import Hardware
    from cohesive.protocols.scenario import Workspace

    data = _without_nones(msgspec.to_builtins(scenario))
    if scenario.hardware == Hardware():
        del data["hardware"]
    if scenario.workspace == Workspace():
        del data["workspace"]
    for robot in data["robots"]:
        if robot.get("force_sign") == 1 and robot.get("force_scale") == 1.0:
            del robot["force_sign"], robot["force_scale"]
    header = (
        f"# Calibrated by `cohesive calibrate` from {source}: spring stiffnesses measured [N/m],\n"
        f"# gains designed for a settling time of {settling:.4g} s. SI units.\n"
    )
    try:
        with open(path, "w", encoding="utf-8") as handle:
            handle.write(header + tomli_w.dumps(data))
    except OSError as exc:
        raise UserError(f"--out {path}: cannot write ({exc.strerror})") from None


def _without_nones(value: Any) -> Any:
    """TOML has no null: unset optional fields are left out."""
    if isinstance(value, dict):
        return {k: _without_nones(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_without_nones(v) for v in value]
    return value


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
