"""The world process: physics, sensors, faults and the tick loop, over the bus.

Each tick: compute every robot's sensing from the truth, publish it with the
world state, collect the robots' commands (lockstep: wait for every live robot up
to a deadline; realtime: take each robot's latest), then integrate
`r' = u + g(r, t)` over the tick with the commands held. The world is the only
process that knows positions. It watches liveliness: a lost robot gets the
scenario's policy (hold or remove) and gets its slot back when it returns.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import IO

import numpy as np

from protocol import Cmd, Event, Keys, ProtocolError, WorldState, ZenformError
from protocol.bus import Bus, EventLog

from .faults import PROCESS_KINDS, Fault
from .scenario import Scenario
from .sim import Tick, WorldSim


@dataclass
class _Inbox:
    """Commands received for the tick in progress (guarded by the world's lock)."""

    tick: int = -1
    waiting: set[int] = field(default_factory=set)
    received: dict[int, tuple[float, float]] = field(default_factory=dict)
    abandoned: set[int] = field(default_factory=set)  # lost while the world waited for them


# A `zenform chaos` plan (base64 JSON in the query's parameters): a few faults take a few hundred.
MAX_FAULT_PLAN_CHARS = 64 * 1024
CMD_RING_MIN = 256  # commands waiting for the world's callback, at least (see WorldNode.__init__)


def _p99(values: list[float]) -> float | None:
    return None if not values else float(np.percentile(np.asarray(values), 99))


class WorldNode:
    """Runs one scenario to the end over the bus and returns the run summary."""

    def __init__(self, bus: Bus, keys: Keys, scenario: Scenario, *, wait_recorder: bool = False,
                 start_timeout_s: float = 60.0, progress: bool = False,
                 process_faults: tuple[IO[str], IO[str]] | None = None,
                 start_after_robots: int | None = None, start_after_s: float | None = None,
                 relays: int = 0) -> None:
        self.bus, self.keys, self.sc = bus, keys, scenario
        self.wait_recorder = wait_recorder
        self.start_timeout_s = start_timeout_s
        # Start with every robot, or with this many, or with whoever is there after this long.
        self.start_after_robots = scenario.count if start_after_robots is None else start_after_robots
        self.start_after_s = start_after_s
        # Relay mode: sensing reaches the robots from relays on their hosts (computed from
        # world/state); the world still computes it, to know whom to wait for, but sends none.
        self.relays = relays
        self.relays_alive: set[str] = set()
        self._slot_of_nonce: dict[str, tuple[int, float]] = {}  # --join: nonce -> (slot, reserved until)
        self.progress = progress
        self.process_faults = process_faults  # (to the launcher, from the launcher) or None
        self.sim = WorldSim(scenario)
        n = self.n = scenario.count
        self.alive = np.zeros(n, dtype=bool)  # liveliness as seen on the bus
        self.goal_delivered = np.zeros(n, dtype=bool)
        self.incarnation: dict[int, str] = {}  # which process holds each slot
        self.recorder_alive = False
        self.deadline_misses = 0
        self.late_commands = 0
        self.robot_rejections = 0
        self.robots_lost = 0
        self.miss_streak = np.zeros(n, dtype=np.int64)
        self.published = {"sense": 0, "goal": 0, "world_state": 0, "event": 0}
        self.command_ages_ms: list[float] = []
        self.tick_jitter_ms: list[float] = []
        # Timing for `zenform bench`: a few floats a tick, no effect on what is published.
        self.cmd_latency_ms: list[float] = []  # sense put -> its cmd received, per command for the tick in progress
        self._sense_sent_at = [0.0] * n
        self._tick_started: list[float] = []
        self.ready_unix = 0.0
        self.loop_s = 0.0
        self.loop_cpu_s = 0.0  # this process's CPU time (all threads) over the tick loop
        self._loop_cpu0 = 0.0
        self._lock = threading.Condition()
        self._inbox = _Inbox()
        self._latest_cmd: dict[int, tuple[int, tuple[float, float], float]] = {}  # rid -> tick, u, received
        self._started = False
        self._liveness_changes: list[tuple[int, bool]] = []
        self._ready: list[tuple[int, str]] = []  # (robot, incarnation) pinned since the last tick
        self._resumed: list[tuple[int, int]] = []  # (robot, tick of its first answer after a return)
        self._answered_up_to: dict[int, int] = {}  # robot -> newest tick it answered (lockstep)
        self._ignored: list[tuple[int, int]] = []  # (robot, tick): a first answer that was not applied
        self._grants: dict[int, int] = {}  # processes that took each slot so far
        self._granted: dict[tuple[int, str], str] = {}  # (robot, request nonce) -> incarnation

        self.faults: list[Fault] = list(scenario.faults)  # the plan, plus what `zenform chaos` adds
        self._chaos: list[Fault] = []  # received, not yet applied
        self.chaos_robot_faults: set[int] = set()  # indices of process faults chaos carries out itself
        self._announced_start: set[int] = set()
        self._announced_end: set[int] = set()
        self.events = EventLog(bus, keys, "world")
        self._sense_pub = [bus.publisher(keys.sense(i)) for i in range(n)]
        self._goal_pub = [bus.publisher(keys.goal(i)) for i in range(n)]
        self._state_pub = bus.publisher(keys.world_state)
        # Realtime: commands through a ring (see ZenohBus.subscribe_latest), so a flood of garbage on a
        # cmd key is shed inside Zenoh instead of queueing the real commands behind it for seconds
        # (stale commands are what breaks a realtime swarm). Lockstep examines every message: it
        # waits for its commands anyway, and its counts and its log stay exact.
        subscribe_latest = getattr(bus, "subscribe_latest", None)
        if subscribe_latest is not None and scenario.mode == "realtime":
            subscribe_latest(keys.all_cmds, self._on_cmd, max(CMD_RING_MIN, 4 * n))
        else:
            bus.subscribe(keys.all_cmds, self._on_cmd)
        bus.subscribe(keys.events, self._on_event)
        bus.serve(keys.all_goals, self._on_goal_query)
        bus.serve(f"{keys.ns}/world/faults", self._on_fault_query)
        bus.serve(keys.slots, self._on_slot_query)
        bus.serve(keys.world_scenario, self._on_scenario_query)
        bus.watch_liveliness(keys.alive_all, self._on_liveliness)
        bus.declare_token(keys.alive_world)

    # --- bus callbacks (Zenoh threads: short, never blocking) -------------------------------
    def _robot_id(self, key: str, leaf: str) -> int | None:
        rk = self.keys.robot_of(key.split("?", 1)[0])
        if rk is None or rk[1] != leaf or not 0 <= rk[0] < self.n:
            return None
        return rk[0]

    def _on_cmd(self, key: str, payload: bytes) -> None:
        rid = self._robot_id(key, "cmd")
        if rid is None:
            self.events.reject(key, "no robot with that id in this scenario")
            return
        try:
            cmd = Cmd.decode(payload)
        except ProtocolError as err:
            self.events.reject(key, err, rid)
            return
        now = time.monotonic()
        with self._lock:
            if cmd.inc != self.incarnation.get(rid):
                self.events.reject(key, f"cmd.inc: {cmd.inc!r} is not the process that holds slot {rid}", rid)
                return
            if not self.goal_delivered[rid]:
                # Back after a freeze or a partition: the process still has its goal. This answer was
                # not waited for, so it is never applied (the log says so: resim relies on it).
                self.goal_delivered[rid] = True
                self._resumed.append((rid, cmd.tick))
                self.late_commands += 1
                return
            inbox = self._inbox
            if cmd.tick > inbox.tick:
                self.events.reject(key, f"cmd.tick: {cmd.tick} is ahead of the world's tick {inbox.tick}", rid)
            elif self.sc.mode == "realtime":
                prev = self._latest_cmd.get(rid)
                if prev is None or cmd.tick > prev[0]:
                    self._latest_cmd[rid] = (cmd.tick, cmd.u, now)
                    if cmd.tick < inbox.tick:
                        self.late_commands += 1
                    else:
                        self.cmd_latency_ms.append((now - self._sense_sent_at[rid]) * 1e3)
            elif cmd.tick < inbox.tick or rid not in inbox.waiting:
                self.late_commands += 1  # an old tick or a duplicate: never applied
                if cmd.tick > self._answered_up_to.get(rid, -1):
                    # The robot's first answer for that tick, not applied (late, or for a tick the
                    # world did not wait for it): the log must say so, or resim would apply it.
                    self._answered_up_to[rid] = cmd.tick
                    self._ignored.append((rid, cmd.tick))
            else:
                self._answered_up_to[rid] = cmd.tick
                self.cmd_latency_ms.append((now - self._sense_sent_at[rid]) * 1e3)
                inbox.received[rid] = cmd.u
                inbox.waiting.discard(rid)
                if not inbox.waiting:
                    self._lock.notify_all()

    def _on_event(self, key: str, payload: bytes) -> None:
        # Robots announce what they rejected; the world totals it for the summary.
        try:
            ev = Event.decode(payload)
        except ProtocolError as err:
            self.events.reject(key, err)
            return
        if ev.kind == "rejected_message" and ev.source != "world":
            count = ev.data.get("count", 1)
            if isinstance(count, int) and not isinstance(count, bool) and 0 < count < 1 << 40:
                with self._lock:
                    self.robot_rejections += count

    def _on_goal_query(self, key: str, params: str = "") -> bytes | list[tuple[str, bytes]] | None:
        rid = self._robot_id(key, "goal")
        if rid is not None:  # a robot asking for its own goal: it is ready once answered
            nonce = dict(p.partition("=")[::2] for p in params.split(";") if p).get("nonce", "")
            with self._lock:
                inc = self._granted.get((rid, nonce))
                if inc is None:  # a new process takes the slot: grant it the next incarnation
                    inc = f"{rid}.{self._grants.get(rid, 0)}"
                    self._grants[rid] = self._grants.get(rid, 0) + 1
                    self._granted[(rid, nonce)] = inc
                    self.incarnation[rid] = inc
                    self._ready.append((rid, inc))
                self.goal_delivered[rid] = True
                return dataclasses.replace(self.sim.goals[rid], holder=inc).encode()
        if key == self.keys.all_goals:  # an observer (e.g. the monitor) asking for every goal
            return [(self.keys.goal(i), g.encode()) for i, g in enumerate(self.sim.goals)]
        return None

    def _on_slot_query(self, key: str, params: str = "") -> bytes:
        """`zenform robot --join`: the lowest slot with no live process and no pending claim.

        A claim lasts until the claimant's liveliness token appears (then the slot is taken
        while it lives) or for 10 s; asking again with the same nonce gives the same slot."""
        nonce = dict(p.partition("=")[::2] for p in params.split(";") if p).get("nonce", "")
        if not 8 <= len(nonce) <= 64 or not nonce.isalnum():
            return json.dumps({"error": "a join request needs nonce=<8-64 letters or digits>"}).encode()
        now = time.monotonic()
        with self._lock:
            for other, (slot, until) in list(self._slot_of_nonce.items()):
                if until < now and not self.alive[slot]:
                    del self._slot_of_nonce[other]  # an expired claim, never followed by a robot
            mine = self._slot_of_nonce.get(nonce)
            if mine is not None:
                return json.dumps({"slot": mine[0], "robots": self.n}).encode()
            claimed = {slot for slot, _ in self._slot_of_nonce.values()}
            free = [i for i in range(self.n) if not self.alive[i] and i not in claimed]
            if not free:
                return json.dumps({"error": f"all {self.n} slots are taken"}).encode()
            self._slot_of_nonce[nonce] = (free[0], now + 10.0)
            return json.dumps({"slot": free[0], "robots": self.n}).encode()

    def _on_scenario_query(self, key: str, params: str = "") -> bytes:
        return json.dumps(self.sc.to_dict(), sort_keys=True).encode()

    def _on_fault_query(self, key: str, params: str) -> bytes | None:
        """`zenform chaos`: faults for a running swarm, times relative to now (sim time)."""
        from .faults import parse_fault
        from .toml_reader import ScenarioError
        from .toml_reader import Table as _Table

        if len(params) > MAX_FAULT_PLAN_CHARS:  # checked before any decoding, as every payload is
            self.events.reject(key, f"fault plan of {len(params)} characters exceeds {MAX_FAULT_PLAN_CHARS}")
            return json.dumps({"error": f"plan longer than {MAX_FAULT_PLAN_CHARS} characters"}).encode()
        fields = dict(p.partition("=")[::2] for p in params.split(";") if p)
        now = self.events.sim_time_ns * 1e-9
        try:
            plan = json.loads(base64.urlsafe_b64decode(fields.get("plan", "") + "=="))
            if not isinstance(plan, list):
                raise ValueError("expected a list of faults")
            faults = []
            for i, raw in enumerate(plan):
                if not isinstance(raw, dict):
                    raise ValueError(f"fault {i} is not a table")
                raw = dict(raw)
                raw["start_s"] = now + float(raw.get("start_s", 0.0))
                if raw.get("end_s") is not None:
                    raw["end_s"] = now + float(raw["end_s"])
                faults.append(parse_fault(_Table(raw, f"chaos[{i}]", "chaos"), self.n, self.sc.duration_s))
        except (ScenarioError, ValueError, TypeError, ArithmeticError, RecursionError) as err:
            # ArithmeticError: float() of a huge JSON integer; RecursionError: JSON nested too deep.
            self.events.reject(key, f"fault plan refused: {err}")
            return json.dumps({"error": str(err).replace("chaos: ", "", 1)}).encode()
        from .faults import LINK_KINDS, SENSOR_KINDS

        if self.relays and any(f.kind in SENSOR_KINDS or (f.kind in LINK_KINDS and f.link == "sense")
                               for f in faults):
            return json.dumps({"error": "sensing relays compute sensing from the scenario's faults only: "
                                        "sensor and sense-link faults cannot be added to a running relay run"}).encode()
        with self._lock:
            first = len(self.faults) + len(self._chaos)
            self._chaos.extend(faults)
        return json.dumps({"accepted": [f.describe() for f in faults], "now_s": now,
                           "indices": list(range(first, first + len(faults)))}).encode()

    def _add_fault(self, f: Fault) -> None:
        from .faults import LINK_KINDS, SENSOR_KINDS

        self.faults.append(f)
        sim = self.sim
        if f.kind in SENSOR_KINDS:
            sim.sensor_faults.append(f)
        elif f.kind == "partition":
            sim.partitions.append(f)
        elif f.kind in LINK_KINDS:
            (sim.sense_link if f.link == "sense" else sim.cmd_link).faults.append(f)
        elif f.kind in PROCESS_KINDS:
            self.chaos_robot_faults.add(len(self.faults) - 1)

    def _on_liveliness(self, key: str, alive: bool) -> None:
        if key == self.keys.alive_recorder:
            self.recorder_alive = alive
            return
        relay_prefix = self.keys.alive_relay("")
        if key.startswith(relay_prefix):
            with self._lock:
                (self.relays_alive.add if alive else self.relays_alive.discard)(key[len(relay_prefix):])
            return
        rid = self._robot_id(key, "alive")
        if rid is None:
            return
        with self._lock:
            if bool(self.alive[rid]) == alive:
                return
            self.alive[rid] = alive
            if not alive:
                self.goal_delivered[rid] = False
                for nonce, (slot, _) in list(self._slot_of_nonce.items()):
                    if slot == rid:  # a joined robot's slot is free again once its process is gone
                        del self._slot_of_nonce[nonce]
                if rid in self._inbox.waiting:
                    self._inbox.abandoned.add(rid)
                self._inbox.waiting.discard(rid)
                self._latest_cmd.pop(rid, None)
                if not self._inbox.waiting:
                    self._lock.notify_all()
            if self._started:
                self._liveness_changes.append((rid, alive))

    # --- the run ---------------------------------------------------------------------------
    def wait_for_swarm(self, stop: threading.Event) -> None:
        """Until the robots the start needs are up (with their goals), and the recorder and
        relays if asked for. Robots that come later join the running world like a restart."""
        t0 = time.monotonic()
        deadline = t0 + self.start_timeout_s
        while not stop.is_set():
            ready = self.alive & self.goal_delivered
            count = int(ready.sum())
            enough = count >= self.start_after_robots or (
                self.start_after_s is not None and time.monotonic() - t0 >= self.start_after_s and count > 0)
            others = (self.recorder_alive or not self.wait_recorder) and len(self.relays_alive) >= self.relays
            if enough and others:
                return
            if time.monotonic() > deadline:
                missing = [i for i in range(self.n) if not ready[i]]
                shown = ", ".join(map(str, missing[:10])) + (" …" if len(missing) > 10 else "")
                if not enough:
                    what = f"robots {shown} did not come up"
                elif not (self.recorder_alive or not self.wait_recorder):
                    what = "the recorder did not come up"
                else:
                    what = f"{len(self.relays_alive)} of {self.relays} sensing relays came up"
                raise ZenformError(f"{what} within {self.start_timeout_s:g} s")
            stop.wait(0.02)

    def _effective_alive(self, t_s: float) -> np.ndarray:
        """Robots that command their bodies: alive on the bus and not cut off."""
        with self._lock:
            alive = self.alive.copy()
        return alive & ~self.sim.partitioned(t_s)

    def _fault_windows(self, k: int, t_s: float, dt: float) -> None:
        """Announce each fault's start and end at its tick; hand process faults to the launcher."""
        with self._lock:
            pending, self._chaos = self._chaos, []
        for f in pending:
            self._add_fault(f)
        for idx, f in enumerate(self.faults):
            # Each start and end is announced once, at the first tick at or after its time.
            for phase, at, announced in (("start", f.start_s, self._announced_start),
                                         ("end", f.end_s, self._announced_end)):
                if at is None or idx in announced or at > t_s:
                    continue
                announced.add(idx)
                self.events.emit(f"fault_{phase}", None, f.describe(), fault=idx, fault_kind=f.kind,
                                 robots=list(f.robots))
                if f.kind in PROCESS_KINDS:
                    self._process_fault(idx, f, phase)

    def _process_fault(self, idx: int, f: Fault, phase: str) -> None:
        if idx in self.chaos_robot_faults:
            return  # `zenform chaos` acts on the processes itself when it sees the fault_start event
        if self.process_faults is None:
            self.events.emit("fault_skipped", None, f"{f.kind} needs a launcher (zenform run or zenform chaos) "
                             "to act on processes", fault=idx)
            return
        out, inp = self.process_faults
        out.write(json.dumps({"process_fault": {"index": idx, "phase": phase, **f.plain()}}) + "\n")
        out.flush()
        inp.readline()  # the launcher answers once it has acted: the fault lands at this tick
        # Let its effect reach the bus before the next tick, so it lands at this tick in sim time too.
        if f.kind == "kill":
            self._wait(lambda: not any(self.alive[r] for r in f.robots), 5.0)
        elif f.kind == "restart":
            self._wait(lambda: all(self.alive[r] and self.goal_delivered[r] for r in f.robots),
                       self.start_timeout_s)

    def _wait(self, condition, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition() and time.monotonic() < deadline:
            time.sleep(0.005)

    def _handle_liveness(self, t_s: float) -> None:
        with self._lock:
            changes, self._liveness_changes = self._liveness_changes, []
            ready, self._ready = self._ready, []
            resumed, self._resumed = self._resumed, []
        for rid, tick in resumed:
            self.events.emit("robot_resumed", rid, f"robot {rid} answers again (from tick {tick})", tick=tick,
                             robots=[rid])
        for rid, inc in ready:  # the log says which process holds each slot (resim applies only those)
            self.events.emit("robot_ready", rid, f"robot {rid} is process {inc}", inc=inc)
        for rid, alive in changes:
            if alive:  # a robot that froze or was cut off keeps its goal; re-send it all the same
                self._goal_pub[rid].put(self.sim.goals[rid].encode())
                self.published["goal"] += 1
            if not alive:
                self.robots_lost += 1
            self.events.emit("robot_alive" if alive else "robot_lost", rid,
                             f"robot {rid} {'is back' if alive else 'lost (liveliness token gone)'}"
                             f" at t = {t_s:.2f} s", policy=self.sc.robots.lost_policy)

    def _resend_goals(self, robots: list[int]) -> None:
        for i in robots:
            self._goal_pub[i].put(self.sim.goals[i].encode())
            self.published["goal"] += 1
        if robots:
            self.events.emit("goals_changed", None, f"goals re-sent to robots {robots}", robots=robots,
                             present=[int(i) for i in np.flatnonzero(self.sim.present)])

    def run(self, stop: threading.Event) -> dict:
        sc, sim = self.sc, self.sim
        self.wait_for_swarm(stop)
        self.ready_unix = time.time()
        wall0 = time.monotonic()
        self._started = True
        for i, goal in enumerate(sim.goals):
            self._goal_pub[i].put(goal.encode())
            self.published["goal"] += 1
        self.events.emit("run_start", None, f"scenario {sc.name}: {self.n} robots, {sc.ticks} ticks",
                         scenario_json=json.dumps(sc.to_dict(), sort_keys=True))
        last_progress = 0.0
        k = 0
        prev_effective = np.ones(self.n, dtype=bool)
        for k in range(sc.ticks + 1):
            t_s = k / sc.tick_hz
            due = wall0 + t_s
            if sc.mode == "realtime":
                time.sleep(max(0.0, due - time.monotonic()))
                self.tick_jitter_ms.append((time.monotonic() - due) * 1e3)
            if not self._tick_started:
                self._loop_cpu0 = time.process_time()
            self._tick_started.append(time.monotonic())
            self.events.sim_time_ns = round(k * 1e9 / sc.tick_hz)
            self._fault_windows(k, t_s, sc.dt_s)
            self._handle_liveness(t_s)
            effective = self._effective_alive(t_s)
            for rid in np.flatnonzero(effective != prev_effective):
                if self.sim.partitioned(t_s)[rid] or self.sim.partitioned(t_s - sc.dt_s)[rid]:
                    self.events.emit("robot_alive" if effective[rid] else "robot_lost", int(rid),
                                     f"robot {rid} {'reconnected' if effective[rid] else 'partitioned'}",
                                     reason="partition")
            prev_effective = effective
            self._resend_goals(sim.set_alive(effective))
            tick = sim.observe(k)
            if tick.order_broken_now:
                self.events.emit("order_violation", None, f"ring order broken at t = {tick.t_s:.2f} s")
            for kind, detail, data in tick.monitor_events:
                self.events.emit(kind, None, f"{detail} at t = {tick.t_s:.2f} s", **data)
            last = k == sc.ticks or stop.is_set()
            # The inbox opens for tick k before anything of tick k leaves: a relay answers the
            # state itself, so a command may come back before the sensing below is even sent.
            deliveries, expected = ([], set()) if last else self._open_tick(tick)
            self._state_pub.put(WorldState(k, tick.t_ns, sim.pos, tick.vel, sim.alive,
                                           (*tick.target_pos.tolist(), *tick.target_vel.tolist()),
                                           sim.present).encode())
            self.published["world_state"] += 1
            if last:
                break
            self._publish_sensing(deliveries)
            if sc.mode == "realtime":
                received = self._take_latest(tick, effective)
            else:
                received = self._collect(k, expected, stop)
            sim.apply_commands(tick, received)
            sim.advance(tick)
            now = time.monotonic()
            if self.progress and now - last_progress > 0.2:
                last_progress = now
                print(json.dumps({"tick": k, "ticks": sc.ticks, "sim_time_s": tick.t_s,
                                  "wall_s": now - wall0}), flush=True)
        self.loop_s = time.monotonic() - self._tick_started[0] if self._tick_started else 0.0
        self.loop_cpu_s = time.process_time() - self._loop_cpu0 if self._tick_started else 0.0
        time.sleep(0.6)  # robots announce suppressed rejections every 0.5 s: take the last ones in
        self.events.flush_rejections()
        summary = self.summary(k, time.monotonic() - wall0)
        self.events.emit("run_end", None, f"{k} ticks", summary=summary,
                         published={**self.published, "event": self.events.published + 1})
        return summary

    def _open_tick(self, tick: Tick) -> tuple[list[list[bytes]], set[int]]:
        """Tick k's sensing payloads, and the inbox that waits for the commands they ask for."""
        deliveries = self.sim.sense_payloads(tick)
        with self._lock:
            expected = {i for i, d in enumerate(deliveries) if d and self.goal_delivered[i]}
            self._inbox = _Inbox(tick.k, set(expected))
        return deliveries, expected

    def _publish_sensing(self, deliveries: list[list[bytes]]) -> None:
        if self.relays:
            return  # the relays send it, computed from the world state just published
        sent_at, clock = self._sense_sent_at, time.monotonic
        for i, delivered in enumerate(deliveries):
            for payload in delivered:
                sent_at[i] = clock()
                self._sense_pub[i].put(payload)
                self.published["sense"] += 1

    def _take_latest(self, tick: Tick, effective: np.ndarray) -> dict[int, tuple[float, float]]:
        """Realtime: each live robot's newest command; one older than two ticks is a miss."""
        now = time.monotonic()
        received = {}
        missed = []
        with self._lock:
            latest = dict(self._latest_cmd)
        for rid in np.flatnonzero(effective):
            entry = latest.get(int(rid))
            if entry is None:
                continue
            cmd_tick, u, at = entry
            self.command_ages_ms.append((now - at) * 1e3)
            received[int(rid)] = u
            if tick.k - cmd_tick > 2:
                missed.append(int(rid))
        if missed:
            self.deadline_misses += len(missed)
            self.events.emit("deadline_miss", missed[0] if len(missed) == 1 else None,
                             f"robots {missed}: latest command older than two ticks at tick {tick.k}",
                             tick=tick.k, robots=missed, count=len(missed))
        return received

    def _collect(self, k: int, expected: set[int], stop: threading.Event) -> dict[int, tuple[float, float]]:
        deadline = time.monotonic() + self.sc.deadline_ms / 1000.0
        with self._lock:
            inbox = self._inbox
            while inbox.waiting and not stop.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._lock.wait(min(left, 0.1))
            missed = sorted(inbox.waiting)
            abandoned = sorted(inbox.abandoned)
            received = dict(inbox.received)
            inbox.waiting = set()
        with self._lock:
            ignored, self._ignored = self._ignored, []
        if ignored:
            self.events.emit("commands_ignored", None, f"{len(ignored)} answers came too late to be applied",
                             commands=[[r, t] for r, t in ignored])
        if abandoned:  # their late answers are never applied: the log says so (resim relies on it)
            self.events.emit("tick_abandoned", None, f"robots {abandoned} lost while tick {k} waited for them",
                             tick=k, robots=abandoned)
        for rid in received:
            self.miss_streak[rid] = 0
        if missed:
            self.deadline_misses += len(missed)
            for rid in missed:
                self.miss_streak[rid] += 1
            self.events.emit("deadline_miss", missed[0] if len(missed) == 1 else None,
                             f"robots {missed} missed tick {k}; they keep their last command",
                             tick=k, robots=missed, count=len(missed),
                             streaks=[int(self.miss_streak[r]) for r in missed])
        return received

    def summary(self, ticks: int, wall_s: float) -> dict:
        m = self.sim.metrics.summary()
        mon = self.sim.monitors
        out = {
            "scenario": self.sc.name, "robots": self.n, "ticks": ticks,
            "sim_time_s": ticks / self.sc.tick_hz,
            "radial_error_max_m": m["radial_error_max_m"], "spacing_error_max_rad": m["spacing_error_max_rad"],
            "min_pair_distance_m": m["min_pair_distance_m"],
            "initial_min_pair_distance_m": m["initial_min_pair_distance_m"],
            "order_violations": m["order_violations"], "convergence_time_s": m["convergence_time_s"],
            "deadline_misses": self.deadline_misses,
            "rejected_messages": self.events.rejected + self.robot_rejections,
            "wall_time_s": round(wall_s, 3), "log_path": None,
            "late_commands": self.late_commands,
            "command_age_p99_ms": _p99(self.command_ages_ms),
            "tick_jitter_p99_ms": _p99(self.tick_jitter_ms),
            "safety_violations": mon.safety_violations,
            "divergence_events": mon.divergence_events,
            "robots_lost": self.robots_lost,
            "faults": len(self.faults),
        }
        return out


    def timing(self) -> dict:
        """Wall-clock figures of the run for `zenform bench` (not part of the summary: not reproducible)."""
        starts = np.asarray(self._tick_started)
        rounds_ms = np.diff(starts)[5:] * 1e3 if starts.size > 6 else np.diff(starts) * 1e3
        lat = np.asarray(self.cmd_latency_ms)

        def pct(a: np.ndarray, q: float) -> float | None:
            return None if a.size == 0 else float(np.percentile(a, q))

        ticks = max(0, len(self._tick_started) - 1)  # the last one only observes
        return {"mode": self.sc.mode, "robots": self.n, "tick_hz": self.sc.tick_hz, "ticks": ticks,
                "ready_unix": self.ready_unix, "loop_s": self.loop_s, "loop_cpu_s": self.loop_cpu_s,
                "rounds_per_s": ticks / self.loop_s if self.loop_s > 0 else None,
                "round_p50_ms": pct(rounds_ms, 50), "round_p99_ms": pct(rounds_ms, 99),
                "cmd_latency_p50_ms": pct(lat, 50), "cmd_latency_p99_ms": pct(lat, 99),
                "commands": int(lat.size), "late_commands": self.late_commands,
                "deadline_misses": self.deadline_misses,
                "tick_jitter_p99_ms": _p99(self.tick_jitter_ms)}


def stdio_process_faults() -> tuple[IO[str], IO[str]]:
    """The launcher's channel for process faults: instructions on stdout, acknowledgements on stdin."""
    return sys.stdout, sys.stdin
