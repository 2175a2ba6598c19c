"""The world process: the wiring of the world over the bus, and its tick loop.

Each tick (`WorldSim.step`, the one order every driver uses): who commands a body, what
the world looks like, then the exchange with the robots: the world state and every
robot's sensing out, the commands back (lockstep: every live robot's answer for this
tick, up to a deadline; realtime: each robot's latest), then the integration of
`r' = u + g(r, t)` over the tick with the commands held. The world is the only process
that knows positions.

What the world keeps is in modules of its own: the slots and their holders
(`world.node.slots`), the command inbox (`world.node.inbox`), the fault schedule
(`world.node.schedule`), the counters and the summary (`world.node.run_summary`). This module holds
the bus callbacks (Zenoh threads: short, never blocking) and the loop.
"""

from __future__ import annotations

import dataclasses
import functools
import gc
import json
import sys
import threading
import time

import numpy as np

from protocol import Cmd, Event, Keys, ProtocolError, WorldState, ZenformError
from protocol.bus import Answer, Bus, ErrorReply, EventLog
from protocol.control import (
    FaultAck,
    FaultAnnouncement,
    FaultPlan,
    FaultPlanAccepted,
    GoalRefusal,
    Refusal,
    SensingRequest,
    SlotRequest,
)
from protocol.events import EventKind as K
from world.model.commands import CommandBuffer
from world.model.resume_point import ResumePoint
from world.model.sim import Commands, Tick, WorldSim
from world.scenario.faultplan import PROCESS_KINDS, Fault
from world.scenario.specs import Scenario

from .clock import REAL_CLOCK, Clock
from .inbox import LatestInbox, LockstepInbox, Outcome
from .relay import SensingLedger
from .run_summary import RunCounters, run_summary, run_timing
from .schedule import FaultSchedule, PlanRefused
from .slots import Slots, query_params

CMD_RING_MIN = 256  # commands waiting for the world's callback, at least (realtime; see WorldNode)
# After the last tick, what robots may still say before the summary (see WorldNode._end_pause):
# a robot announces the rejections its event budget held back every 0.5 s.
END_PAUSE_S = 0.6
# A process fault is carried out where its robots live (by supervisors, `zenform run`, the robots
# themselves or chaos), each acknowledging it on <ns>/world/acks: robots nobody acknowledges within
# this many wall seconds are announced as unhandled.
UNHANDLED_AFTER_S = 3.0
# A relay up under a host's name that has not claimed that host's ready robots yet holds the first
# tick this long at most (then the world senses them until it does; see WorldNode._unclaimed).
RELAY_CLAIM_WAIT_S = 5.0


