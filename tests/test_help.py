"""Every command's --help: each flag explains itself, states its real default once, and a
number-valued flag states its unit; the router offers only what fits a router."""

from __future__ import annotations

import argparse
import re

import pytest

from cohesive.cli import build_parser
from cohesive.cli.flags import positive

PARSER, _ = build_parser()
SUBPARSERS = next(a for a in PARSER._actions if isinstance(a, argparse._SubParsersAction))
COMMANDS = sorted(SUBPARSERS.choices)
UNITLESS = {"--seed", "--repeat", "--port", "--baud", "--sensing-delay"}
"""Number-valued flags that count things rather than measure them."""


def _options(command: str) -> list[argparse.Action]:
    parser = SUBPARSERS.choices[command]
    return [a for a in parser._actions if a.option_strings and a.dest != "help"]


@pytest.mark.parametrize("command", COMMANDS)
def test_each_flag_states_its_default_once_and_its_unit(command: str) -> None:
    text = SUBPARSERS.choices[command].format_help()
    assert "(default: None)" not in text
    assert "(default: [])" not in text
    for action in _options(command):
        flag = action.option_strings[-1]
        assert action.help, f"{command} {flag} has no help"
        assert action.help.count("(default: ") <= 1, f"{command} {flag}: {action.help}"
        takes_value = action.nargs != 0
        if takes_value and not action.required and action.default not in (None, [], False):
            assert "(default: " in action.help, f"{command} {flag}: {action.help}"
        if action.type in (positive, float) and flag not in UNITLESS:
            assert re.search(r"\[[^\]]+\]", action.help), f"{command} {flag} has no unit"


def test_clock_and_duration_are_explained_where_they_appear() -> None:
    for command in ("up", "agent", "twin"):
        clock = next(a for a in _options(command) if a.dest == "clock")
        assert "(default: realtime)" in str(clock.help)
    for command in ("up", "twin", "trials"):
        duration = next(a for a in _options(command) if a.dest == "duration")
        assert "[s]" in str(duration.help)


def test_the_router_takes_only_what_fits_a_router() -> None:
    flags = {flag for a in _options("router") for flag in a.option_strings}
    assert "--connect" not in flags
    assert "--fleet" not in flags
    assert "--listen" in flags
