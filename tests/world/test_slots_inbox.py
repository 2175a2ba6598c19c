"""The world's slots, command inboxes and fault schedule: pure bookkeeping, no bus."""

from __future__ import annotations

import threading
import time

import pytest

from protocol.control import FaultPlan, Refusal, SlotGrant
from world.node.inbox import LatestInbox, LockstepInbox, Outcome
from world.node.schedule import FaultSchedule, PlanRefused
from world.node.slots import Slots, query_params
from world.scenario.faultplan import Fault


def test_incarnations_per_process():
    slots = Slots(3)
    assert slots.grant(1, "aaaa1111") == "1.0"
    assert slots.grant(1, "aaaa1111") == "1.0"  # the same process asking again
    assert slots.grant(1, "bbbb2222") == "1.1" and slots.incarnation[1] == "1.1"
    assert slots.take_ready() == [(1, "1.0"), (1, "1.1")] and slots.take_ready() == []
    assert slots.goal_delivered[1]


def test_join_claims():
    slots = Slots(2)
    assert slots.claim("short", 0.0) == Refusal("a join request needs a nonce of 8-64 letters or digits")
    assert slots.claim("nonce0001", 0.0) == SlotGrant(0, 2)
    assert slots.claim("nonce0001", 0.0).slot == 0
    assert slots.claim("nonce0001", 1.0).slot == 0
    assert slots.claim("nonce0002", 1.0).slot == 1
    assert isinstance(slots.claim("nonce0003", 1.0), Refusal)
    assert slots.claim("nonce0003", 20.0).slot == 0  # claims expire unless taken
    slots.set_alive(1, True)
    slots.set_alive(1, False)  # the claimant came and went: its slot is free again
    assert slots.claim("nonce0004", 20.0).slot == 1


def test_liveliness_and_resume():
    slots = Slots(2)
    slots.grant(0, "x" * 8)
    assert slots.set_alive(0, True) and not slots.set_alive(0, True)
    assert slots.ready_mask().tolist() == [True, False]
    slots.set_alive(0, False)
    assert not slots.goal_delivered[0]
    assert slots.resumed(0) and not slots.resumed(0)
    assert query_params("nonce=ab;x=1;nonce=cd") == {"nonce": "cd", "x": "1"}


def test_lockstep_inbox_takes_first_answers():
    lock = threading.Condition()
    inbox = LockstepInbox(lock, 2)
    with lock:
        inbox.open(5, {0, 1})
        assert inbox.offer(0, 6, (1.0, 1.0), 0.1) is Outcome.AHEAD
        assert inbox.offer(0, 5, (1.0, 2.0), 0.1) is Outcome.TAKEN
        assert inbox.offer(0, 5, (9.0, 9.0), 0.1) is Outcome.LATE
        assert inbox.offer(1, 4, (0.0, 0.0), 0.1) is Outcome.LATE_FIRST
    received, missed, abandoned, ignored = inbox.wait(time.monotonic() + 0.05, threading.Event(), time.monotonic)
    assert received.to_dict() == {0: (1.0, 2.0)} and missed == [1] and abandoned == [] and ignored == [(1, 4)]


def test_lockstep_inbox_stops_waiting_for_the_lost():
    lock = threading.Condition()
    inbox = LockstepInbox(lock, 2)
    with lock:
        inbox.open(0, {0, 1})
        inbox.offer(0, 0, (1.0, 0.0), 0.1)

    def lose() -> None:
        time.sleep(0.05)
        with lock:
            inbox.robot_lost(1)

    threading.Thread(target=lose).start()
    t0 = time.monotonic()
    received, missed, abandoned, _ = inbox.wait(t0 + 10.0, threading.Event(), time.monotonic)
    assert time.monotonic() - t0 < 5.0 and received.to_dict() == {0: (1.0, 0.0)} and missed == [] and abandoned == [1]


