"""zenform.host.faults: what each process fault does, the same through either strategy."""

from __future__ import annotations

import signal
import sys

from zenform.host.children import Children
from zenform.host.faults import ChildRobots, LocalRobots, ProcessFaults


class _Recorder:
    """A RobotProcesses that records what it is asked to do; robot 9 has no process."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def find(self, rid: int) -> list[str]:
        return [] if rid == 9 else [f"p{rid}"]

    def kill(self, process: str) -> None:
        self.calls.append(("kill", process))

    def signal(self, process: str, sig: int) -> None:
        self.calls.append(("signal", process, sig))

    def start_robot(self, rid: int) -> None:
        self.calls.append(("start_robot", rid))

    def start_babbler(self, rid: int) -> None:
        self.calls.append(("start_babbler", rid))

    def stop_babbler(self, rid: int) -> None:
        self.calls.append(("stop_babbler", rid))


def test_what_each_fault_does():
    where = _Recorder()
    faults = ProcessFaults(where)
    assert faults.act("kill", True, [1, 9]) == [1, 0]
    assert faults.intended_exits == {"robot-1"}
    faults.act("freeze", True, [2])
    faults.act("freeze", False, [2])
    faults.act("restart", True, [3])
    faults.act("restart", False, [3])  # restart is instant: its end does nothing
    faults.act("babble", True, [4])
    faults.act("babble", False, [4])
    assert where.calls == [("kill", "p1"), ("signal", "p2", signal.SIGSTOP), ("signal", "p2", signal.SIGCONT),
                           ("kill", "p3"), ("start_robot", 3), ("start_babbler", 4), ("stop_babbler", 4)]
    assert faults.intended_exits == {"robot-1"}  # a restarted robot's next exit is not intended


def test_child_robots(tmp_path):
    sleeper = [sys.executable, "-c", "import time; time.sleep(60)"]
    children = Children(tmp_path)
    faults = ProcessFaults(ChildRobots(children, lambda i: sleeper, lambda i: sleeper))
    try:
        for i in (0, 1):
            children.start(f"robot-{i}", sleeper)
        first = children.procs["robot-1"]
        faults.act("kill", True, [0])
        assert children.procs["robot-0"].returncode == -signal.SIGKILL and faults.intended_exits == {"robot-0"}
        assert faults.act("kill", True, [0]) == [0]  # already dead: nothing found
        faults.act("restart", True, [1])
        assert first.returncode == -signal.SIGKILL and children.procs["robot-1"].poll() is None
        assert "robot-1" not in faults.intended_exits
        faults.act("babble", True, [2])
        assert children.procs["babbler-2"].poll() is None
        faults.act("babble", False, [2])
        assert children.procs["babbler-2"].poll() is not None
    finally:
        children.close()


def test_local_robots_find_none_of_a_swarm_no_process_has():
    faults = ProcessFaults(LocalRobots("no-such-swarm-" + "x" * 20, []))
    assert faults.act("freeze", True, [0, 1]) == [0, 0]
    faults.act("babble", False, [0])  # no babbler of ours: nothing to stop
