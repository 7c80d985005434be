"""The ``cohesive`` command: one entry point, one subcommand per job.

``main`` stays thin: it parses, dispatches to a command module's ``run`` and turns a user's
mistake (UserError) into one line on stderr with exit code 2. It ships with the agent, so a
robot with only protocols and agent installed has ``cohesive agent``; the commands of packages
that are not installed (the twin's, on a robot) are left out. Command modules import their
heavy dependencies inside ``run``, so ``--help`` is quick.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from types import ModuleType
from typing import NoReturn

from cohesive.agent.process import end_with_parent
from cohesive.protocols.errors import UserError

COMMANDS: dict[str, tuple[str, str]] = {
    "agent": ("cohesive.agent.commands.agent", "run one robot's agent (soft or hardware)"),
    "conformance": (
        "cohesive.agent.commands.conformance",
        "check a robot's firmware against the serial protocol, rule by rule",
    ),
    "sim": ("cohesive.twin.commands.sim", "simulate a scenario offline (paper Table I)"),
    "design": ("cohesive.twin.commands.design", "choose gains and check stability (paper Fig. 2)"),
    "paper": ("cohesive.twin.commands.paper", "regenerate the paper's simulation figures, Table I"),
    "twin": ("cohesive.twin.commands.twin", "run the digital twin: object model, virtual robots"),
    "up": ("cohesive.twin.commands.up", "run a whole trial: router, agents, twin, metrics"),
    "goal": ("cohesive.twin.commands.goal", "send the leaders a new goal (operator)"),
    "stop": ("cohesive.twin.commands.stop", "stop every robot now (operator)"),
    "fleet": ("cohesive.twin.commands.fleet", "list the robots present on a fleet (read only)"),
    "router": ("cohesive.twin.commands.router", "host a Zenoh router for a fleet"),
    "keys": ("cohesive.twin.commands.keys", "make a fleet's certificates, keys and router ACL"),
    "emulate": ("cohesive.twin.commands.emulate", "emulate robots' hardware on serial ports"),
    "calibrate": ("cohesive.twin.commands.calibrate", "measure the stiffnesses (paper IV-A)"),
    "trials": ("cohesive.twin.commands.trials", "repeat emulated trials of both laws (mean ± std)"),
    "demo": ("cohesive.twin.commands.demo", "the paper's trial live: both laws, viewer, table"),
    "record": ("cohesive.viewer.commands.record", "record a fleet's messages to MCAP (or salvage)"),
    "report": ("cohesive.viewer.commands.report", "metrics, Table I and figures from recordings"),
    "view": ("cohesive.viewer.commands.view", "watch a fleet live in the browser, or a recording"),
    "foxglove": ("cohesive.viewer.commands.foxglove", "serve a fleet live to the Foxglove app"),
}
"""Subcommand name → (module with add_arguments/run, one-line summary)."""

EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, ModuleType]]:
    """The full parser, and the command modules that could be imported."""
    parser = _Parser(
        prog="cohesive",
        description="Communication-free cohesive transport of a flexible object by a robot team, "
        "with the cohesive DSR law (Gombo, Tiwari and Devasia). SI units throughout.",
    )
    subparsers = parser.add_subparsers(
        dest="command", metavar="COMMAND", required=True, parser_class=_Parser
    )
    modules: dict[str, ModuleType] = {}
    for name, (module_name, summary) in COMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name and module_name.startswith(exc.name):
                continue  # that package is not installed here (a robot has no twin or viewer)
            raise
        modules[name] = module
        sub = subparsers.add_parser(
            name, help=summary, description=module.__doc__, formatter_class=_Formatter
        )
        module.add_arguments(sub)
    return parser, modules


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Keep the command docstrings' layout; each flag's help states its unit and default."""


class _Parser(argparse.ArgumentParser):
    """A parser whose mistakes are one line on stderr, exit code 2, pointing at --help."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USER_ERROR, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``cohesive`` with ``argv`` (default: sys.argv[1:]); returns the exit code."""
    parser, modules = build_parser()
    args = parser.parse_args(argv)
    try:
        end_with_parent(f"cohesive {args.command}")
        return int(modules[args.command].run(args, sys.stdout))
    except UserError as exc:
        print(f"cohesive {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print(f"cohesive {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
