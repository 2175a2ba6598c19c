"""`zenform soak`: a realtime swarm under continual, seeded random chaos, and an account of it.

The soak is its own launcher, as `zenform run --separate-router` is (a `zenform router`, the
world as its client, the recorder, one process per robot, each in its own process group), so
that it can also restart the router. Its chaos is planned from the seed before the run
starts (`chaos_plan`): one step at a random time in each `--chaos-every` slot, the kinds
drawn from a shuffled bag so that every kind comes round: a kill (and, a few seconds later,
a restart of the slot), a freeze, a restart, a babbler, a link delay, a link drop, a router
restart. Faults reach the world as `zenform chaos` sends them (a plan on `<ns>/world/faults`,
times counted from the world's now); the world announces each window's start and end, and
the soak, as the launcher, carries out the process faults on its own children through
`ProcessFaults` (`chaos.ProcessActions`). The router restart is the soak's own: SIGKILL, a
pause, a new router on the same port.

After the run it reads the MCAP log (`analyse`) and reports, as text and as JSON next to the
log (`<stem>.report.json`): the faults applied and whether the swarm came back after each;
the losses and returns the world logged; each process's published count (the world's
`run_end`, each robot's `robot_exit`, each babbler's last line) against what the log holds
per key, every difference explained or a failure; RSS and open descriptors of the world,
the recorder and the router (growth under 10 %); that no process is left over; the final
errors. The exit code is 1 if anything failed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import queue
import re
import secrets
import signal
import sys
import threading
import time
from array import array
from bisect import bisect_right
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol.errors import BadInput, ZenformError

from ..args import duration, integer

KINDS = ("kill", "freeze", "restart", "babble", "delay", "drop", "router")
PROCESS_STEPS = ("kill", "freeze", "restart", "babble")
WARMUP_S = 5.0  # no fault before: the start sample is taken on a swarm that is up and ticking
TAIL_FRACTION, TAIL_MIN_S = 0.15, 10.0  # no fault in the last part: the swarm re-converges
SETTLE_S = 3.0  # a robot hit by a process fault gets no other until this long after its end
ROUTER_CLEAR_S = 4.0  # no fault edge from a router restart until this long after it is back
RECOVERY_LIMIT_S = 10.0  # every robot answers again within this long of a fault's end
GROWTH_LIMIT = 0.10  # RSS and descriptors, end against start
SAMPLE_EVERY_S = 5.0
# The start of RSS and descriptors is measured after this warm-up (at most a minute, and at most
# 40 % of the run): measured, the recorder's RSS rises by 10-15 % over its first 45 s with no
# Python object piling up (allocator arenas, zstd buffers), then stays level.
RESOURCE_WARMUP_S, RESOURCE_WARMUP_FRACTION = 60.0, 0.4
RECONNECT_S = 5.0  # the clients are back on a restarted router within this long of its start
START_TIMEOUT_S = 120.0
FREEZE_MARGIN_TICKS = 50  # around a freeze window: what the frozen process had in hand
OUTAGE_MARGIN_TICKS = 500  # around a router outage: how late a loaded robot may answer


# --- the plan --------------------------------------------------------------------------------

@dataclass(frozen=True)
class ChaosStep:
    """One step of the chaos: `at_s` after the run's start, `kind` (one of KINDS), the robots
    it hits, how long its window lasts (kill: until the slot's restart; router: time down),
    and the `zenform chaos` plan it sends the world (none for a router restart)."""

    at_s: float
    kind: str
    robots: tuple[int, ...] = ()
    duration_s: float = 0.0
    plan: tuple[dict, ...] = ()

    def describe(self) -> str:
        """The step in a few words, as the report lists it."""
        who = f" robot{'s' if len(self.robots) > 1 else ''} {','.join(map(str, self.robots))}" if self.robots else ""
        extra = ""
        if self.kind in ("delay", "drop"):
            f = self.plan[0]
            extra = (f" {f['link']} {f['delay_ms']:.0f}±{f['jitter_ms']:.0f} ms" if self.kind == "delay"
                     else f" {f['link']} p={f['probability']:.2f}")
        length = {"kill": f", restarted after {self.duration_s:.1f} s", "restart": "",
                  "router": f", a new one started {self.duration_s:.1f} s later"}.get(self.kind, f" for {self.duration_s:.1f} s")
        return f"{self.kind}{who}{extra}{length}"


def tail_s(duration_s: float) -> float:
    """The quiet end of a soak of `duration_s`: no fault there."""
    return max(TAIL_MIN_S, TAIL_FRACTION * duration_s)


def chaos_plan(rng, robots: int, duration_s: float, every_s: float, max_gain: float = 1.0) -> list[ChaosStep]:
    """The soak's chaos, drawn from `rng` (a numpy Generator): one step at a random time in each
    slot of `every_s` from WARMUP_S on, every window over before the quiet tail. A robot is hit
    by one process fault at a time; a router restart waits until every window has closed, and
    the next step waits until the clients are surely back. Delays stay inside the margin
    k·delay < 0.36 of controller.md for the largest gain `max_gain`."""
    end = duration_s - tail_s(duration_s)
    steps: list[ChaosStep] = []
    busy = [0.0] * robots  # a robot is free for process faults from this time on
    clear = 0.0  # every window so far is over (and its robots settled) by this time
    not_before = 0.0
    bag: list[str] = []
    slot = 0
    max_delay_ms = min(120.0, 250.0 / max(max_gain, 1e-9))
    while True:
        at = round(max(WARMUP_S + slot * every_s + float(rng.uniform(0.0, 0.5 * every_s)), not_before), 3)
        slot += 1
        if at >= end:
            break
        if not bag:
            bag = [str(k) for k in rng.permutation(KINDS)]
        kind = bag.pop()
        if kind == "router":
            at = round(max(at, clear + 1.0), 3)
            down = round(float(rng.uniform(0.5, 1.5)), 3)
            if at + down + ROUTER_CLEAR_S > end:
                continue
            steps.append(ChaosStep(at, kind, (), down))
            not_before = clear = at + down + ROUTER_CLEAR_S
            continue
        if kind in PROCESS_STEPS:
            free = [r for r in range(robots) if busy[r] <= at]
            if not free:
                bag.insert(0, kind)
                continue
            rid = int(free[int(rng.integers(len(free)))])
            span = round(float(rng.uniform(1.5, 3.5)) if kind != "babble" else float(rng.uniform(2.0, 4.0)), 3)
            if kind == "restart":
                span = 0.0
            if at + span + SETTLE_S > end:
                continue
            step_plan: tuple[dict, ...]
            if kind == "kill":
                step_plan = ({"kind": "kill", "robots": [rid], "start_s": 0.0},
                             {"kind": "restart", "robots": [rid], "start_s": span})
            elif kind == "restart":
                step_plan = ({"kind": "restart", "robots": [rid], "start_s": 0.0},)
            else:
                step_plan = ({"kind": kind, "robots": [rid], "start_s": 0.0, "end_s": span},)
            busy[rid] = at + span + SETTLE_S
            clear = max(clear, busy[rid])
            steps.append(ChaosStep(at, kind, (rid,), span, step_plan))
            continue
        span = round(float(rng.uniform(1.0, 4.0)), 3)
        if at + span > end:
            continue
        count = int(rng.integers(1, max(1, robots // 3) + 1))
        ids = sorted(int(i) for i in rng.choice(robots, size=count, replace=False))
        link = "sense" if rng.uniform() < 0.5 else "cmd"
        fault: dict[str, Any] = {"kind": kind, "link": link, "robots": ids, "start_s": 0.0, "end_s": span}
        if kind == "delay":
            fault["delay_ms"] = round(float(rng.uniform(20.0, max_delay_ms)), 1)
            fault["jitter_ms"] = round(float(rng.uniform(0.0, fault["delay_ms"] / 6.0)), 1)
        else:
            fault["probability"] = round(float(rng.uniform(0.1, 0.5)), 3)
        clear = max(clear, at + span + 0.5)
        steps.append(ChaosStep(at, kind, tuple(ids), span, (fault,)))
    return steps


# --- the scenario, made realtime ----------------------------------------------------------------

def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else _toml_string(key)


def _toml_string(text: str) -> str:
    # JSON's escapes are TOML's; TOML also wants DEL escaped, and no surrogates (ensure_ascii off).
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def toml_value(value: Any) -> str:
    """Plain data (`Scenario.to_dict()`) as a TOML value: tables inline, None left out."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {toml_value(v)}" for k, v in value.items() if v is not None) + "}"
    raise TypeError(f"no TOML for {type(value).__name__}")


