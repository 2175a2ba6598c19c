"""Who carries out a process fault: the announcement read from an event, each (fault, phase) done
once and only for the robots a strategy owns, a `--join` child's slot from its log, a robot's
supervisor among its ancestors, an unsupervised robot's own kill, and what chaos collects."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

from agents.robot import SUPERVISED_ENV as ROBOT_SUPERVISED_ENV
from agents.robot import RobotNode, honour_kill
from protocol import Event, EventKind, Keys, decode_event
from protocol.bus import EventLog, MemoryBus
from protocol.events import FaultCarriedOut
from tests.zenform_tests.test_process_faults import _Recorder
from zenform.host.chaos import ProcessActions
from zenform.host.children import SUPERVISED_ENV, Children
from zenform.host.faults import (
    Announcement,
    ProcessFaults,
    SupervisedRobots,
    action,
    announcement,
    parse_announcements,
    supervised,
)

KEYS = Keys("unit")


def _window(kind: str, fault_kind: str, robots: list[int], idx: int = 4, source: str = "world") -> Event:
    return decode_event(Event(0, kind, source, None, "", {"fault": idx, "fault_kind": fault_kind,
                                                          "robots": robots}).encode())


def test_announcements_are_the_worlds_process_fault_windows_only():
    assert announcement(_window("fault_start", "kill", [3])) == Announcement(4, "kill", True, (3,))
    assert announcement(_window("fault_end", "freeze", [1, 2])) == Announcement(4, "freeze", False, (1, 2))
    assert announcement(_window("fault_start", "delay", [3])) is None  # the world's own
    assert announcement(_window("fault_start", "kill", [3], source="chaos")) is None
    assert announcement(decode_event(Event(0, "robot_lost", "world", 3).encode())) is None


def test_actions_in_words():
    assert action("kill", True, 1) == "SIGKILL" and action("kill", True, 0) == "no live process"
    assert action("freeze", True, 1) == "SIGSTOP" and action("freeze", False, 1) == "SIGCONT"
    assert action("restart", True, 1) == "killed and started anew"
    assert action("restart", True, 0) == "started (no live process)"
    assert action("babble", True, 0) == "babbler started" and action("babble", False, 0) == "babbler stopped"


class _Owned(_Recorder):
    """A strategy that owns robots 1 and 2 (robot 2 has no live process) and records its calls."""

    def owns(self, rid: int) -> bool:
        return rid in (1, 2)

    def find(self, rid: int) -> list[int]:  # type: ignore[override]
        return [100 + rid] if rid == 1 else []


def test_each_fault_and_phase_is_carried_out_once_and_only_for_owned_robots():
    reports: list[tuple] = []
    where = _Owned()
    faults = ProcessFaults(where, report=lambda a, rid, what, pids: reports.append((a.index, rid, what, pids)))
    a = Announcement(7, "kill", True, (0, 1, 2, 3))
    assert faults.carry_out(a) == [(1, "SIGKILL"), (2, "no live process")]
    assert faults.carry_out(a) == []  # heard again (the bus and the world's stdout): not done twice
    faults({"index": 7, "kind": "kill", "phase": "start", "robots": [0, 1, 2, 3]})
    assert where.calls == [("kill", 101)]
    assert reports == [(7, 1, "SIGKILL", [101]), (7, 2, "no live process", [])]
    faults({"index": 8, "kind": "freeze", "phase": "start", "robots": [1]})
    faults({"index": 8, "kind": "freeze", "phase": "end", "robots": [1]})  # the end is its own phase
    assert [c[0] for c in where.calls] == ["kill", "signal", "signal"]


def test_a_joined_childs_slot_is_read_from_its_log_since_its_start(tmp_path):
    children = Children(tmp_path)
    sup = SupervisedRobots(children, lambda i: [sys.executable, "-c", "pass"])
    (tmp_path / "joiner-0.log").write_text("zenform robot: joined as robot 5\n")  # a former process's
    say = "import sys, time; print('zenform robot: joined as robot 2', file=sys.stderr, flush=True); time.sleep(30)"
    try:
        sup.start("joiner-0", [sys.executable, "-c", say])
        sup.start("robot-7", [sys.executable, "-c", "import time; time.sleep(30)"])
        deadline = time.monotonic() + 10
        while sup.slot_of("joiner-0") is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sup.slot_of("joiner-0") == 2 and sup.slot_of("robot-7") == 7
        assert sup.owns(2) and sup.owns(7) and not sup.owns(5)
        assert sup.find(2) == [children.procs["joiner-0"]]
        old = children.procs["joiner-0"]
        assert ProcessFaults(sup).carry_out(Announcement(0, "restart", True, (2,))) == [(2, "killed and started anew")]
        new = children.procs["joiner-0"]
        assert old.poll() is not None and new.poll() is None and new.pid != old.pid  # the same child, a new process
        deadline = time.monotonic() + 10
        while sup.slot_of("joiner-0") is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sup.slot_of("joiner-0") == 2
    finally:
        children.close()


def test_a_robot_with_a_launcher_among_its_ancestors_is_supervised():
    assert SUPERVISED_ENV == ROBOT_SUPERVISED_ENV
    # A parent whose command line reads `... zenform robots`, and its child.
    code = "import subprocess, sys, time; p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(30)']); " \
           "print(p.pid, flush=True); time.sleep(30)"
    for verb, expected in (("robots", True), ("monitor", False)):
        parent = subprocess.Popen([sys.executable, "-c", code, "zenform", verb], stdout=subprocess.PIPE, text=True)
        child = 0
        try:
            assert parent.stdout is not None
            child = int(parent.stdout.readline())
            assert supervised(child) is expected, verb
            assert supervised(parent.pid) is False
        finally:
            if child:
                os.kill(child, signal.SIGKILL)
            parent.kill()
            parent.wait()
            parent.stdout.close()  # type: ignore[union-attr]


def test_an_unsupervised_robot_kills_itself_for_a_kill_that_names_it():
    bus = MemoryBus()
    node = RobotNode(bus, KEYS, 3)
    died: list[bool] = []
    seen: list[Event] = []
    bus.subscribe(KEYS.events, lambda k, p: seen.append(decode_event(p)))
    honour_kill(bus, KEYS, node, die=lambda: died.append(True))
    # The world's announcements key carries the process faults' windows (world.node.process); events do not count.
    world = bus.publisher(KEYS.fault_announcements)

    def announce(source: str, fault: int, kind: str, robots: list[int]) -> None:
        world.put(Event(0, EventKind.FAULT_START, source, None, "", {"fault": fault, "fault_kind": kind,
                                                                   "robots": robots}).encode())

    announce("world", 1, "freeze", [3])
    announce("world", 2, "kill", [4])
    announce("chaos", 3, "kill", [3])
    EventLog(bus, KEYS, "world").emit(EventKind.FAULT_START, None, "", fault=4, fault_kind="kill", robots=[3])
    world.put(b"\x00 not an event")
    assert died == []
    announce("world", 5, "kill", [2, 3])
    assert died == [True]
    done = [e for e in seen if e.kind == EventKind.FAULT_CARRIED_OUT]
    assert len(done) == 1 and done[0].robot == 3 and done[0].source == "robot-3"
    assert isinstance(done[0].payload, FaultCarriedOut) and done[0].payload.action == "killed itself"


def _carried(idx: int, rid: int, phase: str = "start", by: str = "zenform robots pid 9") -> Event:
    return decode_event(Event(0, "fault_carried_out", "robots", rid, "", {
        "fault": idx, "fault_kind": "freeze", "phase": phase, "action": "SIGSTOP", "host": "c", "by": by}).encode())


def test_chaos_collects_every_robots_report_and_is_done_when_all_are_accounted_for():
    actions = ProcessActions(Keys("no-such-swarm-" + "x" * 20), [], {0: {"kind": "freeze", "robots": [1, 2]}},
                             wait_s=0.5)
    actions.on_event("", _carried(0, 1))  # a report may come before the announcement it answers
    actions.on_event("", _window("fault_start", "freeze", [1, 2], idx=0))  # no local process: chaos does nothing
    assert not actions.done.is_set()
    actions.on_event("", decode_event(Event(0, "fault_unhandled", "world", None, "", {
        "fault": 0, "fault_kind": "freeze", "phase": "start", "robots": [2], "waited_s": 3.0}).encode()))
    actions.on_event("", _window("fault_end", "freeze", [1, 2], idx=0))
    assert not actions.done.is_set()
    actions.on_event("", _carried(0, 1, "end"))
    actions.on_event("", _carried(9, 2, "end"))  # another plan's fault
    actions.on_event("", _window("fault_end", "freeze", [1, 2], idx=0))  # again: nothing new
    actions.check()
    assert not actions.done.is_set()
    time.sleep(0.6)
    actions.check()
    assert actions.done.is_set()
    assert actions.log == ["fault_start freeze robot 1: SIGSTOP by zenform robots pid 9 on c",
                           "fault_start freeze robot 2: nobody carried it out (the world waited 3 s)",
                           "fault_end freeze robot 1: SIGSTOP by zenform robots pid 9 on c",
                           "fault_end freeze robot 2: no report within 0.5 s"]


def test_the_worlds_announcements_as_a_supervisor_polls_them():
    def answer(nxt: int, items: list) -> bytes:
        return json.dumps({"next": nxt, "announcements": items}).encode()

    kill = {"fault": 3, "fault_kind": "kill", "phase": "start", "robots": [7]}
    thaw = {"fault": 4, "fault_kind": "freeze", "phase": "end", "robots": [1, 2]}
    assert parse_announcements(answer(2, []), -1) == (2, [])  # from now: the past is not ours
    assert parse_announcements(answer(4, [kill, thaw]), 2) == (4, [Announcement(3, "kill", True, (7,)),
                                                                  Announcement(4, "freeze", False, (1, 2))])
    assert parse_announcements(answer(1, []), 4) == (1, [])  # a new world: start again at its count
    for bad in (b"", b"[]", b'{"next": -1, "announcements": []}', answer(1, [{**kill, "fault_kind": "delay"}]),
                answer(1, [{**kill, "robots": [-1]}]), answer(1, [{**kill, "phase": "middle"}]), answer(1, [3])):
        assert parse_announcements(bad, 0) is None, bad
