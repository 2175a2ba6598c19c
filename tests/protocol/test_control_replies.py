"""The control plane's replies (protocol/control.py): every codec round-trips, bad bytes raise one
ProtocolError naming what was wrong, and decoding validates each field."""

from __future__ import annotations

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import ProtocolError
from protocol.control import (
    MAX_REASON_CHARS,
    REPLY_CLASSES,
    REPLY_DECODERS,
    REPLY_MAX_BYTES,
    FaultPlan,
    FaultPlanAccepted,
    GoalRefusal,
    Refusal,
    SensingAnswer,
    SensingRequest,
    SlotGrant,
    SlotRequest,
)

SAMPLES = {
    "goal_refusal": [GoalRefusal(0, "robot 0 is a joined robot's slot (zenform robot --join)")],
    "refusal": [Refusal("all 9 slots are taken")],
    "slot_request": [SlotRequest("a1b2c3d4"), SlotRequest("Z" * 64)],
    "slot_grant": [SlotGrant(0, 1), SlotGrant(8, 9)],
    "sensing_request": [SensingRequest("host-a", "n0000001"), SensingRequest("b_2", "n0000001", (0, 3), (5,))],
    "sensing_answer": [SensingAnswer(0, {}, {}, {}),
                       SensingAnswer(7, {0: 0, 3: 7}, {5: 6, 6: None}, {2: "relay b senses it"})],
    "fault_plan": [FaultPlan(()), FaultPlan(({"kind": "kill", "robots": [2], "start_s": 1.0},
                                             {"kind": "delay", "delay_ms": 50, "robots": "all", "end_s": None}))],
    "fault_plan_accepted": [FaultPlanAccepted(0.0, (), ()), FaultPlanAccepted(2.5, (3, 4), ("kill robot 2", "delay"))],
}


def test_every_reply_type_has_samples_and_a_decoder():
    assert set(SAMPLES) == set(REPLY_CLASSES) == set(REPLY_DECODERS) == set(REPLY_MAX_BYTES)


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_round_trip(kind):
    for msg in SAMPLES[kind]:
        assert REPLY_DECODERS[kind](msg.encode()) == msg


@pytest.mark.parametrize("kind", sorted(SAMPLES))
@pytest.mark.parametrize("payload, problem", [
    (b"", "not msgpack"), (b"\xc1", "not msgpack"), (msgpack.packb([1, 2]), "expected a map, got list"),
    (msgpack.packb({"v": 2}), "unknown version 2"), (msgpack.packb({"v": True}), "unknown version True"),
    (msgpack.packb({}), "unknown version None"),
])
def test_bad_bytes_raise_one_protocol_error(kind, payload, problem):
    with pytest.raises(ProtocolError, match=problem) as err:
        REPLY_DECODERS[kind](payload)
    assert str(err.value).startswith(kind)


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_missing_unknown_and_oversized_fields_are_refused(kind):
    good = msgpack.unpackb(SAMPLES[kind][-1].encode())
    for name in REPLY_CLASSES[kind].REQUIRED:
        with pytest.raises(ProtocolError, match="missing") as err:
            REPLY_DECODERS[kind](msgpack.packb({k: v for k, v in good.items() if k != name}))
        assert err.value.field == name
    with pytest.raises(ProtocolError, match="unknown field") as err:
        REPLY_DECODERS[kind](msgpack.packb({**good, "extra": 1}))
    assert err.value.field == "extra"
    with pytest.raises(ProtocolError, match="exceeds"):
        REPLY_DECODERS[kind](msgpack.packb({**good, "pad": "x" * REPLY_MAX_BYTES[kind]}))
    with pytest.raises(ProtocolError, match="not bytes"):
        REPLY_DECODERS[kind]("text")  # type: ignore[arg-type]


def _packed(**fields: object) -> bytes:
    return msgpack.packb({"v": 1, **fields})


