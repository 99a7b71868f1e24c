"""The Transport's queries: a value served, and a request answered from the query's payload, over the
in-memory bus and over a real Zenoh session pair on loopback — the same behaviour from both."""

import time

import pytest

from apfnav.common.processes import free_loopback_port
from apfnav.common.transport import LoopbackBus, LoopbackTransport, ZenohTransport
from apfnav.common.zenoh_session import ConnectionOptions, open_session


def loopback_pair():
    bus = LoopbackBus()
    return LoopbackTransport(bus), LoopbackTransport(bus)


def zenoh_pair():
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    server = ZenohTransport(open_session(ConnectionOptions(listen=(endpoint,))))
    client = ZenohTransport(open_session(ConnectionOptions(connect=(endpoint,), listen=())))
    return server, client


@pytest.mark.parametrize("pair", [loopback_pair, zenoh_pair], ids=["loopback", "zenoh"])
def test_a_request_is_answered_from_its_payload_and_a_served_value_ignores_it(pair):
    server, client = pair()
    try:
        server.answer("t/echo", lambda request: None if request == b"ignore me" else b"got " + (request or b"nothing"))
        server.serve("t/value", lambda: b"the value")
        deadline = time.monotonic() + 10.0
        while not client.query("t/value", 0.5) and time.monotonic() < deadline:  # the sessions meet first
            time.sleep(0.05)
        assert client.query("t/echo", 2.0, b"hello") == [b"got hello"]
        assert client.query("t/echo", 2.0) == [b"got nothing"]
        assert client.query("t/echo", 0.5, b"ignore me") == []  # a responder's None is no reply
        assert client.query("t/value", 2.0, b"whatever") == [b"the value"]
        server.answer("t/broken", lambda request: 1 / 0)  # a responder that raises: no reply, no exception
        assert client.query("t/broken", 0.5, b"x") == []
    finally:
        client.close()
        server.close()
