"""Who carries out a process fault: each (fault, phase) done once and only for the robots a
strategy owns, a `--join` child's slot from its RobotReport, an unsupervised robot found by its
report, an unsupervised robot's own kill (acknowledged), what chaos collects, and the world's
announcement, history and acknowledgements."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time

from agents.robot import RobotNode, honour_kill, report_process
from protocol import Event, Keys, decode_event
from protocol.bus import MemoryBus
from protocol.control import FaultAck, FaultAnnouncement, RobotReport
from protocol.events import EventKind, FaultCarriedOut, FaultUnhandled
from tests.zenform_tests.test_process_faults import _Recorder
from zenform.host.chaos import ProcessActions
from zenform.host.children import Children
from zenform.host.faults import LocalRobots, ProcessFaults, SupervisedRobots, action

KEYS = Keys("unit")


def _announced(idx: int, kind: str, robots: list[int], phase: str = "start") -> FaultAnnouncement:
    return FaultAnnouncement(0, idx, kind, phase, tuple(robots))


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
    faults = ProcessFaults(where, report=lambda a, rid, what, pids: reports.append((a.fault, rid, what, pids)))
    a = _announced(7, "kill", [0, 1, 2, 3])
    assert faults.carry_out(a) == [(1, "SIGKILL"), (2, "no live process")]
    assert faults.carry_out(a) == []  # heard again (live and from the history): not done twice
    assert where.calls == [("kill", 101)]
    assert reports == [(7, 1, "SIGKILL", [101]), (7, 2, "no live process", [])]
    faults.carry_out(_announced(8, "freeze", [1]))
    faults.carry_out(_announced(8, "freeze", [1], "end"))  # the end is its own phase
    assert [c[0] for c in where.calls] == ["kill", "signal", "signal"]


def _sleeper() -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"], start_new_session=True)


def test_a_joined_childs_slot_is_the_one_its_process_reports(tmp_path):
    """No log is read: the slot comes from the RobotReport the child's process puts (here by the test,
    for the child's real pid), and a restarted child holds nothing until its new process reports."""
    bus = MemoryBus()
    children = Children(tmp_path)
    sup = SupervisedRobots(children, lambda i: [sys.executable, "-c", "pass"])
    sup.directory.attach(bus, KEYS)
    sleep = [sys.executable, "-c", "import time; time.sleep(30)"]
    try:
        sup.start("joiner-0", sleep)
        sup.start("robot-7", sleep)
        (tmp_path / "joiner-0.log").write_text("zenform robot: joined as robot 5\n")  # never read
        assert sup.slot_of("joiner-0") is None and sup.slot_of("robot-7") == 7
        old = children.procs["joiner-0"]
        bus.put(KEYS.robot_report(2), RobotReport(2, old.pid, socket.gethostname(), "1.0", True).encode())
        bus.put(KEYS.robot_report(3), b"\x00 not a report")
        assert sup.slot_of("joiner-0") == 2
        assert sup.owns(2) and sup.owns(7) and not sup.owns(5)
        assert sup.find(2) == [old]
        assert ProcessFaults(sup).carry_out(_announced(0, "restart", [2])) == [(2, "killed and started anew")]
        new = children.procs["joiner-0"]
        assert old.poll() is not None and new.poll() is None and new.pid != old.pid  # the same child, a new process
        assert sup.slot_of("joiner-0") is None  # until it reports
        bus.put(KEYS.robot_report(4), RobotReport(4, new.pid, socket.gethostname(), "1.1", True).encode())
        assert sup.slot_of("joiner-0") == 4
    finally:
        children.close()


def test_chaos_finds_unsupervised_robots_of_its_host_by_their_reports():
    """`zenform chaos`'s LocalRobots: the pids of slot 3's unsupervised processes on this host, from
    the reports the robots answer a query with (a RobotNode's own queryable here), not from /proc
    command lines; a supervised one, one on another host and one that has exited are not found."""
    bus = MemoryBus()
    procs = [_sleeper() for _ in range(3)]
    try:
        node = RobotNode(bus, KEYS, 3)
        node.incarnation = "1.0"
        report_process(bus, KEYS, node)  # answers for this test process: unsupervised (no SUPERVISED_ENV)
        bus.put(KEYS.robot_report(3), RobotReport(3, procs[0].pid, socket.gethostname(), "1.1", False).encode())
        bus.put(KEYS.robot_report(3), RobotReport(3, procs[1].pid, socket.gethostname(), "1.2", True).encode())
        bus.put(KEYS.robot_report(3), RobotReport(3, procs[2].pid, "elsewhere", "1.3", False).encode())
        local = LocalRobots(KEYS.swarm, [], bus=bus)  # asks at its first look-up: the queryable answers
        assert sorted(local.find(3)) == sorted([os.getpid()])  # the puts came before it listened
        bus.put(KEYS.robot_report(3), RobotReport(3, procs[0].pid, socket.gethostname(), "1.1", False).encode())
        bus.put(KEYS.robot_report(3), RobotReport(3, procs[1].pid, socket.gethostname(), "1.2", True).encode())
        assert sorted(local.find(3)) == sorted([os.getpid(), procs[0].pid])
        assert local.find(4) == []
        procs[0].kill()
        procs[0].wait()
        assert local.find(3) == [os.getpid()]
    finally:
        for p in procs:
            p.kill()
            p.wait()


