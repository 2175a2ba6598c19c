"""The soak as a launcher: the router, the world, the recorder and the robots as its children, the
chaos carried out while they run, and the record of what it did and saw (`SoakRecord`)."""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from protocol.errors import ZenformError

from .plan import SAMPLE_EVERY_S, START_TIMEOUT_S, WARMUP_S, ChaosStep
from .procs import adopt_orphans, leftovers, proc_sample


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
    killed: dict[int, int] = field(default_factory=dict)  # robot -> its processes the soak's faults killed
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

    def close(self) -> None:
        """Stop what is left and close the logs (see `Children.close`)."""
        self.inner.close()


class Soak:
    """One soak: the processes, the chaos, the samples; `run` returns the record."""

    def __init__(self, args: argparse.Namespace, scenario, scenario_path: Path, steps: list[ChaosStep],
                 out_stem: Path, swarm: str) -> None:
        self.args, self.sc, self.scenario_path, self.steps = args, scenario, scenario_path, steps
        self.log_path = out_stem.with_suffix(".mcap")  # the name recorded to: split, its parts beside it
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
        self._babbled: dict[int, int] = {}  # babbler pid -> the count its BabbleReport says it sent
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
        from ..chaos import send_plan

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
            self.record.applied.append({"step": i, "kind": step.kind, "at_s": round(t, 3), "now_s": answer.now_s,
                                        "indices": list(answer.indices), "accepted": list(answer.accepted)})
            self.say(f"t = {answer.now_s:6.1f} s  {step.describe()}")
            self._register(list(answer.indices), list(step.plan))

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
    def _index(a) -> int | None:
        return a.fault

    def _restart_router(self, i: int, step: ChaosStep) -> None:
        from ..children import signal_group

        children = self.children
        self._router_down.set()
        old = children.procs["router"]
        killed = time.time()
        signal_group(old, signal.SIGKILL)
        old.wait()
        self.say(f"t = {killed - self.record.t0_wall:6.1f} s  router killed (pid {old.pid}); back in "
                 f"{step.duration_s:.1f} s")
        self.stop.wait(step.duration_s)
        try:
            new = self.launcher.start_role("router")  # its declared wait: listening again
        except ZenformError as err:
            new = children.procs["router"]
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

    def _on_announcement(self, key: str, a) -> None:
        self._queue.put(a)  # carried out off Zenoh's thread: a fault may take seconds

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
                self.record.carried_out.setdefault(str(idx), []).append(f"fault_{ev.phase}")
            self.actions.on_announcement(self.record.swarm, ev)
        except Exception as exc:  # a fault the launcher could not carry out is a finding, not a crash
            self.record.errors.append(f"carrying out fault_{ev.phase} {ev.detail}: {type(exc).__name__}: {exc}")

    # -- the launcher ---------------------------------------------------------------------------
    def log_files(self) -> list[Path]:
        """The files the recorder wrote, in order: `log_path` itself, or its split parts."""
        from ...logs.recorder import split_files

        return [self.log_path] if self.log_path.exists() else split_files(self.log_path)

    def run(self) -> SoakRecord:
        """Start everything, run the chaos, stop everything in order; the record of it all."""
        from protocol import Keys, decode_event, open_session, zenoh_config
        from protocol.bus import ZenohBus
        from protocol.control import BabbleReport, FaultAnnouncement

        from ..chaos import ProcessActions
        from ..children import free_port
        from ..faults import ChildRobots, ProcessFaults
        from ..launcher import Launcher, forking_children
        from ..topology import LEASE_MS, soak_topology
        from ..world_pipe import WorldProgress

        keys = Keys(self.record.swarm)
        adopt_orphans()  # what outlives its parent stays ours, for `leftovers` to find
        for old in self.logdir.glob("*.log") if self.logdir.exists() else ():
            old.unlink()
        inner = forking_children(self.logdir, self.logdir.parent)
        children = self.children = _TrackedChildren(inner)
        self.port = free_port()
        endpoint = f"tcp/127.0.0.1:{self.port}"
        summary_file = self.logdir / "summary.json"
        summary_file.unlink(missing_ok=True)
        launcher = Launcher(soak_topology(scenario=self.scenario_path, count=self.sc.count, endpoint=endpoint,
                                          port=self.port, swarm=keys.swarm, log_path=self.log_path,
                                          summary_file=summary_file, start_timeout_s=START_TIMEOUT_S,
                                          split_size=getattr(self.args, "split_size", None)), children)
        self.launcher = launcher
        faults = ProcessFaults(ChildRobots(children, launcher.topology.robot_argv,  # type: ignore[arg-type]
                                           launcher.topology.babble_argv))
        self.faults = faults
        self.actions = ProcessActions(keys, [], {}, faults=faults)
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        progress = None
        bus = None
        rec = self.record
        worker = threading.Thread(target=self._events_worker, name="soak-events", daemon=True)
        chaos = None
        try:
            launcher.prestart()
            launcher.start("router")
            bus = ZenohBus(open_session(zenoh_config(mode="client", connect=[endpoint], lease_ms=LEASE_MS)))
            self.actions.acks = bus.publisher(keys.fault_acks)  # what it carried out, acknowledged
            bus.subscribe_typed(keys.events, decode_event, self._on_event, lambda key, error: None)
            bus.subscribe_typed(keys.fault_announcements, FaultAnnouncement.decode, self._on_announcement,
                                lambda key, error: None)
            bus.subscribe_typed(keys.babble_reports, BabbleReport.decode,
                                lambda key, r: self._babbled.__setitem__(r.pid, r.sent), lambda key, error: None)
            prefix = keys.ns + "/alive/"
            bus.watch_liveliness(keys.alive_all, lambda key, alive: rec.liveliness.append(
                (round(time.time(), 3), key.removeprefix(prefix), alive)))
            worker.start()
            world = launcher.start("world")["world"]
            progress = WorldProgress(world, enabled=False)
            launcher.start("recorder", "robots")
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
                launcher.check(skip=("router",) if self._router_down.is_set() else ())
                for name in faults.unexpected_exits(children.procs, launcher.robots(), warned):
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
            launcher.end_world_early(progress.finished if progress else None)
        finally:
            self.stop.set()
            if chaos is not None:
                self._chaos_idle.wait(60.0)  # a router restart under way finishes first
            with self._acting, faults.lock:  # no fault is carried out any more: stop as `zenform run` does
                self._stopping = True
                rec.left_pending = [{"index": i, **f} for i, f in self.actions.pending.items()]
                rec.actions_log = list(self.actions.log)
                rec.killed = dict(self.actions.killed)
                launcher.stop({"world": lambda: self._release_world(bus, progress)})
            self._release.set()
            self._queue.put(None)
            for thread in (chaos, worker):
                if thread is not None and thread.is_alive():
                    thread.join(10.0)
        for entry in children.every:
            if entry["name"].startswith("babbler-"):
                rec.babblers.append({"slot": int(entry["name"].split("-")[1]), "pid": entry["proc"].pid,
                                     "started": entry["started"],
                                     "stopped": entry["stopped"]})
        self._babbler_counts()
        rec.leftovers = leftovers(children.every, keys.swarm)
        if summary_file.exists():
            rec.summary = json.loads(summary_file.read_text())
        recorder = children.procs.get("recorder")
        if recorder is not None and recorder.returncode not in (0, None) and not rec.interrupted:
            rec.errors.append(f"the recorder failed: {children.last_line('recorder')}")
        return rec

    def _release_world(self, bus, progress) -> None:
        """Before the world is stopped: the soak's own session closes; a world that has not
        finished ends its run early; then it is released from its pipe."""
        from ..children import signal_group

        if bus is not None:
            bus.close(timeout_s=3.0)
        if progress is not None:
            if not progress.finished.is_set():
                signal_group(self.children.procs["world"], signal.SIGTERM)
            progress.release(10.0)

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
        """Each babbler's own count, from the BabbleReport it put as it exited (by its pid)."""
        for b in self.record.babblers:
            b["published"] = self._babbled.get(b.get("pid", -1))
