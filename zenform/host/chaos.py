"""`zenform chaos`: faults for a swarm that is already running.

Link, sensor and partition faults go to the world over a queryable
(`<ns>/world/faults`) and are applied there like a scenario's own; times are
relative to the moment they arrive. Process faults (kill, freeze, restart, babble)
go to the world the same way; the world announces each one's start and end once (a
FaultAnnouncement on `<ns>/world/announcements`), and it is carried out where each robot
lives: by the robot's supervisor (`zenform robots`, `zenform run`), by an unsupervised
robot itself (kill), or by chaos, for the unsupervised robot processes of its own host
(freeze, restart, babble; found by the RobotReport each robot puts, what chaos starts is
its own child, kept until the run ends). Each acknowledges what it did (a FaultAck on
`<ns>/world/acks`), which the world logs as a `fault_carried_out` event, and the world
names the robots nobody acted on in a `fault_unhandled` one; chaos prints both and exits
once each robot of its faults is accounted for. So chaos works from any host, for any robot.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from protocol import Event, EventKind, Keys, ProtocolError, decode_event
from protocol.bus import Bus, Publisher, ask
from protocol.control import FaultAck, FaultAnnouncement, FaultPlan, FaultPlanAccepted, Refusal
from protocol.errors import BadInput, ZenformError
from protocol.events import FaultCarriedOut, FaultUnhandled

from ..args import duration, number, robot_ids
from ..roles.common import ZenohOptions, close_bus, open_bus, zenoh_options

if TYPE_CHECKING:
    from .faults import ProcessFaults

# tomllib is imported where used: every zenform verb but a forked robot builds the parser this
# module adds to.


def build_plan(args: argparse.Namespace) -> list[dict]:
    """The faults asked for, as scenario-style tables with times relative to now."""
    plan: list[dict] = []
    if args.plan:
        from world.scenario.toml_reader import tomllib
        try:
            data = tomllib.loads(Path(args.plan).read_text())
        except FileNotFoundError:
            raise BadInput(f"{args.plan}: no such file") from None
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise BadInput(f"{args.plan}: {exc}") from None
        faults = data.get("faults", [])
        if not isinstance(faults, list) or set(data) - {"faults"}:
            raise BadInput(f"{args.plan}: expected only [[faults]] tables")
        plan.extend(faults)
    window = {"start_s": args.at}
    if args.duration is not None:
        window["end_s"] = args.at + args.duration
    robots = args.robots.text if args.robots else "all"
    for kind, ids in (("kill", args.kill), ("freeze", args.freeze), ("restart", args.restart),
                      ("babble", args.babble), ("partition", args.partition)):
        if ids:
            f = {"kind": kind, "robots": ids.text, "start_s": args.at}
            if kind in ("freeze", "babble", "partition"):
                if args.duration is None:
                    raise BadInput(f"--{kind} needs --for DURATION")
                f["end_s"] = window["end_s"]
            plan.append(f)
    link = {"link": args.link}
    if args.delay is not None:
        plan.append({"kind": "delay", "robots": robots, **window, **link, "delay_ms": args.delay * 1e3,
                     "jitter_ms": (args.jitter or 0.0) * 1e3})
    if args.drop is not None:
        plan.append({"kind": "drop", "robots": robots, **window, **link, "probability": args.drop})
    if args.noise is not None:
        plan.append({"kind": "noise", "robots": robots, **window, "std_m": args.noise})
    if args.occlude:
        plan.append({"kind": "occlude", "robots": robots, **window, "side": args.occlude})
    if not plan:
        raise BadInput("nothing to do: give a plan file or a fault (--kill, --freeze, --delay, --drop, ...)")
    return plan


REPORT_WAIT_S = 6.0  # how long chaos waits for a robot's report (the world's own wait is 3 s)


class ProcessActions:
    """What chaos does when the world announces the start or end of one of its process faults.

    By default (`zenform chaos`): carries out its share, on the unsupervised robot processes of
    this host (freeze, restart, babble; an unsupervised robot kills itself), acknowledges it (a
    FaultAck through `acks`), and collects every report for the faults, its
    own, the supervisors', the robots' and the world's `fault_unhandled`, as lines of `log`; `done`
    is set once every robot of every announced window is accounted for, or `wait_s` has passed.

    With `faults` (`zenform soak`: the launcher's own children): does each fault through it, as
    the launcher of every robot, and logs how many processes it found."""

    def __init__(self, keys: Keys, connect: list[str], pending: dict[int, dict], secure: str | None = None,
                 faults: ProcessFaults | None = None, acks: Publisher | None = None,
                 wait_s: float = REPORT_WAIT_S, bus: Bus | None = None) -> None:
        from .faults import LocalRobots, ProcessFaults, who_am_i

        self.keys, self.pending = keys, pending
        self.indices = set(pending)
        self.local = LocalRobots(keys.swarm, connect, secure, bus) if faults is None else None
        self.faults = faults or ProcessFaults(self.local, report=self._report)  # type: ignore[arg-type]
        self.acks = acks
        self.host, self.by = who_am_i("chaos" if faults is None else "soak")
        self.wait_s = wait_s
        self.done = threading.Event()
        self.log: list[str] = []
        self.killed: Counter[int] = Counter()  # robot -> its processes this launcher killed (kill, restart)
        self._lock = threading.Lock()
        self._kinds: dict[int, str] = {i: f["kind"] for i, f in pending.items()}
        self._waiting: dict[tuple[int, str], tuple[float, set[int]]] = {}  # (fault, phase) -> (deadline, robots)
        self._reported: dict[tuple[int, str], set[int]] = {}
        if not pending:
            self.done.set()

    def listen(self, bus: Bus) -> None:
        """Act on the world's announcements, and note the reports, from now on."""
        bus.subscribe_typed(self.keys.events, decode_event, self.on_event, self.on_bad_message)
        bus.subscribe_typed(self.keys.fault_announcements, FaultAnnouncement.decode, self.on_announcement,
                            self.on_bad_message)

    def on_bad_message(self, key: str, error: ProtocolError) -> None:
        """Not an event or an announcement: nothing to act on."""

    def on_event(self, key: str, ev: Event) -> None:
        """A fault_carried_out or fault_unhandled of one of ours: noted."""
        if ev.kind in (EventKind.FAULT_CARRIED_OUT, EventKind.FAULT_UNHANDLED):
            self._note(ev)

    def on_announcement(self, key: str, a: FaultAnnouncement) -> None:
        """A pending process fault's start or end: carry out this process's share."""
        idx = a.fault
        if idx not in self.pending:
            return
        from .faults import action

        f = self.pending[idx]
        start = a.start
        robots = list(a.robots) or list(f["robots"])
        if self.local is None:  # a launcher's children: all ours
            found = self.faults.act(f["kind"], start, robots)
            for rid, n in zip(robots, found, strict=True):
                self.log.append(f"fault_{a.phase} {f['kind']} robot {rid}: {n} local process(es)")
                if start and f["kind"] in ("kill", "restart"):
                    self.killed[rid] += n
                self._report(a, rid, action(f["kind"], start, n), [], log=False)
        else:
            phase = a.phase
            with self._lock:
                seen = self._reported.get((idx, phase), set())
                self._waiting[(idx, phase)] = (time.monotonic() + self.wait_s, set(robots) - seen)
            if f["kind"] != "kill":  # an unsupervised robot carries out its own kill
                self.faults.carry_out(a)
        if not start or f["kind"] in ("kill", "restart"):
            self.pending.pop(idx, None)
        self.check()

    def _note(self, ev: Event) -> None:
        data = ev.payload
        if isinstance(data, FaultCarriedOut):
            if data.fault not in self.indices or (data.by == self.by and data.host == self.host):
                return  # not ours, or our own report coming back
            rids = [ev.robot] if ev.robot is not None else []
            where = f"{data.action} by {data.by or ev.source}" + (f" on {data.host}" if data.host else "")
        elif isinstance(data, FaultUnhandled):
            if data.fault not in self.indices:
                return
            rids = list(data.robots)
            where = f"nobody carried it out (the world waited {data.waited_s:g} s)"
        else:
            return
        phase = data.phase
        with self._lock:
            self._reported.setdefault((data.fault, phase), set()).update(rids)
            waiting = self._waiting.get((data.fault, phase))
            if waiting is not None:
                waiting[1].difference_update(rids)
        for rid in rids:
            self.log.append(f"fault_{phase} {data.fault_kind} robot {rid}: {where}")
        self.check()

    def _report(self, a: FaultAnnouncement, rid: int, action: str, pids: list[int], log: bool = True) -> None:
        """This process's own share of a fault, done: a line (unless not `log`) and its acknowledgement."""
        if log:
            self.log.append(f"fault_{a.phase} {a.fault_kind} robot {rid}: {action} by {self.by} on {self.host}")
        with self._lock:
            self._reported.setdefault((a.fault, a.phase), set()).add(rid)
            waiting = self._waiting.get((a.fault, a.phase))
            if waiting is not None:
                waiting[1].discard(rid)
        if self.acks is not None:
            self.acks.put(FaultAck(a.fault, a.fault_kind, a.phase, rid, action, self.by, self.host, tuple(pids)).encode())

    def check(self) -> None:
        """Set `done` once nothing is pending and every announced window's robots are accounted for
        (a robot still unaccounted for when its wait is over is said so)."""
        now = time.monotonic()
        with self._lock:
            for (idx, phase), (deadline, robots) in list(self._waiting.items()):
                if robots and now >= deadline:
                    for rid in sorted(robots):
                        self.log.append(f"fault_{phase} {self._kinds.get(idx, '?')} robot {rid}: "
                                        f"no report within {self.wait_s:g} s")
                    robots.clear()
            settled = all(not robots for _d, robots in self._waiting.values())
        if not self.pending and settled:
            self.done.set()

    def started(self) -> list[str]:
        """What chaos started that still runs (restarted robots, babblers)."""
        return self.local.started() if self.local is not None else []

    def close(self) -> None:
        """Stop what chaos started."""
        if self.local is not None:
            self.local.close()


def send_plan(bus: Bus, keys: Keys, plan: list[dict], stop: threading.Event, timeout_s: float) -> FaultPlanAccepted:
    """Hand a plan to the world's `<ns>/world/faults` queryable (a FaultPlan, the query's payload);
    returns its answer (`accepted`, the faults described, `indices`, their indices in the run, and
    `now_s`, the world's time they count from). ZenformError if no world answers within `timeout_s`,
    BadInput if it refuses the plan (a reply error carrying a Refusal) or the plan cannot be sent."""
    try:
        request = FaultPlan(tuple(plan)).encode()
    except (TypeError, ValueError, OverflowError) as err:  # a value msgpack cannot carry (a TOML date)
        raise BadInput(f"the plan cannot be sent: {err}") from None
    deadline = time.monotonic() + timeout_s
    key = f"{keys.ns}/world/faults"
    while True:
        replies = ask(bus, key, max(0.1, deadline - time.monotonic()), FaultPlanAccepted.decode, Refusal.decode,
                      payload=request)
        # An empty answer that comes back at once means no queryable matched: a client that has just
        # connected to a world that is itself the router (zenform run) may not know the world's
        # queryables yet (seen: 3 of 4 first queries). Asked again until the timeout; a query that
        # reached the world and had no reply in time used up the whole timeout, so it is never resent.
        if replies or stop.is_set() or time.monotonic() >= deadline - 0.2:
            break
        stop.wait(0.2)
    if not replies:
        raise ZenformError(f"no world answered on {key} within {timeout_s:g} s")
    if replies[0].err is not None:
        raise BadInput(f"the world refused the plan: {replies[0].err.reason}")
    answer: FaultPlanAccepted = replies[0].ok
    return answer


def run_chaos(bus: Bus, keys: Keys, plan: list[dict], connect: list[str], stop: threading.Event,
              timeout_s: float, secure: str | None = None, wait_s: float = REPORT_WAIT_S) -> list[str]:
    """Send the plan; carry out this host's share of its process faults and collect who did the
    rest; keep what chaos started until the run ends; returns what was accepted and done."""
    # Imported before the plan goes out, not once the world has answered: a fault may start a
    # fraction of a second after the answer. (Not at the top of this module: every robot process
    # imports it, its parser has the chaos verb.)
    import world.model.links  # noqa: F401 - numpy, for _ids

    from . import faults  # noqa: F401 - for ProcessActions

    # Subscribed before the plan goes out: a fault that starts at once is announced right after the
    # world's answer, before a subscription made then would be in place. Events that come before the
    # answer names the plan's indices wait here, and are handed over once it does.
    early: list[tuple[str, Event | FaultAnnouncement]] = []
    holder: list[ProcessActions] = []
    lock = threading.Lock()
    run_over = threading.Event()

    def on_event(key: str, ev: Event) -> None:
        if ev.kind == EventKind.RUN_END and ev.source == "world":
            run_over.set()
        with lock:
            if not holder:
                early.append((key, ev))
                return
        holder[0].on_event(key, ev)

    def on_announcement(key: str, a: FaultAnnouncement) -> None:
        with lock:
            if not holder:
                early.append((key, a))
                return
        holder[0].on_announcement(key, a)

    def on_world(key: str, alive: bool) -> None:
        if not alive:
            run_over.set()

    bus.subscribe_typed(keys.events, decode_event, on_event, lambda key, error: None)
    bus.subscribe_typed(keys.fault_announcements, FaultAnnouncement.decode, on_announcement, lambda key, error: None)
    answer = send_plan(bus, keys, plan, stop, timeout_s)
    kinds = dict(zip(answer.indices, plan, strict=True))
    process = {i: {**f, "robots": _ids(f.get("robots", "all"))} for i, f in kinds.items()
               if f["kind"] in ("kill", "freeze", "restart", "babble")}
    actions = ProcessActions(keys, connect, process, secure, acks=bus.publisher(keys.fault_acks), wait_s=wait_s,
                             bus=bus)
    try:
        with lock:
            holder.append(actions)
            waiting, early[:] = list(early), []
        for key, msg in waiting:
            if isinstance(msg, FaultAnnouncement):
                actions.on_announcement(key, msg)
            else:
                actions.on_event(key, msg)
        while not actions.done.wait(0.1) and not stop.is_set():
            actions.check()
        kept = actions.started()
        if kept and not stop.is_set():
            # What chaos started is its child: it stays as long as the swarm runs, and no longer.
            print(f"zenform chaos: keeping {', '.join(kept)} until the run ends", file=sys.stderr, flush=True)
            bus.watch_liveliness(keys.alive_world, on_world)
            while not run_over.wait(0.2) and not stop.is_set() and actions.started():
                pass
    finally:
        actions.close()
    return [f"accepted at t = {answer.now_s:.2f} s: {d}" for d in answer.accepted] + actions.log


def _ids(value) -> list[int]:
    if isinstance(value, list):
        return value
    from world.scenario.faultplan import parse_robot_set

    ids = parse_robot_set(value, 1 << 20)
    return list(ids) if isinstance(ids, tuple) else []


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The `zenform chaos` arguments: a TOML plan of faults, or one fault from the flags (when, for
    how long, which robots, and which process, link or sensor fault)."""
    when, ids = duration(0), robot_ids(allow_all=True)
    p.add_argument("plan", nargs="?", help="a TOML file of [[faults]] tables (times relative to now)")
    p.add_argument("--at", type=when, default=0.0, metavar="T", help="start T from now (e.g. 2s)")
    p.add_argument("--for", dest="duration", type=when, metavar="D", help="how long (e.g. 5s)")
    p.add_argument("--robots", type=ids, metavar="IDS",
                   help="which robots the link/sensor faults hit (e.g. 0-4; default all)")
    p.add_argument("--kill", type=ids, metavar="IDS", help="SIGKILL these robots' processes")
    p.add_argument("--freeze", type=ids, metavar="IDS", help="SIGSTOP, then SIGCONT after --for")
    p.add_argument("--restart", type=ids, metavar="IDS", help="kill and start a new process for these slots")
    p.add_argument("--babble", type=ids, metavar="IDS", help="a babbling process for these slots, for --for")
    p.add_argument("--partition", type=ids, metavar="IDS", help="cut these robots off from the world, for --for")
    p.add_argument("--delay", type=when, metavar="D", help="link delay (e.g. 150ms)")
    p.add_argument("--jitter", type=when, metavar="D", help="with --delay: jitter (std)")
    p.add_argument("--drop", type=number(0, maximum=1), metavar="P", help="drop probability on the link")
    p.add_argument("--link", choices=("sense", "cmd"), default="sense", help="which path (default sense)")
    p.add_argument("--noise", type=number(0), metavar="M", help="Gaussian position noise std (m)")
    p.add_argument("--occlude", choices=("next", "prev", "both"), help="hide a neighbour from the robots")
    p.add_argument("--timeout", type=when, default=10.0, metavar="S", help="how long to wait for the world")


@dataclass(frozen=True)
class ChaosConfig:
    """The chaos role (`zenform chaos`): a plan of faults (scenario-style tables, times relative to
    when the world gets it), how long to wait for the world, and how to reach the swarm."""

    plan: tuple[Mapping[str, Any], ...]
    timeout_s: float = 10.0
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)


def config_from(args: argparse.Namespace) -> ChaosConfig:
    """The config the flags of `add_arguments` (and the Zenoh ones) gave; BadInput for a bad plan file."""
    return ChaosConfig(plan=tuple(build_plan(args)), timeout_s=args.timeout, zenoh=zenoh_options(args))


def main(config: ChaosConfig) -> int:
    """Inject the plan's faults into the running swarm, then print what was done: exit code 0."""
    from protocol.process import stop_on_signals

    stop = stop_on_signals()
    keys, bus = open_bus(config.zenoh, "chaos")
    try:
        lines = run_chaos(bus, keys, [dict(f) for f in config.plan], config.zenoh.endpoints(), stop, config.timeout_s,
                          secure=config.zenoh.secure)
    finally:
        close_bus(bus)
    for line in lines:
        print(line)
    return 0
