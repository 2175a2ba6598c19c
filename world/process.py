"""The world process: physics, sensors and the tick loop, over the bus.

Each tick: compute every robot's sensing from the truth, publish it with the
world state, collect the robots' commands (lockstep: wait for all live robots up to
a deadline; realtime: take the latest), then integrate `r' = u + g(r, t)` over the
tick with the commands held. The world is the only process that knows positions.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from protocol import Cmd, Event, Keys, ProtocolError, WorldState, ZenformError
from protocol.bus import Bus, EventLog

from .scenario import Scenario
from .sim import Tick, WorldSim

SUMMARY_KEYS = (
    "scenario", "robots", "ticks", "sim_time_s", "radial_error_max_m", "spacing_error_max_rad",
    "min_pair_distance_m", "initial_min_pair_distance_m", "order_violations", "convergence_time_s",
    "deadline_misses", "rejected_messages", "wall_time_s", "log_path",
)


@dataclass
class _Inbox:
    """Commands received for the tick in progress (guarded by the world's lock)."""

    tick: int = -1
    waiting: set[int] = field(default_factory=set)
    received: dict[int, tuple[float, float]] = field(default_factory=dict)


class WorldNode:
    """Runs one scenario to the end over the bus and returns the run summary."""

    def __init__(self, bus: Bus, keys: Keys, scenario: Scenario, *, wait_recorder: bool = False,
                 start_timeout_s: float = 60.0, progress: bool = False) -> None:
        self.bus, self.keys, self.sc = bus, keys, scenario
        self.wait_recorder = wait_recorder
        self.start_timeout_s = start_timeout_s
        self.progress = progress
        self.sim = WorldSim(scenario)
        n = self.n = scenario.count
        self.goals = self.sim.goals
        self.alive = np.zeros(n, dtype=bool)  # liveliness as seen on the bus
        self.goal_delivered = np.zeros(n, dtype=bool)
        self.recorder_alive = False
        self.deadline_misses = 0
        self.late_commands = 0
        self.robot_rejections = 0
        self.miss_streak = np.zeros(n, dtype=np.int64)
        self.published = {"sense": 0, "goal": 0, "world_state": 0, "event": 0}
        self._lock = threading.Condition()
        self._inbox = _Inbox()
        self._latest_cmd: dict[int, tuple[float, float]] = {}
        self._started = False

        self.events = EventLog(bus, keys, "world")
        self._sense_pub = [bus.publisher(keys.sense(i)) for i in range(n)]
        self._goal_pub = [bus.publisher(keys.goal(i)) for i in range(n)]
        self._state_pub = bus.publisher(keys.world_state)
        bus.subscribe(keys.all_cmds, self._on_cmd)
        bus.subscribe(keys.events, self._on_event)
        bus.serve(keys.all_goals, self._on_goal_query)
        bus.watch_liveliness(keys.alive_all, self._on_liveliness)
        bus.declare_token(keys.alive_world)

    # --- bus callbacks (Zenoh threads: short, never blocking) -------------------------------
    def _robot_id(self, key: str, leaf: str) -> int | None:
        rk = self.keys.robot_of(key)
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
        with self._lock:
            inbox = self._inbox
            if self.sc.mode == "realtime":
                self._latest_cmd[rid] = cmd.u
                return
            if cmd.tick > inbox.tick:
                self.events.reject(key, f"cmd.tick: {cmd.tick} is ahead of the world's tick {inbox.tick}", rid)
            elif cmd.tick < inbox.tick or rid not in inbox.waiting:
                self.late_commands += 1  # an old tick or a duplicate: never applied
            else:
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

    def _on_goal_query(self, key: str) -> bytes | list[tuple[str, bytes]] | None:
        rid = self._robot_id(key, "goal")
        if rid is not None:  # a robot asking for its own goal: it is ready once answered
            self.goal_delivered[rid] = True
            return self.goals[rid].encode()
        if key == self.keys.all_goals:  # an observer (e.g. the monitor) asking for every goal
            return [(self.keys.goal(i), g.encode()) for i, g in enumerate(self.goals)]
        return None

    def _on_liveliness(self, key: str, alive: bool) -> None:
        if key == self.keys.alive_recorder:
            self.recorder_alive = alive
            return
        rid = self._robot_id(key, "alive")
        if rid is None:
            return
        with self._lock:
            was = bool(self.alive[rid])
            self.alive[rid] = alive
            if not alive:
                self.goal_delivered[rid] = False
                self._inbox.waiting.discard(rid)
                if not self._inbox.waiting:
                    self._lock.notify_all()
        if self._started and was != alive:
            self.events.emit("robot_alive" if alive else "robot_lost", rid,
                             f"robot {rid} {'is alive' if alive else 'lost (liveliness token gone)'}")

    # --- the run ---------------------------------------------------------------------------
    def wait_for_swarm(self, stop: threading.Event) -> None:
        deadline = time.monotonic() + self.start_timeout_s
        while not stop.is_set():
            ready = self.alive & self.goal_delivered
            if ready.all() and (self.recorder_alive or not self.wait_recorder):
                return
            if time.monotonic() > deadline:
                missing = [i for i in range(self.n) if not ready[i]]
                shown = ", ".join(map(str, missing[:10])) + (" …" if len(missing) > 10 else "")
                what = f"robots {shown} did not come up" if missing else "the recorder did not come up"
                raise ZenformError(f"{what} within {self.start_timeout_s:g} s")
            stop.wait(0.02)

    def run(self, stop: threading.Event) -> dict:
        sc, sim = self.sc, self.sim
        self.wait_for_swarm(stop)
        wall0 = time.monotonic()
        self._started = True
        for i, goal in enumerate(self.goals):
            self._goal_pub[i].put(goal.encode())
            self.published["goal"] += 1
        self.events.emit("run_start", None, f"scenario {sc.name}: {self.n} robots, {sc.ticks} ticks",
                         scenario_json=json.dumps(sc.to_dict(), sort_keys=True))
        rt_next = time.monotonic()
        last_progress = 0.0
        k = 0
        for k in range(sc.ticks + 1):
            with self._lock:
                sim.alive = self.alive.copy()
            tick = sim.observe(k)
            self.events.sim_time_ns = tick.t_ns
            if tick.order_broken_now:
                self.events.emit("order_violation", None, f"ring order broken at t = {tick.t_s:.2f} s")
            self._state_pub.put(WorldState(k, tick.t_ns, sim.pos, tick.vel, sim.alive,
                                           (*tick.target_pos.tolist(), *tick.target_vel.tolist()),
                                           sim.present).encode())
            self.published["world_state"] += 1
            if k == sc.ticks or stop.is_set():
                break
            self._publish_sensing(tick)
            if sc.mode == "realtime":
                rt_next += sc.dt_s
                time.sleep(max(0.0, rt_next - time.monotonic()))
                with self._lock:
                    for rid, u in self._latest_cmd.items():
                        sim.u[rid] = u
            else:
                self._collect(k, stop)
            sim.advance(tick)
            now = time.monotonic()
            if self.progress and now - last_progress > 0.2:
                last_progress = now
                print(json.dumps({"tick": k, "ticks": sc.ticks, "sim_time_s": tick.t_s,
                                  "wall_s": now - wall0}), flush=True)
        time.sleep(0.6)  # robots announce suppressed rejections every 0.5 s: take the last ones in
        self.events.flush_rejections()
        summary = self.summary(k, time.monotonic() - wall0)
        self.events.emit("run_end", None, f"{k} ticks", summary=summary,
                         published={**self.published, "event": self.events.published + 1})
        return summary

    def _publish_sensing(self, tick: Tick) -> None:
        senses = self.sim.senses(tick)
        with self._lock:
            self._inbox = _Inbox(tick.k, {i for i, s in enumerate(senses) if s is not None})
        for i, sense in enumerate(senses):
            if sense is not None:
                self._sense_pub[i].put(sense.encode())
                self.published["sense"] += 1

    def _collect(self, k: int, stop: threading.Event) -> None:
        deadline = time.monotonic() + self.sc.deadline_ms / 1000.0
        with self._lock:
            inbox = self._inbox
            while inbox.waiting and not stop.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._lock.wait(min(left, 0.1))
            missed = sorted(inbox.waiting)
            for rid, u in inbox.received.items():
                self.sim.u[rid] = u
                self.miss_streak[rid] = 0
            inbox.waiting = set()
        if missed:
            self.deadline_misses += len(missed)
            for rid in missed:
                self.miss_streak[rid] += 1
            self.events.emit("deadline_miss", missed[0] if len(missed) == 1 else None,
                             f"robots {missed} missed tick {k}; they keep their last command",
                             tick=k, robots=missed, count=len(missed),
                             streaks=[int(self.miss_streak[r]) for r in missed])

    def summary(self, ticks: int, wall_s: float) -> dict:
        m = self.sim.metrics.summary()
        return {
            "scenario": self.sc.name, "robots": self.n, "ticks": ticks,
            "sim_time_s": ticks / self.sc.tick_hz,
            "radial_error_max_m": m["radial_error_max_m"], "spacing_error_max_rad": m["spacing_error_max_rad"],
            "min_pair_distance_m": m["min_pair_distance_m"],
            "initial_min_pair_distance_m": m["initial_min_pair_distance_m"],
            "order_violations": m["order_violations"], "convergence_time_s": m["convergence_time_s"],
            "deadline_misses": self.deadline_misses,
            "rejected_messages": self.events.rejected + self.robot_rejections,
            "wall_time_s": round(wall_s, 3), "log_path": None,
        }