@pytest.mark.parametrize("decode, fields, field, problem", [
    (GoalRefusal.decode, {"robot": -1, "reason": "x"}, "robot", "out of range"),
    (GoalRefusal.decode, {"robot": True, "reason": "x"}, "robot", "expected an integer"),
    (GoalRefusal.decode, {"robot": 1, "reason": ""}, "reason", "one non-empty line"),
    (GoalRefusal.decode, {"robot": 1, "reason": "two\nlines"}, "reason", "one non-empty line"),
    (GoalRefusal.decode, {"robot": 1, "reason": "x" * (MAX_REASON_CHARS + 1)}, "reason", "longer than"),
    (Refusal.decode, {"reason": 3}, "reason", "expected a string"),
    (SlotRequest.decode, {"nonce": "short"}, "nonce", "8-64 letters or digits"),
    (SlotRequest.decode, {"nonce": "not-alnum!"}, "nonce", "8-64 letters or digits"),
    (SlotRequest.decode, {"nonce": "x" * 65}, "nonce", "longer than 64"),
    (SlotGrant.decode, {"slot": 3, "robots": 3}, "slot", "not below robots"),
    (SlotGrant.decode, {"slot": 0, "robots": 0}, "robots", "out of range"),
    (SensingRequest.decode, {"relay": "a/b", "nonce": "n0000001"}, "relay", "letters, digits"),
    (SensingRequest.decode, {"relay": "a", "nonce": "n0000001", "take": "0,1"}, "take", "list of at most"),
    (SensingRequest.decode, {"relay": "a", "nonce": "n0000001", "give": [0, 1.0]}, "give[1]", "expected an integer"),
    (SensingRequest.decode, {"relay": "a", "nonce": "n0000001", "take": list(range(9000))}, "take", "at most 8192"),
    (SensingAnswer.decode, {"tick": 0, "take": {"0": 1}, "give": [], "refused": []}, "take", "pairs"),
    (SensingAnswer.decode, {"tick": 0, "take": [[0]], "give": [], "refused": []}, "take[0]", "pair"),
    (SensingAnswer.decode, {"tick": 0, "take": [[0, 1], [0, 2]], "give": [], "refused": []}, "take[1][0]", "twice"),
    (SensingAnswer.decode, {"tick": 0, "take": [[0, None]], "give": [], "refused": []}, "take[0][1]", "integer"),
    (SensingAnswer.decode, {"tick": 0, "take": [], "give": [[1, "x"]], "refused": []}, "give[0][1]", "integer"),
    (SensingAnswer.decode, {"tick": 0, "take": [], "give": [], "refused": [[1, 2]]}, "refused[0][1]", "string"),
    (FaultPlan.decode, {"faults": {"kind": "kill"}}, "faults", "list of at most"),
    (FaultPlan.decode, {"faults": ["kill"]}, "faults[0]", "expected a table"),
    (FaultPlan.decode, {"faults": [{"kind": "drop", "probability": float("nan")}]}, "faults[0]", "not finite"),
    (FaultPlan.decode, {"faults": [{"a": [[[[[[1]]]]]]}]}, "faults[0]", "nested too deep"),
    (FaultPlan.decode, {"faults": [{}] * 1025}, "faults", "at most 1024"),
    (FaultPlanAccepted.decode, {"now_s": -1.0, "indices": [], "accepted": []}, "now_s", ">= 0"),
    (FaultPlanAccepted.decode, {"now_s": float("inf"), "indices": [], "accepted": []}, "now_s", "not finite"),
    (FaultPlanAccepted.decode, {"now_s": 0.0, "indices": [1], "accepted": []}, "accepted", "one an index"),
    (FaultPlanAccepted.decode, {"now_s": 0.0, "indices": [1], "accepted": [2]}, "accepted[0]", "expected a string"),
])
def test_decoding_validates_each_field(decode, fields, field, problem):
    with pytest.raises(ProtocolError, match=problem.replace("[", r"\[")) as err:
        decode(_packed(**fields))
    assert err.value.field == field
    assert "\n" not in str(err.value)


def test_a_refusal_made_of_any_text_is_one_line_that_decodes():
    made = Refusal.of("chaos[0].kind: expected one of\n kill, freeze" + " x" * 500)
    assert "\n" not in made.reason and len(made.reason) <= MAX_REASON_CHARS
    assert Refusal.decode(made.encode()) == made
    assert Refusal.of("  \n ").reason == "refused"
    assert GoalRefusal.decode(GoalRefusal.of(3, "a\nb").encode()) == GoalRefusal(3, "a b")


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(sorted(SAMPLES)), st.binary(max_size=200))
def test_random_bytes_never_raise_anything_but_a_protocol_error(kind, payload):
    try:
        REPLY_DECODERS[kind](payload)
    except ProtocolError:
        pass
