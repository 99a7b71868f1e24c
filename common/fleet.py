"""Fleets (docs/contract/scenarios.md, "Fleets"): robot keys, shards, and what each robot knows of the others.

Every robot's keys are the single-robot contract under ``<fleet ns>/<name>``; a fleet member process
subscribes once per topic with a wildcard (``fleet/*/odom``) and tells the robots apart by the
key's chunk after the fleet's namespace. Pure: no I/O.
"""

from __future__ import annotations

import math
import re
import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .keys import Keys
from .messages import Odometry

DEFAULT_FLEET_NAMESPACE = "fleet"
_ROBOT = re.compile(r"^[a-z0-9_]+$")


@dataclass(frozen=True)
class FleetKeys:
    """The keys of a world's robots under one namespace: each robot's :class:`Keys`, and the wildcards over
    them. ``solo``: a world of one, whose unnamed robot has the namespace's own keys (``robot/odom``)."""

    namespace: str = DEFAULT_FLEET_NAMESPACE
    solo: bool = False
    _split: dict[str, tuple[str | None, str]] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        Keys(self.namespace)  # validates the namespace

    def robot(self, name: str) -> Keys:
        return Keys(self.namespace if self.solo else f"{self.namespace}/{name}")

    def every(self, topic: str) -> str:
        """``<ns>/*/<topic>``: that topic of every robot (``topic`` may have several chunks: ``alive/apf``);
        a world of one: ``<ns>/<topic>``."""
        return f"{self.namespace}/{topic}" if self.solo else f"{self.namespace}/*/{topic}"

    def robot_of(self, key: str) -> str | None:
        """The robot a concrete key belongs to, or None when the key is not a robot's."""
        return self.split(key)[0]

    def split(self, key: str) -> tuple[str | None, str]:
        """(robot, topic) of a concrete key (``fleet/r1/alive/apf`` → ``("r1", "alive/apf")``); (None, "")
        when the key is not a robot's. Remembered per key: it is asked for every sample."""
        known = self._split.get(key)
        if known is None:
            rest = key.removeprefix(self.namespace + "/")
            if self.solo:
                known = ("", rest) if rest != key else (None, "")
            else:
                name, _, topic = rest.partition("/")
                known = (name, topic) if rest != key and _ROBOT.match(name) else (None, "")
            if len(self._split) < 100_000:  # bounded: garbage keys cannot grow it for ever
                self._split[key] = known
        return known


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


#: A fleet member's view of the other robots: (its odometry, a reach) → rows (x, y, vx, vy, radius) holding
#: at least every robot whose body comes within the reach of its centre (:meth:`FleetTable.neighbours`).
Neighbours = Callable[[Odometry, float], np.ndarray]

#: Above this many robots a stamp's view builds a KD-tree (``scipy.spatial.cKDTree``) for the reach
#: queries; below it every robot is a candidate (the callers' exact tests are cheaper than a tree).
TREE_FROM = 24
#: The reach queries' margin: the tree's distances need not round as the callers' exact tests do.
REACH_SLACK_M = 1e-6


@dataclass(frozen=True)
class _View:
    """The fleet at one sim time: every robot's row carried forward to it (those with an odometry old
    enough), their slots in the table, a KD-tree over their positions when there are many, and per
    table slot where in its history the newest odometry strictly older than the time is (−1: none)."""

    stamp: float
    rows: np.ndarray  # (m, 5): x, y, vx, vy, radius
    slots: np.ndarray  # (m,) table slots, ascending
    tree: object | None  # scipy.spatial.cKDTree over rows[:, :2]
    older_at: np.ndarray  # (n,) history index per table slot


