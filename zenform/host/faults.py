"""Process faults, implemented once: kill, freeze/thaw, restart and babble, done to robot OS
processes on this host, by whoever owns them.

`ProcessFaults` owns what each fault does (kill: SIGKILL the robot's processes; freeze:
SIGSTOP at the start, SIGCONT at the end; restart: kill, then start a fresh robot for the
slot; babble: a babbling process for the slot from start to end). Where a robot's
processes are and how to start one is a strategy:

- `ChildRobots`: the launcher's own children (`zenform run`): `robot-<id>` in its
  `Children`, signalled by process group and reaped;
- `SupervisedRobots`: a `zenform robots` supervisor's children, by the slot each holds (a
  `--join` robot's slot is read from its "joined as robot N" line);
- `LocalRobots`: the unsupervised robot processes of a swarm on this host, found in /proc by
  their command line (`zenform chaos`'s fallback); what it starts is its own child.

The world announces each process fault's start and end as `fault_start` / `fault_end` events,
and keeps them for whoever asks (`announced=N` on `<ns>/world/faults`). `FaultListener` is how a
supervisor learns of them (`zenform run` hears the events; `zenform robots` asks, every 0.2 s,
so its host's link does not carry every event of the run) and carries out its own share,
reporting each robot's as a `fault_carried_out` event; `ProcessFaults` carries out each
(fault, phase) once, however many ways it arrives (`zenform run` also gets its scenario's faults
from its world's stdout).

Who supervises a robot: the robot has `children.SUPERVISED_ENV` in its environment (every `Children`
child, and a forked robot), or, seen from another process, a zenform launcher among its
ancestors (`supervised`).
"""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from .children import Children, signal_group, zenform_argv

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"  # zenform.cli's default, for a supervisor given no --connect
PROCESS_KINDS = ("kill", "freeze", "restart", "babble")
# The zenform verbs that start robots as their children: their robots are theirs to fault.
LAUNCHER_VERBS = ("run", "robots", "soak", "bench", "sweep")
_JOINED = re.compile(rb"joined as robot (\d+)")


def robot_name(rid: int) -> str:
    """A robot's process name: the launcher's child and log file `robot-<id>`."""
    return f"robot-{rid}"


@dataclass(frozen=True)
class Announcement:
    """A process fault's start or end as the world announced it."""

    index: int
    kind: str
    start: bool
    robots: tuple[int, ...]

    @property
    def phase(self) -> str:
        """The phase's name: start or end."""
        return "start" if self.start else "end"


def announcement(ev: Any) -> Announcement | None:
    """The process fault a decoded `fault_start` / `fault_end` event announces (None for any other
    event, or a fault that is not a process fault)."""
    from protocol import EventKind
    from protocol.events import FaultWindow

    if ev.kind not in (EventKind.FAULT_START, EventKind.FAULT_END) or ev.source != "world":
        return None
    w = ev.payload
    if not isinstance(w, FaultWindow) or w.fault_kind not in PROCESS_KINDS:
        return None
    return Announcement(w.fault, w.fault_kind, ev.kind == EventKind.FAULT_START, tuple(w.robots))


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


def parse_announcements(payload: bytes, asked: int) -> tuple[int, list[Announcement]] | None:
    """The world's answer to `announced=<asked>` on `<ns>/world/faults`: (where to ask from next,
    the announcements), or None if it is not one. Asked from -1 (from now) or from beyond the end
    (a new world, fewer announcements): none, and the next ask starts at the world's count."""
    try:
        answer = json.loads(payload)
        nxt, items = answer["next"], answer["announcements"]
    except (ValueError, TypeError, KeyError, RecursionError):
        return None
    if not isinstance(nxt, int) or isinstance(nxt, bool) or nxt < 0 or not isinstance(items, list):
        return None
    out = []
    for item in items:
        try:
            fault, kind, phase, robots = item["fault"], item["fault_kind"], item["phase"], item["robots"]
        except (TypeError, KeyError):
            return None
        if (not isinstance(fault, int) or kind not in PROCESS_KINDS or phase not in ("start", "end")
                or not isinstance(robots, list) or not all(isinstance(r, int) and r >= 0 for r in robots)):
            return None
        out.append(Announcement(fault, kind, phase == "start", tuple(robots)))
    if asked < 0 or asked > nxt or len(out) != nxt - asked:
        return nxt, []
    return nxt, out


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
                 report: Callable[[Announcement, int, str, list[int]], None] | None = None) -> None:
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

    def carry_out(self, a: Announcement) -> list[tuple[int, str]]:
        """Do this strategy's share of an announced fault (the robots it `owns`), once per fault and
        phase however often it is handed over; (robot, action) for each robot acted on, each also
        handed to `report`."""
        done: list[tuple[int, str, list[int]]] = []
        with self.lock:
            if (a.index, a.start) in self._done:
                return []
            self._done.add((a.index, a.start))
            for rid in a.robots:
                if self.processes.owns(rid):
                    found = self.processes.find(rid)
                    done.append((rid, action(a.kind, a.start, len(found)), _pids(found)))
                    self._act(a.kind, a.start, rid, found)
        if self.report is not None:
            for rid, what, pids in done:
                self.report(a, rid, what, pids)
        return [(rid, what) for rid, what, _p in done]

    def __call__(self, fault: dict) -> None:
        """A fault as the world hands it to its launcher (`zenform world --process-faults stdio`):
        `{"index", "kind", "phase": "start" | "end", "robots": [ids]}`; one the launcher has carried
        out already (it heard the announcement first) is not done again."""
        robots = tuple(fault.get("robots", []))
        if isinstance(fault.get("index"), int):
            self.carry_out(Announcement(fault["index"], fault["kind"], fault["phase"] == "start", robots))
        else:
            self.act(fault["kind"], fault["phase"] == "start", robots)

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


