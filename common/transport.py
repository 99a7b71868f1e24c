"""What a service shell needs from the network, and two ways to have it.

:class:`ZenohTransport` is the real one: a Zenoh session (publishers,
subscribers, a queryable, liveliness tokens). :class:`LoopbackBus` is an
in-memory bus with the same semantics for what apfnav uses (key expressions
with ``*`` and ``**``, queries, liveliness with history), delivering in the
publisher's thread; unit tests run real service shells over it, without Zenoh.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any, Protocol

import zenoh
import zenoh.ext

PayloadHandler = Callable[[str, bytes], None]
#: (key, payload, attachment or None): for wires that carry metadata in the attachment (rmw_zenoh).
AttachedHandler = Callable[[str, bytes, bytes | None], None]
TokenHandler = Callable[[str, bool], None]
#: A queryable's answer to one query: the query's payload (None: it carried none) → the reply (None: none).
Responder = Callable[[bytes | None], bytes | None]


def answered(key: str, respond: Responder, request: bytes | None) -> bytes | None:
    """``respond(request)``; a responder that raises is logged and gives no reply (the querier sees a
    timeout, never the queryable's exception), on every transport alike."""
    try:
        return respond(request)
    except Exception:
        logging.getLogger("apfnav.transport").exception("answering a query on %s failed", key)
        return None


class Request(Protocol):
    """One query held by a request server (:meth:`Transport.answer_requests`): replied to now or
    later, then finished (the querier's get completes)."""

    payload: bytes | None
    attachment: bytes | None

    def reply(self, payload: bytes, attachment: bytes | None = None) -> None: ...

    def finish(self) -> None: ...


RequestHandler = Callable[[Request], None]


class Publisher(Protocol):
    def put(self, payload: bytes, *, attachment: bytes | None = None) -> None: ...


class Transport(Protocol):
    """The network as a service shell sees it: bytes in, bytes out, tokens."""

    def publisher(
        self, key: str, *, express: bool = True, block_when_congested: bool = False, cache: int = 0
    ) -> Publisher:
        """A publisher on ``key``. ``cache`` > 0: transient-local (reliable, blocking): an advanced
        subscriber that joins late gets its last ``cache`` samples from the publisher (ROS 2's latched
        topics)."""
        ...

    def subscribe(self, key_expr: str, handler: PayloadHandler) -> None: ...

    def subscribe_attached(self, key_expr: str, handler: AttachedHandler) -> None: ...

    def subscribe_latest(self, key_expr: str) -> Callable[[], bytes | None]:
        """A poll for the newest payload on ``key_expr`` (None when nothing came since the last poll),
        without a callback per sample: for watchers that look once a second at a 50 Hz stream."""
        ...

    def serve(self, key: str, payload_source: Callable[[], bytes | None]) -> None:
        """Answer queries on ``key`` with what ``payload_source`` gives (None: no reply): a value to fetch."""
        ...

    def answer(self, key: str, respond: Responder) -> None:
        """Answer each query on ``key`` with ``respond(its payload)`` (None: no reply): a request's reply."""
        ...

    def answer_requests(self, key: str, handler: RequestHandler) -> None:
        """A complete queryable on ``key``: ``handler`` gets each query (payload and attachment), replies
        to it when it can, and finishes it; a ROS 2 service server (rmw_zenoh's clients ask complete
        queryables only, and get_result waits for a goal's end)."""
        ...

    def query(self, key: str, timeout_s: float, payload: bytes | None = None) -> list[bytes]:
        """The replies to a query on ``key`` (carrying ``payload``, if any) within ``timeout_s``."""
        ...

    def declare_token(self, key: str) -> None: ...

    def zid(self) -> str:
        """This endpoint's ZenohId, lowercase hex (what ROS 2 liveliness tokens name a session by)."""
        ...

    def watch_tokens(self, key_expr: str, handler: TokenHandler) -> None: ...

    def close(self) -> None: ...


class _ZenohRequest:
    """A held Zenoh query: the query stays open (its get waiting) until :meth:`finish`."""

    def __init__(self, key: str, query: zenoh.Query) -> None:
        self.key = key
        self._query: zenoh.Query | None = query
        self.payload = query.payload.to_bytes() if query.payload is not None else None
        self.attachment = query.attachment.to_bytes() if query.attachment is not None else None
        self._lock = threading.Lock()

    def reply(self, payload: bytes, attachment: bytes | None = None) -> None:
        with self._lock:
            if self._query is not None:
                self._query.reply(self.key, payload, attachment=attachment)

    def finish(self) -> None:
        with self._lock:
            query, self._query = self._query, None
        if query is not None:
            query.drop()


class SerialPublisher:
    """A zenoh publisher whose puts are serialised. Handlers run on several Zenoh threads, and a
    zenoh-python publisher refuses a second put while one is under way ("Already mutably borrowed"),
    which would lose that message."""

    def __init__(self, publisher: Any) -> None:
        self._publisher = publisher
        self._lock = threading.Lock()

    def put(self, payload: bytes, **options: Any) -> None:
        with self._lock:
            self._publisher.put(payload, **options)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._publisher, name)


