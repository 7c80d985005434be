"""The viewer's CPU cost at 1000 robots and 30 frames/s, against the same arrays pushed
straight through viser, in the same run.

Each run serves a fresh ``viser.ViserServer`` on a free loopback port with one connected client
(``bench/_viser_client.py``, a child process that reads and discards every message, so its CPU
is not counted) and drives it for ``--seconds`` at ``--rate`` frames/s on absolute deadlines.
The figure is this process's CPU time (``time.process_time``: every thread, viser's event
loop and its serialising included) over the wall time, as a fraction of one core.

- **bare viser**: one batched mesh and one line-segments node, and per frame the precomputed
  robot positions and colours and spring end points and colours assigned to them (the least a
  viewer of this scene can send).
- **viewer**: ``cohesive.viewer`` as ``cohesive view`` runs it: per frame a Snapshot payload
  (msgpack, as on the network) into ``FleetState.receive``, the frame composed and pushed by
  ``Viewer.show``, the panels (status, health, plots) refreshed every sixth frame (5 Hz).
- **viewer + states**: the same, with every robot's RobotState payload decoded each frame too
  (a live fleet whose robots are all agents; the live feed decodes one state per robot a frame).

The network is a grid of 25 × 40 robots (``topologies.grid``) moving in a travelling wave.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np
import viser
from _common import guarded_main

from cohesive.protocols import keys
from cohesive.protocols.messages import RobotState, Snapshot, encode
from cohesive.twin.topologies import grid
from cohesive.viewer.app import Viewer
from cohesive.viewer.fleet import FleetState
from cohesive.viewer.frame import Options, compose
from cohesive.viewer.render import icosphere, shown_as
from cohesive.viewer.scene import Layout, layout_of

CLIENT = Path(__file__).resolve().with_name("_viser_client.py")
FLEET = "bench"
AIM = 0.20
"""The viewer's aim: under this fraction of one core at 1000 robots and 30 Hz."""
CYCLE = 90
"""Distinct frames of motion, replayed in a loop (3 s at 30 Hz)."""
GRACE = 10.0
"""Seconds the client gets to connect, and to exit once the server stops."""
PANEL_EVERY = 6
"""Panels refresh every this many frames (5 Hz at 30 Hz, as in ``cohesive view``)."""


@dataclass(frozen=True)
class Motion:
    """Precomputed frames: network payloads and the arrays they make."""

    layout: Layout
    snapshots: list[bytes]
    states: list[list[tuple[str, bytes]]]
    """Per frame, (key, payload) of every robot's RobotState."""
    positions: list[np.ndarray]
    """Per frame, n × 3 float32 world positions [m]."""
    colours: np.ndarray
    segments: list[np.ndarray]
    segment_colours: list[np.ndarray]


def motion(rows: int, cols: int) -> Motion:
    """A travelling wave over a rows × cols grid, CYCLE frames long."""
    layout = layout_of(grid(rows, cols))
    n = layout.size
    phase = 2 * np.pi * (layout.homes[:, 0] + layout.homes[:, 1]) / 3.0
    snapshots, states, positions, segments, segment_colours = [], [], [], [], []
    fleet = FleetState(layout, record_series=False)
    colours = np.zeros((n, 3), np.uint8)
    for m in range(CYCLE):
        t = m / 30.0
        displacement = np.zeros((n, 3))
        displacement[:, 1] = 0.05 * np.sin(2 * np.pi * t / 3.0 + phase)
        forces = np.zeros((n, 3))
        forces[:, 1] = -0.5 * displacement[:, 1]
        payload = encode(
            Snapshot(
                step=m,
                time=t,
                positions=displacement.astype("<f8").tobytes(),
                forces=forces.astype("<f8").tobytes(),
                deformation=float(np.ptp(displacement[:, 1])),
                source=(0.0, 0.05, 0.0),
            )
        )
        snapshots.append(payload)
        states.append([(keys.robot_state(FLEET, rid), _state(rid, m, t)) for rid in layout.ids])
        fleet.receive(keys.twin(FLEET, "snapshot"), payload, t)
        frame = compose(fleet, t, Options())
        positions.append(frame.positions.astype(np.float32))
        colours = shown_as(frame.colours)
        segments.append(frame.segments.astype(np.float32))
        segment_colours.append(shown_as(frame.segment_colours))
    return Motion(layout, snapshots, states, positions, colours, segments, segment_colours)


