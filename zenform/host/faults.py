"""Process faults, implemented once: kill, freeze/thaw, restart and babble, done to robot OS
processes on this host, by whoever owns them.

`ProcessFaults` owns what each fault does (kill: SIGKILL the robot's processes; freeze:
SIGSTOP at the start, SIGCONT at the end; restart: kill, then start a fresh robot for the
slot; babble: a babbling process for the slot from start to end). Where a robot's
processes are and how to start one is a strategy:

- `ChildRobots`: the launcher's own children (`zenform run`): `robot-<id>` in its
  `Children`, signalled by process group and reaped;
- `SupervisedRobots`: a `zenform robots` supervisor's children, by the slot each holds (a
  `--join` robot's slot is the one its RobotReport names);
- `LocalRobots`: the unsupervised robot processes of a swarm on this host, found by the
  RobotReport each robot puts (slot, pid, host, incarnation, supervised) (`zenform chaos`'s
  fallback); what it starts is its own child.

The world announces each process fault's start and end once, as a `FaultAnnouncement` on
`<ns>/world/announcements`, and answers a query there with the announcements still waiting for
someone (a late joiner's history). `FaultListener` is how a supervisor (`zenform robots`,
`zenform run`) hears them and carries out its own share, acknowledging each robot's with a
`FaultAck` on `<ns>/world/acks` (the world logs it as a `fault_carried_out` event);
`ProcessFaults` carries out each (fault, phase) once, however many ways it arrives (live, and
from the history).

Who supervises a robot: the robot has `children.SUPERVISED_ENV` in its environment (every `Children`
child, and a forked robot), and says so in its RobotReport.
"""

from __future__ import annotations

import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, Protocol

from protocol.control import FaultAck, FaultAnnouncement, RobotReport

from .children import Children, signal_group, zenform_argv

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"  # zenform.cli's default, for a supervisor given no --connect
PROCESS_KINDS = ("kill", "freeze", "restart", "babble")
REPORT_ASK_S = 1.0  # how long a look-up of robots' reports waits for their answers


def robot_name(rid: int) -> str:
    """A robot's process name: the launcher's child and log file `robot-<id>`."""
    return f"robot-{rid}"


def action(kind: str, start: bool, found: int) -> str:
    """What doing a fault's start (or end) of `kind` to a slot with `found` live processes is, in words."""
    if kind == "babble":
        return "babbler started" if start else "babbler stopped"
    if kind == "restart":
        if not start:
            return "nothing (a restart has no end)"
        return "killed and started anew" if found else "started (no live process)"
    if not found:
        return "no live process"
    if kind == "kill":
        return "SIGKILL"
    return "SIGSTOP" if start else "SIGCONT"


class RobotProcesses(Protocol):
    """Where the robot processes are, and how to start one: what `ProcessFaults` acts through."""

    def owns(self, rid: int) -> bool:
        """Whether slot `rid` is this strategy's to act on."""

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

    def __init__(self, processes: RobotProcesses,
                 report: Callable[[FaultAnnouncement, int, str, list[int]], None] | None = None) -> None:
        self.processes = processes
        self.intended_exits: set[str] = set()
        self.lock = threading.Lock()
        self.report = report  # (announcement, robot, action, pids) for each robot acted on
        self._done: set[tuple[int, bool]] = set()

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

    def carry_out(self, a: FaultAnnouncement) -> list[tuple[int, str]]:
        """Do this strategy's share of an announced fault (the robots it `owns`), once per fault and
        phase however often it is handed over; (robot, action) for each robot acted on, each also
        handed to `report`."""
        done: list[tuple[int, str, list[int]]] = []
        with self.lock:
            if (a.fault, a.start) in self._done:
                return []
            self._done.add((a.fault, a.start))
            for rid in a.robots:
                if self.processes.owns(rid):
                    found = self.processes.find(rid)
                    done.append((rid, action(a.fault_kind, a.start, len(found)), _pids(found)))
                    self._act(a.fault_kind, a.start, rid, found)
        if self.report is not None:
            for rid, what, pids in done:
                self.report(a, rid, what, pids)
        return [(rid, what) for rid, what, _p in done]

    def _act(self, kind: str, start: bool, rid: int, found: list | None = None) -> int:
        found = self.processes.find(rid) if found is None else found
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


