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


@dataclass(frozen=True)
class Keys:
    """The key of every topic of one robot."""

    namespace: str = DEFAULT_NAMESPACE

    def __post_init__(self) -> None:
        validate_namespace(self.namespace)

    @property
    def odom(self) -> str:
        return f"{self.namespace}/odom"

    @property
    def desired_pose(self) -> str:
        return f"{self.namespace}/desired_pose"

    @property
    def cmd_vel(self) -> str:
        return f"{self.namespace}/cmd_vel"

    @property
    def goal(self) -> str:
        return f"{self.namespace}/goal"

    @property
    def scan(self) -> str:
        return f"{self.namespace}/scan"

    @property
    def route(self) -> str:
        return f"{self.namespace}/route"

    @property
    def tracks(self) -> str:
        return f"{self.namespace}/tracks"

    @property
    def obstacles(self) -> str:
        return f"{self.namespace}/obstacles"

    @property
    def run_summary(self) -> str:
        return f"{self.namespace}/run/summary"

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