def _state(robot: str, step: int, time_s: float) -> bytes:
    zero = (0.0, 0.0, 0.0)
    return encode(
        RobotState(
            robot=robot,
            step=step,
            time=time_s,
            position=zero,
            origin=zero,
            force=zero,
            velocity=zero,
            command_time=time_s,
            hold_after=1 / 30,
            law="dsr",
            running=True,
        )
    )


@dataclass(frozen=True)
class Run:
    """One timed run."""

    cpu: float
    """CPU seconds of this process per wall second (1.0 = one core)."""
    frames_per_s: float
    sent_kb_per_s: float
    """What the client received over the timed seconds [kB/s] (the initial scene included)."""


def timed(
    setup: Callable[[viser.ViserServer], Callable[[int], None]], rate: float, seconds: float
) -> Run:
    """Serve, connect the client, then call the frame function ``rate`` times a second."""
    with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner
        server = viser.ViserServer("127.0.0.1", 0, verbose=False)
    client = None
    try:
        frame = setup(server)
        url = f"ws://127.0.0.1:{server.get_port()}"
        client = subprocess.Popen(
            [sys.executable, str(CLIENT), "--url", url], stdout=subprocess.PIPE, text=True
        )
        assert client.stdout is not None
        if client.stdout.readline().strip() != "connected":
            raise RuntimeError(f"the viser client did not connect (code {client.poll()})")
        period = 1.0 / rate
        frame(0)  # the first frame's arrays replace the initial ones, outside the timing
        began_wall, began_cpu = time.perf_counter(), time.process_time()
        deadline, frames = began_wall, 0
        while time.perf_counter() - began_wall < seconds:
            frames += 1
            frame(frames)
            deadline += period
            time.sleep(max(deadline - time.perf_counter(), 0.0))
        wall = time.perf_counter() - began_wall
        cpu = time.process_time() - began_cpu
    finally:
        with contextlib.redirect_stdout(io.StringIO()):  # viser says it stopped
            server.stop()
        if client is not None:
            out, _ = client.communicate(timeout=GRACE)
    report = json.loads(out.strip().splitlines()[-1])
    return Run(cpu / wall, frames / wall, report["bytes"] / 1e3 / wall)


def bare(scene: Motion) -> Callable[[viser.ViserServer], Callable[[int], None]]:
    """The baseline: precomputed arrays straight into two viser nodes."""

    def setup(server: viser.ViserServer) -> Callable[[int], None]:
        unit, faces = icosphere()
        n = scene.layout.size
        robots = server.scene.add_batched_meshes_simple(
            "/robots",
            unit * 0.045,
            faces,
            np.tile([1.0, 0, 0, 0], (n, 1)),
            scene.positions[0],
            batched_colors=scene.colours,
        )
        springs = server.scene.add_line_segments(
            "/object",
            scene.segments[0],
            scene.segment_colours[0],
            thickness=6.0,
            thickness_units="screen",
        )

        def frame(m: int) -> None:
            k = m % CYCLE
            with server.atomic():
                robots.batched_positions = scene.positions[k]
                robots.batched_colors = scene.colours
                springs.points = scene.segments[k]
                springs.colors = scene.segment_colours[k]

        return frame

    return setup


def through_viewer(
    scene: Motion, states: bool
) -> Callable[[viser.ViserServer], Callable[[int], None]]:
    """The viewer's own path, from payloads to the browser."""

    def setup(server: viser.ViserServer) -> Callable[[int], None]:
        fleet = FleetState(scene.layout)
        viewer = Viewer(server, fleet, "bench")
        snapshot_key = keys.twin(FLEET, "snapshot")
        started = time.time()

        def frame(m: int) -> None:
            k = m % CYCLE
            now = time.time()
            fleet.receive(snapshot_key, scene.snapshots[k], now)
            if states:
                for key, payload in scene.states[k]:
                    fleet.receive(key, payload, now)
            viewer.show(now - started, panels=m % PANEL_EVERY == 0)

        return frame

    return setup


