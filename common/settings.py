"""Settings as msgspec Structs, and their command-line flags generated from them.

Each graph member declares its settings as a Struct beside its core (the planner's
``PlannerSettings``, the controller's ``ControllerSettings``, the sim's ``SimConfig``);
this module turns a Struct into flags, flags back into the Struct, and the Struct into
the argv that gives it, so a field is written once: its name is the flag (``q_star_m``:
``--q-star-m``), its ``msgspec.Meta(description=...)`` the help, its type and bounds the
check. A bool defaulting to True is switched off by ``--no-NAME``; one defaulting to
False on by ``--NAME``; ``float | None`` with a default takes ``none`` for None. A
field's former spelling is still accepted, hidden from ``--help`` and noted on stderr when used
(``Meta(extra={"aliases": [...]})``).

The profile and the obstacle source are shared by planner and controller, so they
are flags of their own here, added once per command.
"""

from __future__ import annotations

import argparse
import operator
import types
import typing
from collections.abc import Callable, Iterable
from typing import Annotated, Any, Literal, TypeVar

import msgspec

from .argtypes import finite_float, renamed
from .obstacles import OBSTACLE_SOURCES, ObstacleSource

S = TypeVar("S", bound=msgspec.Struct)

#: A setting that must be a finite number > 0 (a gain, a limit).
Positive = Annotated[float, msgspec.Meta(gt=0.0)]

#: ``smooth`` (the default): conic pull, repulsion scaled to it, routes and sub-goals, no spinning on the
#: spot; ``paper``: the source paper's field and controller exactly (docs/contract/equations.md, corrected).
Profile = Literal["smooth", "paper"]
PROFILES: tuple[Profile, ...] = ("smooth", "paper")
DEFAULT_PROFILE: Profile = "smooth"


def profile_obstacles(profile: Profile) -> ObstacleSource:
    """A profile's obstacle source: the default profile layers the map and the scan; the paper's plans
    from the map, as the source paper did."""
    return "layered" if profile == "smooth" else "map"


