"""What a command shows on stderr while it works: one status line rewritten in place on a
terminal, and announcements, each on a line of its own."""

from __future__ import annotations

import sys
from collections.abc import Callable

WIDTH = 60
"""Characters a status line is padded to, so that a shorter one covers a longer one."""


def status_line(tty: bool) -> Callable[[str], None]:
    """A progress callback that rewrites one line of stderr on a terminal, silent otherwise."""

    def progress(text: str) -> None:
        if tty:
            print(f"\r{text:{WIDTH}}", end="", file=sys.stderr, flush=True)

    return progress


def announcer(tty: bool) -> Callable[[str], None]:
    """A callback that prints a line to stderr; on a terminal it covers the status line."""

    def announce(line: str) -> None:
        print(f"\r{line:{WIDTH}}" if tty else line, file=sys.stderr, flush=True)

    return announce
