"""Encoding and guarded decoding of messages; the only place payloads become objects.

One :class:`Codec` per message type is built once and reused (msgspec's
performance advice). :meth:`Codec.decode` raises only :class:`InvalidMessageError`,
whatever the bytes, so a shell can count and drop bad input with one ``except``.
"""

from __future__ import annotations

import logging
import re
import time
from typing import Generic, TypeVar

import msgspec

from .messages import (
    CancelGoal,
    CancelResponse,
    DesiredPose,
    Goal,
    GoalResponse,
    LaserScan,
    NavigationFeedback,
    NavigationGoal,
    NavigationResult,
    ObstacleMap,
    Odometry,
    RoutePlan,
    RunSummary,
    Status,
    Tracks,
    Twist,
)

T = TypeVar("T")

#: Every tagged message. Decoding against the union makes the tag mandatory and
#: lets a wrong-type error name both types (msgspec accepts a missing tag when
#: decoding a single tagged Struct).
AnyMessage = (
    Odometry
    | DesiredPose
    | Twist
    | Goal
    | ObstacleMap
    | Status
    | RunSummary
    | LaserScan
    | RoutePlan
    | NavigationGoal
    | GoalResponse
    | CancelGoal
    | CancelResponse
    | NavigationFeedback
    | NavigationResult
    | Tracks
)

#: Ordinary messages are ~100-300 bytes; anything far larger is garbage or an attack.
DEFAULT_MAX_PAYLOAD_BYTES = 64 * 1024
#: An obstacle map of 10^5 circles is ~2.7 MB of MessagePack.
OBSTACLE_MAP_MAX_PAYLOAD_BYTES = 32 * 1024 * 1024
#: A scan of the most beams a LaserScan may have (10^5 ranges, 9 bytes each).
SCAN_MAX_PAYLOAD_BYTES = 1024 * 1024
#: A goal of the most waypoints (10^4, about 70 bytes each) or a result of as many points (about 40 each).
NAVIGATION_MAX_PAYLOAD_BYTES = 1024 * 1024

_ENCODER = msgspec.msgpack.Encoder()


class InvalidMessageError(ValueError):
    """A payload that is not a valid message of the expected type."""


def encode(message: msgspec.Struct) -> bytes:
    """MessagePack bytes of a message (its tag included)."""
    return _ENCODER.encode(message)


class Codec(Generic[T]):
    """Decoder for one message type with a payload size limit."""

    def __init__(self, message_type: type[T], max_payload_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES) -> None:
        self.message_type = message_type
        self.max_payload_bytes = max_payload_bytes
        self._decoder = msgspec.msgpack.Decoder(AnyMessage)

    def decode(self, payload: bytes) -> T:
        """Decode ``payload``; raise :class:`InvalidMessageError` naming what is wrong."""
        if len(payload) > self.max_payload_bytes:
            raise InvalidMessageError(
                f"{self.message_type.__name__}: payload of {len(payload)} bytes exceeds "
                f"the {self.max_payload_bytes}-byte limit"
            )
        try:
            message = self._decoder.decode(payload)
        except (msgspec.DecodeError, ValueError, TypeError, OverflowError, RecursionError) as exc:
            raise InvalidMessageError(f"{self.message_type.__name__}: {exc}") from None
        if type(message) is not self.message_type:
            raise InvalidMessageError(
                f"expected {self.message_type.__name__}, got {type(message).__name__} - at `$.type`"
            )
        return message


class RateLimitedLog:
    """Log at most one line per ``interval_s`` per key, counting what it suppressed."""

    def __init__(self, logger: logging.Logger, interval_s: float = 2.0) -> None:
        self._logger = logger
        self._interval_s = interval_s
        self._last_logged: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warning(self, key: str, message: str) -> None:
        now = time.monotonic()
        last = self._last_logged.get(key)
        if last is not None and now - last < self._interval_s:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return
        suppressed = self._suppressed.pop(key, 0)
        self._last_logged[key] = now
        suffix = f" ({suppressed} similar suppressed)" if suppressed else ""
        self._logger.warning("%s%s", message, suffix)


# One decoder per key, built once and shared by every shell that reads that key.
ODOMETRY = Codec(Odometry)
DESIRED_POSE = Codec(DesiredPose)
TWIST = Codec(Twist)
GOAL = Codec(Goal)
OBSTACLE_MAP = Codec(ObstacleMap, max_payload_bytes=OBSTACLE_MAP_MAX_PAYLOAD_BYTES)
SCAN = Codec(LaserScan, max_payload_bytes=SCAN_MAX_PAYLOAD_BYTES)
ROUTE = Codec(RoutePlan, max_payload_bytes=SCAN_MAX_PAYLOAD_BYTES)
TRACKS = Codec(Tracks, max_payload_bytes=SCAN_MAX_PAYLOAD_BYTES)
STATUS = Codec(Status)
RUN_SUMMARY = Codec(RunSummary)
# The navigator's (docs/contract/navigation.md): the requests and replies of its queryables, its puts.
NAVIGATION_GOAL = Codec(NavigationGoal, max_payload_bytes=NAVIGATION_MAX_PAYLOAD_BYTES)
GOAL_RESPONSE = Codec(GoalResponse)
CANCEL_GOAL = Codec(CancelGoal)
CANCEL_RESPONSE = Codec(CancelResponse)
NAVIGATION_FEEDBACK = Codec(NavigationFeedback)
NAVIGATION_RESULT = Codec(NavigationResult, max_payload_bytes=NAVIGATION_MAX_PAYLOAD_BYTES)

#: The codec of each topic of a namespace (the key after ``<ns>/``); status keys are ``status/<service>``.
CODECS_BY_TOPIC: dict[str, Codec] = {
    "odom": ODOMETRY,
    "desired_pose": DESIRED_POSE,
    "cmd_vel": TWIST,
    "goal": GOAL,
    "obstacles": OBSTACLE_MAP,
    "scan": SCAN,
    "route": ROUTE,
    "tracks": TRACKS,
    "map_pose": ODOMETRY,
    "run/summary": RUN_SUMMARY,
    "navigate/feedback": NAVIGATION_FEEDBACK,
    "navigate/result": NAVIGATION_RESULT,
}


#: A fleet robot's name (docs/contract/scenarios.md, "Fleets").
_ROBOT_NAME = re.compile(r"^[a-z0-9_]+$")


def robot_topic(namespace: str, key: str) -> tuple[str, str] | None:
    """(robot, topic) of a key of the contract under ``namespace``: ``robot/odom`` → ("", "odom"), a fleet
    robot's ``fleet/r1/odom`` → ("r1", "odom"); None for a key outside it."""
    if not key.startswith(namespace + "/"):
        return None
    topic = key[len(namespace) + 1 :]
    if _known(topic):
        return "", topic
    name, _, rest = topic.partition("/")
    return (name, rest) if _ROBOT_NAME.match(name) and _known(rest) else None


def _known(topic: str) -> bool:
    return topic in CODECS_BY_TOPIC or (topic.startswith("status/") and topic.count("/") == 1)


def codec_for_key(namespace: str, key: str) -> Codec | None:
    """The codec of ``key`` under ``namespace``, a fleet robot's keys too (None for a key outside apfnav's
    contract)."""
    found = robot_topic(namespace, key)
    if found is None:
        return None
    return STATUS if found[1].startswith("status/") else CODECS_BY_TOPIC[found[1]]