def add_profile_argument(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    parser.add_argument(
        "--profile",
        choices=PROFILES,
        default=DEFAULT_PROFILE,
        help="smooth (default): conic pull, a margin, routes out of traps; paper: the source paper's field exactly",
    )


def add_obstacle_arguments(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    parser.add_argument(
        "--obstacles",
        choices=OBSTACLE_SOURCES,
        help="where the planner takes obstacles from: the map (robot/obstacles), the lidar alone (robot/scan), or "
        "layered, both (default: the profile's, layered for smooth, map for paper)",
    )


def obstacles_of(args: argparse.Namespace) -> ObstacleSource:
    """The obstacle source those flags give (``--obstacles``, else the ``--profile``'s)."""
    return profile_obstacles(args.profile) if args.obstacles is None else args.obstacles


# -- one field ---------------------------------------------------------------------------
def _field_type(annotation: Any) -> tuple[Any, bool, list[msgspec.Meta]]:
    """(the type, whether None is allowed, every Meta on the way) of a field annotation: Annotated and
    ``X | None`` are taken apart, in either order (msgspec wants bounds inside the union)."""
    metas: list[msgspec.Meta] = []
    allow_none = False
    while True:
        if typing.get_origin(annotation) is typing.Annotated:
            annotation, *extras = typing.get_args(annotation)
            metas += [m for m in extras if isinstance(m, msgspec.Meta)]
        elif typing.get_origin(annotation) in (typing.Union, types.UnionType) and type(None) in typing.get_args(
            annotation
        ):
            rest = [a for a in typing.get_args(annotation) if a is not type(None)]
            if len(rest) != 1:
                return annotation, True, metas
            annotation, allow_none = rest[0], True
        else:
            return annotation, allow_none, metas


def _meta(metas: list[msgspec.Meta], name: str) -> Any:
    return next((getattr(m, name) for m in metas if getattr(m, name) is not None), None)


#: msgspec's numeric bounds, as the check each makes and the words that say it.
_BOUNDS = (("ge", operator.ge, ">="), ("gt", operator.gt, ">"), ("le", operator.le, "<="), ("lt", operator.lt, "<"))


def _number_parser(metas: list[msgspec.Meta], allow_none: bool) -> Callable[[str], float | None]:
    checks = [(bound, test, says) for name, test, says in _BOUNDS if (bound := _meta(metas, name)) is not None]

    def parse(text: str) -> float | None:
        if allow_none and text.strip().lower() == "none":
            return None
        value = finite_float(text)
        for bound, test, says in checks:
            if not test(value, bound):
                raise argparse.ArgumentTypeError(f"{text!r} must be {says} {bound:g}")
        return value

    return parse


def flag_of(name: str) -> str:
    return "--" + name.replace("_", "-")


def _hints(struct_type: type[msgspec.Struct]) -> dict[str, Any]:
    return typing.get_type_hints(struct_type, include_extras=True)


def add_struct_arguments(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    struct_type: type[msgspec.Struct],
    *,
    skip: Iterable[str] = (),
    defaults: msgspec.Struct | None = None,
) -> None:
    """One flag per field of ``struct_type`` (``skip``: fields a command sets otherwise, e.g. the profile).

    ``defaults``: the values the help shows (a Struct of that type; default: its own defaults).
    """
    shown = defaults if defaults is not None else struct_type()
    hints = _hints(struct_type)
    for field in msgspec.structs.fields(struct_type):
        if field.name in skip:
            continue
        base, allow_none, metas = _field_type(hints[field.name])
        text = _meta(metas, "description") or field.name.replace("_", " ")
        aliases = list((_meta(metas, "extra") or {}).get("aliases", ()))
        default = getattr(shown, field.name)
        dest = {"dest": field.name, "default": argparse.SUPPRESS}
        flag = flag_of("no_" + field.name) if base is bool and field.default is True else flag_of(field.name)
        if base is bool:
            action = "store_false" if field.default is True else "store_true"
            parser.add_argument(flag, action=action, help=text, **dest)
        elif typing.get_origin(base) is Literal:
            parser.add_argument(flag, choices=typing.get_args(base), help=f"{text} (default {default})", **dest)
        elif base in (float, int):
            shows = "the profile's" if default is None and allow_none else default
            parser.add_argument(
                flag,
                type=_number_parser(metas, allow_none),
                metavar="NONE|X" if allow_none and field.default is not None else "X",
                help=f"{text} (default {shows})",
                **dest,
            )
        else:
            metavar = (_meta(metas, "extra") or {}).get("metavar")
            parser.add_argument(flag, metavar=metavar, help=f"{text} (default {default})", **dest)
        for alias in aliases:
            renamed(parser, alias, flag)


def struct_from_args(struct_type: type[S], args: argparse.Namespace, **fixed: object) -> S:
    """The Struct those flags give: each field given on the command line, else its default; ``fixed``
    sets fields the command takes otherwise (the shared ``--profile``)."""
    given = {f.name: getattr(args, f.name) for f in msgspec.structs.fields(struct_type) if hasattr(args, f.name)}
    return struct_type(**{**given, **fixed})


def struct_argv(settings: msgspec.Struct, *, skip: Iterable[str] = ()) -> list[str]:
    """The flags that give ``settings`` (only the fields that differ from the defaults: argv stays short)."""
    default = type(settings)()
    hints = _hints(type(settings))
    argv: list[str] = []
    for field in msgspec.structs.fields(type(settings)):
        value = getattr(settings, field.name)
        if field.name in skip or value == getattr(default, field.name):
            continue
        if _field_type(hints[field.name])[0] is bool:
            argv.append(flag_of(field.name) if value else flag_of("no_" + field.name))
        else:
            text = "none" if value is None else (repr(value) if isinstance(value, float) else str(value))
            argv += [flag_of(field.name), text]
    return argv


def as_field_name(written: str) -> str:
    """A flag as the field name it spells (``--q-star-m``, ``q-star-m`` → ``q_star_m``): :func:`flag_of` backwards."""
    return written.strip().removeprefix("--").replace("-", "_")


def field_named(struct_type: type[msgspec.Struct], name: str) -> str | None:
    """The field of ``struct_type`` that ``name`` means, however a user writes it: the field (``q_star_m``),
    its flag (``--q-star-m``, ``q-star-m``) or a former spelling (``q_star``); None if none."""
    wanted = as_field_name(name)
    hints = _hints(struct_type)
    for field in msgspec.structs.fields(struct_type):
        aliases = (_meta(_field_type(hints[field.name])[2], "extra") or {}).get("aliases", ())
        if wanted == field.name or wanted in map(as_field_name, aliases):
            return field.name
    return None
