"""Argument types shared by the twin's commands: each rejects a bad value with one line."""

from __future__ import annotations

import argparse
import math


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
