"""Compiling the reference firmware's C test programs (firmware/tests/) for the tests, with the
flags the firmware promises to be clean under (C99, -Wall -Wextra -Werror -pedantic)."""

from __future__ import annotations

import subprocess
from pathlib import Path

from cohesive.twin.emulation.native_build import SOURCE_DIR, compiler

WARNINGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")


def build(out: Path, sources: list[str], *flags: str) -> Path:
    """``out`` compiled from ``sources`` (paths under firmware/), with ``flags``."""
    paths = [str(SOURCE_DIR / source) for source in sources]
    argv = [compiler(), *WARNINGS, *flags, f"-I{SOURCE_DIR}", "-o", str(out), *paths, "-lm"]
    done = subprocess.run(argv, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return out
