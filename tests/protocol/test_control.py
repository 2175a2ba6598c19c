"""The process-fault control messages (protocol/control.py): each round-trips, and each malformed
payload is refused with one ProtocolError naming the field."""

from __future__ import annotations

import msgpack
import pytest

from protocol import Keys, ProtocolError
from protocol.control import (
    FAULT_DECODERS,
    MAX_FAULT_MESSAGE_BYTES,
    BabbleReport,
    FaultAck,
    FaultAnnouncement,
    RobotReport,
)

GOOD = [FaultAnnouncement(50_000_000, 3, "kill", "start", (1, 2), "kill robots [1, 2]"),
        FaultAnnouncement(0, 0, "babble", "end", ()),
        FaultAck(3, "freeze", "end", 1, "SIGCONT", "zenform robots pid 9", "b", (4242, 4243)),
        RobotReport(4, 4242, "b", "1.3", True), BabbleReport(2, 77, 1234)]


@pytest.mark.parametrize("msg", GOOD, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    assert type(msg).decode(msg.encode()) == msg
    assert FAULT_DECODERS[type(msg).KIND](msg.encode()) == msg


def _packed(**fields) -> bytes:
    return msgpack.packb({"v": 1, **fields}, use_bin_type=True)


ANNOUNCED = {"t_ns": 0, "fault": 1, "fault_kind": "kill", "phase": "start", "robots": [3]}
ACKED = {"fault": 1, "fault_kind": "kill", "phase": "start", "robot": 3, "action": "SIGKILL", "by": "x", "host": "h"}
REPORTED = {"robot": 3, "pid": 42, "host": "h", "inc": "1.0", "supervised": False}


@pytest.mark.parametrize("cls, payload, field", [
    (FaultAnnouncement, _packed(**{**ANNOUNCED, "fault_kind": "delay"}), "fault_kind"),  # not a process fault
    (FaultAnnouncement, _packed(**{**ANNOUNCED, "phase": "middle"}), "phase"),
    (FaultAnnouncement, _packed(**{**ANNOUNCED, "robots": [-1]}), "robots[0]"),
    (FaultAnnouncement, _packed(**{**ANNOUNCED, "robots": 3}), "robots"),
    (FaultAnnouncement, _packed(**{k: v for k, v in ANNOUNCED.items() if k != "fault"}), "fault"),
    (FaultAnnouncement, _packed(**ANNOUNCED, extra=1), "extra"),
    (FaultAck, _packed(**{**ACKED, "robot": True}), "robot"),
    (FaultAck, _packed(**{**ACKED, "pids": ["1"]}), "pids[0]"),
    (FaultAck, _packed(**{**ACKED, "action": "x" * 200}), "action"),
    (RobotReport, _packed(**{**REPORTED, "supervised": 1}), "supervised"),
    (RobotReport, _packed(**{**REPORTED, "pid": 0}), "pid"),
    (BabbleReport, _packed(robot=1, pid=2, sent=-5), "sent"),
    (BabbleReport, msgpack.packb({"v": 2, "robot": 1, "pid": 2, "sent": 5}), "v"),
])
def test_malformed_payloads_name_the_field(cls, payload, field):
    with pytest.raises(ProtocolError) as err:
        cls.decode(payload)
    assert err.value.field == field, err.value


@pytest.mark.parametrize("payload", [b"", b"\x00garbage", msgpack.packb([1, 2]), b"\x91" * (MAX_FAULT_MESSAGE_BYTES + 1)])
def test_garbage_is_refused(payload):
    for decode in FAULT_DECODERS.values():
        with pytest.raises(ProtocolError):
            decode(payload)


def test_the_keys_carry_their_types():
    k = Keys("s")
    assert k.message_type_of(k.fault_announcements) == "fault_announcement"
    assert k.message_type_of(k.fault_acks) == "fault_ack"
    assert k.message_type_of(k.robot_report(3)) == "robot_report"
    assert k.message_type_of(k.babble_report(3)) == "babble_report"
    assert k.message_type_of(f"{k.ns}/world/faults") is None  # a queryable: nothing published there