def realtime_scenario(path: str, robots: int | None, duration_s: float, seed: int | None):
    """The scenario at `path` with the soak's overrides and mode = "realtime": (Scenario, TOML
    text that reads back as exactly it)."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # Python 3.10: the same parser, as the tomli package (a dependency there only)
        import tomli as tomllib
    from world.scenario import load_scenario, parse_scenario

    base = load_scenario(path, robots=robots, duration_s=duration_s, seed=seed)
    data = {**base.to_dict(), "mode": "realtime"}
    text = "# written by zenform soak from " + path.replace("\n", " ") + "\n" + "".join(
        f"{_toml_key(k)} = {toml_value(v)}\n" for k, v in data.items() if v is not None)
    scenario = parse_scenario(tomllib.loads(text), path)
    if scenario.to_dict() != data:  # never run something other than what was asked for
        raise ZenformError(f"{path}: the realtime copy of the scenario does not read back as the scenario")
    return scenario, text


# --- processes -----------------------------------------------------------------------------------

def proc_sample(pid: int) -> dict | None:
    """RSS (kB) and open descriptors of process `pid`, from /proc; None if it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None
    m = re.search(r"^VmRSS:\s+(\d+)\s+kB", status, re.M)
    return {"pid": pid, "rss_kb": int(m.group(1)) if m else 0, "fds": fds}


def _ppid_table() -> dict[int, tuple[int, str]]:
    """Each process visible in /proc: pid -> (parent pid, command line)."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_bytes()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        fields = stat.rsplit(b")", 1)[1].split()
        out[int(entry.name)] = (int(fields[1]), cmdline + (" <zombie>" if fields[0] == b"Z" else ""))
    return out


def leftovers(started: list[dict], swarm: str) -> list[str]:
    """What is still there of a finished soak: a child or its process group still alive, a
    descendant of this process other than multiprocessing's own helpers, any process whose
    command line names the swarm."""
    left = []
    for entry in started:
        proc = entry["proc"]
        try:
            pid = proc.pid
        except ProcessLookupError:
            continue  # a fork that never happened
        if proc.poll() is None:
            left.append(f"{entry['name']} (pid {pid}) is still running")
        try:
            os.killpg(pid, 0)
            left.append(f"the process group of {entry['name']} (pgid {pid}) still has processes")
        except ProcessLookupError:
            pass
        except PermissionError:
            left.append(f"the process group {pid} of {entry['name']} exists (not ours now)")
    table = _ppid_table()
    me = os.getpid()
    children: defaultdict[int, list[int]] = defaultdict(list)
    for pid, (ppid, _cmd) in table.items():
        children[ppid].append(pid)
    stack = list(children[me])
    while stack:
        pid = stack.pop()
        cmd = table[pid][1]
        if "multiprocessing" in cmd and pid in children[me]:  # the fork server, the resource tracker
            stack.extend(children[pid])
            continue
        left.append(f"pid {pid} ({cmd[:120]}) is still a descendant of the soak")
        stack.extend(children[pid])
    for pid, (_ppid, cmd) in table.items():
        words = cmd.split()
        if pid != me and any(words[i] == "--swarm" and words[i + 1] == swarm for i in range(len(words) - 1)):
            entry_text = f"pid {pid} ({cmd[:120]}) names the swarm {swarm}"
            if not any(f"pid {pid} " in line for line in left):
                left.append(entry_text)
    return left


# --- the run --------------------------------------------------------------------------------------

@dataclass
class SoakRecord:
    """What the soak did and saw while it ran (wall times are `time.time()` seconds)."""

    swarm: str
    t0_wall: float = 0.0  # when the world's run_start reached the soak
    applied: list[dict] = field(default_factory=list)  # one per step: what the world accepted, when
    outages: list[dict] = field(default_factory=list)  # router restarts: killed, back, pids
    samples: dict[str, list[dict]] = field(default_factory=lambda: {"world": [], "recorder": [], "router": []})
    load: list[tuple[float, float, float, float]] = field(default_factory=list)  # (t, 1, 5, 15 min)
    unexpected_exits: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    actions_log: list[str] = field(default_factory=list)
    carried_out: dict[str, list[str]] = field(default_factory=dict)  # fault index -> window edges acted on
    liveliness: list[tuple[float, str, bool]] = field(default_factory=list)  # (wall, token, alive) seen here
    left_pending: list[dict] = field(default_factory=list)
    leftovers: list[str] = field(default_factory=list)
    babblers: list[dict] = field(default_factory=list)  # slot, start/stop wall, count
    summary: dict | None = None
    interrupted: bool = False


class _TrackedChildren:
    """Wraps the launcher's children so that every process ever started is remembered (a
    restart replaces a name's process), with its start and stop wall times."""

    def __init__(self, children) -> None:
        self.inner = children
        self.every: list[dict] = []

    @property
    def procs(self):
        """The live map name -> process of the wrapped children."""
        return self.inner.procs

    @property
    def logdir(self) -> Path:
        """Where the children's logs are."""
        return self.inner.logdir

    def start(self, name: str, argv: list[str], capture_stdio: bool = False):
        """Start a child (see `Children.start`) and remember it."""
        proc = self.inner.start(name, argv, capture_stdio)
        self.every.append({"name": name, "proc": proc, "started": time.time(), "stopped": None})
        return proc

    def stop(self, names: list[str], timeout_s: float) -> None:
        """Stop children (see `Children.stop`), noting when."""
        now = time.time()
        for entry in self.every:
            if entry["name"] in names and entry["stopped"] is None and entry["proc"] is self.procs.get(entry["name"]):
                entry["stopped"] = now
        self.inner.stop(names, timeout_s)

    def last_line(self, name: str) -> str:
        """The last line of a child's log."""
        return self.inner.last_line(name)