def test_an_unsupervised_robot_kills_itself_for_a_kill_that_names_it_and_acknowledges_it():
    bus = MemoryBus()
    node = RobotNode(bus, KEYS, 3)
    died: list[bool] = []
    acks: list[FaultAck] = []
    bus.subscribe_typed(KEYS.fault_acks, FaultAck.decode, lambda k, a: acks.append(a), lambda k, e: None)
    honour_kill(bus, KEYS, node, die=lambda: died.append(True))
    world = bus.publisher(KEYS.fault_announcements)
    world.put(_announced(1, "freeze", [3]).encode())
    world.put(_announced(2, "kill", [4]).encode())
    world.put(_announced(3, "kill", [3], "end").encode())
    bus.put(KEYS.events, Event(0, "fault_start", "world", None, "", {"fault": 4, "fault_kind": "kill",
                                                                     "robots": [3]}).encode())  # events do not count
    world.put(b"\x00 not an announcement")
    assert died == [] and acks == []
    world.put(_announced(5, "kill", [2, 3]).encode())
    assert died == [True]
    assert len(acks) == 1 and (acks[0].fault, acks[0].robot, acks[0].phase) == (5, 3, "start")
    assert acks[0].action == "killed itself" and acks[0].pids == (os.getpid(),)


def _carried(idx: int, rid: int, phase: str = "start", by: str = "zenform robots pid 9") -> Event:
    return decode_event(Event(0, "fault_carried_out", "robots", rid, "", {
        "fault": idx, "fault_kind": "freeze", "phase": phase, "action": "SIGSTOP", "host": "c", "by": by}).encode())


def test_chaos_collects_every_robots_report_and_is_done_when_all_are_accounted_for():
    actions = ProcessActions(Keys("no-such-swarm-" + "x" * 20), [], {0: {"kind": "freeze", "robots": [1, 2]}},
                             wait_s=0.5)
    actions.on_event("", _carried(0, 1))  # a report may come before the announcement it answers
    actions.on_announcement("", _announced(0, "freeze", [1, 2]))  # no local process: chaos does nothing
    assert not actions.done.is_set()
    actions.on_event("", decode_event(Event(0, "fault_unhandled", "world", None, "", {
        "fault": 0, "fault_kind": "freeze", "phase": "start", "robots": [2], "waited_s": 3.0}).encode()))
    actions.on_announcement("", _announced(0, "freeze", [1, 2], "end"))
    assert not actions.done.is_set()
    actions.on_event("", _carried(0, 1, "end"))
    actions.on_event("", _carried(9, 2, "end"))  # another plan's fault
    actions.on_announcement("", _announced(0, "freeze", [1, 2], "end"))  # again: nothing new
    actions.check()
    assert not actions.done.is_set()
    time.sleep(0.6)
    actions.check()
    assert actions.done.is_set()
    assert actions.log == ["fault_start freeze robot 1: SIGSTOP by zenform robots pid 9 on c",
                           "fault_start freeze robot 2: nobody carried it out (the world waited 3 s)",
                           "fault_end freeze robot 1: SIGSTOP by zenform robots pid 9 on c",
                           "fault_end freeze robot 2: no report within 0.5 s"]


def test_the_world_announces_once_keeps_a_history_of_the_unacknowledged_and_logs_the_acks():
    """A WorldNode over a MemoryBus: one FaultAnnouncement on the announcements key per window edge
    (no Event there), a query there answers what nobody has acknowledged yet (a late joiner's
    history), an acknowledgement is logged as fault_carried_out and shrinks that history, and what is
    left when the wait is over ends fault_unhandled."""
    from tests.conftest import SCENARIOS
    from world.node.process import WorldNode
    from world.scenario.faultplan import Fault
    from world.scenario.file import load_scenario

    bus = MemoryBus()
    heard: list[bytes] = []
    events: list[Event] = []
    bus.subscribe(KEYS.fault_announcements, lambda k, p: heard.append(p))
    bus.subscribe_typed(KEYS.events, decode_event, lambda k, e: events.append(e), lambda k, e: None)
    scenario = load_scenario(SCENARIOS / "uniform_circle.toml", robots=3, duration_s=0.05)
    world = WorldNode(bus, KEYS, scenario)
    world.schedule.faults.append(Fault("freeze", 0.0, 1.0, (0, 2)))
    world.fault_windows(0.0)
    assert [FaultAnnouncement.decode(p) for p in heard] == [FaultAnnouncement(0, 0, "freeze", "start", (0, 2),
                                                                                "freeze robots [0, 2]")] or \
        [FaultAnnouncement.decode(p).robots for p in heard] == [(0, 2)]
    history = [FaultAnnouncement.decode(p) for _k, p in bus.query(KEYS.fault_announcements, 1.0)]
    assert [(a.fault, a.phase, a.robots) for a in history] == [(0, "start", (0, 2))]
    bus.put(KEYS.fault_acks, FaultAck(0, "freeze", "start", 2, "SIGSTOP", "zenform robots pid 9", "h", (42,)).encode())
    bus.put(KEYS.fault_acks, b"\x00 not an ack")
    history = [FaultAnnouncement.decode(p) for _k, p in bus.query(KEYS.fault_announcements, 1.0)]
    assert [(a.fault, a.robots) for a in history] == [(0, (0,))]
    done = [e for e in events if e.kind == EventKind.FAULT_CARRIED_OUT]
    assert len(done) == 1 and done[0].robot == 2 and isinstance(done[0].payload, FaultCarriedOut)
    assert (done[0].payload.action, done[0].payload.by, done[0].payload.pids) == ("SIGSTOP", "zenform robots pid 9",
                                                                                   (42,))
    assert any(e.kind == EventKind.REJECTED_MESSAGE for e in events) or world.events.rejected
    world._announce_unhandled(final=True)
    unhandled = [e.payload for e in events if e.kind == EventKind.FAULT_UNHANDLED]
    assert len(unhandled) == 1 and isinstance(unhandled[0], FaultUnhandled) and list(unhandled[0].robots) == [0]
    assert bus.query(KEYS.fault_announcements, 1.0) == []
    assert threading.active_count() >= 1
