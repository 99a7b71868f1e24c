"""Fleets (design.md "Fleets"): robot keys, shards, and what each robot knows of the others.

Every robot's keys are the single-robot contract under ``<fleet ns>/<name>``; a fleet member process
subscribes once per topic with a wildcard (``fleet/*/odom``) and tells the robots apart by the
key's chunk after the fleet's namespace. Pure: no I/O.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from .keys import Keys
from .messages import Odometry

DEFAULT_FLEET_NAMESPACE = "fleet"
_ROBOT = re.compile(r"^[a-z0-9_]+$")


@dataclass(frozen=True)
class FleetKeys:
    """The keys of a fleet under one namespace: each robot's :class:`Keys`, and the wildcards over them."""

    namespace: str = DEFAULT_FLEET_NAMESPACE

    def __post_init__(self) -> None:
        Keys(self.namespace)  # validates the namespace

    def robot(self, name: str) -> Keys:
        return Keys(f"{self.namespace}/{name}")

    def every(self, topic: str) -> str:
        """``<ns>/*/<topic>``: that topic of every robot (``topic`` may have several chunks: ``alive/apf``)."""
        return f"{self.namespace}/*/{topic}"

    def robot_of(self, key: str) -> str | None:
        """The robot a concrete key belongs to, or None when the key is not a robot's."""
        rest = key.removeprefix(self.namespace + "/")
        if rest == key:
            return None
        name = rest.split("/", 1)[0]
        return name if _ROBOT.match(name) else None


def parse_shard(text: str) -> tuple[int, int]:
    """``K/N`` → (K, N), 1 ≤ K ≤ N; ValueError with the reason otherwise."""
    try:
        k_text, n_text = text.split("/")
        k, n = int(k_text), int(n_text)
    except ValueError:
        raise ValueError(f"--shard {text!r}: expected K/N, e.g. 1/2") from None
    if not 1 <= k <= n:
        raise ValueError(f"--shard {text!r}: K must be between 1 and N")
    return k, n


def shard_robots(names: Sequence[str], k: int, n: int) -> list[str]:
    """The robots of shard ``k`` of ``n``: every n-th robot of the scenario's order, starting with the k-th,
    so shards differ in size by one at most and the split needs nothing but the scenario."""
    return list(names[k - 1 :: n])


def choose_robots(names: Sequence[str], robots: Iterable[str] | None, shard: tuple[int, int] | None) -> list[str]:
    """The robots a member process serves: ``--robots`` (each must be in the fleet), a shard, or all."""
    if robots is not None:
        chosen = list(robots)
        unknown = [name for name in chosen if name not in names]
        if unknown:
            raise ValueError(f"--robots: no robot {', '.join(unknown)} in the fleet ({', '.join(names)})")
        if not chosen:
            raise ValueError("--robots: name at least one robot")
        return chosen
    if shard is not None:
        return shard_robots(names, *shard)
    return list(names)


class FleetTable:
    """The newest odometry of every robot, as the others' planners see it.

    :meth:`neighbours_of` gives robot ``name`` the other robots at the sim time of its own odometry,
    each from its newest odometry strictly older than that time, carried forward at its velocity.
    Strictly older is what makes lockstep deterministic: the sim publishes every robot's odometry k
    only after all answered k − 1, so when any odometry k arrives, all of k − 1 have, whatever the
    order within step k. (At step 0 nothing is older: no neighbours yet.)
    """

    #: Odometry older than this (sim s) is not carried forward: that robot is off the network.
    max_age_s = 1.0

    def __init__(self, radius_m: float) -> None:
        self.radius_m = radius_m
        self._index: dict[str, int] = {}
        self._by_name: list[tuple[str, int]] = []  # sorted: the rows' order, whatever the arrival order
        self._current: list[Odometry | None] = []
        self._previous: list[Odometry | None] = []

    def _slot(self, name: str) -> int:
        if name not in self._index:
            self._index[name] = len(self._current)
            self._by_name = sorted(self._index.items())
            self._current.append(None)
            self._previous.append(None)
        return self._index[name]

    def update(self, name: str, odom: Odometry) -> None:
        """Note robot ``name``'s odometry (a re-send of the same stamp changes nothing)."""
        i = self._slot(name)
        current = self._current[i]
        if current is not None and current.stamp == odom.stamp:
            self._current[i] = odom
            return
        if current is not None and odom.stamp < current.stamp:  # a restarted sim: history starts again
            self._previous[i] = None
        else:
            self._previous[i] = current
        self._current[i] = odom

    def neighbours_of(self, name: str, stamp: float) -> np.ndarray:
        """(n, 5) rows (x, y, vx, vy, radius) of the other robots at sim time ``stamp``."""
        rows = []
        for other, i in self._by_name:  # by name: the field's sums come out the same on every host
            if other == name:
                continue
            odom = self._current[i]
            if odom is None or odom.stamp >= stamp - 1e-9:
                odom = self._previous[i]
            if odom is None or odom.stamp >= stamp - 1e-9 or stamp - odom.stamp > self.max_age_s:
                continue
            vx, vy = odom.v * math.cos(odom.theta), odom.v * math.sin(odom.theta)
            ahead = stamp - odom.stamp
            rows.append((odom.x + vx * ahead, odom.y + vy * ahead, vx, vy, self.radius_m))
        return np.asarray(rows, dtype=float).reshape(-1, 5)
