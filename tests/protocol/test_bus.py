"""The in-memory bus implements all of Bus, as ZenohBus does (tests/integration/test_bus.py)."""

from __future__ import annotations

import inspect

import pytest

from protocol import Cmd, Goal, ProtocolError
from protocol.bus import (
    Answered,
    Bus,
    ErrorReply,
    MemoryBus,
    Reply,
    ZenohBus,
    ask,
    fixed_key,
    query_typed,
)
from protocol.control import Refusal, SlotGrant, SlotRequest

GOOD = Cmd(1, 2, (0.5, -0.5), "1.0")


PROTOCOL_METHODS = sorted(name for name, value in vars(Bus).items()
                          if callable(value) and (not name.startswith("_") or name in ("__enter__", "__exit__")))


def test_the_protocol_lists_what_callers_use():
    assert {"subscribe_latest", "subscribe_typed", "stop_receiving", "__enter__", "publisher",
            "serve", "query", "replies", "close"} <= set(PROTOCOL_METHODS)


@pytest.mark.parametrize("cls", [MemoryBus, ZenohBus])
def test_both_buses_implement_every_method_of_the_protocol(cls):
    for name in PROTOCOL_METHODS:
        assert callable(getattr(cls, name, None)), f"{cls.__name__}.{name}"
        wanted = list(inspect.signature(getattr(Bus, name)).parameters)
        assert list(inspect.signature(getattr(cls, name)).parameters)[: len(wanted)] == wanted, name


def test_subscribe_typed_decodes_once_and_rejects_bad_bytes():
    bus = MemoryBus()
    got, bad = [], []
    bus.subscribe_typed("x/robot/*/cmd", Cmd.decode, lambda k, m: got.append((k, m)), lambda k, e: bad.append((k, e)))
    bus.put("x/robot/1/cmd", GOOD.encode())
    bus.put("x/robot/2/cmd", b"\xc1")
    assert got == [("x/robot/1/cmd", GOOD)]
    assert [k for k, _ in bad] == ["x/robot/2/cmd"] and isinstance(bad[0][1], ProtocolError)
    assert bus.errors == []


def test_no_exception_leaves_a_typed_callback(capsys):
    bus = MemoryBus()

    def boom(key, message):
        raise RuntimeError("in on_message")

    def boom_reject(key, error):
        raise ValueError("in on_reject")

    bus.subscribe_typed("k", Cmd.decode, boom, boom_reject)
    bus.put("k", GOOD.encode())  # nothing raises out of put: as over Zenoh
    bus.put("k", b"garbage")
    assert [type(e) for e in bus.errors] == [RuntimeError, ValueError]
    err = capsys.readouterr().err
    assert "zenform: error in the callback of k: RuntimeError: in on_message" in err
    assert "ValueError: in on_reject" in err


def test_publisher_matching_follows_subscriptions():
    bus = MemoryBus()
    pub = bus.publisher("a/b/c")
    assert pub.matching is False
    bus.subscribe("a/**", lambda k, p: None)
    assert pub.matching is True
    bus.stop_receiving()
    assert pub.matching is False


def test_queries_carry_parameters_and_payload():
    bus = MemoryBus()
    bus.serve("q/plain", lambda key, params: params.encode())
    bus.serve("q/payload", lambda key, params, payload: b"%s|%s" % (params.encode(), payload or b"-"),
              with_payload=True)
    assert bus.query("q/plain", 1.0, "a=1") == [("q/plain", b"a=1")]
    assert bus.query("q/payload", 1.0, "b=2", payload=b"hi") == [("q/payload", b"b=2|hi")]
    assert bus.query("q/payload", 1.0) == [("q/payload", b"|-")]


def test_query_typed_keeps_the_good_replies():
    bus = MemoryBus()
    goal = Goal(0, 0, 1.0, 1.0, 1.0)
    bus.serve("g/*", lambda key, params: [("g/1", goal.encode()), ("g/2", b"junk")])
    bad = []
    assert query_typed(bus, "g/*", 1.0, Goal.decode, on_reject=lambda k, e: bad.append(k)) == [("g/1", goal)]
    assert bad == ["g/2"]


def test_reply_errors_are_replies_of_their_own():
    bus = MemoryBus()

    def claim(key, params, payload):
        nonce = SlotRequest.decode(payload).nonce
        return SlotGrant(0, 2).encode() if nonce == "first001" else ErrorReply(Refusal("all 2 slots are taken").encode())

    bus.serve("s", claim, with_payload=True)
    assert bus.replies("s", 1.0, payload=SlotRequest("other001").encode()) == [
        Reply("s", Refusal("all 2 slots are taken").encode(), ok=False)]
    assert bus.query("s", 1.0, payload=SlotRequest("other001").encode()) == []  # query: the ok replies only
    assert ask(bus, "s", 1.0, SlotGrant.decode, Refusal.decode, payload=SlotRequest("first001").encode()) == [
        Answered("s", ok=SlotGrant(0, 2))]
    assert ask(bus, "s", 1.0, SlotGrant.decode, Refusal.decode, payload=SlotRequest("other001").encode()) == [
        Answered("s", err=Refusal("all 2 slots are taken"))]
    # A reply of the wrong type is refused by the decoder of what it claims to be, never guessed at.
    bus.serve("t", lambda key, params: ErrorReply(SlotGrant(0, 2).encode()))
    bad = []
    assert ask(bus, "t", 1.0, SlotGrant.decode, Refusal.decode, on_reject=lambda k, e: bad.append(e)) == []
    assert [e.message_type for e in bad] == ["refusal"]


def test_stop_receiving_and_the_context_manager():
    got = []
    with MemoryBus() as bus:
        bus.subscribe("k", lambda k, p: got.append(p))
        bus.watch_liveliness("alive/**", lambda k, alive: got.append((k, alive)))
        bus.declare_token("alive/a")
        bus.serve("q", lambda k, p: b"answer")
        bus.put("k", b"1")
    assert got == [("alive/a", True), b"1"]
    bus.put("k", b"2")  # closed: nobody receives any more
    assert got == [("alive/a", True), b"1"] and bus.query("q", 1.0) == [] and not bus.tokens


def test_fixed_key():
    assert fixed_key("zenform/x/robot/3/sense") == "zenform/x/robot/3/sense"
    assert fixed_key("zenform/x/robot/*/cmd") is None and fixed_key("zenform/x/**") is None
    assert fixed_key("zenform/x/$*a") is None


def test_a_closing_session_lingers_only_as_long_as_its_last_put_may_still_be_queued():
    import time

    from protocol.bus import LINGER_S, linger_after

    assert linger_after(None) == 0.0  # nothing put: close at once
    assert linger_after(time.monotonic() - 2 * LINGER_S) == 0.0
    assert 0.9 * LINGER_S < linger_after(time.monotonic()) <= LINGER_S
    assert linger_after(time.monotonic(), window_s=0.5) > LINGER_S