class Soak:
    """One soak: the processes, the chaos, the samples; `run` returns the record."""

    def __init__(self, args: argparse.Namespace, scenario, scenario_path: Path, steps: list[ChaosStep],
                 out_stem: Path, swarm: str) -> None:
        self.args, self.sc, self.scenario_path, self.steps = args, scenario, scenario_path, steps
        self.log_path = out_stem.with_suffix(".mcap")
        self.logdir = out_stem.parent / (out_stem.name + ".logs")
        self.record = SoakRecord(swarm)
        self.stop = threading.Event()
        self.started = threading.Event()
        self._router_down = threading.Event()
        self._chaos_idle = threading.Event()
        self._release = threading.Event()  # set once every child is stopped: the threads may end
        self._acting = threading.Lock()
        self._stopping = False
        self._lock = threading.Lock()
        self._early: list = []
        self._answered: set[int] = set()
        self.quiet = bool(getattr(args, "quiet", False))

    def say(self, line: str) -> None:
        """One line on stderr, unless --quiet."""
        if not self.quiet:
            print(f"zenform soak: {line}", file=sys.stderr, flush=True)

    # -- the chaos thread ---------------------------------------------------------------------
    def _chaos(self, bus, keys) -> None:
        # This thread starts routers, and a child started with PR_SET_PDEATHSIG gets its signal
        # when the *thread* that started it ends: it stays until every child has been stopped.
        try:
            self._chaos_steps(bus, keys)
        finally:
            self._chaos_idle.set()
            self._release.wait()

    def _chaos_steps(self, bus, keys) -> None:
        from .chaos import send_plan

        t0 = time.monotonic()
        for i, step in enumerate(self.steps):
            if self.stop.wait(max(0.0, t0 + step.at_s - time.monotonic())):
                return
            try:
                if step.kind == "router":
                    self._restart_router(i, step)
                    continue
                answer = send_plan(bus, keys, list(step.plan), self.stop, 10.0)
            except ZenformError as err:
                self.record.errors.append(f"step {i} ({step.describe()}): {err}")
                continue
            t = time.monotonic() - t0
            self.record.applied.append({"step": i, "kind": step.kind, "at_s": round(t, 3), "now_s": answer["now_s"],
                                        "indices": answer["indices"], "accepted": answer["accepted"]})
            self.say(f"t = {answer['now_s']:6.1f} s  {step.describe()}")
            self._register(answer["indices"], list(step.plan))

    def _register(self, indices: list[int], plan: list[dict]) -> None:
        with self._lock:
            for idx, f in zip(indices, plan, strict=True):
                self._answered.add(idx)
                if f["kind"] in ("kill", "freeze", "restart", "babble"):
                    self.actions.pending[idx] = {**f, "robots": list(f["robots"])}
            waiting = [ev for ev in self._early if self._index(ev) in self._answered]
            self._early = [ev for ev in self._early if self._index(ev) not in self._answered]
        for ev in waiting:
            self._act(ev)

    @staticmethod
    def _index(ev) -> int | None:
        idx = ev.data.get("fault")
        return idx if isinstance(idx, int) else None

    def _restart_router(self, i: int, step: ChaosStep) -> None:
        from .children import signal_group, wait_for_port

        children = self.children
        self._router_down.set()
        old = children.procs["router"]
        killed = time.time()
        signal_group(old, signal.SIGKILL)
        old.wait()
        self.say(f"t = {killed - self.record.t0_wall:6.1f} s  router killed (pid {old.pid}); back in "
                 f"{step.duration_s:.1f} s")
        self.stop.wait(step.duration_s)
        new = children.start("router", self.router_argv)
        try:
            wait_for_port(self.port, new, 30.0)
        except ZenformError as err:
            self.record.errors.append(f"step {i} (router restart): {err}")
        up = time.time()
        self._router_down.clear()
        self.record.outages.append({"step": i, "killed_wall": killed, "up_wall": up, "old_pid": old.pid,
                                    "new_pid": new.pid, "down_s": round(up - killed, 3)})
        self.record.applied.append({"step": i, "kind": "router", "at_s": round(killed - self.record.t0_wall, 3),
                                    "accepted": [f"router restart: down {up - killed:.2f} s"]})

    # -- events: fault windows to act on ------------------------------------------------------
    def _on_event(self, key: str, ev) -> None:
        if ev.kind == "run_start" and not self.started.is_set():
            self.record.t0_wall = time.time()
            self.started.set()
        elif ev.kind in ("fault_start", "fault_end") and ev.source == "world":
            self._queue.put(ev)  # carried out off Zenoh's thread: a fault may take seconds

    def _events_worker(self) -> None:
        # Ends only once every child has been stopped (babblers started here: see _chaos).
        while True:
            ev = self._queue.get()
            if ev is None:
                self._release.wait()
                return
            with self._lock:
                if self._index(ev) not in self._answered:
                    self._early.append(ev)  # the world's answer naming it is not in yet
                    continue
            self._act(ev)

    def _act(self, ev) -> None:
        with self._acting:
            if self._stopping:  # the soak is stopping its children: nothing new may start
                return
            self._act_now(ev)

    def _act_now(self, ev) -> None:
        idx = self._index(ev)
        try:
            if idx in self.actions.pending:
                self.record.carried_out.setdefault(str(idx), []).append(ev.kind)
            self.actions.on_event(self.record.swarm, ev)
        except Exception as exc:  # a fault the launcher could not carry out is a finding, not a crash
            self.record.errors.append(f"carrying out {ev.kind} {ev.detail}: {type(exc).__name__}: {exc}")

    # -- the launcher ---------------------------------------------------------------------------
    def run(self) -> SoakRecord:
        """Start everything, run the chaos, stop everything in order; the record of it all."""
        from protocol import Keys, decode_event, open_session, zenoh_config
        from protocol.bus import EventLog, ZenohBus

        from .chaos import ProcessActions
        from .children import free_port, signal_group, wait_for_port, zenform_argv
        from .faults import ChildRobots, ProcessFaults
        from .launch import LEASE_MS, _Progress
        from .spawn import ForkingChildren

        keys = Keys(self.record.swarm)
        for old in self.logdir.glob("*.log") if self.logdir.exists() else ():
            old.unlink()
        try:
            inner = ForkingChildren(self.logdir)
        except OSError as exc:
            raise BadInput(f"--out {self.logdir.parent}: cannot hold {self.logdir.name}/ ({exc.strerror})") from None
        children = self.children = _TrackedChildren(inner)
        self.port = free_port()
        endpoint = f"tcp/127.0.0.1:{self.port}"
        link = ["--swarm", keys.swarm, "--lease-ms", str(LEASE_MS)]
        common = ["--connect", endpoint, *link]
        self.router_argv = zenform_argv("router", "--listen", endpoint, *link)
        summary_file = self.logdir / "summary.json"
        summary_file.unlink(missing_ok=True)
        faults = ProcessFaults(ChildRobots(children, lambda i: zenform_argv("robot", "--id", str(i), *common),  # type: ignore[arg-type]
                                           lambda i: zenform_argv("babble", "--id", str(i), *common)))
        self.faults = faults
        self.actions = ProcessActions(keys, [], {}, faults=faults)
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        robots = [f"robot-{i}" for i in range(self.sc.count)]
        progress = None
        bus = None
        rec = self.record
        worker = threading.Thread(target=self._events_worker, name="soak-events", daemon=True)
        chaos = None
        try:
            inner.prestart()
            router = children.start("router", self.router_argv)
            wait_for_port(self.port, router, 30.0)
            bus = ZenohBus(open_session(zenoh_config(mode="client", connect=[endpoint], lease_ms=LEASE_MS)))
            self.actions.events = EventLog(bus, keys, "soak")  # its fault_carried_out reports
            bus.subscribe_typed(keys.events, decode_event, self._on_event, lambda key, error: None)
            prefix = keys.ns + "/alive/"
            bus.watch_liveliness(keys.alive_all, lambda key, alive: rec.liveliness.append(
                (round(time.time(), 3), key.removeprefix(prefix), alive)))
            worker.start()
            world = children.start("world", zenform_argv(
                "world", str(self.scenario_path), *common, "--wait-recorder", "--progress",
                "--process-faults", "stdio", "--start-timeout", str(START_TIMEOUT_S),
                "--summary-json", str(summary_file)), capture_stdio=True)
            progress = _Progress(world, enabled=False, on_fault=faults)
            children.start("recorder", zenform_argv("record", "-o", str(self.log_path), *common))
            for i, name in enumerate(robots):
                children.start(name, zenform_argv("robot", "--id", str(i), *common))
            self.say(f"{self.sc.count} robots, {self.sc.duration_s:g} s realtime, {len(self.steps)} chaos steps; "
                     f"logs in {self.logdir}")
            deadline = time.monotonic() + START_TIMEOUT_S + 10.0
            while not self.started.wait(0.1):
                if world.poll() is not None or progress.finished.is_set():
                    raise ZenformError(f"the world exited before the run started "
                                       f"({children.last_line('world') or 'no message'}); logs in {self.logdir}")
                if time.monotonic() > deadline:
                    raise ZenformError(f"the run did not start within {START_TIMEOUT_S:g} s; logs in {self.logdir}")
            t_start = time.monotonic()
            chaos = threading.Thread(target=self._chaos, args=(bus, keys), name="soak-chaos", daemon=True)
            chaos.start()
            next_sample = t_start + min(3.0, WARMUP_S * 0.6)
            warned: set[int] = set()
            while world.poll() is None and not progress.finished.is_set():
                if not self._router_down.is_set() and children.procs["router"].poll() is not None:
                    raise ZenformError(f"the router exited ({children.last_line('router') or 'no message'}); "
                                       f"logs in {self.logdir}")
                if children.procs["recorder"].poll() is not None:
                    raise ZenformError(f"the recorder exited ({children.last_line('recorder') or 'no message'}); "
                                       f"logs in {self.logdir}")
                for name in faults.unexpected_exits(children.procs, robots, warned):
                    rec.unexpected_exits.append(f"{name} exited with code {children.procs[name].returncode} "
                                                f"(log: {self.logdir / (name + '.log')})")
                    self.say(f"warning: {rec.unexpected_exits[-1]}")
                if time.monotonic() >= next_sample:
                    next_sample += SAMPLE_EVERY_S
                    self._sample(time.monotonic() - t_start)
                time.sleep(0.1)
            self._sample(time.monotonic() - t_start)
            if not progress.finished.is_set() and world.wait() != 0:
                raise ZenformError(f"the world failed: {children.last_line('world') or 'no message'}")
        except KeyboardInterrupt:
            rec.interrupted = True
            world_proc = children.procs.get("world")
            if world_proc is not None and world_proc.poll() is None:
                signal_group(world_proc, signal.SIGTERM)
                end = time.monotonic() + 10.0
                while world_proc.poll() is None and not (progress and progress.finished.is_set()) \
                        and time.monotonic() < end:
                    time.sleep(0.05)
        finally:
            self.stop.set()
            if chaos is not None:
                self._chaos_idle.wait(60.0)  # a router restart under way finishes first
            with self._acting, faults.lock:  # no fault is carried out any more: stop as `zenform run` does
                self._stopping = True
                rec.left_pending = [{"index": i, **f} for i, f in self.actions.pending.items()]
                rec.actions_log = list(self.actions.log)
                for name in list(children.procs):
                    signal_group(children.procs[name], signal.SIGCONT)
                children.stop([n for n in children.procs if n.startswith(("robot-", "babbler-"))], 5.0)
                children.stop(["recorder"], 30.0)
                if bus is not None:
                    bus.close(3.0)
                if progress is not None:
                    if not progress.finished.is_set():
                        signal_group(children.procs["world"], signal.SIGTERM)
                    progress.release(10.0)
                children.stop(["world"], 5.0)
                children.stop(["router"], 5.0)
                inner.close()
            self._release.set()
            self._queue.put(None)
            for thread in (chaos, worker):
                if thread is not None and thread.is_alive():
                    thread.join(10.0)
        for entry in children.every:
            if entry["name"].startswith("babbler-"):
                rec.babblers.append({"slot": int(entry["name"].split("-")[1]), "started": entry["started"],
                                     "stopped": entry["stopped"]})
        self._babbler_counts()
        rec.leftovers = leftovers(children.every, keys.swarm)
        if summary_file.exists():
            rec.summary = json.loads(summary_file.read_text())
        recorder = children.procs.get("recorder")
        if recorder is not None and recorder.returncode not in (0, None) and not rec.interrupted:
            rec.errors.append(f"the recorder failed: {children.last_line('recorder')}")
        return rec

    def _sample(self, t: float) -> None:
        for role in ("world", "recorder", "router"):
            if role == "router" and self._router_down.is_set():
                continue
            proc = self.children.procs.get(role)
            if proc is None or proc.poll() is not None:
                continue
            s = proc_sample(proc.pid)
            if s is not None:
                self.record.samples[role].append({"t_s": round(t, 1), **s})
        self.record.load.append((round(t, 1), *os.getloadavg()))

    def _babbler_counts(self) -> None:
        """Each babbler's own count, from the lines it wrote to its log, in order per slot."""
        per_slot: defaultdict[int, list[int]] = defaultdict(list)
        for path in self.logdir.glob("babbler-*.log"):
            slot = int(path.stem.split("-")[1])
            per_slot[slot] = [int(n) for n in re.findall(r"^babbled (\d+) messages$", path.read_text(errors="replace"), re.M)]
        seen: Counter[int] = Counter()
        for b in sorted(self.record.babblers, key=lambda b: b["started"]):
            k = seen[b["slot"]]
            seen[b["slot"]] += 1
            counts = per_slot.get(b["slot"], [])
            b["published"] = counts[k] if k < len(counts) else None


