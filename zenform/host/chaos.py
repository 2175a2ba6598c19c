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
import os
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from protocol import Event, Keys, ProtocolError
from protocol.errors import BadInput, ZenformError

if TYPE_CHECKING:
    import subprocess
# tomllib and subprocess are imported where used: every zenform process (a robot too) builds the
# parser this module adds to.

_UNITS = {"ms": 1e-3, "s": 1.0, "min": 60.0, "": 1.0}


def parse_seconds(text: str) -> float:
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*(ms|s|min|)\s*", text)
    if not m:
        raise argparse.ArgumentTypeError(f"expected a duration like 2s, 150ms or 1.5, got {text!r}")
    return float(m.group(1)) * _UNITS[m.group(2)]


def build_plan(args: argparse.Namespace) -> list[dict]:
    """The faults asked for, as scenario-style tables with times relative to now."""
    plan: list[dict] = []
    if args.plan:
        try:
            import tomllib
        except ModuleNotFoundError:  # Python 3.10
            import tomli as tomllib  # type: ignore[no-redef]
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
    robots = args.robots or "all"
    for kind, ids in (("kill", args.kill), ("freeze", args.freeze), ("restart", args.restart),
                      ("babble", args.babble), ("partition", args.partition)):
        if ids:
            f = {"kind": kind, "robots": ids, "start_s": args.at}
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


def _robot_pids(swarm: str, robot: int) -> list[int]:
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


class ProcessActions:
    """Does a process fault to the local robot processes when the world says it starts or ends."""

    def __init__(self, keys: Keys, connect: list[str], pending: dict[int, dict], secure: str | None = None) -> None:
        self.keys, self.connect, self.pending = keys, connect, pending
        self.secure = secure  # a restarted or babbling robot joins a secure swarm with its slot's files
        self.done = threading.Event()
        self.babblers: dict[int, subprocess.Popen] = {}
        self.log: list[str] = []
        if not pending:
            self.done.set()

    def _spawn(self, *args: str) -> subprocess.Popen:
        import subprocess

        common = [a for ep in self.connect for a in ("--connect", ep)] + ["--swarm", self.keys.swarm]
        common += ["--secure", self.secure] if self.secure else []
        return subprocess.Popen([sys.executable, "-m", "zenform", *args, *common], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)

    def on_event(self, key: str, payload: bytes) -> None:
        try:
            ev = Event.decode(payload)
        except ProtocolError:
            return
        idx = ev.data.get("fault")
        # A valid event may carry any JSON value here (a list is not even hashable): only ints index.
        if ev.kind not in ("fault_start", "fault_end") or not isinstance(idx, int) or idx not in self.pending:
            return
        f = self.pending[idx]
        start = ev.kind == "fault_start"
        for rid in f["robots"]:
            pids = _robot_pids(self.keys.swarm, rid)
            if f["kind"] == "kill" or (f["kind"] == "restart" and start):
                for pid in pids:
                    os.kill(pid, signal.SIGKILL)
                if f["kind"] == "restart":
                    self._spawn("robot", "--id", str(rid))
            elif f["kind"] == "freeze":
                for pid in pids:
                    os.kill(pid, signal.SIGSTOP if start else signal.SIGCONT)
            elif f["kind"] == "babble":
                if start:
                    self.babblers[rid] = self._spawn("babble", "--id", str(rid))
                elif rid in self.babblers:
                    self.babblers.pop(rid).terminate()
            self.log.append(f"{ev.kind} {f['kind']} robot {rid}: {len(pids)} local process(es)")
        if not start or f["kind"] in ("kill", "restart"):
            self.pending.pop(idx, None)
        if not self.pending:
            self.done.set()


def run_chaos(bus, keys: Keys, plan: list[dict], connect: list[str], stop: threading.Event,
              timeout_s: float, secure: str | None = None) -> list[str]:
    """Send the plan; carry out its process faults; returns what was accepted and done."""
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
    kinds = dict(zip(answer["indices"], plan, strict=True))
    process = {i: {**f, "robots": _ids(f["robots"])} for i, f in kinds.items()
               if f["kind"] in ("kill", "freeze", "restart", "babble")}
    actions = ProcessActions(keys, connect, process, secure)
    bus.subscribe(keys.events, actions.on_event)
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
    p.add_argument("plan", nargs="?", help="a TOML file of [[faults]] tables (times relative to now)")
    p.add_argument("--at", type=parse_seconds, default=0.0, metavar="T", help="start T from now (e.g. 2s)")
    p.add_argument("--for", dest="duration", type=parse_seconds, metavar="D", help="how long (e.g. 5s)")
    p.add_argument("--robots", metavar="IDS", help="which robots the link/sensor faults hit (e.g. 0-4; default all)")
    p.add_argument("--kill", metavar="IDS", help="SIGKILL these robots' processes")
    p.add_argument("--freeze", metavar="IDS", help="SIGSTOP, then SIGCONT after --for")
    p.add_argument("--restart", metavar="IDS", help="kill and start a new process for these slots")
    p.add_argument("--babble", metavar="IDS", help="a babbling process for these slots, for --for")
    p.add_argument("--partition", metavar="IDS", help="cut these robots off from the world, for --for")
    p.add_argument("--delay", type=parse_seconds, metavar="D", help="link delay (e.g. 150ms)")
    p.add_argument("--jitter", type=parse_seconds, metavar="D", help="with --delay: jitter (std)")
    p.add_argument("--drop", type=float, metavar="P", help="drop probability on the link")
    p.add_argument("--link", choices=("sense", "cmd"), default="sense", help="which path (default sense)")
    p.add_argument("--noise", type=float, metavar="M", help="Gaussian position noise std (m)")
    p.add_argument("--occlude", choices=("next", "prev", "both"), help="hide a neighbour from the robots")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S", help="how long to wait for the world")
