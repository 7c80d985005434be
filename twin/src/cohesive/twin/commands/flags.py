"""Argument types shared by the twin's commands: each rejects a bad value with one line."""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from pathlib import Path


def positive(value: str) -> float:
    """A finite number > 0."""
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
    if not (math.isfinite(number) and number > 0.0):
        raise argparse.ArgumentTypeError(f"{value!r}: allowed is a finite number > 0")
    return number


def whole(value: str) -> int:
    """A whole number ≥ 0."""
    try:
        number = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a whole number") from None
    if number < 0:
        raise argparse.ArgumentTypeError(f"{value!r}: allowed is a whole number ≥ 0")
    return number


def output_file(*suffixes: str) -> Callable[[str], str]:
    """A file to write later, checked now: its folder exists and is writable, and its name ends
    with one of ``suffixes`` (any name when none are given)."""

    def check(value: str) -> str:
        path = Path(value)
        if suffixes and path.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(
                f"{value!r}: allowed is a file name ending in {' or '.join(suffixes)}"
            )
        folder = path.parent if str(path.parent) else Path(".")
        if not folder.is_dir():
            raise argparse.ArgumentTypeError(f"{value!r}: folder {str(folder)!r} does not exist")
        if not os.access(folder, os.W_OK):
            raise argparse.ArgumentTypeError(f"{value!r}: folder {str(folder)!r} is not writable")
        return value

    return check


def folder_to_fill(value: str) -> str:
    """A folder to write into: it exists, or its parent does (then it is made)."""
    path = Path(value)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{value!r} exists and is not a folder")
    parent = path if path.is_dir() else path.parent
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(
            f"{value!r}: folder {str(parent)!r} does not exist; create it first"
        )
    if not os.access(parent, os.W_OK):
        raise argparse.ArgumentTypeError(f"{value!r}: folder {str(parent)!r} is not writable")
    return value
