"""Key expressions, all under one namespace prefix (default ``robot``).

Several robots can share a Zenoh network by giving each its own ``--ns``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

DEFAULT_NAMESPACE = "robot"

_CHUNK = re.compile(r"^[A-Za-z0-9_\-.]+$")


def validate_namespace(namespace: str) -> str:
    """Return ``namespace`` if it is one or more plain key chunks, else raise ValueError.

    Wildcards (``*``, ``**``), ``$``, ``?``, ``#`` and empty chunks are refused:
    a namespace names concrete keys, it is not a pattern.
    """
    chunks = namespace.split("/")
    if not namespace or any(not _CHUNK.match(chunk) for chunk in chunks):
        raise ValueError(
            f"invalid namespace {namespace!r}: use chunks of letters, digits, '_', '-', '.' separated by '/'"
        )
    return namespace


class _Topic:
    """One topic of the contract: on :class:`Keys`, ``<namespace>/<path>`` (the attribute's name unless given)."""

    def __init__(self, path: str | None = None) -> None:
        self.path = path

    def __set_name__(self, owner: type, name: str) -> None:
        self.path = self.path or name

    def __get__(self, keys: Keys | None, owner: type | None = None) -> str:
        if keys is None:
            raise AttributeError("a topic's key belongs to a Keys of some namespace")
        return f"{keys.namespace}/{self.path}"


@dataclass(frozen=True)
class Keys:
    """The key of every topic of one robot; ``localized``: its members take its pose from ``map_pose``."""

    namespace: str = DEFAULT_NAMESPACE
    localized: bool = False

    odom = _Topic()
    desired_pose = _Topic()
    cmd_vel = _Topic()
    goal = _Topic()
    scan = _Topic()
    route = _Topic()
    tracks = _Topic()
    #: The robot's pose on the map (``apfnav localize``): an Odometry in the map frame.
    map_pose = _Topic()
    obstacles = _Topic()
    run_summary = _Topic("run/summary")

    def __post_init__(self) -> None:
        validate_namespace(self.namespace)

    @property
    def pose(self) -> str:
        """Where the planner, the controller and the navigator take the robot's pose from: its odometry, or
        (``localized``) its pose on the map from ``apfnav localize``."""
        return self.map_pose if self.localized else self.odom

    def status(self, service: str) -> str:
        return f"{self.namespace}/status/{service}"

    def alive(self, service: str) -> str:
        return f"{self.namespace}/alive/{service}"

    @property
    def all_status(self) -> str:
        return f"{self.namespace}/status/*"

    @property
    def all_alive(self) -> str:
        return f"{self.namespace}/alive/*"


#: The parts of the navigator's keys, ``<ns>/navigate/<part>``.
NAVIGATE_PARTS = ("goal", "cancel", "feedback", "result")


@dataclass(frozen=True)
class NavigateKeys:
    """The navigator's keys under a namespace (docs/contract/navigation.md): ``goal`` and ``cancel`` are
    queryables, ``feedback`` and ``result`` puts (``result`` answered as a query too)."""

    namespace: str = DEFAULT_NAMESPACE
    goal: str = field(init=False)
    cancel: str = field(init=False)
    feedback: str = field(init=False)
    result: str = field(init=False)

    def __post_init__(self) -> None:
        validate_namespace(self.namespace)
        for part in NAVIGATE_PARTS:
            object.__setattr__(self, part, f"{self.namespace}/navigate/{part}")  # frozen: set once, here
