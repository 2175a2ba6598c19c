"""The world's control-plane queryables, fuzzed through the real WorldNode over the in-memory bus:
`--join`'s slot requests, the sensing ledger's requests, and a refused goal. Whatever arrives, the
answer is a typed reply (protocol/control.py) or a reply error carrying a typed refusal; a request
that does not decode changes nothing and is counted once, and a good one after it is still answered."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from protocol import Goal
from protocol.bus import ErrorReply, MemoryBus
from protocol.control import (
    GoalRefusal,
    Refusal,
    SensingAnswer,
    SensingRequest,
    SlotGrant,
    SlotRequest,
)
from tests.fuzz import CASES
from tests.fuzz.payloads import fuzz_settings, is_bad, payloads, sensing_requests, slot_requests
from tests.fuzz.test_receivers import KEYS, SCENARIO, N, _world
from world.node.process import WorldNode


def _slot(answer: object) -> int | str:
    """A slot query's answer: the slot granted, or the refusal's reason (a reply error)."""
    if isinstance(answer, ErrorReply):
        return Refusal.decode(answer.payload).reason
    grant = SlotGrant.decode(answer)  # type: ignore[arg-type]
    assert grant.robots == N
    return grant.slot


@fuzz_settings(300)
@given(st.one_of(payloads("slot_request", slot_requests()), st.none()))
def test_world_slot_queryable(payload):
    CASES["world _on_slot_query"] += 1
    bus, w = _world()
    for i in (2, 5):
        bus.drop_token(KEYS.alive_robot(i))  # two free slots
    before, rejected = (w.slots.claims, w.slots.alive.tolist()), w.events.rejected
    answer = w.on_slot_query(KEYS.slots, "", payload)
    if payload is not None and not is_bad("slot_request", payload):
        nonce = SlotRequest.decode(payload).nonce
        assert _slot(answer) == 2 and w.slots.claims[nonce] == 2
        assert _slot(w.on_slot_query(KEYS.slots, "", payload)) == 2  # the same asker, the same slot
        assert _slot(w.on_slot_query(KEYS.slots, "", SlotRequest("another1" if nonce != "another1" else "another2").encode())) == 5
        assert _slot(w.on_slot_query(KEYS.slots, "", SlotRequest("someone9" if nonce != "someone9" else "someone8").encode())) == f"all {N} slots are taken"
    else:
        assert isinstance(_slot(answer), str) and (w.slots.claims, w.slots.alive.tolist()) == before
        assert w.events.rejected == rejected + 1
        assert _slot(w.on_slot_query(KEYS.slots, "", SlotRequest("someone9").encode())) == 2  # never wedged


def test_a_process_refused_its_slot_by_id_gets_a_reply_error():
    bus, w = _world()
    bus.drop_token(KEYS.alive_robot(4))
    assert _slot(w.on_slot_query(KEYS.slots, "", SlotRequest("joiner01").encode())) == 4
    answer = w.on_goal_query(KEYS.goal(4), "nonce=fixed0001")
    assert isinstance(answer, ErrorReply)
    assert GoalRefusal.decode(answer.payload) == GoalRefusal(4, "robot 4 is a joined robot's slot (zenform robot "
                                                                "--join); ask again once it is gone, or start with --join")
    assert Goal.decode(w.on_goal_query(KEYS.goal(4), "nonce=joiner01")).holder == "4.1"  # the joiner's


@fuzz_settings(300)
@given(st.one_of(payloads("sensing_request", sensing_requests(N)), st.none()))
def test_world_sensing_queryable(payload):
    CASES["world _on_sensing_query"] += 1
    bus = MemoryBus()
    w = WorldNode(bus, KEYS, SCENARIO, relays=1)
    rejected = w.events.rejected
    answer = w.on_sensing_query(KEYS.world_sensing, "", payload)
    if isinstance(answer, ErrorReply):
        assert "\n" not in Refusal.decode(answer.payload).reason and w.events.rejected == rejected + 1
        assert w.sensing.holders == {} and w.sensing.take_changes() == []
    else:
        request, got = SensingRequest.decode(payload), SensingAnswer.decode(answer)
        assert set(got.take) == set(request.take) and set(got.give) == set(request.give)
        assert {i: h[:2] for i, h in w.sensing.holders.items()} == {i: (request.relay, request.nonce) for i in got.take}
    # never wedged: a good request after it is answered
    good = w.on_sensing_query(KEYS.world_sensing, "", SensingRequest("zz", "n0000009", (N - 1,)).encode())
    assert isinstance(SensingAnswer.decode(good), SensingAnswer)