def test_latest_inbox_keeps_the_newest():
    lock = threading.Condition()
    inbox = LatestInbox(lock)
    with lock:
        inbox.open(10, set())
        assert inbox.offer(2, 10, (1.0, 0.0), 1.0, 0.0) is Outcome.TAKEN
        assert inbox.offer(2, 9, (5.0, 0.0), 1.0, 0.0) is Outcome.STALE
        inbox.open(12, set())
        assert inbox.offer(2, 11, (2.0, 0.0), 1.0, 0.0) is Outcome.LATE
        inbox.robot_lost(3)
    assert inbox.snapshot()[2][:2] == (11, (2.0, 0.0))


def _plan(faults: list) -> FaultPlan:
    return FaultPlan.decode(FaultPlan(tuple(faults)).encode())  # as the world gets it


def test_fault_schedule_announces_each_edge_once():
    sched = FaultSchedule([Fault("drop", 1.0, 2.0, (0,), probability=0.5)], robots=3, duration_s=10.0)
    assert list(sched.due(0.5)) == []
    assert [(i, p) for i, _, p in sched.due(1.0)] == [(0, "start")]
    assert list(sched.due(1.5)) == []
    added = sched.parse(_plan([{"kind": "kill", "robots": [2], "start_s": 1.0}]), now_s=2.0)
    assert sched.accept(added) == [1]
    assert sched.take_pending() == added and sched.by_chaos == {1}
    assert [(i, p) for i, _, p in sched.due(3.0)] == [(0, "end"), (1, "start")]


@pytest.mark.parametrize("faults, words", [
    ([{"kind": "gremlin"}], "chaos[0]"),
    ([{"kind": "drop", "start_s": {"a": 1}}], "float"),
    ([{"kind": "kill", "robots": [7]}], "chaos[0]"),
])
def test_fault_schedule_refuses_bad_plans(faults, words):
    """The plan's shape and size are FaultPlan.decode's (tests/protocol/test_control.py); each fault's
    fields are checked here as a scenario's [[faults]]."""
    with pytest.raises(PlanRefused, match=words.replace("[", r"\[").replace("]", r"\]")):
        FaultSchedule([], robots=3, duration_s=10.0).parse(_plan(faults), now_s=0.0)


def test_relay_runs_refuse_sensing_faults():
    sched = FaultSchedule([], robots=3, duration_s=10.0, relays=True)
    with pytest.raises(PlanRefused, match="relays"):
        sched.parse(_plan([{"kind": "noise", "std_m": 0.1}]), now_s=0.0)


def test_a_joiner_never_gets_a_slot_granted_by_id_before_its_token_comes():
    slots = Slots(2)
    assert slots.grant(0, "fixed000", now=100.0) == "0.0"  # `robot --id 0`: goal answered, token on its way
    assert slots.claim("joiner01", 100.5).slot == 1  # not 0
    assert isinstance(slots.claim("joiner02", 100.5), Refusal)
    slots.set_alive(0, True)
    slots.set_alive(0, False)  # the fixed robot came and went: its slot is free again
    assert slots.claim("joiner02", 101.0).slot == 0
    # a grant never followed by its process's token stops keeping joiners off after JOIN_CLAIM_S
    other = Slots(1)
    other.grant(0, "fixed000", now=0.0)
    assert isinstance(other.claim("joiner01", 5.0), Refusal)
    assert other.claim("joiner01", 10.5).slot == 0


def test_a_process_asking_by_id_for_a_joiners_slot_waits_until_the_joiner_is_gone():
    slots = Slots(2)
    assert slots.claim("joiner01", 0.0).slot == 0
    assert slots.grant(0, "fixed000", now=0.1) is None  # `robot --id 0` after the claim: refused
    assert slots.grant(0, "joiner01", now=0.2) == "0.0"  # the joiner takes its slot
    slots.set_alive(0, True)
    assert slots.grant(0, "fixed000", now=0.3) is None  # asked again: refused again, told once
    assert slots.take_refused() == [(0, "fixed000")] and slots.take_refused() == []
    assert slots.incarnation[0] == "0.0" and slots.take_ready() == [(0, "0.0")]
    slots.set_alive(0, False)  # the joiner is gone: its claim with it
    assert slots.grant(0, "fixed000", now=1.0) == "0.1"
    assert slots.grant(0, "restart0", now=2.0) == "0.2"  # by id after by id: a restart takes over, as before
