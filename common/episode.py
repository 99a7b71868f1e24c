"""Episodes and re-sends in a stream of stamped messages: the one place both are decided.

The sim owns time and starts every episode at stamp 0, so a stamp back to 0
after a later one means the sim restarted (a new episode: forget a latched
goal, a stall, a drawn path). In lockstep the sim re-sends odometry k when its
answer is late; the answer to a re-sent odometry must be the very same message,
or the run would depend on timing.
"""

from __future__ import annotations

from typing import Generic, Protocol, TypeVar

from .codec import InvalidMessageError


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
