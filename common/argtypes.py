"""argparse value types shared by every command, so bad flags fail the same clear way (exit 2)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def finite_float(text: str) -> float:
    """A finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} must be finite")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0."""
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive finite number")
    return value


def float_in(low: float, high: float) -> Callable[[str], float]:
    """A number in [low, high)."""

    def parse(text: str) -> float:
        value = finite_float(text)
        if not low <= value < high:
            raise argparse.ArgumentTypeError(f"{text!r} must be in [{low:g}, {high:g})")
        return value

    return parse