class FleetTable:
    """The newest odometry of every robot, as the others' planners see it.

    :meth:`neighbours_of` gives robot ``name`` the other robots at the sim time of its own odometry,
    each from its newest odometry strictly older than that time, carried forward at its velocity.
    Strictly older is what makes lockstep deterministic: the sim publishes every robot's odometry k
    only after all answered k − 1, so when any odometry k arrives, all of k − 1 have, whatever the
    order within step k. (At step 0 nothing is older: no neighbours yet.)

    In real time a planner that lags (its robot's odometry is older than the others' newest) is asked
    for a time that the others' odometry has passed: each robot keeps its last :attr:`depth` odometries,
    so the one strictly older is still there; a robot all of whose kept odometries are newer than the
    time asked is carried *back* from its oldest one. A lagging planner never loses a neighbour. (In
    lockstep no odometry is ever newer than one step past the time asked, so this never happens.)

    The carried rows are computed once per sim time (a :class:`_View`, kept while no odometry changes
    what is strictly older than it), so a fleet's step costs one pass over the robots, not one per robot;
    a reach query picks its candidates from the view's KD-tree. Either way a row is computed as it
    always was and the rows keep the table's order, so what the callers compute from them is the same
    to the bit as with every robot handed over.
    """

    #: Odometry older than this (sim s) is not carried forward: that robot is off the network.
    max_age_s = 1.0

    def __init__(self, radius_m: float, depth: int = 16) -> None:
        """``depth``: odometries kept per robot (16: 0.32 s at 50 Hz, a lag the sim's motor timeout of
        0.5 s still lets drive)."""
        self.radius_m = radius_m
        self.depth = depth
        self._index: dict[str, int] = {}
        self._names: list[str] = []
        # Per robot, sorted by name (the rows' order, whatever the arrival order: the field's sums come
        # out the same on every host): its last odometries as (x, y, vx, vy, stamp), newest first; NaN: none.
        self._history = np.empty((0, self.depth, 5))
        self._view: _View | None = None
        # One robot's update never interleaves with another's read (they run on different threads).
        self._lock = threading.Lock()

    def _slot(self, name: str) -> int:
        if name not in self._index:
            names = sorted([*self._names, name])
            order = [self._index.get(n, -1) for n in names]
            blank = np.full((1, self.depth, 5), np.nan)
            self._history = np.concatenate([self._history, blank])[order]
            self._names = names
            self._index = {n: i for i, n in enumerate(names)}
            self._view = None
        return self._index[name]

    def update(self, name: str, odom: Odometry) -> None:
        """Note robot ``name``'s odometry (a re-send of the same stamp changes nothing)."""
        with self._lock:
            self._update(name, odom)

    def _update(self, name: str, odom: Odometry) -> None:
        i = self._slot(name)
        history = self._history[i]
        stamp = history[0, 4]
        row = (odom.x, odom.y, odom.v * math.cos(odom.theta), odom.v * math.sin(odom.theta), odom.stamp)
        view = self._view
        # The view stands when its row of this robot does: a newer odometry not older than the view's time
        # goes in front of the one it used, which stays kept one place further back.
        if view is not None and not (
            odom.stamp > stamp and odom.stamp >= view.stamp - 1e-9 and 0 <= view.older_at[i] < self.depth - 1
        ):
            self._view = None
        if stamp == odom.stamp:
            history[0] = row
            return
        if odom.stamp < stamp:  # a restarted sim: history starts again
            history[1:] = np.nan
        else:
            history[1:] = history[:-1].copy()
        history[0] = row

    def neighbours(self, name: str) -> Neighbours:
        """Robot ``name``'s view of the others at the time of each of its odometries (:data:`Neighbours`)."""
        return lambda odom, reach_m: self.neighbours_of(name, odom.stamp, odom.x, odom.y, reach_m)

    def neighbours_of(
        self, name: str, stamp: float, x: float = 0.0, y: float = 0.0, reach_m: float = math.inf
    ) -> np.ndarray:
        """(n, 5) rows (x, y, vx, vy, radius) of the other robots at sim time ``stamp``, in the table's
        order: all of them, or (``reach_m`` finite) a subset holding every one whose centre lies within
        ``reach_m`` + its radius of (``x``, ``y``)."""
        with self._lock:
            view = self._view if self._view is not None and self._view.stamp == stamp else self._make_view(stamp)
            mine = self._index.get(name, -1)
        if view.tree is not None and math.isfinite(reach_m):
            picked = view.tree.query_ball_point((x, y), reach_m + self.radius_m + REACH_SLACK_M, return_sorted=True)
            picked = np.asarray(picked, dtype=np.intp)
            return view.rows[picked[view.slots[picked] != mine]]
        return view.rows[view.slots != mine]

    def _make_view(self, stamp: float) -> _View:
        history = self._history
        stamps = history[:, :, 4]
        older = stamps < stamp - 1e-9  # NaN compares False: no odometry
        has_older = older.any(axis=1)
        oldest = np.maximum((~np.isnan(stamps)).sum(axis=1) - 1, 0)  # kept rows are newest first, no gaps
        older_at = np.where(has_older, older.argmax(axis=1), -1)
        rows = history[np.arange(len(history)), np.where(has_older, older_at, oldest)]
        ahead = stamp - rows[:, 4]
        # The newest strictly older, else the oldest kept if strictly newer (carried back); NaN: none.
        keep = (has_older | (ahead < -1e-9)) & (np.abs(ahead) <= self.max_age_s)
        rows, ahead = rows[keep], ahead[keep]
        out = np.empty((len(rows), 5))
        out[:, 0] = rows[:, 0] + rows[:, 2] * ahead
        out[:, 1] = rows[:, 1] + rows[:, 3] * ahead
        out[:, 2:4] = rows[:, 2:4]
        out[:, 4] = self.radius_m
        tree = None
        if len(out) > TREE_FROM:
            from scipy.spatial import cKDTree

            tree = cKDTree(out[:, :2])
        self._view = _View(stamp, out, np.flatnonzero(keep), tree, older_at)
        return self._view
