"""A listening zenform session takes hundreds of clients at once: the Zenoh settings of
`protocol.session.zenoh_config` that a swarm of 500 robots needs (issue 25), checked on real
sessions over loopback in this one process."""

from __future__ import annotations

import os
import threading

import pytest
import zenoh

from protocol import open_session, zenoh_config
from tests.conftest import free_port

pytestmark = pytest.mark.integration

CLIENTS = 400  # Zenoh's shared-memory negotiation refused every session after the 351st here


def _shm_mapped() -> list[str]:
    """Zenoh shared-memory segments this process has mapped."""
    with open(f"/proc/{os.getpid()}/maps") as maps:
        return [line.split()[-1] for line in maps if line.rstrip().endswith(".zenoh")]


def test_a_router_takes_400_clients_and_routes_between_them():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(zenoh_config(mode="router", listen=[endpoint]))
    clients: list[zenoh.Session] = []
    got = threading.Event()
    try:
        for _ in range(CLIENTS):
            clients.append(open_session(zenoh_config(connect=[endpoint], connect_timeout_ms=20_000)))
        assert len(clients) == CLIENTS
        key = f"t{free_port()}/ping"
        clients[0].declare_subscriber(key, lambda sample: got.set())
        # the subscription reaches the router before the last client's put (retried until then)
        for _ in range(50):
            clients[-1].put(key, b"x")
            if got.wait(0.1):
                break
        assert got.is_set(), "a put from the last client never reached the first one"
        # No shared memory negotiated: not one segment in /dev/shm mapped by these 401 sessions
        assert _shm_mapped() == []
    finally:
        for s in clients:
            s.close()
        router.close()

