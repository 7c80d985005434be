"""The paper's trial, live: both laws one after the other, as agent processes in real time,
watched in the browser and recorded, then Table I from the two recordings.

It hosts a Zenoh router for the whole demo, starts the viewer (its URL is printed first), runs
the baseline law and then the cohesive DSR law, each with the recorder on, and prints the
comparison of the two recordings with `cohesive report`. The viewer, recorder and report are
the viewer package's commands, run as processes: they observe, the demo drives. No hardware is
needed. The recordings and the report's figures stay in --out; `cohesive view --replay
DIR/dsr.mcap` plays one again. The viewer stays open after Table I until Ctrl-C (--view-exit:
the demo ends with the table). Ctrl-C ends every process.

--secure runs the whole demo secured: its router serves mTLS only with the fleet's ACL, each
agent and the twin prove their identities, the viewer and the recorder watch as `observer`.
A bare --secure makes a throwaway key folder for the scenario (its path is printed), removed
at exit, Ctrl-C included; --secure DIR uses the key folder DIR.

examples:
  cohesive demo
  cohesive demo --duration 60 --port 8081 --out demo
  cohesive demo --duration 10 --view-exit
  cohesive demo --secure
"""

from __future__ import annotations

import argparse
import contextlib
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from cohesive.agent.scheduling import add_rt_priority_argument
from cohesive.cli.flags import LAW_KINDS, positive
from cohesive.protocols.session import THROWAWAY_KEYS, NetworkOptions, add_network_arguments
from cohesive.twin.commands.shipped import SHIPPED, scenario_path
from cohesive.twin.commands.terminal import announcer, status_line

if TYPE_CHECKING:
    from cohesive.protocols.scenario import Scenario
    from cohesive.twin.launcher import Plan