# --- the log, accounted for -----------------------------------------------------------------------

@dataclass
class _LogTally:
    """What the MCAP log holds, as the accounting needs it."""

    counts: Counter = field(default_factory=Counter)  # per topic
    state_ticks: array = field(default_factory=lambda: array("q"))
    state_log_ns: array = field(default_factory=lambda: array("q"))
    sense_ticks: dict[int, array] = field(default_factory=dict)
    inc_ticks: dict[str, array] = field(default_factory=dict)  # robot incarnation -> its command ticks
    inc_slot: dict[str, int] = field(default_factory=dict)
    babble_inc: Counter = field(default_factory=Counter)  # babbler incarnation -> its commands
    babble_inc_span: dict[str, list[int]] = field(default_factory=dict)  # log times, first and last
    garbage: dict[int, array] = field(default_factory=dict)  # slot -> log times of bad bytes on its cmd
    events: list = field(default_factory=list)
    other_topics: Counter = field(default_factory=Counter)


def _tally(path: Path, keys, robots: int, tick_hz: float) -> _LogTally:
    from protocol import Cmd, Event, ProtocolError

    from ..logs.reader import read_messages

    t = _LogTally()
    ns = keys.ns + "/"
    per_tick_ns = 1e9 / tick_hz
    for m in read_messages(path):
        t.counts[m.topic] += 1
        if not m.topic.startswith(ns):
            continue
        rest = m.topic[len(ns):]
        if rest == "world/state":
            t.state_ticks.append(round(m.publish_time_ns / per_tick_ns))
            t.state_log_ns.append(m.log_time_ns)
        elif rest == "events":
            try:
                t.events.append(Event.decode(m.data))
            except ProtocolError:
                t.other_topics["events (undecodable)"] += 1
        elif rest.startswith("robot/"):
            parts = rest.split("/")
            if len(parts) != 3 or not parts[1].isdigit():
                t.other_topics[m.topic] += 1
                continue
            rid, leaf = int(parts[1]), parts[2]
            if leaf == "sense":
                t.sense_ticks.setdefault(rid, array("q")).append(round(m.publish_time_ns / per_tick_ns))
            elif leaf == "cmd":
                try:
                    cmd = Cmd.decode(m.data)
                except ProtocolError:
                    t.garbage.setdefault(rid, array("q")).append(m.log_time_ns)
                    continue
                if cmd.inc.startswith("babbler-"):
                    t.babble_inc[cmd.inc] += 1
                    span = t.babble_inc_span.setdefault(cmd.inc, [m.log_time_ns, m.log_time_ns])
                    span[0], span[1] = min(span[0], m.log_time_ns), max(span[1], m.log_time_ns)
                else:
                    t.inc_ticks.setdefault(cmd.inc, array("q")).append(cmd.tick)
                    t.inc_slot.setdefault(cmd.inc, rid)
        # goals, and anything else: counted per topic only
    return t