def _argv_of(pid: int | str) -> list[str]:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return []
    return [a.decode(errors="replace") for a in raw.split(b"\0") if a]


def _verb(args: list[str]) -> str | None:
    """The zenform verb of a command line (`python -m zenform robots ...`, `zenform run ...`), or None."""
    for i, a in enumerate(args[:-1]):
        if a == "zenform" or a.endswith("/zenform") or a.endswith("/zenform/__main__.py"):
            return args[i + 1]
    return None


def _parent(pid: int) -> int:
    try:
        return int(Path(f"/proc/{pid}/stat").read_bytes().rsplit(b")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return 0


def supervised(pid: int) -> bool:
    """Whether a zenform launcher (`zenform robots`, `run`, `soak`, `bench`, `sweep`) is among the
    process's ancestors: a forked robot's parent is its launcher's fork server, an exec'd one's the
    launcher itself. Such a robot's faults are its launcher's to carry out."""
    p = _parent(pid)
    for _ in range(8):
        if p <= 1:
            return False
        if _verb(_argv_of(p)) in LAUNCHER_VERBS:
            return True
        p = _parent(p)
    return False


def robot_pids(swarm: str, robot: int) -> list[int]:
    """Robot processes of this swarm on this host (by their command line)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        args = _argv_of(entry.name)
        if "zenform" not in " ".join(args) or "robot" not in args or "--id" not in args:
            continue
        i = args.index("--id")
        sw = args[args.index("--swarm") + 1] if "--swarm" in args else "default"
        if i + 1 < len(args) and args[i + 1] == str(robot) and sw == swarm:
            pids.append(int(entry.name))
    return pids


class LocalRobots:
    """The unsupervised robot processes of `swarm` on this host (found by pid; a robot with a
    launcher among its ancestors is that launcher's). A restarted robot or a babbler is started
    as this process's own child (connecting to `connect`, with its slot's files from `secure`),
    and `close` stops them: nothing it starts outlives it."""

    def __init__(self, swarm: str, connect: list[str], secure: str | None = None) -> None:
        self.swarm, self.connect, self.secure = swarm, connect, secure
        self._children: Children | None = None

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
        """Slot `rid`'s unsupervised robot processes of this swarm (pids from /proc), and the
        replacement this started for it, if it still runs."""
        own = self._children.procs.get(robot_name(rid)) if self._children else None
        if own is not None and own.poll() is None:
            return [own]
        return [pid for pid in robot_pids(self.swarm, rid) if not supervised(pid)]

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
    slot by name; a `--join` child (`joiner-<k>`) holds the slot its log's last "joined as robot N"
    line since its start names. `start` is how the supervisor starts every child, so each start's
    place in the log is known; `babble_argv(id)` is a babbler's command line."""

    def __init__(self, children: Children, babble_argv: Callable[[int], list[str]]) -> None:
        self.children, self.babble_argv = children, babble_argv
        self.argv: dict[str, list[str]] = {}
        self._log_start: dict[str, int] = {}
        self._slot: dict[tuple[str, int], int] = {}  # (name, pid) -> slot, once read

    def start(self, name: str, argv: list[str]) -> None:
        """Start child `name`, remembering where its log stood."""
        log = self.children.logdir / f"{name}.log"
        self._log_start[name] = log.stat().st_size if log.exists() else 0
        self.argv[name] = argv
        self.children.start(name, argv)

    def slot_of(self, name: str) -> int | None:
        """The slot child `name` holds: its id, or the one it joined (None: not joined yet)."""
        if name.startswith("robot-"):
            return int(name.removeprefix("robot-"))
        proc = self.children.procs.get(name)
        if proc is None:
            return None
        key = (name, proc.pid)
        if key not in self._slot:
            try:
                with open(self.children.logdir / f"{name}.log", "rb") as f:
                    f.seek(self._log_start.get(name, 0))
                    found = _JOINED.findall(f.read())
            except OSError:
                return None
            if not found:
                return None
            self._slot[key] = int(found[-1])
        return self._slot[key]

    def _names(self, rid: int) -> list[str]:
        return [n for n in self.argv if self.slot_of(n) == rid]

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
    """Hears the world's process-fault announcements on `<ns>/events` and carries out this process's
    share through `faults` (on a worker thread of its own: no Zenoh callback waits for a process),
    reporting each robot's as a `fault_carried_out` event from `source`.

    `open_bus` makes the session; it is called on a thread of its own, so a supervisor whose
    router is not up yet goes on starting its robots meanwhile. With `worker=False` the faults
    wait for the owner's `drain` instead (a supervisor's loop, which alone starts its children).
    With `poll_s`, the announcements are asked of the world every `poll_s` s (`announced=N` on
    `<ns>/world/faults`) instead of heard among every event of the run: a robot host then does
    not receive the whole event stream (a commands_applied event every tick) over its link."""

    def __init__(self, open_bus: Callable[[], Any], keys: Any, faults: ProcessFaults, source: str, verb: str,
                 *, worker: bool = True, say: Callable[[str], None] | None = None,
                 poll_s: float | None = None) -> None:
        self.keys, self.faults, self.source, self.say, self.poll_s = keys, faults, source, say, poll_s
        self.host, self.by = who_am_i(verb)
        self.bus: Any = None
        self._events: Any = None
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
        from protocol import decode_event
        from protocol.bus import EventLog

        try:
            bus = open_bus()
        except BaseException as exc:  # noqa: BLE001 - a listener that cannot connect says so; the robots go on
            if not self._closed.is_set():
                print(f"zenform: warning: process faults will not be carried out here: {exc}", file=sys.stderr)
            return
        self._events = EventLog(bus, self.keys, self.source)
        if self.poll_s is None:
            bus.subscribe_typed(self.keys.events, decode_event, self._on_event, lambda key, error: None)
        self.bus = bus
        if self._closed.is_set():
            bus.close()
        elif self.poll_s is not None:
            self._poll(bus, self.poll_s)

    def _poll(self, bus: Any, every_s: float) -> None:
        asked = -1  # from now: what the world announced before this listener asked is not ours to do
        while not self._closed.wait(every_s):
            try:
                replies = bus.query(self.keys.world_faults, 2.0, f"announced={asked}")
            except Exception:  # noqa: BLE001 - no world (yet), a session closing: ask again
                continue
            got = parse_announcements(replies[0][1], asked) if replies else None
            if got is not None:
                asked, new = got
                for a in new:
                    self._queue.put(a)

    def _on_event(self, key: str, ev: Any) -> None:
        a = announcement(ev)
        if a is not None:
            self._queue.put(a)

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

    def _carry_out(self, a: Announcement) -> None:
        try:
            self.faults.carry_out(a)
        except Exception as exc:  # noqa: BLE001 - a fault that fails is said, not a crash of the supervisor
            print(f"zenform: warning: {a.kind} {a.phase} of robots {list(a.robots)} failed: {exc}", file=sys.stderr)

    def _report(self, a: Announcement, rid: int, action: str, pids: list[int]) -> None:
        from protocol import EventKind

        if self.say is not None:
            self.say(f"fault {a.index} ({a.kind} {a.phase}): robot {rid}: {action}")
        if self._events is not None:
            self._events.emit(EventKind.FAULT_CARRIED_OUT, rid, f"{a.kind} {a.phase}: {action} ({self.by})",
                              fault=a.index, fault_kind=a.kind, phase=a.phase, action=action, host=self.host,
                              by=self.by, pids=pids)

    def close(self) -> None:
        """Stop acting (what is under way finishes) and close the session."""
        self._closed.set()
        self._queue.put(None)
        if self._worker is not None:
            self._worker.join(10.0)
        if self.bus is not None:
            self.bus.close()


def client_bus(connect: list[str], lease_ms: int | None = None, config_file: str | None = None,
               secure: Any = None) -> Any:
    """A client session to `connect` for a listener (with `secure`, a SecureProfile: in secure
    mode), opened on the calling thread (no signal handling: that is the main thread's), waiting
    for a router as long as it takes."""
    import zenoh

    from protocol import zenoh_config
    from protocol.bus import ZenohBus

    return ZenohBus(zenoh.open(zenoh_config(mode="client", connect=connect, lease_ms=lease_ms,
                                            config_file=config_file, secure=secure)))