class WorldNode:
    """Runs one scenario to the end over the bus and returns the run summary."""

    def __init__(self, bus: Bus, keys: Keys, scenario: Scenario, *, wait_recorder: bool = False,
                 start_timeout_s: float = 60.0, progress: bool = False,
                 wait_process_faults: bool = False,
                 start_after_robots: int | None = None, start_after_s: float | None = None,
                 relays: int | None = None, resume: ResumePoint | None = None,
                 clock: Clock = REAL_CLOCK) -> None:
        self.bus, self.keys, self.sc = bus, keys, scenario
        self.clock = clock  # where the loop reads the time, sleeps and waits (world.node.clock)
        n = self.n = scenario.count
        if resume is not None and start_after_robots is None:
            start_after_robots = int(np.count_nonzero(resume.alive))  # those alive when the world died
        self.wait_recorder = wait_recorder
        self.start_timeout_s = start_timeout_s
        # Start with every robot, or with this many, or with whoever is there after this long.
        self.start_after_robots = n if start_after_robots is None else start_after_robots
        self.start_after_s = start_after_s
        # Relay mode (`relays` not None): relays on the robots' hosts take over robots' sensing
        # (computed from world/state), each from a tick the world names (`on_sensing_query`); the
        # world still computes every robot's, to know whom to wait for, and sends the others'.
        # It waits for `relays` relays before the first tick.
        self.relays = relays
        self.relays_alive: set[str] = set()
        self.robot_hosts: dict[int, str] = {}  # robot -> the host its token names (what a relay learns)
        self.recorder_alive = False
        self.progress = progress
        # The scenario's process faults hold the tick until acknowledged (a launcher that owns every robot:
        # `zenform run`), so each lands at its tick; otherwise (and for chaos's) the run goes on meanwhile.
        self.wait_process_faults = wait_process_faults
        self.sim = WorldSim(scenario, resume)  # a resumed world starts at the crashed one's last state
        self.sensing = SensingLedger(n, self.sim.first_tick)  # which relay senses which robot, from when
        self.counters = RunCounters()
        self.miss_streak = np.zeros(n, dtype=np.int64)

        self._lock = threading.Condition()  # guards the slots, the inbox and what callbacks count
        self.slots = Slots(n)
        if resume is not None:
            self.slots.restore(resume.holders)
        self.inbox: LockstepInbox | LatestInbox = (
            LatestInbox(self._lock) if scenario.mode == "realtime" else LockstepInbox(self._lock, n))
        self.schedule = FaultSchedule(scenario.faults, n, scenario.duration_s, relays=relays is not None)
        self._started = False
        self._liveness_changes: list[tuple[int, bool]] = []
        self._resumed: list[tuple[int, int]] = []  # (robot, tick of its first answer after a return)
        self._sense_sent_at = [0.0] * n
        self._cmd_key_ids = {keys.cmd(i): i for i in range(n)}  # the hot path parses no key it knows
        # (fault, phase) -> (wall deadline, the announcement, robots nobody has acknowledged it for yet):
        # also what a late joiner's query on the announcements key is answered with (its history).
        self._unconfirmed: dict[tuple[int, str], tuple[float, FaultAnnouncement, set[int]]] = {}

        self.events = EventLog(bus, keys, "world")
        self._sense_pub = [bus.publisher(keys.sense(i)) for i in range(n)]
        self._goal_pub = [bus.publisher(keys.goal(i)) for i in range(n)]
        self._state_pub = bus.publisher(keys.world_state)
        self._announce_pub = bus.publisher(keys.fault_announcements)
        # Realtime: commands through a ring (see ZenohBus.subscribe_latest), so a flood of garbage on a
        # cmd key is shed inside Zenoh instead of queueing the real commands behind it for seconds
        # (stale commands are what breaks a realtime swarm). Lockstep examines every message: it
        # waits for its commands anyway, and its counts and its log stay exact.
        if scenario.mode == "realtime":
            bus.subscribe_latest(keys.all_cmds, self.on_cmd, max(CMD_RING_MIN, 4 * n))
        else:
            bus.subscribe(keys.all_cmds, self.on_cmd)
        bus.subscribe(keys.events, self.on_event)
        bus.subscribe_typed(keys.fault_acks, FaultAck.decode, self.on_fault_ack,
                            lambda key, err: self.events.reject(key, err))
        bus.serve(keys.fault_announcements, self.on_announcements_query)
        bus.serve(keys.all_goals, self.on_goal_query)
        bus.serve(keys.world_faults, self.on_fault_query, with_payload=True)
        bus.serve(keys.slots, self.on_slot_query, with_payload=True)
        bus.serve(keys.world_scenario, self.on_scenario_query)
        bus.serve(keys.world_sensing, self.on_sensing_query, with_payload=True)
        bus.watch_liveliness(keys.alive_all, self.on_liveliness)
        bus.declare_token(keys.alive_world)

    @property
    def faults(self) -> list[Fault]:
        """The run's faults: the scenario's, then those `zenform chaos` added."""
        return self.schedule.faults

    # --- bus callbacks (Zenoh threads: short, never blocking) -------------------------------
    def _robot_id(self, key: str, leaf: str) -> int | None:
        rk = self.keys.robot_of(key.split("?", 1)[0])
        if rk is None or rk[1] != leaf or not 0 <= rk[0] < self.n:
            return None
        return rk[0]

    def on_cmd(self, key: str, payload: bytes) -> None:
        """A robot's command: validated, checked against the slot's holder, then offered to the inbox."""
        rid = self._cmd_key_ids.get(key)
        if rid is None:
            rid = self._robot_id(key, "cmd")
            if rid is None:
                self.events.reject(key, "no robot with that id in this scenario")
                return
        try:
            cmd = Cmd.decode(payload)
        except ProtocolError as err:
            self.events.reject(key, err, rid)
            return
        now = self.clock.monotonic()
        latency_ms = (now - self._sense_sent_at[rid]) * 1e3
        with self._lock:
            if cmd.inc != self.slots.incarnation.get(rid):
                self.events.reject(key, f"cmd.inc: {cmd.inc!r} is not the process that holds slot {rid}", rid)
                return
            if self.slots.resumed(rid):
                # Back after a freeze or a partition: the process still has its goal. This answer was
                # not waited for, so it is never applied (the log says so: resim relies on it).
                self._resumed.append((rid, cmd.tick))
                self.counters.late_commands += 1
                return
            inbox = self.inbox
            if isinstance(inbox, LatestInbox):
                outcome = inbox.offer(rid, cmd.tick, cmd.u, latency_ms, now)
            else:
                outcome = inbox.offer(rid, cmd.tick, cmd.u, latency_ms)
            if outcome in (Outcome.LATE, Outcome.LATE_FIRST):
                self.counters.late_commands += 1
            tick = inbox.tick
        if outcome is Outcome.AHEAD:
            self.events.reject(key, f"cmd.tick: {cmd.tick} is ahead of the world's tick {tick}", rid)

    def on_event(self, key: str, payload: bytes) -> None:
        """Robots announce what they rejected; the world totals it for the summary."""
        try:
            ev = Event.decode(payload)
        except ProtocolError as err:
            self.events.reject(key, err)
            return
        if ev.kind == K.REJECTED_MESSAGE and ev.source != "world":
            count = ev.data.get("count", 1)
            if isinstance(count, int) and not isinstance(count, bool) and 0 < count < 1 << 40:
                with self._lock:
                    self.counters.robot_rejections += count
        # The recorder can no longer write (disk full, log directory gone, read-only): the scenario's
        # recorder.on_failure says whether the run goes on or ends at the next tick, as if stopped.
        if ev.kind == K.RECORDER_FAILED and ev.source == "recorder" and not getattr(self, "_recorder_failed", False):
            self._recorder_failed = True
            policy, stop = self.sc.recorder.on_failure, getattr(self, "_run_stop", None)
            reason = str(ev.data.get("reason", "?"))[:80].replace("\n", " ")
            print(f"zenform world: the recorder failed ({reason}); recorder.on_failure = {policy}: "
                  f"{'the run ends at the next tick' if policy == 'stop' else 'the run goes on'}",
                  file=sys.stderr, flush=True)
            if policy == "stop" and stop is not None:
                stop.set()

    def on_fault_ack(self, key: str, ack: FaultAck) -> None:
        """Someone carried out its share of a process fault: logged (fault_carried_out), and the
        robot is no longer waited for."""
        with self._lock:
            waiting = self._unconfirmed.get((ack.fault, ack.phase))
            if waiting is not None:
                waiting[2].discard(ack.robot)
        self.events.emit(K.FAULT_CARRIED_OUT, ack.robot, f"{ack.fault_kind} {ack.phase}: {ack.action} ({ack.by})",
                         fault=ack.fault, fault_kind=ack.fault_kind, phase=ack.phase, action=ack.action,
                         host=ack.host, by=ack.by, pids=list(ack.pids))

    def on_announcements_query(self, key: str, params: str = "") -> list[tuple[str, bytes]]:
        """A late joiner's history: each announced process fault still waiting for someone, naming
        only the robots nobody has acknowledged yet."""
        with self._lock:
            waiting = [dataclasses.replace(a, robots=tuple(sorted(robots)))
                       for _deadline, a, robots in self._unconfirmed.values() if robots]
        return [(self.keys.fault_announcements, a.encode()) for a in waiting]

    def on_goal_query(self, key: str, params: str = "") -> Answer:
        """A robot asking for its own goal takes its slot (and is ready once answered); an
        observer (the monitor) asking for every goal gets them all. A process refused the slot
        gets a reply error carrying a GoalRefusal."""
        rid = self._robot_id(key, "goal")
        if rid is not None:
            nonce = query_params(params).get("nonce", "")
            with self._lock:
                inc = self.slots.grant(rid, nonce, self.clock.monotonic())
                if inc is None:  # a joined robot's slot: the asker (--id) is refused, and exits
                    for slot, _ in self.slots.take_refused():
                        print(f"zenform world: robot {slot} is a joined robot's slot: refused a process "
                              f"asking for it by id (--id {slot})", file=sys.stderr, flush=True)
                    return ErrorReply(GoalRefusal(rid, f"robot {rid} is a joined robot's slot (zenform robot --join); "
                                                       "ask again once it is gone, or start with --join").encode())
                return dataclasses.replace(self.sim.goals[rid], holder=inc).encode()
        if key == self.keys.all_goals:
            return [(self.keys.goal(i), g.encode()) for i, g in enumerate(self.sim.goals)]
        return None

    def on_slot_query(self, key: str, params: str = "", payload: bytes | None = None) -> Answer:
        """`zenform robot --join` (a SlotRequest): a SlotGrant of the lowest free slot, or a reply
        error carrying a Refusal (see `Slots.claim`)."""
        try:
            request = SlotRequest.decode(payload or b"")
        except ProtocolError as err:
            self.events.reject(key, err)
            return ErrorReply(Refusal.of(str(err)).encode())
        with self._lock:
            answer = self.slots.claim(request.nonce, self.clock.monotonic())
        return answer.encode() if not isinstance(answer, Refusal) else ErrorReply(answer.encode())

    def on_scenario_query(self, key: str, params: str = "") -> bytes:
        """The scenario that runs (a relay needs it to compute sensing as the world does)."""
        return json.dumps(self.sc.to_dict(), sort_keys=True).encode()

    def on_sensing_query(self, key: str, params: str = "", payload: bytes | None = None) -> Answer:
        """A relay (a SensingRequest) takes over robots' sensing, or hands it back: a
        SensingAnswer, or a reply error carrying a Refusal (see `world.node.relay.SensingLedger`)."""
        if self.relays is None:
            return ErrorReply(Refusal("this world sends all sensing itself: start it with --relays N").encode())
        try:
            request = SensingRequest.decode(payload or b"")
        except ProtocolError as err:
            self.events.reject(key, f"sensing request refused: {err}")
            return ErrorReply(Refusal.of(str(err)).encode())
        with self._lock:
            answer = self.sensing.request(request)
        if isinstance(answer, Refusal):
            self.events.reject(key, f"sensing request refused: {answer.reason}")
            return ErrorReply(answer.encode())
        return answer.encode()

    def on_fault_query(self, key: str, params: str, payload: bytes | None = None) -> Answer:
        """`zenform chaos` (a FaultPlan): faults for a running swarm, times relative to now (sim
        time), answered by a FaultPlanAccepted or a reply error carrying a Refusal."""
        now = self.events.sim_time_ns * 1e-9
        try:
            faults = self.schedule.parse(FaultPlan.decode(payload or b""), now)
        except (PlanRefused, ProtocolError) as err:
            self.events.reject(key, f"fault plan refused: {err}")
            return ErrorReply(Refusal.of(str(err)).encode())
        with self._lock:
            indices = self.schedule.accept(faults)
        return FaultPlanAccepted(now, tuple(indices), tuple(f.describe() for f in faults)).encode()

    def on_liveliness(self, key: str, alive: bool) -> None:
        """Robots, the recorder and relays come and go."""
        if key == self.keys.alive_recorder:
            self.recorder_alive = alive
            return
        relay_prefix = self.keys.alive_relay("")
        if key.startswith(relay_prefix):
            name = key[len(relay_prefix):]
            with self._lock:
                (self.relays_alive.add if alive else self.relays_alive.discard)(name)
                if not alive:  # its robots' sensing comes from the world again, from the next tick
                    self.sensing.relay_gone(name)
            return
        host_robot = self.keys.host_robot_of(key)
        if host_robot is not None:
            host, i = host_robot
            with self._lock:
                if alive:
                    self.robot_hosts[i] = host
                elif self.robot_hosts.get(i) == host:
                    del self.robot_hosts[i]
            return
        rid = self._robot_id(key, "alive")
        if rid is None:
            return
        with self._lock:
            if not self.slots.set_alive(rid, alive):
                return
            if not alive:
                self.inbox.robot_lost(rid)
            if self._started:
                self._liveness_changes.append((rid, alive))

    # --- the run ---------------------------------------------------------------------------
    def wait_for_swarm(self, stop: threading.Event) -> None:
        """Until the robots the start needs are up (with their goals), and the recorder and
        relays if asked for. Robots that come later join the running world like a restart."""
        t0 = self.clock.monotonic()
        deadline = t0 + self.start_timeout_s
        claims_due: float | None = None  # until when the relays' first claims are waited for
        while not stop.is_set():
            ready = self.slots.ready_mask()
            count = int(ready.sum())
            enough = count >= self.start_after_robots or (
                self.start_after_s is not None and self.clock.monotonic() - t0 >= self.start_after_s and count > 0)
            others = (self.recorder_alive or not self.wait_recorder) and len(self.relays_alive) >= (self.relays or 0)
            if enough and others:
                unclaimed = self._unclaimed(ready)
                if not unclaimed:
                    return
                now = self.clock.monotonic()
                claims_due = now + RELAY_CLAIM_WAIT_S if claims_due is None else claims_due
                if now > claims_due:
                    print(f"zenform world: warning: robots {unclaimed} are on hosts whose relay has not "
                          f"claimed them after {RELAY_CLAIM_WAIT_S:g} s; the world senses them until it does",
                          file=sys.stderr, flush=True)
                    return
            if self.clock.monotonic() > deadline:
                missing = [i for i in range(self.n) if not ready[i]]
                shown = ", ".join(map(str, missing[:10])) + (" …" if len(missing) > 10 else "")
                if not enough:
                    what = f"robots {shown} did not come up"
                elif not (self.recorder_alive or not self.wait_recorder):
                    what = "the recorder did not come up"
                else:
                    what = f"{len(self.relays_alive)} of {self.relays} sensing relays came up"
                raise ZenformError(f"{what} within {self.start_timeout_s:g} s")
            self.clock.wait(stop, 0.02)

    def _unclaimed(self, ready: np.ndarray) -> list[int]:
        """Ready robots whose host has a relay up under that host's name (a relay's default name)
        that has not claimed them yet. A relay learns its host's robots from their tokens, as the
        world does, and may hear of one after the world: the first tick waits for its claim, so a
        world told to wait for relays senses none of their robots itself."""
        if self.relays is None:
            return []
        with self._lock:
            return sorted(i for i, host in self.robot_hosts.items()
                          if i < self.n and ready[i] and host in self.relays_alive and i not in self.sensing.holders)

    def _effective_alive(self, t_s: float) -> np.ndarray:
        """Robots that command their bodies: alive on the bus and not cut off."""
        with self._lock:
            alive = self.slots.alive.copy()
        return alive & ~self.sim.partitioned(t_s) if self.sim.partitions else alive

    def fault_windows(self, t_s: float) -> None:
        """Announce each fault's start and end at its tick; process faults also on the announcements key."""
        with self._lock:
            added = self.schedule.take_pending()
        for f in added:
            self.sim.add_fault(f)
        self._announce_unhandled()
        for idx, f, phase in self.schedule.due(t_s):
            self.events.emit(K.FAULT_START if phase == "start" else K.FAULT_END, None, f.describe(), fault=idx, fault_kind=f.kind,
                             robots=list(f.robots))
            if f.kind in PROCESS_KINDS:
                self._process_fault(idx, f, phase)

    def _process_fault(self, idx: int, f: Fault, phase: str) -> None:
        """Announce it, once (the one message for whoever owns its robots), and wait on the
        acknowledgements: robots nobody acknowledges are announced as unhandled (see
        `_announce_unhandled`). With `wait_process_faults` a scenario fault holds the tick until
        acknowledged and its effect is seen, so it lands at this tick in sim time too."""
        a = FaultAnnouncement(self.events.sim_time_ns, idx, f.kind, phase, tuple(f.robots), f.describe())
        key = (idx, phase)
        with self._lock:  # waited on before it leaves: an acknowledgement cannot come first
            self._unconfirmed[key] = (self.clock.monotonic() + UNHANDLED_AFTER_S, a, set(f.robots))
        self._announce_pub.put(a.encode())
        if idx in self.schedule.by_chaos or not self.wait_process_faults:
            return
        self._wait(lambda: not self._awaited(key), UNHANDLED_AFTER_S)
        slots = self.slots
        if f.kind == "kill":
            self._wait(lambda: not any(slots.alive[r] for r in f.robots), 5.0)
        elif f.kind == "restart":
            self._wait(lambda: all(slots.alive[r] and slots.goal_delivered[r] for r in f.robots),
                       self.start_timeout_s)

    def _awaited(self, key: tuple[int, str]) -> set[int]:
        """The robots of a (fault, phase) nobody has acknowledged yet (none once its wait is over)."""
        with self._lock:
            waiting = self._unconfirmed.get(key)
            return set(waiting[2]) if waiting is not None else set()

    def _announce_unhandled(self, final: bool = False) -> None:
        """A `fault_unhandled` event for each process fault whose wait is over (or, `final`, the run)
        with robots nobody reported carrying it out for."""
        now = self.clock.monotonic()
        with self._lock:
            due = [(key, v) for key, v in self._unconfirmed.items() if final or now >= v[0] or not v[2]]
            for key, _v in due:
                del self._unconfirmed[key]
        for (idx, phase), (deadline, a, robots) in due:
            kind = a.fault_kind
            if robots:
                shown = ", ".join(map(str, sorted(robots)))
                self.events.emit(K.FAULT_UNHANDLED, None, f"{kind} {phase}: nobody carried it out for robots {shown}",
                                 fault=idx, fault_kind=kind, phase=phase, robots=sorted(robots),
                                 waited_s=round(UNHANDLED_AFTER_S - max(0.0, deadline - now), 3))

    def _wait(self, condition, timeout_s: float) -> None:
        deadline = self.clock.monotonic() + timeout_s
        while not condition() and self.clock.monotonic() < deadline:
            self.clock.sleep(0.005)

    def _handle_liveness(self, t_s: float) -> None:
        with self._lock:
            changes, self._liveness_changes = self._liveness_changes, []
            ready = self.slots.take_ready()
            resumed, self._resumed = self._resumed, []
            handovers = self.sensing.take_changes()
        for robots, relay, tick in handovers:  # the log says who sensed each robot from which tick
            self.events.emit(K.SENSING_HANDOVER, None,
                             f"robots {robots}: sensing from {f'relay {relay}' if relay else 'the world'} "
                             f"from tick {tick}", robots=robots, relay=relay, tick=tick)
        for rid, tick in resumed:
            self.events.emit(K.ROBOT_RESUMED, rid, f"robot {rid} answers again (from tick {tick})", tick=tick,
                             robots=[rid])
        for rid, inc in ready:  # the log says which process holds each slot (resim applies only those)
            self.events.emit(K.ROBOT_READY, rid, f"robot {rid} is process {inc}", inc=inc)
        for rid, alive in changes:
            if alive:  # a robot that froze or was cut off keeps its goal; re-send it all the same
                self._goal_pub[rid].put(self.sim.goals[rid].encode())
                self.counters.published["goal"] += 1
            else:
                self.counters.robots_lost += 1
            self.events.emit(K.ROBOT_ALIVE if alive else K.ROBOT_LOST, rid,
                             f"robot {rid} {'is back' if alive else 'lost (liveliness token gone)'}"
                             f" at t = {t_s:.2f} s", policy=self.sc.robots.lost_policy)

    def _resend_goals(self, robots: list[int]) -> None:
        for i in robots:
            self._goal_pub[i].put(self.sim.goals[i].encode())
            self.counters.published["goal"] += 1
        if robots:
            self.events.emit(K.GOALS_CHANGED, None, f"goals re-sent to robots {robots}", robots=robots,
                             present=[int(i) for i in np.flatnonzero(self.sim.present)])

    def run(self, stop: threading.Event) -> dict:
        """The whole run: wait for the swarm, tick to the end (or until `stop`), summarise."""
        sc, sim, counters = self.sc, self.sim, self.counters
        self._run_stop = stop  # what a recorder failure sets under recorder.on_failure = "stop" (on_event)
        self.wait_for_swarm(stop)
        gc.freeze()  # start-up's objects never change again: the collector stops scanning them
        counters.ready_unix = time.time()
        wall0 = self.clock.monotonic()
        self._started = True
        for i, goal in enumerate(sim.goals):
            self._goal_pub[i].put(goal.encode())
            counters.published["goal"] += 1
        k0 = sim.first_tick
        resumed = sim.resumed_from
        law = {}
        if sc.control.law:  # the plug-in law's identity, for `zenform info` and `resim`
            from agents.plugin import identity

            law = {"law": identity(sc.control.law)}
        if resumed is None:
            self.events.emit(K.RUN_START, None, f"scenario {sc.name}: {self.n} robots, {sc.ticks} ticks",
                             scenario_json=json.dumps(sc.to_dict(), sort_keys=True), **law)
        else:
            gap_s = max(0.0, (time.time_ns() - resumed.log_end_unix_ns) * 1e-9) if resumed.log_end_unix_ns else 0.0
            self.events.emit(K.RUN_START, None, f"scenario {sc.name}: {self.n} robots, resumed at tick {k0} of "
                             f"{sc.ticks} after {gap_s:.1f} s without a world",
                             scenario_json=json.dumps(sc.to_dict(), sort_keys=True),
                             resumed_from={"log": resumed.log, "tick": k0, "gap_s": round(gap_s, 3),
                                           "log_end_unix_ns": resumed.log_end_unix_ns}, **law)
        last_progress = 0.0
        loop_cpu0 = time.process_time()
        prev_effective = sim.alive.copy() if resumed is not None else np.ones(self.n, dtype=bool)
        k = k0
        for k in range(k0, sc.ticks + 1):
            t_s = k / sc.tick_hz
            if sc.mode == "realtime":
                due = wall0 + (k - k0) / sc.tick_hz
                self.clock.sleep(max(0.0, due - self.clock.monotonic()))
                counters.tick_jitter_ms.append((self.clock.monotonic() - due) * 1e3)
            counters.tick_started.append(self.clock.monotonic())
            self.events.sim_time_ns = round(k * 1e9 / sc.tick_hz)
            self.fault_windows(t_s)
            self._handle_liveness(t_s)
            effective = self._effective_alive(t_s)
            if sim.partitions:
                for rid in np.flatnonzero(effective != prev_effective):
                    if sim.partitioned(t_s)[rid] or sim.partitioned(t_s - sc.dt_s)[rid]:
                        self.events.emit(K.ROBOT_ALIVE if effective[rid] else K.ROBOT_LOST, int(rid),
                                         f"robot {rid} {'reconnected' if effective[rid] else 'partitioned'}",
                                         reason="partition")
            prev_effective = effective
            last = k == sc.ticks or stop.is_set()
            sim.step(k, effective, functools.partial(self._exchange, effective=effective, last=last, stop=stop))
            now = self.clock.monotonic()
            if self.progress and now - last_progress > 0.2:
                last_progress = now
                print(json.dumps({"tick": k, "ticks": sc.ticks, "sim_time_s": t_s, "wall_s": now - wall0}),
                      flush=True)
            if last:
                break
        counters.loop_s = self.clock.monotonic() - counters.tick_started[0] if counters.tick_started else 0.0
        counters.loop_cpu_s = time.process_time() - loop_cpu0 if counters.tick_started else 0.0
        self._end_pause()
        self._announce_unhandled(final=True)
        self.events.flush_rejections()
        summary = self.summary(k, self.clock.monotonic() - wall0)
        self.events.emit(K.RUN_END, None, f"{k} ticks", summary=summary,
                         published={**counters.published, "event": self.events.published + 1})
        return summary

    def _end_pause(self) -> None:
        """Wait, after the last tick, for what may still come that the summary counts:
        - a robot (or relay) that announced a rejection may hold more back: an EventLog holds
          rejections back only once a second's budget of announcements is spent, and announces
          them within 0.5 s; so once any came, the world waits END_PAUSE_S for the rest;
        - a process fault not yet acknowledged: up to END_PAUSE_S for the acknowledgements.
        Otherwise nothing the summary counts can still come (in lockstep, a robot's events left
        before its last command did), and the run ends at once."""
        with self._lock:
            rejected = self.counters.robot_rejections > 0
        if rejected:
            self.clock.sleep(END_PAUSE_S)
            return
        self._wait(self._nothing_awaited, END_PAUSE_S)

    def _nothing_awaited(self) -> bool:
        """Whether every announced process fault has been acknowledged for all its robots."""
        with self._lock:
            return not any(robots for _deadline, _a, robots in self._unconfirmed.values())

    def _exchange(self, tick: Tick, changed: list[int], effective: np.ndarray, last: bool,
                  stop: threading.Event) -> Commands | CommandBuffer | None:
        """The world's part of a tick: its state and every robot's sensing out, the commands back."""
        sim, counters = self.sim, self.counters
        self._resend_goals(changed)
        if tick.order_broken_now:
            self.events.emit(K.ORDER_VIOLATION, None, f"ring order broken at t = {tick.t_s:.2f} s")
        for kind, detail, data in tick.monitor_events:
            self.events.emit(K(kind), None, f"{detail} at t = {tick.t_s:.2f} s", **data)
        # The inbox opens for tick k before anything of tick k leaves: a relay answers the
        # state itself, so a command may come back before the sensing below is even sent.
        deliveries: list[tuple[bytes, ...]] = []
        if not last:
            deliveries = sim.sense_payloads(tick)
        with self._lock:
            if not last:
                ready = self.slots.goal_delivered
                expected = {i for i, d in enumerate(deliveries) if d and ready[i]}
                self.inbox.open(tick.k, expected)
            # Who senses whom at this tick is settled now, before its state leaves: a relay's
            # request from here on takes effect at the next tick.
            relayed = self.sensing.decide(tick.k)
        self._state_pub.put(WorldState(tick.k, tick.t_ns, sim.pos, tick.vel, sim.alive,
                                       (*tick.target_pos.tolist(), *tick.target_vel.tolist()),
                                       sim.present, sim.heading).encode())
        counters.published["world_state"] += 1
        if last:
            return None
        # The robots a relay took over get theirs from it, computed from the world state just published.
        sent_at, clock, pubs, sent = self._sense_sent_at, self.clock.monotonic, self._sense_pub, 0
        for i, delivered in enumerate(deliveries):
            if i in relayed:
                continue
            for payload in delivered:
                sent_at[i] = clock()
                pubs[i].put(payload)
                sent += 1
        counters.published["sense"] += sent
        if isinstance(self.inbox, LatestInbox):
            return self._take_latest(tick, effective)
        return self._collect(tick.k, stop)

    def _take_latest(self, tick: Tick, effective: np.ndarray) -> Commands:
        """Realtime: each live robot's newest command; one older than two ticks is a miss."""
        assert isinstance(self.inbox, LatestInbox)
        now = self.clock.monotonic()
        received: Commands = {}
        missed = []
        latest = self.inbox.snapshot()
        ages = self.counters.command_ages_ms
        for rid in np.flatnonzero(effective).tolist():
            entry = latest.get(rid)
            if entry is None:
                continue
            cmd_tick, u, at = entry
            ages.append((now - at) * 1e3)
            received[rid] = u
            if tick.k - cmd_tick > 2:
                missed.append(rid)
        if missed:
            self.counters.deadline_misses += len(missed)
            self.events.emit(K.DEADLINE_MISS, missed[0] if len(missed) == 1 else None,
                             f"robots {missed}: latest command older than two ticks at tick {tick.k}",
                             tick=tick.k, robots=missed, count=len(missed))
        return received

    def _collect(self, k: int, stop: threading.Event) -> CommandBuffer:
        """Lockstep: wait for every awaited robot's answer for tick k, up to the deadline."""
        assert isinstance(self.inbox, LockstepInbox)
        deadline = self.clock.monotonic() + self.sc.deadline_ms / 1000.0
        received, missed, abandoned, ignored = self.inbox.wait(deadline, stop, self.clock.monotonic,
                                                                self.clock.wait)
        if ignored:
            self.events.emit(K.COMMANDS_IGNORED, None, f"{len(ignored)} answers came too late to be applied",
                             commands=[[r, t] for r, t in ignored])
        if abandoned:  # their late answers are never applied: the log says so (resim relies on it)
            self.events.emit(K.TICK_ABANDONED, None, f"robots {abandoned} lost while tick {k} waited for them",
                             tick=k, robots=abandoned)
        applied = received.ids()
        # The record of what this tick applied: resim replays exactly it (nothing inferred).
        self.events.emit(K.COMMANDS_APPLIED, None, "", tick=k, robots=applied.tolist())
        streak = self.miss_streak
        streak[applied] = 0
        if missed:
            self.counters.deadline_misses += len(missed)
            streak[missed] += 1
            self.events.emit(K.DEADLINE_MISS, missed[0] if len(missed) == 1 else None,
                             f"robots {missed} missed tick {k}; they keep their last command",
                             tick=k, robots=missed, count=len(missed),
                             streaks=[int(streak[r]) for r in missed])
        return received

    def summary(self, ticks: int, wall_s: float) -> dict:
        """The run summary (see `world.node.run_summary.run_summary`)."""
        sim = self.sim
        summary = run_summary(self.sc.name, self.n, ticks, self.sc.tick_hz, wall_s, sim.metrics, sim.monitors,
                              self.counters, self.events.rejected, len(self.schedule.faults))
        if sim.resumed_from is not None:  # its metrics cover the ticks from there (see world.model.resume_point)
            summary["resumed_at_tick"] = sim.first_tick
        return summary

    def timing(self) -> dict:
        """Wall-clock figures of the run for `zenform bench` (not reproducible: not in the summary)."""
        return run_timing(self.sc.mode, self.n, self.sc.tick_hz, self.counters, self.inbox.latency_ms)

