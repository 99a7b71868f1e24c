"""Episodes and re-sends in a stream of stamped messages: the one place both are decided.

The sim owns time and starts every episode at stamp 0, so a stamp back to 0
after a later one means the sim restarted (a new episode: forget a latched
goal, a stall, a drawn path). In lockstep the sim re-sends odometry k when its
answer is late; the answer to a re-sent odometry must be the very same message,
or the run would depend on timing.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import Generic, Protocol, TypeVar

from .codec import InvalidMessageError
from .messages import Goal, Odometry


class StampOrder:
    """The stamps of one odometry stream.

    :meth:`observe` says whether a stamp starts a new episode. With ``strict``
    a stamp older than the newest one (other than 0) is refused with
    :class:`InvalidMessageError`; otherwise it is let through unremarked.
    """

    def __init__(self, strict: bool = False) -> None:
        self.strict = strict
        self.newest: float | None = None

    def observe(self, stamp: float) -> bool:
        """Take ``stamp``; True when it begins a new episode (back to 0 after a later stamp)."""
        newest = self.newest
        if newest is not None and stamp < newest:
            if stamp == 0.0:
                self.newest = 0.0
                return True
            if self.strict:
                raise InvalidMessageError(f"odometry stamp {stamp} is older than the last one ({newest})")
            return False
        self.newest = stamp
        return False


class Stamped(Protocol):
    @property
    def stamp(self) -> float: ...


A = TypeVar("A", bound=Stamped)
T = TypeVar("T")


class AnswerCache(Generic[A]):
    """The last answer given, so that a re-sent question (same stamp) gets the same one."""

    def __init__(self) -> None:
        self._last: A | None = None

    def get(self, stamp: float) -> A | None:
        last = self._last
        return last if last is not None and last.stamp == stamp else None

    def put(self, answer: A) -> A:
        self._last = answer
        return answer

    def clear(self) -> None:
        self._last = None


def remember(buffer: OrderedDict[float, T], stamp: float, message: T, limit: int) -> None:
    """Keep ``message`` under ``stamp`` in a buffer of the ``limit`` newest (the oldest go first)."""
    buffer[stamp] = message
    while len(buffer) > limit:
        buffer.popitem(last=False)


class TargetPairing:
    """Which of the navigator's targets (:class:`~apfnav.common.messages.Goal`) is in force for each
    odometry, for the planner, the controller and the sim alike (docs/contract/navigation.md).

    A target decided at odometry stamp s is in force for odometry after s; one decided later than an
    odometry (a previous episode's) never is. In lockstep (``Goal.lockstep``) the navigator answers
    every step, so odometry k waits until the target decided at odometry k − 1 has come (the first
    odometry of an episode: the one decided before it, ``decided_s`` −1); in real time the newest
    target serves. :meth:`on_odom` gives the odometry with its target when it can be answered, else
    keeps it; :meth:`on_target` gives a kept odometry once the target it waited for has come. Each
    pair gives the target :meth:`~apfnav.common.messages.Goal.plain` and says whether it differs from
    the one last paired (``changed``). With ``answer``, :meth:`take_target` and :meth:`take_odom` (a
    shell's handlers) hand each pair to it instead, outside the pairing's lock.
    """

    def __init__(self, answer: Callable[[Odometry, Goal, bool], None] | None = None) -> None:
        self._answer = answer
        self._lock = threading.Lock()
        self.newest: Goal | None = None
        self.applied: Goal | None = None
        self._pending: Odometry | None = None
        self._current = -math.inf  # the stamp last answered in this episode ...
        self._previous = -math.inf  # ... and the one before it

    def take_target(self, target: Goal) -> None:
        with self._lock:
            paired = self.on_target(target)
        if paired is not None:
            self._answer(*paired)  # type: ignore[misc]

    def take_odom(self, odom: Odometry) -> None:
        with self._lock:
            paired = self.on_odom(odom)
        if paired is not None:
            self._answer(*paired)  # type: ignore[misc]

    def on_target(self, target: Goal) -> tuple[Odometry, Goal, bool] | None:
        self.newest = target
        pending, self._pending = self._pending, None
        return self.on_odom(pending) if pending is not None else None

    def on_odom(self, odom: Odometry) -> tuple[Odometry, Goal, bool] | None:
        t = odom.stamp
        if t < self._current and t == 0.0:  # a new episode: an odometry kept from the last one is dropped
            self._current = self._previous = -math.inf
            self._pending = None
        previous = self._current if t > self._current else self._previous
        target = self.newest
        if target is None or not self._in_force(target, t, previous):
            self._pending = odom
            return None
        if t > self._current:
            self._previous, self._current = self._current, t
        plain = target.plain()
        changed = plain != self.applied
        self.applied = plain
        return odom, plain, changed

    @staticmethod
    def _in_force(target: Goal, t: float, previous: float) -> bool:
        if target.lockstep:
            return previous <= target.decided_s < t
        return target.decided_s <= t