class ZenohTransport:
    """:class:`Transport` over one Zenoh session (which it closes)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._entities: list[object] = []

    def _keep(self, entity: object) -> None:
        self._entities.append(entity)

    def publisher(
        self, key: str, *, express: bool = True, block_when_congested: bool = False, cache: int = 0
    ) -> Publisher:
        # express: sent at once instead of batched (lower latency). Congestion: the loop's keys drop
        # (a late sample is worth less than the next one); block_when_congested waits for room instead,
        # for streams whose consumers count every sample (the ROS 2 mirror's sequence numbers).
        if cache > 0:  # rmw_zenoh's transient-local publisher: an AdvancedPublisher with a cache
            pub = zenoh.ext.declare_advanced_publisher(
                self.session,
                key,
                congestion_control=zenoh.CongestionControl.BLOCK,
                cache=zenoh.ext.CacheConfig(max_samples=cache),
                publisher_detection=True,
                sample_miss_detection=zenoh.ext.MissDetectionConfig(sporadic_heartbeat=0.5),
            )
        else:
            congestion = zenoh.CongestionControl.BLOCK if block_when_congested else zenoh.CongestionControl.DROP
            pub = self.session.declare_publisher(
                key, express=express, priority=zenoh.Priority.INTERACTIVE_HIGH, congestion_control=congestion
            )
        self._keep(pub)
        return SerialPublisher(pub)

    def subscribe(self, key_expr: str, handler: PayloadHandler) -> None:
        # Called on the network thread that received the sample (not zenoh-python's default of one Python
        # thread per subscriber): samples of different keys from one publisher's session are then handled
        # in the order they were put (a step's scan before its odometry), which lockstep relies on.
        callback = zenoh.handlers.Callback(lambda s: handler(str(s.key_expr), s.payload.to_bytes()), indirect=False)
        self._keep(self.session.declare_subscriber(key_expr, callback))

    def subscribe_attached(self, key_expr: str, handler: AttachedHandler) -> None:
        def _on_sample(sample: zenoh.Sample) -> None:
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
            handler(str(sample.key_expr), sample.payload.to_bytes(), attachment)

        self._keep(self.session.declare_subscriber(key_expr, _on_sample))

    def subscribe_latest(self, key_expr: str) -> Callable[[], bytes | None]:
        # A ring of one on the Rust side: samples never wake Python; the poll takes the newest.
        subscriber = self.session.declare_subscriber(key_expr, zenoh.handlers.RingChannel(1))
        self._keep(subscriber)

        def poll() -> bytes | None:
            sample = subscriber.try_recv()
            return None if sample is None else sample.payload.to_bytes()

        return poll

    def serve(self, key: str, payload_source: Callable[[], bytes | None]) -> None:
        self.answer(key, lambda _request: payload_source())

    def answer(self, key: str, respond: Responder) -> None:
        def _on_query(query: zenoh.Query) -> None:
            request = query.payload.to_bytes() if query.payload is not None else None
            reply = answered(key, respond, request)
            if reply is not None:
                query.reply(key, reply)

        self._keep(self.session.declare_queryable(key, _on_query))

    def answer_requests(self, key: str, handler: RequestHandler) -> None:
        def _on_query(query: zenoh.Query) -> None:
            request = _ZenohRequest(key, query)
            try:
                handler(request)
            except Exception:
                logging.getLogger("apfnav.transport").exception("answering a request on %s failed", key)
                request.finish()

        self._keep(self.session.declare_queryable(key, _on_query, complete=True))

    def query(self, key: str, timeout_s: float, payload: bytes | None = None) -> list[bytes]:
        replies = self.session.get(key, timeout=timeout_s, payload=payload)
        return [reply.ok.payload.to_bytes() for reply in replies if reply.ok]

    def declare_token(self, key: str) -> None:
        self._keep(self.session.liveliness().declare_token(key))

    def zid(self) -> str:
        return str(self.session.zid())

    def watch_tokens(self, key_expr: str, handler: TokenHandler) -> None:
        def _on_token(sample: zenoh.Sample) -> None:
            handler(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._keep(self.session.liveliness().declare_subscriber(key_expr, _on_token, history=True))

    def close(self) -> None:
        for entity in reversed(self._entities):
            entity.undeclare()  # type: ignore[attr-defined]
        self._entities.clear()
        self.session.close()


def key_matches(key_expr: str, key: str) -> bool:
    """Whether concrete ``key`` matches ``key_expr`` (``*``: one chunk, ``**``: any number of chunks)."""

    def match(pattern: list[str], chunks: list[str]) -> bool:
        if not pattern:
            return not chunks
        head, rest = pattern[0], pattern[1:]
        if head == "**":
            return any(match(rest, chunks[i:]) for i in range(len(chunks) + 1))
        return bool(chunks) and (head == "*" or head == chunks[0]) and match(rest, chunks[1:])

    return match(key_expr.split("/"), key.split("/"))


class _LoopbackRequest:
    def __init__(self, payload: bytes | None) -> None:
        self.payload = payload
        self.attachment: bytes | None = None
        self.replies: list[bytes] = []
        self.finished = threading.Event()

    def reply(self, payload: bytes, attachment: bytes | None = None) -> None:
        if not self.finished.is_set():
            self.replies.append(payload)

    def finish(self) -> None:
        self.finished.set()


class LoopbackBus:
    """An in-memory network shared by :class:`LoopbackTransport` endpoints (one per service)."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._subscribers: list[tuple[str, AttachedHandler]] = []
        self._queryables: list[tuple[str, Responder]] = []
        self._requests: list[tuple[str, RequestHandler]] = []
        self._tokens: dict[str, int] = {}
        self._watchers: list[tuple[str, TokenHandler]] = []
        self.log: list[tuple[str, bytes]] = []  # every put, in order: what a test asserts on
        self.attachments: dict[int, bytes] = {}  # index in ``log`` -> the attachment put with it

    def endpoint(self) -> LoopbackTransport:
        return LoopbackTransport(self)

    def put(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        with self._lock:
            if attachment is not None:
                self.attachments[len(self.log)] = attachment
            self.log.append((key, payload))
            handlers = [h for expr, h in self._subscribers if key_matches(expr, key)]
        for handler in handlers:
            handler(key, payload, attachment)

    def token(self, key: str, alive: bool) -> None:
        with self._lock:
            count = self._tokens.get(key, 0) + (1 if alive else -1)
            if count > 0:
                self._tokens[key] = count
            else:
                self._tokens.pop(key, None)
            handlers = [h for expr, h in self._watchers if key_matches(expr, key)]
        for handler in handlers:
            handler(key, alive)


class LoopbackTransport:
    """:class:`Transport` on a :class:`LoopbackBus`; closing it withdraws everything it declared."""

    def __init__(self, bus: LoopbackBus) -> None:
        self.bus = bus
        self._mine: list[tuple[list, object]] = []
        self._tokens: list[str] = []
        #: Every key expression this endpoint subscribed to or queried: what a test asserts on.
        self.subscribed: list[str] = []
        self.queried: list[str] = []

    def _declare(self, registry: list, entry: object) -> None:
        with self.bus._lock:
            registry.append(entry)
        self._mine.append((registry, entry))

    def publisher(
        self, key: str, *, express: bool = True, block_when_congested: bool = False, cache: int = 0
    ) -> Publisher:
        bus = self.bus

        class _Publisher:
            def put(self, payload: bytes, *, attachment: bytes | None = None) -> None:
                bus.put(key, payload, attachment)

        return _Publisher()

    def subscribe(self, key_expr: str, handler: PayloadHandler) -> None:
        self.subscribe_attached(key_expr, lambda key, payload, _attachment: handler(key, payload))

    def subscribe_attached(self, key_expr: str, handler: AttachedHandler) -> None:
        self.subscribed.append(key_expr)
        self._declare(self.bus._subscribers, (key_expr, handler))

    def subscribe_latest(self, key_expr: str) -> Callable[[], bytes | None]:
        newest: list[bytes | None] = [None]

        def keep(_key: str, payload: bytes) -> None:
            newest[0] = payload

        self.subscribe(key_expr, keep)

        def poll() -> bytes | None:
            payload, newest[0] = newest[0], None
            return payload

        return poll

    def serve(self, key: str, payload_source: Callable[[], bytes | None]) -> None:
        self.answer(key, lambda _request: payload_source())

    def answer(self, key: str, respond: Responder) -> None:
        self._declare(self.bus._queryables, (key, respond))

    def answer_requests(self, key: str, handler: RequestHandler) -> None:
        self._declare(self.bus._requests, (key, handler))

    def query(self, key: str, timeout_s: float, payload: bytes | None = None) -> list[bytes]:
        self.queried.append(key)
        with self.bus._lock:
            responders = [respond for expr, respond in self.bus._queryables if key_matches(expr, key)]
            servers = [handler for expr, handler in self.bus._requests if key_matches(expr, key)]
        replies = [reply for respond in responders if (reply := answered(key, respond, payload)) is not None]
        for handler in servers:  # each holds the query until it finishes it (or the timeout)
            request = _LoopbackRequest(payload)
            handler(request)
            request.finished.wait(timeout_s)
            replies.extend(request.replies)
        return replies

    def declare_token(self, key: str) -> None:
        self._tokens.append(key)
        self.bus.token(key, True)

    def zid(self) -> str:
        return f"{id(self):032x}"[-32:]

    def watch_tokens(self, key_expr: str, handler: TokenHandler) -> None:
        with self.bus._lock:
            present = [key for key in self.bus._tokens if key_matches(key_expr, key)]
            self._declare(self.bus._watchers, (key_expr, handler))
        for key in present:  # history: the tokens already there
            handler(key, True)

    def close(self) -> None:
        with self.bus._lock:
            for registry, entry in self._mine:
                registry.remove(entry)
        self._mine.clear()
        for key in self._tokens:
            self.bus.token(key, False)
        self._tokens.clear()