def _runs(ticks: list[int]) -> list[tuple[int, int]]:
    """Sorted ticks as (first, last) runs of consecutive ones."""
    out: list[tuple[int, int]] = []
    for k in ticks:
        if out and k == out[-1][1] + 1:
            out[-1] = (out[-1][0], k)
        else:
            out.append((k, k))
    return out


def analyse(rec: SoakRecord, log_path: Path, scenario, steps: list[ChaosStep]) -> dict:
    """The report: the log read against what the soak did and what every process said it sent."""
    from protocol import Keys

    from ..logs.reader import is_complete

    keys = Keys(rec.swarm)
    n, hz = scenario.count, scenario.tick_hz
    t = _tally(log_path, keys, n, hz)
    failures: list[str] = []
    complete = is_complete(log_path)  # the recorder is stopped last but the world and router: nothing cut
    if not complete:
        failures.append(f"{log_path} has no summary section: the recorder did not close it")
    ev_by_kind: defaultdict[str, list] = defaultdict(list)
    for ev in t.events:
        ev_by_kind[ev.kind].append(ev)
    run_end = next((e for e in ev_by_kind["run_end"] if e.source == "world"), None)
    if run_end is None:
        failures.append("the log holds no run_end event")
    published = dict(run_end.data.get("published", {})) if run_end else {}
    ticks = int(run_end.data["summary"]["ticks"]) if run_end else (max(t.state_ticks) if t.state_ticks else 0)
    rows: list[dict] = []

    def row(process: str, key: str, pub: int | None, logged: int, explanation: str, ok: bool,
            unexplained: int | None = None) -> None:
        diff = None if pub is None else pub - logged
        rows.append({"process": process, "key": key, "published": pub, "logged": logged, "difference": diff,
                     "explanation": explanation, "ok": ok,
                     "unexplained": 0 if ok else (abs(diff or 0) if unexplained is None else unexplained)})
        if not ok:
            failures.append(f"{process} {key}: published {pub}, logged {logged}: {explanation}")

    # The router's outages, as the log shows them: runs of world-state ticks missing.
    state_ticks = sorted(t.state_ticks)
    logged_states = Counter(state_ticks)
    doubled = sum(c - 1 for c in logged_states.values() if c > 1)
    missing = sorted(set(range(ticks + 1)) - set(logged_states))
    outages = rec.outages
    gaps: list[dict[str, Any]] = []
    order = sorted(range(len(t.state_ticks)), key=lambda i: t.state_ticks[i])
    by_tick_log = {t.state_ticks[i]: t.state_log_ns[i] for i in order}
    for first, last in _runs(missing):
        before = by_tick_log.get(first - 1)
        after = by_tick_log.get(last + 1)
        lo = (before or 0) * 1e-9
        hi = (after or 2**62) * 1e-9
        hit = [o for o in outages if lo <= o["up_wall"] + RECONNECT_S and o["killed_wall"] - 1.0 <= hi]
        gaps.append({"ticks": [first, last], "count": last - first + 1,
                     "outage_step": hit[0]["step"] if hit else None, "log_span": [lo, min(hi, 2**61 * 1e-9)]})
    gap_ticks = sum(g["count"] for g in gaps)
    unexplained_gaps = [g for g in gaps if g["outage_step"] is None]
    for g in unexplained_gaps:  # what the soak's own session saw then: whose link to the router went?
        lo, hi = g["log_span"]
        gone = sorted({k for w, k, alive in rec.liveliness if not alive and lo - 2.0 <= w <= hi + 1.0})
        g["tokens_gone"] = gone
    ws_pub = published.get("world_state")
    row("world", "world/state", ws_pub, len(state_ticks),
        (f"{gap_ticks} ticks missing, all while the router was down ({len(gaps)} gaps)" if gaps and not unexplained_gaps
         else "exact" if not gaps and not doubled else
         f"{doubled} doubled; ticks missing with no router outage: "
         + "; ".join(f"{g['ticks'][0]}-{g['ticks'][1]} (liveliness tokens gone then: "
                     f"{', '.join(g['tokens_gone']) or 'none'})" for g in unexplained_gaps)),
        ws_pub == len(state_ticks) + gap_ticks and not doubled and not unexplained_gaps if ws_pub is not None
        else False, unexplained=doubled + sum(g["count"] for g in unexplained_gaps) if ws_pub is not None else None)
    # Sensing and goals: the world counts what it sent, and what the recorder missed of it went out
    # in the ticks whose state it missed too: at most one sensing message a robot a tick (no
    # duplicate fault, and no delay near an outage, in a soak), and one goal for each robot
    # returning.
    for kind, what in (("sense", "sense"), ("goal", "goal")):
        logged = sum(c for topic, c in t.counts.items() if topic.startswith(keys.ns + "/robot/")
                     and topic.endswith("/" + what))
        pub = published.get(kind)
        if pub is None:
            row("world", f"robot/*/{what}", None, logged, "no count in run_end", False)
            continue
        diff = pub - logged
        bound = n * gap_ticks if kind == "sense" else n * len(gaps)
        if diff == 0:
            row("world", f"robot/*/{what}", pub, logged, "exact", True)
        elif 0 < diff <= bound and gaps:
            row("world", f"robot/*/{what}", pub, logged,
                f"published while the router was down (at most {bound} could be)", True)
        else:
            row("world", f"robot/*/{what}", pub, logged,
                f"unexplained ({'more logged than published' if diff < 0 else f'bound {bound}'})", False)
    world_events = sum(1 for e in t.events if e.source == "world")
    pub = published.get("event")
    if pub is not None:
        diff = pub - world_events
        # In an outage the world loses sight of every robot and sees it come back (a robot_lost and
        # a robot_alive each), and may announce rejections (20 a second at most) and a deadline miss.
        bound = sum(2 * n + 1 + math.ceil(20 * g["count"] / hz) for g in gaps)
        if diff == 0:
            row("world", "events", pub, world_events, "exact", True)
        elif 0 < diff <= bound and gaps:
            row("world", "events", pub, world_events, f"published while the router was down (at most {bound})", True)
        else:
            row("world", "events", pub, world_events, f"unexplained (bound {bound})", False)
    else:
        row("world", "events", None, world_events, "no count in run_end", False)

    # Robots: each incarnation (robot_ready names them in order), its commands in the log, and the
    # count its process announced when it stopped (robot_exit; none after a SIGKILL).
    ready: defaultdict[int, list[tuple[str, int]]] = defaultdict(list)
    for ev in ev_by_kind["robot_ready"]:
        if ev.robot is not None and isinstance(ev.data.get("inc"), str):
            ready[ev.robot].append((ev.data["inc"], ev.t_ns))
    exits: defaultdict[int, list] = defaultdict(list)
    for ev in ev_by_kind["robot_exit"]:
        if ev.robot is not None:
            exits[ev.robot].append(ev)
    kills_done: Counter[int] = Counter()
    for line in rec.actions_log:
        m = re.match(r"fault_start (kill|restart) robot (\d+): (\d+) local", line)
        if m:
            kills_done[int(m.group(2))] += int(m.group(3))
    windows = _fault_windows(ev_by_kind, hz)
    freezes: defaultdict[int, list[tuple[int, int]]] = defaultdict(list)
    for w in windows.values():
        if w["kind"] == "freeze":
            for r in w["robots"]:
                freezes[r].append((w["start_tick"], w["end_tick"] if w["end_tick"] is not None else ticks))
    for rid in range(n):
        incs = [inc for inc, _ in ready[rid]]
        ex = exits[rid]
        if len(ex) > len(incs):
            row(f"robot-{rid}", f"robot/{rid}/cmd", sum(e.data["published"]["cmd"] for e in ex), 0,
                f"{len(ex)} robot_exit events for {len(incs)} processes that took the slot", False)
            continue
        exited = dict(zip(incs[len(incs) - len(ex):], ex, strict=True))
        replaced = incs[:len(incs) - len(ex)]
        if len(replaced) > kills_done[rid]:
            failures.append(f"robot-{rid}: {len(replaced)} processes ended without robot_exit, "
                            f"{kills_done[rid]} were killed by the soak")
        for inc, (_inc, ready_ns) in zip(incs, ready[rid], strict=True):
            logged_ticks = t.inc_ticks.get(inc, array("q"))
            logged = len(logged_ticks)
            process = f"robot-{rid} ({inc})"
            if inc in replaced:
                row(process, f"robot/{rid}/cmd", None, logged, "SIGKILLed by the soak: it sent no robot_exit", True)
                continue
            pub = int(exited[inc].data["published"]["cmd"])
            diff = pub - logged
            if diff == 0:
                row(process, f"robot/{rid}/cmd", pub, logged, "exact", True)
                continue
            # Commands computed (and counted) but never delivered. A frozen process's last ones: its
            # link was closed while it was stopped; each answers a sensing message the log holds (the
            # router was up), of a tick around the freeze, with no command of this process in the
            # log. And those put while the router was down, or before every client was back on the
            # new one: at most one a tick, in the ticks around the outage where the log has none of
            # this process's commands (a loaded robot answers late, so the window reaches back).
            frozen = [(a, b) for a, b in freezes[rid] if b * 1e9 / hz >= ready_ns]
            answered = set(logged_ticks)
            life = (min(logged_ticks), max(logged_ticks)) if logged_ticks else (0, -1)
            down = [(max(life[0], g["ticks"][0] - OUTAGE_MARGIN_TICKS), g["ticks"][1] + OUTAGE_MARGIN_TICKS)
                    for g in gaps if g["outage_step"] is not None and g["ticks"][1] >= life[0]]
            in_freeze = _unanswered(t.sense_ticks.get(rid, array("q")), answered, frozen)
            in_outage = {k for a, b in down for k in range(a, b + 1) if k not in answered}
            unanswered = in_freeze | in_outage
            why = " and ".join(x for x in (
                f"frozen ({len(in_freeze)} unanswered sensings around {len(frozen)} freeze(s))" if in_freeze else "",
                f"the router was down ({len(in_outage)} ticks without its command around {len(down)} restart(s))"
                if in_outage else "") if x) or "neither frozen nor cut off by a router restart"
            if 0 < diff <= len(unanswered):
                row(process, f"robot/{rid}/cmd", pub, logged, f"never delivered: {why}", True)
            else:
                row(process, f"robot/{rid}/cmd", pub, logged, f"unexplained ({why})", False)
    stray = sorted(inc for inc in t.inc_ticks if inc not in {i for r in ready.values() for i, _ in r})
    for inc in stray:
        row(f"unknown ({inc})", f"robot/{t.inc_slot[inc]}/cmd", None, len(t.inc_ticks[inc]),
            "commands of a process the world never granted the slot", False)

    # Babblers: garbage on their own slot's key, well-formed commands with their own incarnation on
    # every other key; each says how many it sent in its log.
    babblers = sorted(rec.babblers, key=lambda b: b["started"])
    claimed: set[str] = set()
    garbage_claimed = 0
    for b in babblers:
        lo, hi = b["started"] * 1e9, ((b["stopped"] or time.time()) + 2.0) * 1e9
        incs = [inc for inc, (a, z) in t.babble_inc_span.items() if inc not in claimed and lo <= a and z <= hi]
        claimed.update(incs)
        bad = sum(1 for x in t.garbage.get(b["slot"], ()) if lo <= x <= hi)
        garbage_claimed += bad
        logged = sum(t.babble_inc[i] for i in incs) + bad
        pub = b.get("published")
        process = f"babbler-{b['slot']}"
        if pub is None and logged == 0:
            row(process, "robot/*/cmd", 0, 0, "stopped before it began (no count in its log, none of its "
                "messages in the log)", True)
        elif pub is None:
            row(process, "robot/*/cmd", None, logged, "it left no count in its log", False)
        else:
            row(process, "robot/*/cmd", pub, logged, "exact" if pub == logged else "unexplained", pub == logged)
    loose = sum(c for inc, c in t.babble_inc.items() if inc not in claimed)
    loose += sum(len(v) for v in t.garbage.values()) - garbage_claimed
    if loose:
        row("unknown", "robot/*/cmd", None, loose, "bad or babbling commands no babbler of the soak sent", False)
    unrecorded = sum(int(e.data.get("total", 0)) for e in ev_by_kind["unrecorded_messages"])
    if unrecorded:
        failures.append(f"the recorder left {unrecorded} messages out (flood budget)")
    if t.other_topics:
        failures.append(f"unexpected topics or messages in the log: {dict(t.other_topics)}")

    # Faults: what each step did, whether the swarm came back.
    cmd_ticks: defaultdict[int, list[int]] = defaultdict(list)
    for inc, tk in t.inc_ticks.items():
        cmd_ticks[t.inc_slot[inc]].extend(tk)
    for v in cmd_ticks.values():
        v.sort()
    faults_out = []
    by_step = {a["step"]: a for a in rec.applied}
    for i, step in enumerate(steps):
        a = by_step.get(i)
        entry: dict[str, Any] = {"step": i, "kind": step.kind, "planned_at_s": step.at_s, "what": step.describe()}
        if a is None:
            entry.update(applied=False, survived=False)
            failures.append(f"chaos step {i} ({step.describe()}) was not applied")
            faults_out.append(entry)
            continue
        entry["applied"] = True
        entry["accepted"] = a.get("accepted")
        if step.kind == "router":
            o = next((o for o in rec.outages if o["step"] == i), None)
            gap = next((g for g in gaps if g["outage_step"] == i), None)
            end_tick = gap["ticks"][1] + 1 if gap else _tick_at_wall(o["up_wall"] if o else 0.0, by_tick_log, hz)
            entry.update(down_s=o["down_s"] if o else None, lost_ticks=gap["count"] if gap else 0)
        else:
            idx = a["indices"]
            ws = [windows.get(j) for j in idx]
            if any(w is None for w in ws):
                entry.update(survived=False, note="a fault window has no fault_start in the log")
                failures.append(f"chaos step {i} ({step.describe()}): no fault_start in the log")
                faults_out.append(entry)
                continue
            end_tick = max((w["end_tick"] if w["end_tick"] is not None else w["start_tick"]) for w in ws)  # type: ignore[index]
            entry["window_ticks"] = [min(w["start_tick"] for w in ws), end_tick]  # type: ignore[index]
            if step.kind in PROCESS_STEPS:
                edges = ["fault_start", "fault_end"] if step.kind in ("freeze", "babble") else ["fault_start"]
                entry["carried_out"] = all(rec.carried_out.get(str(j)) == edges for j in idx)
                if not entry["carried_out"]:
                    failures.append(f"chaos step {i} ({step.describe()}) was not carried out on the processes")
        back = []
        for rid in range(n):
            ticks_r = cmd_ticks.get(rid, [])
            j = bisect_right(ticks_r, end_tick)
            back.append(ticks_r[j] if j < len(ticks_r) else None)
        if any(b is None for b in back):
            entry.update(survived=False, recovered_s=None)
        else:
            rs = (max(b for b in back if b is not None) - end_tick) / hz
            entry.update(recovered_s=round(rs, 2), survived=rs <= RECOVERY_LIMIT_S)
        if not entry["survived"]:
            failures.append(f"chaos step {i} ({step.describe()}): the swarm did not answer again within "
                            f"{RECOVERY_LIMIT_S:g} s of its end")
        faults_out.append(entry)

    losses = [{"t_s": round(e.t_ns * 1e-9, 2), "robot": e.robot, "kind": e.kind,
               "reason": e.data.get("reason", "liveliness")} for e in t.events
              if e.source == "world" and e.kind in ("robot_lost", "robot_alive")]
    # The world announces a robot's loss and return alternately; a return with no loss logged
    # before it is a loss announced while the router was down (it never reached the recorder).
    unlogged_losses = 0
    last_kind: dict[int, str] = {}
    for x in losses:
        if x["kind"] == "robot_alive" and last_kind.get(x["robot"], "robot_alive") == "robot_alive":
            unlogged_losses += 1
        last_kind[x["robot"]] = x["kind"]
    resources = {}
    warm_s = warmup_s(scenario.duration_s)
    for role, samples in rec.samples.items():
        if not samples:
            failures.append(f"no resource sample of the {role}")
            continue
        # Start: the samples once the warm-up is over (allocators and buffers fill in the first tens
        # of seconds); end: the last ones. Medians of three, against a sample's noise.
        base = [x for x in samples if x["t_s"] >= warm_s][:3] or samples[:3]
        tail = samples[-3:]
        start = {"t_s": base[0]["t_s"], "rss_kb": _median(x["rss_kb"] for x in base),
                 "fds": _median(x["fds"] for x in base)}
        end = {"t_s": tail[-1]["t_s"], "rss_kb": _median(x["rss_kb"] for x in tail),
               "fds": _median(x["fds"] for x in tail)}
        rss_growth = (end["rss_kb"] - start["rss_kb"]) / max(1, start["rss_kb"])
        fd_growth = (end["fds"] - start["fds"]) / max(1, start["fds"])
        resources[role] = {"first": samples[0], "start": start, "end": end, "rss_growth": round(rss_growth, 4),
                           "fd_growth": round(fd_growth, 4), "processes": len({x["pid"] for x in samples}),
                           "rss_max_kb": max(x["rss_kb"] for x in samples)}
        if rss_growth >= GROWTH_LIMIT or fd_growth >= GROWTH_LIMIT:
            failures.append(f"the {role} grew by {rss_growth:.1%} in RSS and {fd_growth:.1%} in descriptors "
                            f"(limit {GROWTH_LIMIT:.0%})")
    for text in rec.leftovers:
        failures.append(f"left over: {text}")
    for text in rec.unexpected_exits:
        failures.append(f"a robot died on its own: {text}")
    for text in rec.errors:
        failures.append(text)
    for p in rec.left_pending:
        failures.append(f"a process fault was never carried out: {p}")
    summary = rec.summary or (run_end.data.get("summary") if run_end else None)
    convergence = None if summary is None else {k: summary.get(k) for k in (
        "radial_error_max_m", "spacing_error_max_rad", "min_pair_distance_m", "order_violations",
        "convergence_time_s", "deadline_misses", "rejected_messages", "robots_lost", "divergence_events")}
    kinds_applied = Counter(f["kind"] for f in faults_out if f.get("applied"))
    kinds_survived = Counter(f["kind"] for f in faults_out if f.get("survived"))
    loads = [x[1] for x in rec.load]
    return {
        "verdict": "pass" if not failures else "fail",
        "failures": failures,
        "swarm": rec.swarm, "robots": n, "duration_s": scenario.duration_s, "ticks": ticks,
        "log": str(log_path), "log_complete": complete,
        "faults": {"applied": sum(kinds_applied.values()), "survived": sum(kinds_survived.values()),
                   "by_kind": {k: [kinds_applied[k], kinds_survived[k]] for k in KINDS if kinds_applied[k]},
                   "steps": faults_out},
        "world_saw": {"robot_lost": sum(1 for x in losses if x["kind"] == "robot_lost"),
                      "robot_lost_unlogged": unlogged_losses,
                      "robot_alive": sum(1 for x in losses if x["kind"] == "robot_alive"),
                      "robot_ready": len(ev_by_kind["robot_ready"]),
                      "events": losses},
        "router_outages": [{**o, "gap_ticks": next((g["count"] for g in gaps if g["outage_step"] == o["step"]), 0)}
                           for o in rec.outages],
        "messages": {"rows": rows, "log_topics": dict(t.counts),
                     "lost": sum(r["difference"] for r in rows if r["difference"]),
                     "lost_unexplained": sum(r["unexplained"] for r in rows)},
        "resources": resources,
        "load_average": {"start": rec.load[0][1:] if rec.load else None, "end": rec.load[-1][1:] if rec.load else None,
                         "max_1min": max(loads) if loads else None},
        "leftovers": rec.leftovers,
        "convergence": convergence,
    }


