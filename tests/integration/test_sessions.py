"""What a swarm of 500 robots needs of its Zenoh sessions, checked on real sessions over loopback
in this one process: a listening session takes hundreds of clients at once (the settings of
`protocol.session.zenoh_config`), and a closing one waits for its router's barrier, not a pause."""

from __future__ import annotations

import os
import threading
import time

import pytest
import zenoh

from protocol import open_session, zenoh_config
from protocol.bus import LINGER_S, ZenohBus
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



def test_a_barrier_is_answered_by_the_router_and_a_closing_session_waits_for_it_not_a_pause(monkeypatch):
    """`ZenohBus.barrier`: the router's answer to a query nobody serves, after everything the
    session put before it. A closing session that has put something waits for that answer
    instead of pausing LINGER_S; with barriers off (secure mode, a user's Zenoh config) it
    pauses LINGER_S as before, and makes no query."""
    import protocol.bus

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(zenoh_config(mode="router", listen=[endpoint]))
    got: list[bytes] = []
    subscriber = ZenohBus(open_session(zenoh_config(connect=[endpoint])))
    key = f"t{free_port()}/last"
    pauses: list[float] = []
    real_sleep = time.sleep
    try:
        subscriber.subscribe(key, lambda _k, payload: got.append(payload), inline=True)
        assert subscriber.barrier()  # its subscription is at the router now
        monkeypatch.setattr(protocol.bus.time, "sleep", lambda s: (pauses.append(s), real_sleep(s)))
        for barriers, words in ((True, b"last words"), (False, b"said")):
            bus = ZenohBus(open_session(zenoh_config(connect=[endpoint])), barriers=barriers)
            assert bus.barrier() is barriers
            bus.publisher(key).put(words)
            assert bus.close()
            assert pauses == ([] if barriers else [LINGER_S]), (barriers, pauses)
        monkeypatch.undo()
        assert subscriber.barrier()  # and whatever the router had for the subscriber is here
        assert sorted(got) == [b"last words", b"said"]
    finally:
        subscriber.close()
        router.close()
