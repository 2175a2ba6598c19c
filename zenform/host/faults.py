"""Process faults, implemented once: kill, freeze/thaw, restart and babble, done to robot OS
processes on this host.

`ProcessFaults` owns what each fault does (kill: SIGKILL the robot's processes; freeze:
SIGSTOP at the start, SIGCONT at the end; restart: kill, then start a fresh robot for the
slot; babble: a babbling process for the slot from start to end). Where a robot's
processes are and how to start one is a strategy:

- `ChildRobots`: the launcher's own children (`zenform run`): `robot-<id>` in its
  `Children`, signalled by process group and reaped;
- `LocalRobots`: any robot process of a swarm on this host, found in /proc by its command
  line (`zenform chaos`); what it starts is detached from it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, Protocol

from .children import Children, signal_group, zenform_argv


def robot_name(rid: int) -> str:
    """A robot's process name: the launcher's child and log file `robot-<id>`."""
    return f"robot-{rid}"


class RobotProcesses(Protocol):
    """Where the robot processes are, and how to start one: what `ProcessFaults` acts through."""

    def find(self, rid: int) -> list[Any]:
        """The live processes of robot `rid` (handles `kill` and `signal` take)."""

    def kill(self, process: Any) -> None:
        """SIGKILL one process found by `find` (and reap it if it is ours)."""

    def signal(self, process: Any, sig: int) -> None:
        """Send `sig` to one process found by `find`."""

    def start_robot(self, rid: int) -> None:
        """Start a fresh robot process for slot `rid` (the second half of a restart)."""

    def start_babbler(self, rid: int) -> None:
        """Start a babbling process for slot `rid` (a babble fault's start)."""

    def stop_babbler(self, rid: int) -> None:
        """Stop slot `rid`'s babbling process, if there is one (a babble fault's end)."""


class ProcessFaults:
    """Carries out process faults through a `RobotProcesses` strategy.

    `lock` is held while a fault is done; `intended_exits` names (`robot-<id>`) the robots
    killed on purpose, so a launcher watching its robots under `lock` can tell them from
    crashes."""

    def __init__(self, processes: RobotProcesses) -> None:
        self.processes = processes
        self.intended_exits: set[str] = set()
        self.lock = threading.Lock()

    def unexpected_exits(self, procs: dict, names: list[str], warned: set[int]) -> list[str]:
        """The robots of `names` (keys of `procs`, name -> Popen) that exited and were not killed on
        purpose, each process told once (`warned` keeps who was)."""
        out = []
        with self.lock:
            for name in names:
                proc = procs[name]
                if proc.poll() is not None and name not in self.intended_exits and id(proc) not in warned:
                    warned.add(id(proc))
                    out.append(name)
        return out

    def act(self, kind: str, start: bool, robots: Iterable[int]) -> list[int]:
        """Do the start (or end) of one fault of `kind` to each robot; returns, per robot, how
        many of its processes were found."""
        with self.lock:
            return [self._act(kind, start, rid) for rid in robots]

    def __call__(self, fault: dict) -> None:
        """A fault as the world hands it to its launcher (`zenform world --process-faults stdio`):
        `{"kind", "phase": "start" | "end", "robots": [ids]}`."""
        self.act(fault["kind"], fault["phase"] == "start", fault.get("robots", []))

    def _act(self, kind: str, start: bool, rid: int) -> int:
        found = self.processes.find(rid)
        name = robot_name(rid)
        if kind == "kill" or (kind == "restart" and start):
            for process in found:
                self.intended_exits.add(name)
                self.processes.kill(process)
            if kind == "restart":
                self.intended_exits.discard(name)
                self.processes.start_robot(rid)
        elif kind == "freeze":
            for process in found:
                self.processes.signal(process, signal.SIGSTOP if start else signal.SIGCONT)
        elif kind == "babble":
            if start:
                self.processes.start_babbler(rid)
            else:
                self.processes.stop_babbler(rid)
        return len(found)


class ChildRobots:
    """The robots are this launcher's children: `robot-<id>` in `children`; a babbler is
    `babbler-<id>`. `robot_argv(id)` and `babble_argv(id)` are their command lines."""

    def __init__(self, children: Children, robot_argv: Callable[[int], list[str]],
                 babble_argv: Callable[[int], list[str]]) -> None:
        self.children = children
        self.robot_argv, self.babble_argv = robot_argv, babble_argv

    def find(self, rid: int) -> list[subprocess.Popen]:
        """The child `robot-<rid>` if it is still running, else nothing."""
        proc = self.children.procs.get(robot_name(rid))
        return [proc] if proc is not None and proc.poll() is None else []

    def kill(self, process: subprocess.Popen) -> None:
        """SIGKILL the child's whole process group and reap it."""
        signal_group(process, signal.SIGKILL)
        process.wait()

    def signal(self, process: subprocess.Popen, sig: int) -> None:
        """Send `sig` to the child's process group (the robot and anything it started)."""
        signal_group(process, sig)

    def start_robot(self, rid: int) -> None:
        """Start `robot-<rid>` again among the children (its log is appended to)."""
        self.children.start(robot_name(rid), self.robot_argv(rid))

    def start_babbler(self, rid: int) -> None:
        """Start `babbler-<rid>` as a child of this launcher."""
        self.children.start(f"babbler-{rid}", self.babble_argv(rid))

    def stop_babbler(self, rid: int) -> None:
        """Stop `babbler-<rid>` (SIGTERM, then SIGKILL after 5 s)."""
        self.children.stop([f"babbler-{rid}"], 5.0)


def robot_pids(swarm: str, robot: int) -> list[int]:
    """Robot processes of this swarm on this host (by their command line)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        args = [a.decode(errors="replace") for a in argv]
        if "zenform" not in " ".join(args) or "robot" not in args or "--id" not in args:
            continue
        i = args.index("--id")
        sw = args[args.index("--swarm") + 1] if "--swarm" in args else "default"
        if i + 1 < len(args) and args[i + 1] == str(robot) and sw == swarm:
            pids.append(int(entry.name))
    return pids


class LocalRobots:
    """The robots are whatever robot processes of `swarm` run on this host (found by pid); a
    restarted robot or a babbler is started detached, connecting to `connect` (and joining a
    secure swarm with its slot's files from `secure`)."""

    def __init__(self, swarm: str, connect: list[str], secure: str | None = None) -> None:
        self.swarm, self.connect, self.secure = swarm, connect, secure
        self.babblers: dict[int, subprocess.Popen] = {}

    def find(self, rid: int) -> list[int]:
        """The pids of slot `rid`'s robot processes of this swarm, read from /proc."""
        return robot_pids(self.swarm, rid)

    def kill(self, process: int) -> None:
        """SIGKILL the pid (not our child: nothing to reap)."""
        os.kill(process, signal.SIGKILL)

    def signal(self, process: int, sig: int) -> None:
        """Send `sig` to the pid."""
        os.kill(process, sig)

    def start_robot(self, rid: int) -> None:
        """Start a detached `zenform robot --id <rid>` connected to the swarm."""
        self._spawn("robot", "--id", str(rid))

    def start_babbler(self, rid: int) -> None:
        """Start a detached babbler for slot `rid`, kept so the fault's end can stop it."""
        self.babblers[rid] = self._spawn("babble", "--id", str(rid))

    def stop_babbler(self, rid: int) -> None:
        """SIGTERM the babbler this started for slot `rid`, if any."""
        if rid in self.babblers:
            self.babblers.pop(rid).terminate()

    def _spawn(self, *args: str) -> subprocess.Popen:
        common = [a for ep in self.connect for a in ("--connect", ep)] + ["--swarm", self.swarm]
        common += ["--secure", self.secure] if self.secure else []
        return subprocess.Popen(zenform_argv(*args, *common), stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