def parser() -> argparse.ArgumentParser:
    """The command line."""
    ap = argparse.ArgumentParser(
        prog="bench/viewer.py",
        description=(
            "CPU (fraction of one core) of the viewer's update path at 1000 robots and 30 Hz, "
            "against the same arrays pushed straight through viser, with one client connected."
        ),
    )
    ap.add_argument("--rows", type=int, default=25, help="grid rows (default: 25)")
    ap.add_argument("--cols", type=int, default=40, help="grid columns (default: 40)")
    ap.add_argument("--rate", type=float, default=30.0, help="frames/s (default: 30)")
    ap.add_argument("--seconds", type=float, default=5.0, help="per run (default: 5)")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved rounds (default: 3)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    return ap


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print the report (or JSON)."""
    if args.rows < 2 or args.cols < 2 or args.rate <= 0 or args.seconds <= 0 or args.repeats < 1:
        parser().error("--rows and --cols ≥ 2; --rate, --seconds > 0; --repeats ≥ 1")
    began = time.perf_counter()
    scene = motion(args.rows, args.cols)
    kinds = {
        "bare viser": bare(scene),
        "viewer": through_viewer(scene, states=False),
        "viewer + states": through_viewer(scene, states=True),
    }
    runs: dict[str, list[Run]] = {name: [] for name in kinds}
    for _ in range(args.repeats):
        for name, setup in kinds.items():
            runs[name].append(timed(setup, args.rate, args.seconds))
    best = {name: min(done, key=lambda r: r.cpu) for name, done in runs.items()}
    base = best["bare viser"].cpu
    met = best["viewer"].cpu < AIM
    info = {
        "python": platform.python_version(),
        "viser": metadata.version("viser"),
        "cpus": os.cpu_count(),
        "machine": platform.machine(),
    }
    if args.json:
        report = {
            "robots": scene.layout.size,
            "springs": len(scene.layout.springs),
            "rate": args.rate,
            "seconds": args.seconds,
            "repeats": args.repeats,
            **info,
            "runs": {name: [r.__dict__ for r in done] for name, done in runs.items()},
            "best_cpu": {name: r.cpu for name, r in best.items()},
            "viewer_over_bare": best["viewer"].cpu / base,
            "viewer_states_over_bare": best["viewer + states"].cpu / base,
            "aim_met": met,
            "wall_s": time.perf_counter() - began,
        }
        json.dump(report, sys.stdout, indent=2)
        print()
        return 0
    lines = [
        f"cohesive viewer vs bare viser — {scene.layout.size} robots (grid {args.rows}×"
        f"{args.cols}, {len(scene.layout.springs)} springs) at {args.rate:g} Hz, one client, "
        f"least CPU of {args.repeats} runs of {args.seconds:g} s",
        f"python {info['python']}, viser {info['viser']}, {info['cpus']} cpus ({info['machine']})",
        "",
    ]
    for name, r in best.items():
        lines.append(
            f"  {name:<17} {100 * r.cpu:5.1f} % of one core   ({r.frames_per_s:.1f} frames/s, "
            f"{r.sent_kb_per_s:,.0f} kB/s to the client)"
        )
    lines += [
        f"  viewer/bare       {best['viewer'].cpu / base:5.2f}",
        f"  +states/bare      {best['viewer + states'].cpu / base:5.2f}",
        "",
        f"aim: viewer under {100 * AIM:.0f} % of one core: {'met' if met else 'NOT met'}",
        f"whole run {time.perf_counter() - began:.1f} s",
    ]
    print("\n".join(lines))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the command line and run (see ``_common.guarded_main``)."""
    return guarded_main("viewer.py", parser(), run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
