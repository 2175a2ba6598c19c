"""`zenform chaos`: faults for a swarm that is already running.

Link, sensor and partition faults go to the world over a queryable
(`<ns>/world/faults`) and are applied there like a scenario's own; times are
relative to the moment they arrive. Process faults (kill, freeze, restart, babble)
are carried out by chaos itself on the robot processes of this host, when the world
announces each fault's start and end.
"""

from __future__ import annotations

import argparse
import base64
import json
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from protocol import Event, EventKind, Keys, ProtocolError, decode_event, payload_as
from protocol.bus import Bus
from protocol.errors import BadInput, ZenformError
from protocol.events import FaultWindow

from ..args import duration, number, robot_ids

if TYPE_CHECKING:
    from .faults import ProcessFaults

# tomllib is imported where used: every zenform process (a robot too) builds the parser this
# module adds to.


def build_plan(args: argparse.Namespace) -> list[dict]:
    """The faults asked for, as scenario-style tables with times relative to now."""
    plan: list[dict] = []
    if args.plan:
        if sys.version_info >= (3, 11):
            import tomllib
        else:  # Python 3.10: the same parser, as the tomli package (a dependency there only)
            import tomli as tomllib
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


class ProcessActions:
    """Does a process fault to the local robot processes when the world says it starts or ends."""

    def __init__(self, keys: Keys, connect: list[str], pending: dict[int, dict], secure: str | None = None,
                 faults: ProcessFaults | None = None) -> None:
        from .faults import LocalRobots, ProcessFaults

        self.keys, self.pending = keys, pending
        # This host's robot processes, found by pid (a restarted or babbling robot joins a secure
        # swarm with its slot's files); or a launcher's own children (`zenform soak`).
        self.faults = faults or ProcessFaults(LocalRobots(keys.swarm, connect, secure))
        self.done = threading.Event()
        self.log: list[str] = []
        if not pending:
            self.done.set()

    def listen(self, bus: Bus) -> None:
        """Act on the world's fault events from now on."""
        bus.subscribe_typed(self.keys.events, decode_event, self.on_event, self.on_bad_event)

    def on_bad_event(self, key: str, error: ProtocolError) -> None:
        """Not an event, or a fault event without a fault index: nothing to act on."""

    def on_event(self, key: str, ev: Event) -> None:
        """A fault_start or fault_end of a pending process fault: carry it out on the local robots."""
        if ev.kind not in (EventKind.FAULT_START, EventKind.FAULT_END):
            return
        idx = payload_as(ev, FaultWindow).fault
        if idx not in self.pending:
            return
        f = self.pending[idx]
        start = ev.kind == "fault_start"
        found = self.faults.act(f["kind"], start, f["robots"])
        for rid, n in zip(f["robots"], found, strict=True):
            self.log.append(f"{ev.kind} {f['kind']} robot {rid}: {n} local process(es)")
        if not start or f["kind"] in ("kill", "restart"):
            self.pending.pop(idx, None)
        if not self.pending:
            self.done.set()


def send_plan(bus: Bus, keys: Keys, plan: list[dict], stop: threading.Event, timeout_s: float) -> dict:
    """Hand a plan to the world's `<ns>/world/faults` queryable; returns its answer (`accepted`, the
    faults described, `indices`, their indices in the run, and `now_s`, the world's time they count
    from). ZenformError if no world answers within `timeout_s`, BadInput if it refuses the plan."""
    encoded = base64.urlsafe_b64encode(json.dumps(plan).encode()).decode().rstrip("=")
    deadline = time.monotonic() + timeout_s
    while True:
        replies = bus.query(f"{keys.ns}/world/faults", max(0.1, deadline - time.monotonic()), f"plan={encoded}")
        # An empty answer that comes back at once means no queryable matched: a client that has just
        # connected to a world that is itself the router (zenform run) may not know the world's
        # queryables yet (seen: 3 of 4 first queries). Asked again until the timeout; a query that
        # reached the world and had no reply in time used up the whole timeout, so it is never resent.
        if replies or stop.is_set() or time.monotonic() >= deadline - 0.2:
            break
        stop.wait(0.2)
    if not replies:
        raise ZenformError(f"no world answered on {keys.ns}/world/faults within {timeout_s:g} s")
    answer = json.loads(replies[0][1])
    if "error" in answer:
        raise BadInput(f"the world refused the plan: {answer['error']}")
    return answer


def run_chaos(bus: Bus, keys: Keys, plan: list[dict], connect: list[str], stop: threading.Event,
              timeout_s: float, secure: str | None = None) -> list[str]:
    """Send the plan; carry out its process faults; returns what was accepted and done."""
    # Imported before the plan goes out, not once the world has answered: a fault may start a
    # fraction of a second after the answer. (Not at the top of this module: every robot process
    # imports it, its parser has the chaos verb.)
    import world.faults  # noqa: F401 - numpy, for _ids

    from . import faults  # noqa: F401 - for ProcessActions

    # Subscribed before the plan goes out: a fault that starts at once is announced right after the
    # world's answer, before a subscription made then would be in place. Events that come before the
    # answer names the plan's indices wait here, and are handed over once it does.
    early: list[tuple[str, Event]] = []
    holder: list[ProcessActions] = []
    lock = threading.Lock()

    def on_event(key: str, ev: Event) -> None:
        with lock:
            if not holder:
                early.append((key, ev))
                return
        holder[0].on_event(key, ev)

    bus.subscribe_typed(keys.events, decode_event, on_event, lambda key, error: None)
    answer = send_plan(bus, keys, plan, stop, timeout_s)
    kinds = dict(zip(answer["indices"], plan, strict=True))
    process = {i: {**f, "robots": _ids(f["robots"])} for i, f in kinds.items()
               if f["kind"] in ("kill", "freeze", "restart", "babble")}
    actions = ProcessActions(keys, connect, process, secure)
    with lock:
        holder.append(actions)
        waiting, early[:] = list(early), []
    for key, ev in waiting:
        actions.on_event(key, ev)
    while not actions.done.wait(0.1) and not stop.is_set():
        pass
    return [f"accepted at t = {answer['now_s']:.2f} s: {d}" for d in answer["accepted"]] + actions.log


def _ids(value) -> list[int]:
    if isinstance(value, list):
        return value
    from world.faults import parse_robot_set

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