def _pids(found: list) -> list[int]:
    return [p if isinstance(p, int) else p.pid for p in found if isinstance(p, int) or hasattr(p, "pid")]


class ChildRobots:
    """The robots are this launcher's children: `robot-<id>` in `children`; a babbler is
    `babbler-<id>`. `robot_argv(id)` and `babble_argv(id)` are their command lines."""

    def __init__(self, children: Children, robot_argv: Callable[[int], list[str]],
                 babble_argv: Callable[[int], list[str]]) -> None:
        self.children = children
        self.robot_argv, self.babble_argv = robot_argv, babble_argv

    def owns(self, rid: int) -> bool:
        """Slot `rid` is ours if we started `robot-<rid>` (running or not)."""
        return robot_name(rid) in self.children.procs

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


class RobotDirectory:
    """Who holds which slot, from the robots' own RobotReports (`<ns>/robot/<id>/process`): each
    robot puts one once it holds its slot and answers a query for it. Reports heard are kept (a
    frozen robot answers nothing, yet its thaw needs its pid); a look-up that finds nothing asks."""

    def __init__(self) -> None:
        self.bus: Any = None
        self.keys: Any = None
        self._lock = threading.Lock()
        self._by_pid: dict[int, RobotReport] = {}

    def attach(self, bus: Any, keys: Any) -> None:
        """Hear every robot's report on `bus` from now on, and ask for those already put."""
        self.keys = keys
        bus.subscribe_typed(keys.robot_reports, RobotReport.decode, self._heard, lambda key, error: None)
        self.bus = bus
        self.ask()

    def _heard(self, key: str, report: RobotReport) -> None:
        with self._lock:
            self._by_pid[report.pid] = report

    def ask(self, robot: int | None = None) -> None:
        """Ask the robots (every one, or slot `robot`'s) for their reports, waiting up to REPORT_ASK_S."""
        if self.bus is None:
            return
        key = self.keys.robot_reports if robot is None else self.keys.robot_report(robot)
        try:
            replies = self.bus.query(key, REPORT_ASK_S, every_reply=True)
        except Exception:  # noqa: BLE001 - no router (yet), a session closing: nothing learnt
            return
        for k, payload in replies:
            try:
                self._heard(k, RobotReport.decode(payload))
            except Exception:  # noqa: BLE001 - not a report: ignored
                continue

    def slot_of_pid(self, pid: int) -> int | None:
        """The slot process `pid` reported holding (its last report), or None."""
        with self._lock:
            r = self._by_pid.get(pid)
        return None if r is None else r.robot

    def local(self, robot: int) -> list[RobotReport]:
        """The reports of slot `robot`'s processes on this host that still run."""
        host = socket.gethostname()
        with self._lock:
            found = [r for r in self._by_pid.values() if r.robot == robot and r.host == host]
        return [r for r in found if _running(r.pid)]


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_bytes().rsplit(b")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in (b"Z", b"X")


class LocalRobots:
    """The unsupervised robot processes of `swarm` on this host (found by the RobotReports they put
    on `bus`; a robot that reports a launcher supervising it is that launcher's). A restarted robot
    or a babbler is started as this process's own child (connecting to `connect`, with its slot's
    files from `secure`), and `close` stops them: nothing it starts outlives it."""

    def __init__(self, swarm: str, connect: list[str], secure: str | None = None, bus: Any = None) -> None:
        from protocol import Keys

        self.swarm, self.connect, self.secure = swarm, connect, secure
        self._children: Children | None = None
        self.directory = RobotDirectory()
        self._bus, self._keys = bus, Keys(swarm)  # attached at the first look-up: a kill needs none

    @property
    def children(self) -> Children:
        """What this started (restarted robots, babblers), logs in a temporary directory."""
        if self._children is None:
            import tempfile

            self._children = Children(Path(tempfile.mkdtemp(prefix=f"zenform-chaos-{self.swarm}-")))
            self._children.supervised = False  # a replacement is as unsupervised as the robot it replaces
        return self._children

    def started(self) -> list[str]:
        """The names of what this started that still runs (`robot-<id>`, `babbler-<id>`)."""
        if self._children is None:
            return []
        return [n for n, p in self._children.procs.items() if p.poll() is None]

    def owns(self, rid: int) -> bool:
        """Slot `rid` is ours if an unsupervised process of it runs here, or we started one."""
        return bool(self.find(rid))

    def find(self, rid: int) -> list[Any]:
        """Slot `rid`'s unsupervised robot processes of this swarm on this host (pids from their
        reports), and the replacement this started for it, if it still runs."""
        own = self._children.procs.get(robot_name(rid)) if self._children else None
        if own is not None and own.poll() is None:
            return [own]
        if self.directory.bus is None and self._bus is not None:
            self.directory.attach(self._bus, self._keys)
        found = self.directory.local(rid)
        if not found:
            self.directory.ask(rid)
            found = self.directory.local(rid)
        return [r.pid for r in found if not r.supervised]

    def kill(self, process: Any) -> None:
        """SIGKILL the pid (or our own child, and reap it)."""
        if isinstance(process, int):
            os.kill(process, signal.SIGKILL)
        else:
            signal_group(process, signal.SIGKILL)
            process.wait()

    def signal(self, process: Any, sig: int) -> None:
        """Send `sig` to the pid (or our own child's group)."""
        if isinstance(process, int):
            os.kill(process, sig)
        else:
            signal_group(process, sig)

    def start_robot(self, rid: int) -> None:
        """Start `zenform robot --id <rid>` connected to the swarm, as our child; it is as
        unsupervised as the one it replaces (it carries out its own kill)."""
        self.children.start(robot_name(rid), self._argv("robot", "--id", str(rid)))

    def start_babbler(self, rid: int) -> None:
        """Start a babbler for slot `rid` as our child, so the fault's end can stop it."""
        self.children.start(f"babbler-{rid}", self._argv("babble", "--id", str(rid)))

    def stop_babbler(self, rid: int) -> None:
        """Stop the babbler this started for slot `rid`, if any."""
        if self._children is not None:
            self._children.stop([f"babbler-{rid}"], 5.0)

    def close(self) -> None:
        """Stop everything this started."""
        if self._children is not None:
            for p in self._children.procs.values():
                signal_group(p, signal.SIGCONT)
            self._children.close()

    def _argv(self, *args: str) -> list[str]:
        common = [a for ep in self.connect for a in ("--connect", ep)] + ["--swarm", self.swarm]
        common += ["--secure", self.secure] if self.secure else []
        return zenform_argv(*args, *common)


class SupervisedRobots:
    """A `zenform robots` supervisor's children, acted on by slot: `robot-<id>` children hold their
    slot by name; a `--join` child (`joiner-<k>`) holds the slot its process's RobotReport names
    (`directory`, attached to the bus by the supervisor's FaultListener). `start` is how the
    supervisor starts every child; `babble_argv(id)` is a babbler's command line."""

    def __init__(self, children: Children, babble_argv: Callable[[int], list[str]]) -> None:
        self.children, self.babble_argv = children, babble_argv
        self.argv: dict[str, list[str]] = {}
        self.directory = RobotDirectory()

    def start(self, name: str, argv: list[str]) -> None:
        """Start child `name` (again: a restart)."""
        self.argv[name] = argv
        self.children.start(name, argv)

    def slot_of(self, name: str) -> int | None:
        """The slot child `name` holds: its id, or the one it joined (None: not joined yet)."""
        if name.startswith("robot-"):
            return int(name.removeprefix("robot-"))
        proc = self.children.procs.get(name)
        if proc is None:
            return None
        return self.directory.slot_of_pid(proc.pid)

    def _names(self, rid: int) -> list[str]:
        names = [n for n in self.argv if self.slot_of(n) == rid]
        if not names and any(self.slot_of(n) is None for n in self.argv):
            self.directory.ask(rid)  # a joiner whose report this has not heard yet: asked by the slot's own key
            names = [n for n in self.argv if self.slot_of(n) == rid]
        return names

    def owns(self, rid: int) -> bool:
        """Slot `rid` is ours if one of our robot children holds it (or, by name, held it)."""
        return bool(self._names(rid))

    def find(self, rid: int) -> list[Any]:
        """Our running children that hold slot `rid`."""
        procs = [self.children.procs[n] for n in self._names(rid)]
        return [p for p in procs if p.poll() is None]

    def kill(self, process: Any) -> None:
        """SIGKILL the child's group and reap it (the supervisor then sees a failure, as from a crash)."""
        signal_group(process, signal.SIGKILL)
        process.wait()

    def signal(self, process: Any, sig: int) -> None:
        """Send `sig` to the child's group."""
        signal_group(process, sig)

    def start_robot(self, rid: int) -> None:
        """Start the child that held slot `rid` again (a joiner joins anew: the slot is free again)."""
        for name in self._names(rid)[:1]:
            self.start(name, self.argv[name])

    def start_babbler(self, rid: int) -> None:
        """Start `babbler-<rid>` as the supervisor's child."""
        self.children.start(f"babbler-{rid}", self.babble_argv(rid))

    def stop_babbler(self, rid: int) -> None:
        """Stop `babbler-<rid>` (SIGTERM, SIGKILL after 5 s)."""
        self.children.stop([f"babbler-{rid}"], 5.0)


def who_am_i(verb: str) -> tuple[str, str]:
    """(host, by) for a carried-out event: this host's name, `zenform <verb> pid <pid>`."""
    return socket.gethostname(), f"zenform {verb} pid {os.getpid()}"


class FaultListener:
    """Hears the world's process-fault announcements (`<ns>/world/announcements`, and once the
    session is open, the history the world answers a query there with) and carries out this
    process's share through `faults` (on a worker thread of its own: no Zenoh callback waits for a
    process), acknowledging each robot's with a FaultAck on `<ns>/world/acks`.

    `open_bus` makes the session; it is called on a thread of its own, so a supervisor whose
    router is not up yet goes on starting its robots meanwhile. With `worker=False` the faults
    wait for the owner's `drain` instead (a supervisor's loop, which alone starts its children).
    `directory`, if given, is attached to the session: the robots' reports (who holds which slot)."""

    def __init__(self, open_bus: Callable[[], Any], keys: Any, faults: ProcessFaults, source: str, verb: str,
                 *, worker: bool = True, say: Callable[[str], None] | None = None,
                 directory: RobotDirectory | None = None) -> None:
        self.keys, self.faults, self.source, self.say, self.directory = keys, faults, source, say, directory
        self.host, self.by = who_am_i(verb)
        self.bus: Any = None
        self.opened = threading.Event()
        self._acks: Any = None
        self._last_ack_s: float | None = None  # time.monotonic of the last acknowledgement put
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._closed = threading.Event()
        faults.report = self._report
        self._opener = threading.Thread(target=self._open, args=(open_bus,), name="fault-listener-open", daemon=True)
        self._worker: threading.Thread | None = None
        if worker:
            self._worker = threading.Thread(target=self._work, name="fault-listener", daemon=True)
            self._worker.start()
        self._opener.start()

    def _open(self, open_bus: Callable[[], Any]) -> None:
        try:
            bus = open_bus()
        except BaseException as exc:  # noqa: BLE001 - a listener that cannot connect says so; the robots go on
            if not self._closed.is_set():
                print(f"zenform: warning: process faults will not be carried out here: {exc}", file=sys.stderr)
            return
        self._acks = bus.publisher(self.keys.fault_acks)
        # Live first, then the history: what is announced in between comes both ways, and is done once.
        bus.subscribe_typed(self.keys.fault_announcements, FaultAnnouncement.decode,
                            lambda key, a: self._queue.put(a), lambda key, error: None)
        self.bus = bus
        if self.directory is not None:
            self.directory.attach(bus, self.keys)
        if self._closed.is_set():
            bus.close()
            return
        # The history is asked each time a world appears (its token comes after its queryables, so
        # a query then reaches it; a just-connected session's query may match nothing yet).
        bus.watch_liveliness(self.keys.alive_world, self._on_world)
        self.opened.set()

    def _on_world(self, key: str, alive: bool) -> None:
        if alive and not self._closed.is_set():  # not on Zenoh's thread: a query waits for its replies
            threading.Thread(target=self.ask_history, name="fault-history", daemon=True).start()

    def ask_history(self) -> None:
        """Ask the world for the announcements still waiting for someone (a late joiner's history)."""
        try:
            replies = self.bus.query(self.keys.fault_announcements, 2.0, every_reply=True)
        except Exception:  # noqa: BLE001 - no world (yet), a session closing: only live ones then
            return
        if self._closed.is_set():
            return
        for _key, payload in replies:
            try:
                self._queue.put(FaultAnnouncement.decode(payload))
            except Exception:  # noqa: BLE001 - not an announcement: ignored
                continue

    def _work(self) -> None:
        while True:
            a = self._queue.get()
            if a is None:
                return
            self._carry_out(a)

    def drain(self) -> None:
        """Carry out the announcements heard so far (`worker=False`: the owner's loop calls this)."""
        while True:
            try:
                a = self._queue.get_nowait()
            except queue.Empty:
                return
            if a is not None:
                self._carry_out(a)

    def _carry_out(self, a: FaultAnnouncement) -> None:
        try:
            self.faults.carry_out(a)
        except Exception as exc:  # noqa: BLE001 - a fault that fails is said, not a crash of the supervisor
            print(f"zenform: warning: {a.fault_kind} {a.phase} of robots {list(a.robots)} failed: {exc}",
                  file=sys.stderr)

    def _report(self, a: FaultAnnouncement, rid: int, action: str, pids: list[int]) -> None:
        if self.say is not None:
            self.say(f"fault {a.fault} ({a.fault_kind} {a.phase}): robot {rid}: {action}")
        if self._acks is not None:
            self._acks.put(FaultAck(a.fault, a.fault_kind, a.phase, rid, action, self.by, self.host,
                                    tuple(pids)).encode())
            self._last_ack_s = time.monotonic()

    def close(self) -> None:
        """Stop acting (what is under way finishes) and close the session."""
        self._closed.set()
        self._queue.put(None)
        if self._worker is not None:
            self._worker.join(10.0)
        if self.bus is not None:
            from protocol.bus import linger_after

            self.bus.close(linger_s=linger_after(self._last_ack_s))  # acknowledgements are all it puts


def client_bus(connect: list[str], lease_ms: int | None = None, config_file: str | None = None,
               secure: Any = None) -> Any:
    """A client session to `connect` for a listener (with `secure`, a SecureProfile: in secure
    mode), opened on the calling thread (no signal handling: that is the main thread's), waiting
    for a router as long as it takes."""
    import zenoh

    from protocol import zenoh_config
    from protocol.bus import ZenohBus, barriers_allowed

    return ZenohBus(zenoh.open(zenoh_config(mode="client", connect=connect, lease_ms=lease_ms,
                                            config_file=config_file, secure=secure)),
                    barriers=barriers_allowed(secure, config_file))
