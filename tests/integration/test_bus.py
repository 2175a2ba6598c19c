"""ZenohBus over a real Zenoh session (in this process, on loopback): what MemoryBus promises too."""

from __future__ import annotations

import time

import pytest

from protocol import Cmd, ProtocolError, open_session, zenoh_config
from protocol.bus import ErrorReply, Reply, ZenohBus, ask
from protocol.control import GoalRefusal, SlotGrant
from tests.conftest import free_port, wait_until

pytestmark = pytest.mark.integration

GOOD = Cmd(1, 2, (0.5, -0.5), "1.0")


@pytest.fixture
def bus():
    session = open_session(zenoh_config(mode="peer", listen=[f"tcp/127.0.0.1:{free_port()}"]))
    with ZenohBus(session) as b:
        yield b
    assert session.is_closed()


@pytest.mark.parametrize("capacity", [None, 16])
def test_subscribe_typed_over_zenoh(bus, capacity, capsys):
    got, bad = [], []
    calls = []

    def on_message(key, message):
        calls.append(key)
        if len(calls) == 1:
            raise RuntimeError("first one")  # reported; the subscription keeps receiving
        got.append((key, message))

    bus.subscribe_typed("t/robot/1/cmd", Cmd.decode, on_message, lambda k, e: bad.append((k, e)), capacity=capacity)
    bus.subscribe_typed("t/robot/*/cmd", Cmd.decode, lambda k, m: got.append(("any", k)), lambda k, e: None,
                        capacity=capacity)
    pub = bus.publisher("t/robot/1/cmd")
    assert wait_until(lambda: pub.matching, 5)
    for payload in (GOOD.encode(), GOOD.encode(), b"\xc1"):
        pub.put(payload)
    assert wait_until(lambda: len(got) == 3 and len(bad) == 1, 5), (got, bad)
    assert ("t/robot/1/cmd", GOOD) in got and ("any", "t/robot/1/cmd") in got
    assert bad[0][0] == "t/robot/1/cmd" and isinstance(bad[0][1], ProtocolError)
    assert "error in the callback of t/robot/1/cmd: RuntimeError: first one" in capsys.readouterr().err


def test_queries_carry_payload_and_tokens_are_seen(bus):
    bus.serve("t/q", lambda key, params, payload: (params + "|").encode() + (payload or b"-"), with_payload=True)
    seen = []
    bus.watch_liveliness("t/alive/**", lambda key, alive: seen.append((key, alive)))
    bus.declare_token("t/alive/a")
    time.sleep(0.1)
    assert bus.query("t/q", 2.0, "cmd=step", payload=b"hi") == [("t/q", b"cmd=step|hi")]
    assert bus.query("t/q", 2.0) == [("t/q", b"|-")]
    assert wait_until(lambda: ("t/alive/a", True) in seen, 5)


def test_a_reply_error_is_told_apart_by_zenoh_not_by_its_bytes(bus):
    """The same bytes as an ok reply and as a reply error: `replies` says which each is, `query`
    keeps the ok ones only, and `ask` decodes each with its own decoder."""
    same = SlotGrant(1, 3).encode()
    bus.serve("t/ok", lambda key, params: same)
    bus.serve("t/err", lambda key, params: ErrorReply(same))
    bus.serve("t/refuse", lambda key, params, payload: ErrorReply(GoalRefusal(2, f"no: {payload!r}").encode()),
              with_payload=True)
    time.sleep(0.1)
    assert bus.replies("t/ok", 2.0) == [Reply("t/ok", same, ok=True)]
    assert bus.replies("t/err", 2.0) == [Reply("t/err", same, ok=False)]
    assert bus.query("t/err", 2.0) == []
    [got] = ask(bus, "t/refuse", 2.0, SlotGrant.decode, GoalRefusal.decode, payload=b"x")
    assert got.ok is None and got.err == GoalRefusal(2, "no: b'x'")
    bad = []
    assert ask(bus, "t/err", 2.0, SlotGrant.decode, GoalRefusal.decode, on_reject=lambda k, e: bad.append(e)) == []
    assert [e.message_type for e in bad] == ["goal_refusal"]


def test_without_multicast_a_router_does_not_wait_for_peers_it_cannot_scout(tmp_path):
    """Zenoh's open of a router or peer waits `scouting/delay` (500 ms) for scouted peers; with
    multicast off (zenform's default) none can come, and zenform sets it to 0. A config file,
    or multicast asked for, keeps Zenoh's own."""
    import json

    listen = [f"tcp/127.0.0.1:{free_port()}"]
    assert json.loads(zenoh_config(mode="router", listen=listen).get_json("scouting/delay")) == 0
    assert json.loads(zenoh_config(mode="router", listen=listen, multicast=True).get_json("scouting/delay")) is None
    own = tmp_path / "zenoh.json5"
    own.write_text('{ scouting: { delay: 250 } }')
    assert json.loads(zenoh_config(mode="router", listen=listen, config_file=own).get_json("scouting/delay")) == 250
