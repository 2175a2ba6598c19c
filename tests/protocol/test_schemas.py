"""The log's JSON Schemas agree with the decoders: same fields, same required ones, and
every message the decoders accept validates (tests/protocol/jsonschema_subset.py)."""

from __future__ import annotations

import dataclasses
import json

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import DECODERS as DATA_DECODERS
from protocol import Cmd, Event, Goal, ProtocolError, Sense, WorldState
from protocol.control import (
    FAULT_DECODERS,
    REPLY_DECODERS,
    BabbleReport,
    FaultAck,
    FaultAnnouncement,
    RobotReport,
)
from protocol.mcap_schemas import MESSAGE_CLASSES, SCHEMAS, schema_for
from tests.fuzz.payloads import (
    cmd_messages,
    event_messages,
    goal_messages,
    payloads,
    sense_messages,
)
from tests.protocol.jsonschema_subset import errors
from tests.protocol.test_control_replies import SAMPLES as REPLY_SAMPLES

TYPES = sorted(MESSAGE_CLASSES)
DECODERS = {**DATA_DECODERS, **REPLY_DECODERS}  # the data plane's messages and the control plane's


def _schema(kind: str) -> dict:
    return json.loads(schema_for(kind)[1])  # the bytes a log holds


def _decoded(payload: bytes) -> dict:
    return msgpack.unpackb(payload, raw=False)


@pytest.mark.parametrize("kind", TYPES)
def test_required_and_accepted_fields_are_the_decoders(kind):
    cls, schema = MESSAGE_CLASSES[kind], _schema(kind)
    assert set(schema["required"]) == {"v", *cls.REQUIRED}
    assert set(schema["properties"]) == {"v", *cls.REQUIRED, *cls.OPTIONAL}
    assert schema["additionalProperties"] is False
    assert {f.name for f in dataclasses.fields(cls)} == set(cls.REQUIRED) | set(cls.OPTIONAL)


@pytest.mark.parametrize("kind", TYPES)
def test_the_decoder_refuses_a_message_without_a_required_field_and_so_does_the_schema(kind):
    good = _decoded(SAMPLES[kind][0].encode())
    for name in _schema(kind)["required"]:
        broken = {k: v for k, v in good.items() if k != name}
        with pytest.raises(ProtocolError):
            ALL_DECODERS[kind](msgpack.packb(broken, use_bin_type=True))
        assert errors(_schema(kind), broken), name
    assert errors(_schema(kind), {**good, "extra": 1})


ALL_DECODERS = {**DECODERS, **FAULT_DECODERS}  # DECODERS has the replies already
_rng = np.random.default_rng(0)
SAMPLES = {
    "sense": [Sense(1, 2, (1.0, 2.0, 3.0, 4.0)), Sense(3, 4, (0.0,) * 4, (1.0,) * 4, (2.0,) * 4, (0.5, -0.5)),
              Sense(3, 4, (0.0,) * 4, heading=1.5), Sense(3, 4, (0.0,) * 4, vel=(0.5, 0.25))],
    "goal": [Goal(0, 0, 100.0, 0.7, 0.7), Goal(3, 5, 1.0, 1.0, 1.0, feedforward="dob", holder="2.1"),
             Goal(0, 0, 1.0, 1.0, 1.0, model="unicycle", offset_m=0.5, model_max_speed_mps=2.0, max_turn_rate_rad_s=1.0),
             Goal(0, 0, 1.0, 1.0, 1.0, model="double_integrator", max_accel_mps2=2.0, inner_gain_per_s=5.0)],
    "cmd": [Cmd(1, 2, (0.5, -0.5)), Cmd(7, 8, (1.0, 2.0), "3.0")],
    "world_state": [WorldState(5, 6, _rng.normal(size=(4, 2)), _rng.normal(size=(4, 2)), np.ones(4, bool),
                               (1.0, 2.0, 3.0, 4.0)),
                    WorldState(0, 0, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, bool), (0.0,) * 4,
                               np.zeros(0, bool))],
    "fault_announcement": [FaultAnnouncement(50_000_000, 3, "kill", "start", (1, 2), "kill robots [1, 2]"),
                           FaultAnnouncement(0, 0, "freeze", "end", ())],
    "fault_ack": [FaultAck(3, "kill", "start", 1, "SIGKILL", "zenform robots pid 9", "b", (4242,)),
                  FaultAck(0, "restart", "end", 0, "nothing (a restart has no end)", "zenform run pid 1", "h")],
    "robot_report": [RobotReport(4, 4242, "b", "1.3", True), RobotReport(0, 1, "h", "", False)],
    "babble_report": [BabbleReport(2, 77, 1234)],
    "event": [Event(0, "run_start", "world"), Event(5, "deadline_miss", "world", 3, "late",
                                                     {"tick": 4, "robots": [3], "count": 1})],
    **REPLY_SAMPLES,
}


def test_every_control_reply_has_a_schema():
    assert set(REPLY_DECODERS) <= set(MESSAGE_CLASSES)
    assert SCHEMAS["goal_refusal"][0] == "zenform.GoalRefusal" and SCHEMAS["fault_plan"][0] == "zenform.FaultPlan"


@pytest.mark.parametrize("kind", TYPES)
def test_encoded_messages_validate(kind):
    for msg in SAMPLES[kind]:
        assert errors(_schema(kind), _decoded(msg.encode())) == []


def test_only_the_goal_schema_changed_from_the_hand_written_ones():
    """Old logs hold the hand-written schemas; only Goal's `required` was wrong (5 of 13 fields). The
    robot models' fields (issue 18) and a plug-in law's (issue 27) are optional, so a point's goal
    under the paper's law is as before."""
    goal = _schema("goal")
    model_fields = {"model", "offset_m", "model_max_speed_mps", "max_turn_rate_rad_s", "max_accel_mps2",
                    "inner_gain_per_s", "law", "law_params", "law_deadline_s"}
    assert len(goal["required"]) == 14 and set(goal["required"]) == set(goal["properties"]) - {"holder", *model_fields}
    assert SCHEMAS["unknown"][0] == "zenform.Unknown"


STRATEGIES = {"sense": sense_messages(), "goal": goal_messages(), "cmd": cmd_messages(), "event": event_messages()}


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(STRATEGIES)).flatmap(lambda k: st.tuples(st.just(k), payloads(k, STRATEGIES[k]))))
def test_whatever_a_decoder_accepts_validates(case):
    """Near-valid payloads (fields dropped, added, retyped): each one the decoder takes fits the schema."""
    kind, payload = case
    try:
        DECODERS[kind](payload)
    except ProtocolError:
        return
    assert errors(_schema(kind), _decoded(payload)) == []
