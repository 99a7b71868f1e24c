"""argparse value types shared by every command, so bad flags fail the same clear way (exit 2)."""

from __future__ import annotations

import argparse
import math
import sys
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


class _Renamed(argparse.Action):
    """A flag's former spelling: hidden from ``--help``, it acts as the flag it became and says so in one
    line on stderr, so old scripts keep working and their authors learn the one spelling."""

    def __init__(self, option_strings: list[str], dest: str, *, target: argparse.Action, **kwargs: object) -> None:
        if target.required or target.nargs in ("*", "+", argparse.REMAINDER):
            raise ValueError(f"{option_strings[0]}: a required or many-valued target cannot have a former spelling")
        nargs = None if not target.option_strings else target.nargs  # a positional's '?' is one value here
        super().__init__(
            option_strings,
            dest,
            nargs=nargs,
            const=target.const,
            type=target.type,
            choices=target.choices,
            metavar=target.metavar,
            help=argparse.SUPPRESS,
            **kwargs,  # type: ignore[arg-type]
        )
        self.target = target

    @property
    def now(self) -> str:
        """How the flag is spelled now."""
        if self.target.option_strings:
            return self.target.option_strings[0]
        return f"the positional {self.target.metavar or self.target.dest.upper()}"

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: object,
        option_string: str | None = None,
    ) -> None:
        print(f"{parser.prog}: {option_string} is now {self.now}", file=sys.stderr)
        self.target(parser, namespace, values, option_string)


def renamed(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    old: str,
    new: str,
    default: object = argparse.SUPPRESS,
) -> None:
    """Accept ``old`` as a former spelling of ``new`` (an option string or a positional's dest, added
    already): hidden from ``--help``, a one-line note on stderr when used. ``default``: the value the
    destination gets when neither is given (for a positional that must not overwrite it)."""
    # argparse keeps no public index of its actions; groups share their parser's.
    target = parser._option_string_actions.get(new) or next(
        a for a in parser._actions if not a.option_strings and a.dest == new
    )
    # In the target's mutually exclusive group, if it has one: --lockstep --rate 2 stays refused.
    groups = getattr(parser, "_mutually_exclusive_groups", [])
    home = next((g for g in groups if target in g._group_actions), parser)
    home.add_argument(old, dest=target.dest, action=_Renamed, target=target, default=default)


def add_time_limit_argument(parser: argparse.ArgumentParser) -> None:
    """``--time-limit-s S``: the episode's sim time, one spelling wherever a command runs a world."""
    parser.add_argument(
        "--time-limit-s",
        type=positive_float,
        metavar="S",
        help="end the episode after this much sim time (default: the scenario's)",
    )


def add_clock_arguments(parser: argparse.ArgumentParser) -> None:
    """The sim's clock, one spelling wherever a command paces a world: ``--lockstep`` or ``--speed X``."""
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", action="store_true", help="deterministic lockstep clock")
    clock.add_argument("--speed", type=positive_float, default=1.0, metavar="X", help="real-time factor (default 1)")