DURATION = 30.0
"""Seconds of each law's trial: the source covers most of its 0.5 m step by then."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive demo``."""
    parser.add_argument("--scenario", metavar="FILE", help=f"scenario (default: {SHIPPED})")
    parser.add_argument(
        "--duration",
        type=positive,
        default=DURATION,
        metavar="S",
        help=f"length of each law's trial [s] (default: {DURATION:g})",
    )
    parser.add_argument(
        "--port",
        type=int,
        help="the viewer's HTTP port; a port that is taken is an error (default: 8080 or the "
        "next free port)",
    )
    parser.add_argument(
        "--view-exit",
        action="store_true",
        help="end the viewer with Table I (default: it stays open until Ctrl-C)",
    )
    parser.add_argument(
        "--out", metavar="DIR", help="recordings and figures (default: cohesive-demo-<time>)"
    )
    add_rt_priority_argument(parser)
    add_network_arguments(parser, "router, the router it hosts", throwaway=True)


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Run ``cohesive demo``; returns the exit code."""
    import tempfile
    import time

    from cohesive.agent.process import interrupt_on_sigterm
    from cohesive.agent.scheduling import rt_priority_for_new_threads
    from cohesive.protocols.errors import UserError
    from cohesive.protocols.session import network_options, open_session
    from cohesive.twin.launcher import LaunchError, Plan, hold_open, start_viewer
    from cohesive.twin.law_check import load_network
    from cohesive.twin.security.acl import router_settings

    path = str(scenario_path(args.scenario))
    scenario, _ = load_network(path)
    folder = Path(args.out or f"cohesive-demo-{time.strftime('%Y%m%d-%H%M%S')}")
    recordings = {kind: folder / f"{kind}.mcap" for kind in LAW_KINDS}
    taken = [str(p) for p in recordings.values() if p.exists()]
    if taken:
        raise UserError(f"--out: {', '.join(taken)} exists; choose another folder")
    folder.mkdir(parents=True, exist_ok=True)
    tty = sys.stderr.isatty()
    progress, announce = status_line(tty), announcer(tty)

    def plan_for(kind: str) -> Plan:
        return Plan(
            scenario_path=path,
            scenario=scenario,
            agents=list(scenario.robot_ids),
            clock="realtime",
            law=kind,
            duration=args.duration,
            record=str(recordings[kind]),
            rt_priority=args.rt_priority,
        )

    with (
        interrupt_on_sigterm(),
        tempfile.TemporaryDirectory(prefix="cohesive-demo-") as logs,
        _key_folder(args, scenario) as secure,
    ):
        given = argparse.Namespace(**{**vars(args), "secure": secure})
        options = network_options(given, "router").for_router()
        endpoint = options.listening[0]
        argv = [sys.executable, "-m", "cohesive.cli", "view"]
        argv += [] if args.port is None else ["--port", str(args.port)]
        argv += ["--scenario", path, *options.child_argv(endpoint)]
        try:
            viewer, url = start_viewer(argv, Path(logs), "--port")
        except LaunchError as exc:
            print(f"cohesive demo: error: {exc}", file=sys.stderr)
            return 1
        try:
            announce(f"viewer: {url}  (open it in a browser; it follows both trials)")
            if args.secure is THROWAWAY_KEYS:
                announce(f"keys: a throwaway key folder {secure} (removed at exit)")
            with rt_priority_for_new_threads(args.rt_priority):  # the router's threads
                router = open_session(options, "router", router_settings(options))
            with router:
                code = _trials(plan_for, options, endpoint, progress, announce)
            code = code or _table(recordings, folder, out)
            out.flush()
            if not args.view_exit:
                hold_open(viewer, url, announce)
            return code
        finally:
            viewer.end()


@contextlib.contextmanager
def _key_folder(args: argparse.Namespace, scenario: Scenario) -> Iterator[str | None]:
    """The --secure key folder: a throwaway one for the scenario (removed on exit, Ctrl-C
    included) for a bare --secure, else the one given, or None."""
    if args.secure is not THROWAWAY_KEYS:
        yield args.secure
        return
    import datetime as dt

    from cohesive.protocols.endpoints import address
    from cohesive.protocols.keys import DEFAULT_FLEET, check_fleet
    from cohesive.twin.security.folder import throwaway_folder

    listening = NetworkOptions(listen=tuple(args.listen), config_file=args.zenoh_config).listening
    with throwaway_folder(
        fleet=check_fleet(args.fleet or DEFAULT_FLEET),
        scenario=scenario.name,
        robots=scenario.robot_ids,
        hosts=[address(endpoint)[0] for endpoint in listening],
        now=dt.datetime.now(dt.UTC),
    ) as keys:
        yield str(keys.folder)


def _table(recordings: dict[str, Path], folder: Path, out: TextIO) -> int:
    """Table I from the two recordings (`cohesive report`, which ends with the demo); its exit
    code."""
    from cohesive.agent.process import lifeline_popen

    compared = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "report", str(recordings["baseline"]),
         str(recordings["dsr"]), "--out", str(folder / "report")],
        capture_output=True, text=True, check=False, **lifeline_popen(),
    )  # fmt: skip
    out.write("\n" + compared.stdout)
    if compared.returncode:
        print(compared.stderr, end="", file=sys.stderr)
        return compared.returncode
    out.write(f"\nreplay: cohesive view --replay {recordings['dsr']}\n")
    return 0


def _trials(
    plan_for: Callable[[str], Plan],
    options: NetworkOptions,
    endpoint: str,
    progress: Callable[[str], None],
    announce: Callable[[str], None],
) -> int:
    """Both laws' trials on the demo's router; 1 (after saying why) when one fails."""
    from cohesive.twin.launcher import Launcher, LaunchError

    for number, kind in enumerate(LAW_KINDS, 1):
        plan = plan_for(kind)
        announce(f"trial {number}/{len(LAW_KINDS)}: {kind}, {plan.duration:g} s in real time")
        launcher = Launcher(plan, options, progress, router=endpoint, announce=announce)
        try:
            launcher.run()
        except LaunchError as exc:
            print(f"cohesive demo: error: {kind} trial: {exc}", file=sys.stderr)
            return 1
        finally:
            launcher.close()
    return 0