def _unanswered(sense_ticks, answered: set[int], windows: list[tuple[int, int]]) -> set[int]:
    """The ticks of sensing messages in (or within FREEZE_MARGIN_TICKS of) the windows that have no
    command in `answered`."""
    return {k for k in sense_ticks if k not in answered
            and any(a - FREEZE_MARGIN_TICKS <= k <= b + FREEZE_MARGIN_TICKS for a, b in windows)}


def warmup_s(duration_s: float) -> float:
    """When the start of a soak of `duration_s` is measured (RSS, descriptors)."""
    return min(RESOURCE_WARMUP_S, RESOURCE_WARMUP_FRACTION * duration_s)


def _median(values) -> int:
    ordered = sorted(values)
    return ordered[len(ordered) // 2]


def _tick_at_wall(wall_s: float, by_tick_log: dict[int, int], hz: float) -> int:
    """The first logged world-state tick received at or after `wall_s`."""
    later = [k for k, ns in by_tick_log.items() if ns * 1e-9 >= wall_s]
    return min(later) if later else max(by_tick_log, default=0)


def _fault_windows(ev_by_kind, hz: float) -> dict[int, dict]:
    """Fault index -> kind, robots and the ticks its window opened and closed, from the log."""
    out: dict[int, dict] = {}
    for ev in ev_by_kind["fault_start"]:
        idx = ev.data.get("fault")
        if isinstance(idx, int):
            out[idx] = {"kind": ev.data.get("fault_kind"), "robots": list(ev.data.get("robots") or []),
                        "start_tick": round(ev.t_ns * hz / 1e9), "end_tick": None}
    for ev in ev_by_kind["fault_end"]:
        idx = ev.data.get("fault")
        if isinstance(idx, int) and idx in out:
            out[idx]["end_tick"] = round(ev.t_ns * hz / 1e9)
    return out


# --- the report as text ---------------------------------------------------------------------------

def format_report(r: dict) -> str:
    """The report as the lines `zenform soak` prints."""
    f = r["faults"]
    kinds = ", ".join(f"{k} {a}/{s}" for k, (a, s) in f["by_kind"].items())
    lines = [f"soak {r['swarm']}: {r['robots']} robots, {r['duration_s']:g} s realtime, {r['ticks']} ticks: "
             f"{r['verdict'].upper()}",
             f"  faults          {f['applied']} applied, {f['survived']} survived ({kinds}; applied/survived)"]
    for s in f["steps"]:
        rec = s.get("recovered_s")
        state = ("not applied" if not s.get("applied") else
                 f"back in {rec:.2f} s" if s.get("survived") else "NOT BACK")
        lines.append(f"    {s['planned_at_s']:7.1f} s  {s['what']:<48} {state}")
    w = r["world_saw"]
    unlogged = (f" (and {w['robot_lost_unlogged']} announced while the router was down, implied by returns)"
                if w["robot_lost_unlogged"] else "")
    lines.append(f"  world saw       {w['robot_lost']} losses{unlogged}, {w['robot_alive']} returns, "
                 f"{w['robot_ready']} processes taking a slot")
    for o in r["router_outages"]:
        lines.append(f"  router restart  down {o['down_s']:.2f} s, {o['gap_ticks']} world states missing from the log")
    m = r["messages"]
    lines.append(f"  messages        {m['lost']} published and not in the log, {m['lost_unexplained']} of them "
                 "unexplained")
    for row in m["rows"]:
        if row["explanation"] == "exact" and row["process"] != "world":
            continue
        pub = "-" if row["published"] is None else str(row["published"])
        lines.append(f"    {row['process']:<22} {row['key']:<16} published {pub:>8}  logged {row['logged']:>8}  "
                     f"{row['explanation']}")
    exact = sum(1 for row in m["rows"] if row["explanation"] == "exact" and row["process"] != "world")
    lines.append(f"    (and {exact} more processes whose counts match the log exactly)")
    for role, x in r["resources"].items():
        lines.append(f"  {role:<15} RSS {x['start']['rss_kb'] / 1024:.1f} MiB at {x['start']['t_s']:.0f} s -> "
                     f"{x['end']['rss_kb'] / 1024:.1f} MiB at {x['end']['t_s']:.0f} s ({x['rss_growth']:+.1%}; "
                     f"{x['first']['rss_kb'] / 1024:.1f} at {x['first']['t_s']:.0f} s), fds {x['start']['fds']} -> "
                     f"{x['end']['fds']} ({x['fd_growth']:+.1%})"
                     + (f", {x['processes']} processes" if x["processes"] > 1 else ""))
    la = r["load_average"]
    if la["start"]:
        lines.append(f"  load average    {la['start'][0]:.2f} at the start, {la['end'][0]:.2f} at the end, "
                     f"max {la['max_1min']:.2f} (1 min)")
    lines.append(f"  left over       {'nothing' if not r['leftovers'] else '; '.join(r['leftovers'])}")
    c = r["convergence"]
    if c:
        def fig(v, fmt):
            return "none" if v is None else format(v, fmt)
        lines.append(f"  final errors    radial {fig(c['radial_error_max_m'], '.4f')} m, spacing "
                     f"{fig(c['spacing_error_max_rad'], '.4f')} rad, min distance {fig(c['min_pair_distance_m'], '.2f')} m, "
                     f"order violations {c['order_violations']}")
    for text in r["failures"]:
        lines.append(f"  FAILED: {text}")
    lines.append(f"  log             {r['log']}")
    return "\n".join(lines)


# --- the verb -------------------------------------------------------------------------------------

def add_arguments(p: argparse.ArgumentParser) -> None:
    """The `zenform soak` arguments."""
    p.add_argument("scenario", help="scenario TOML file (run in realtime mode, whatever it says)")
    p.add_argument("--duration", type=duration(0, strict=True), default=600.0, metavar="D",
                   help="how long the swarm runs (e.g. 60s, 10m; default 10m)")
    p.add_argument("--chaos-every", type=duration(0, strict=True), default=5.0, metavar="D",
                   help="one fault at a random time in every slot this long (default 5s)")
    p.add_argument("--seed", type=integer(0), metavar="S",
                   help="the scenario's seed and the chaos's (default: the scenario's)")
    p.add_argument("--robots", type=integer(1), metavar="N", help="override the robot count")
    p.add_argument("--out", default="runs", metavar="DIR",
                   help="where the log, the process logs and the report go (default runs/)")
    p.add_argument("--swarm", metavar="NAME", help="swarm name (default: soak-<seed>-<random>)")
    p.add_argument("--quiet", "-q", action="store_true", help="print only the report")


def run_soak(args: argparse.Namespace) -> int:
    """`zenform soak`: run it, read the log, print and write the report; 1 if anything failed."""
    from protocol.keys import check_swarm
    from world.scenario import initial_positions

    from .children import interrupt_on_signals

    interrupt_on_signals()
    scenario, text = realtime_scenario(args.scenario, args.robots, args.duration, args.seed)
    initial_positions(scenario, scenario.rng("initial"))  # an impossible start fails here, before any process
    if args.duration < 2 * WARMUP_S + TAIL_MIN_S:
        raise BadInput(f"--duration {args.duration:g} s: a soak needs at least {2 * WARMUP_S + TAIL_MIN_S:g} s "
                       "(a warm-up, chaos, a quiet end)")
    if args.chaos_every > args.duration - WARMUP_S - tail_s(args.duration):
        raise BadInput(f"--chaos-every {args.chaos_every:g} s: longer than the soak's chaos "
                       f"({args.duration - WARMUP_S - tail_s(args.duration):g} s of {args.duration:g})")
    swarm = check_swarm(args.swarm) if args.swarm else f"soak-{scenario.seed}-{secrets.token_hex(3)}"
    stem = (re.sub(r"[^A-Za-z0-9_.-]+", "-", scenario.name) or "run") + "-soak"
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        scenario_path = out / f"{stem}.scenario.toml"
        scenario_path.write_text(text)
    except OSError as exc:
        raise BadInput(f"--out {out}: cannot write there ({exc.strerror})") from None
    max_gain = max(scenario.control.k_r, scenario.control.k_theta)
    steps = chaos_plan(scenario.rng("soak-chaos"), scenario.count, scenario.duration_s, args.chaos_every, max_gain)
    soak = Soak(args, scenario, scenario_path, steps, out / stem, swarm)
    rec = soak.run()
    if rec.interrupted:
        print("zenform soak: interrupted; no report", file=sys.stderr)
        return 130
    if not soak.log_path.exists():
        raise ZenformError(f"the recorder wrote no log; logs in {soak.logdir}")
    # What the soak did, as it saw it: with the log, all `analyse` reads (a post-mortem can redo it).
    (soak.logdir / "soak-record.json").write_text(json.dumps(dataclasses.asdict(rec), indent=1) + "\n")
    report = analyse(rec, soak.log_path, scenario, steps)
    report["plan"] = [dataclasses.asdict(s) for s in steps]
    report["samples"] = rec.samples
    report_path = out / f"{stem}.report.json"
    report_path.write_text(json.dumps(report, indent=2) + "\n")
    print(format_report(report))
    print(f"  report          {report_path}")
    return 0 if report["verdict"] == "pass" else 1
