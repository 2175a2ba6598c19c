"""The sensing relay: a robot host's sensors, computed next to its robots (docs/across-machines.md,
"Sensing relay (scale-out)").

The world publishes `world/state` once a tick; every relay turns it into the sensing
of the robots on its host, with the world's own code (`transition.Sensors`) and the
scenario's seeded noise and faults, so what each robot receives is byte for byte
what the world would have sent. Cross-host traffic becomes one state a host a tick
instead of one sensing message a robot.

Which robots a relay serves: fixed ids (`zenform relay --robots 0-4`), or, learned,
the robots that hold a liveliness token naming its host (`<ns>/alive/host/<host>/<id>`,
declared by `zenform robot --host NAME`, which `zenform robots` passes on): robots that
`--join`, come late, leave, restart or move to another host are served while they are
on this host.

Each robot's sensing is sent exactly once a tick, by the world or by one relay: the
world (started with `--relays N`) keeps a ledger (`SensingLedger`) of which relay
senses which robot from which tick. A relay asks it (`<ns>/world/sensing`, a
`protocol.control.SensingRequest` as the query's payload) to take robots over or to hand
them back; the world answers (a `SensingAnswer`, or a reply error carrying a `Refusal`) with the first tick the change
holds for, the first tick whose sensers it has not settled yet (it settles a tick just
before it publishes that tick's state, so no state of that tick has left yet). While
its question is out, the relay holds the sensing it computes for those robots, and
once answered publishes what is its own: nothing is sent twice, nothing is skipped.
The world takes back the robots of a relay whose liveliness token goes; a relay that
loses sight of the world, or misses a state, asks again before it sends more.

Seeded noise, sensor faults and sense-link faults carry state from tick to tick. A
relay computes every robot's sensing every tick (vectorised, as the world does), so its
seeded streams are the world's whichever robots it serves; but only if it sees every
tick from 0. A relay with such sensing that missed a tick (or came after tick 0) serves
no robot until the next run's tick 0, and the world senses them itself. A relay
announces itself (the liveliness token the world waits for) once ready for tick 0.
"""

from __future__ import annotations

import collections
import json
import re
import secrets
import threading
import time
from collections.abc import Callable

import numpy as np

from protocol import Keys, WorldState
from protocol.bus import Bus, EventLog, Publisher, ask
from protocol.control import Refusal, SensingAnswer, SensingRequest
from protocol.errors import BadInput
from protocol.events import EventKind
from world.model.sensing import geometry
from world.model.transition import Sensors, State, Tick
from world.scenario.file import ScenarioError, parse_scenario
from world.scenario.specs import Scenario

_NAME_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
HOLD_TICKS = 1024  # ticks of held sensing a relay keeps while the world has not answered yet
CONFIRM_S = 2.0  # how often a relay asks the world again about robots it already serves
REFUSED_RETRY_S = 5.0  # how long a relay waits after a world that takes no relays said so


# --- the world's side: who senses which robot, from which tick ---------------------------------

def _below(ids: tuple[int, ...], n: int) -> list[int] | None:
    """The ids (each below n, at most n of them) as a list, duplicates dropped in order; None if they are not that."""
    if len(ids) > n or not all(i < n for i in ids):
        return None
    return list(dict.fromkeys(ids))


class SensingLedger:
    """The world's ledger of which relay senses which robot, from which tick.

    A relay process is named by its relay name and a nonce of its own; a robot held by none
    is sensed by the world. Every change takes effect at `next_tick`, the first tick whose
    sensers `decide` has not settled. Not thread-safe: the world calls it under its lock.
    """

    def __init__(self, n: int, first_tick: int = 0) -> None:
        self.n = n
        self.decided = first_tick - 1  # the last tick whose sensers are settled
        self.holders: dict[int, tuple[str, str, int]] = {}  # robot -> (relay, nonce, from tick)
        self.ended: dict[tuple[int, str], int] = {}  # (robot, relay nonce) -> the tick its serving ended
        self._changes: list[tuple[list[int], str, int]] = []  # (robots, relay or "" for the world, from tick)
        self._relayed: set[int] = set()

    @property
    def next_tick(self) -> int:
        """The first tick a change asked for now takes effect at."""
        return self.decided + 1

    def decide(self, k: int) -> set[int]:
        """Settle tick k: the robots a relay senses at it (the world senses the others)."""
        self.decided = k
        return self._relayed

    def request(self, req: SensingRequest) -> SensingAnswer | Refusal:
        """A relay's request (`relay`, `nonce`, robots to `take` and to `give` back): the answer,
        or a Refusal naming what was wrong (a robot id not below n).

        A robot taken is the relay's from `take[id]` (the tick it first took it, if it asks again);
        a robot given back is the world's from `give[id]` (None: the relay held it at no tick).
        A new process under a relay name that holds robots replaces the one before it (names
        are one a host): the old one's robots go back to the world."""
        name, nonce = req.relay, req.nonce
        take, give = _below(req.take, self.n), _below(req.give, self.n)
        if take is None or give is None:
            return Refusal(f"take and give are at most {self.n} robot ids below {self.n}, such as 0,2,5")
        k = self.next_tick
        self._end([i for i, (nm, nc, _) in self.holders.items() if nm == name and nc != nonce], k)
        given: dict[int, int | None] = {}
        back = [i for i in give if self.holders.get(i, ("", "", 0))[1] == nonce]
        self._end(back, k)
        for i in give:
            given[i] = self.ended.get((i, nonce))
        taken: dict[int, int] = {}
        refused: dict[int, str] = {}
        new: list[int] = []
        for i in take:
            holder = self.holders.get(i)
            if holder is None:
                self.holders[i] = (name, nonce, k)
                new.append(i)
                taken[i] = k
            elif holder[1] == nonce:
                taken[i] = holder[2]
            else:
                refused[i] = f"relay {holder[0]} senses it"
        if new:
            self._changes.append((new, name, k))
            self._relayed = set(self.holders)
        return SensingAnswer(k, taken, given, refused)

    def relay_gone(self, name: str) -> None:
        """Relay `name`'s liveliness token went: its robots are the world's from the next tick."""
        self._end([i for i, (nm, _, _) in self.holders.items() if nm == name], self.next_tick)

    def _end(self, robots: list[int], k: int) -> None:
        if not robots:
            return
        for i in robots:
            _, nonce, _ = self.holders.pop(i)
            self.ended[(i, nonce)] = k
        self._changes.append((sorted(robots), "", k))
        self._relayed = set(self.holders)

    def take_changes(self) -> list[tuple[list[int], str, int]]:
        """The changes since the last call, for the log: (robots, relay or "" for the world, from tick)."""
        changes, self._changes = self._changes, []
        return changes


# --- the relay's side ------------------------------------------------------------------------

class Relay:
    """Computes every robot's sensing from each world state and publishes that of the robots
    it serves: `robots` (fixed ids), or those whose token names `host` (learned)."""

    def __init__(self, bus: Bus, keys: Keys, robots: list[int] | None, name: str, host: str | None = None) -> None:
        if not _NAME_RE.match(name):
            raise BadInput(f"relay name {name!r}: expected 1-64 letters, digits, '_' or '-'")
        if robots is None and (host is None or not _NAME_RE.match(host)):
            raise BadInput(f"relay host {host!r}: expected 1-64 letters, digits, '_' or '-'")
        self.bus, self.keys, self.name = bus, keys, name
        self.fixed = robots is not None
        self.robots = sorted(set(robots)) if robots is not None else []  # fixed ids, or those served so far
        self.host = host
        self.nonce = secrets.token_hex(8)
        self.events = EventLog(bus, keys, f"relay-{name}")
        self._pubs: dict[int, Publisher] = {i: bus.publisher(keys.sense(i)) for i in self.robots}
        self._lock = threading.Lock()
        self.changed = threading.Event()  # set when the relay has something to ask the world
        self.scenario: Scenario | None = None
        self.sensors: Sensors | None = None
        self.next_tick = 0
        self.in_sync = True  # a stateful relay's sensing is the world's only if it saw every tick from 0
        self.here: set[int] = set(self.robots)  # the robots it should serve (fixed, or on its host now)
        self.owned: dict[int, list[list[int | None]]] = {}  # robot -> [from, until) ticks (until None: open)
        self.pending: set[int] = set()  # robots whose sensing is held while the world has not answered
        self.maybe_held: set[int] = set()  # robots the world may count as this relay's (asked, not given back)
        self.sent_through: dict[int, int] = {}  # robot -> the last tick sent to it
        self.held: collections.deque[tuple[int, dict[int, tuple[bytes, ...]]]] = collections.deque(maxlen=HOLD_TICKS)
        self.refused: dict[int, str] = {}  # robot -> why the world would not hand it over
        self.world_refuses = ""  # what a world that takes no relays said
        self.published = 0
        self.states = 0
        self.missed_ticks = 0
        self.finished_runs = 0
        self.dropped_held = 0
        self._start_checked = False  # whether a stateful relay asked the world's tick before taking robots

    @property
    def stateful(self) -> bool:
        """Whether sensing depends on earlier ticks (seeded noise, sensor or sense-link faults)."""
        return self.sensors is not None and self.sensors.stateful

    def fetch_scenario(self, timeout_s: float = 1.0) -> bool:
        """Ask the world which scenario runs; True once known (then ready for tick 0)."""
        for _key, payload in self.bus.query(self.keys.world_scenario, timeout_s):
            try:
                scenario = parse_scenario(json.loads(payload), source="the world's scenario")
            except (ValueError, ScenarioError) as err:
                self.events.emit("relay_error", None, f"relay {self.name}: bad scenario from the world: {err}")
                continue
            bad = [i for i in self.robots if i >= scenario.count] if self.fixed else []
            if bad:
                raise BadInput(f"--robots: robots {bad} do not exist (the scenario has {scenario.count})")
            with self._lock:
                self.scenario = scenario
                self.sensors = Sensors(scenario)
                self.next_tick = 0
            return True
        return False

    def start(self) -> None:
        """Subscribe to the state, and watch the world and (learned) this host's robots."""
        self.bus.subscribe_typed(self.keys.world_state, WorldState.decode, self._on_state, self.events.reject)
        self.bus.watch_liveliness(self.keys.alive_world, self._on_world)
        if not self.fixed:
            assert self.host is not None
            self.bus.watch_liveliness(self.keys.alive_host(self.host), self._on_host_robot)

    def announce(self) -> None:
        """Declare the relay's liveliness token: a world told to wait for relays starts once it sees it."""
        self.bus.declare_token(self.keys.alive_relay(self.name))

    # --- callbacks (Zenoh threads: short, never blocking) ---------------------------------
    def _on_host_robot(self, key: str, alive: bool) -> None:
        hr = self.keys.host_robot_of(key)
        if hr is None or hr[0] != self.host:
            return
        with self._lock:
            (self.here.add if alive else self.here.discard)(hr[1])
        self.changed.set()

    def _on_world(self, key: str, alive: bool) -> None:
        if alive:
            return
        # The world went (or this host lost sight of it): it may have taken this relay's robots
        # back. Hold their sensing until it says again which are this relay's.
        with self._lock:
            self.pending |= self._open()
            self.owned.clear()  # what the world answers next (this world again, or a new one) holds
            self.held.clear()  # a world that comes back sends new ticks: nothing held is owed
        self.changed.set()

    def _open(self) -> set[int]:
        """Robots this relay serves from some tick on, with no end known yet (under the lock)."""
        return {i for i, spans in self.owned.items() if spans and spans[-1][1] is None}

    def _owns(self, i: int, tick: int) -> bool:
        return any(f is not None and f <= tick and (u is None or tick < u) for f, u in self.owned.get(i, ()))

    def _publish(self, i: int, tick: int, payloads: tuple[bytes, ...]) -> None:
        """Robot i's sensing of `tick` (under the lock, in tick order), if this relay owns that tick."""
        if tick <= self.sent_through.get(i, -1) or not self._owns(i, tick):
            return
        pub = self._pubs[i]  # declared when the world handed the robot over
        for payload in payloads:
            pub.put(payload)
            self.published += 1
        self.sent_through[i] = tick

    def _on_state(self, key: str, st: WorldState) -> None:
        with self._lock:
            sc, sensors = self.scenario, self.sensors
            if sc is None or sensors is None:
                return
            if st.pos.shape[0] != sc.count:
                self.events.reject(key, f"world_state.pos: {st.pos.shape[0]} robots, the scenario has {sc.count}")
                return
            if st.tick == 0 and self.next_tick != 0:
                sensors = self.sensors = Sensors(sc)  # a new run of the same scenario: seeded streams restart
                self.next_tick = 0
                self.in_sync = True
                self.sent_through.clear()
                self.held.clear()
                for spans in self.owned.values():  # a span of the run before (a new world's start at 0)
                    spans[:] = [sp for sp in spans if sp[0] == 0]
                self.changed.set()
            if st.tick != self.next_tick:
                self.missed_ticks += 1
                if self.stateful:
                    if self.in_sync:
                        self.events.emit(EventKind.RELAY_MISSED_TICKS, None,
                                         f"relay {self.name} got tick {st.tick}, expected {self.next_tick}: its "
                                         "seeded sensing would no longer be the world's, so it hands its robots "
                                         "back to the world until the next run", tick=st.tick)
                    self.in_sync = False
                else:  # the world may have taken its robots back meanwhile: hold them until it says
                    self.pending |= self._open()
                self.changed.set()
            self.next_tick = st.tick + 1
            self.states += 1
            self.events.sim_time_ns = st.t_ns
            if st.tick >= sc.ticks:  # the last state: the world asks no more commands
                self.finished_runs += 1
                return
            # The world's state as the world had it when it sensed (the held commands do not
            # enter the sensing: the velocities do, and the message carries them).
            pos, present = np.array(st.pos), np.array(st.present)
            state = State(st.tick, pos, np.zeros_like(pos), np.array(st.alive), present, (),
                          heading=None if st.heading is None else np.array(st.heading))
            x, y, vx, vy = st.target
            target_pos = np.array([x, y])
            tick = Tick(st.tick, st.tick / sc.tick_hz, st.t_ns, target_pos, np.array([vx, vy]), np.array(st.vel),
                        geometry=geometry(pos, target_pos, present))
            # Every robot's, every tick (the seeded streams advance as the world's do): the bytes the
            # world would have sent; this relay sends those of the robots it serves at this tick.
            deliveries = sensors.payloads(state, tick)
            if not self.in_sync:
                return
            if self.pending:
                if len(self.held) == self.held.maxlen:
                    self.dropped_held += len(self.held[0][1])
                self.held.append((st.tick, {i: deliveries[i] for i in self.pending}))
            for i in self.owned:
                if i not in self.pending:
                    self._publish(i, st.tick, deliveries[i])

    # --- asking the world (the relay's main thread) -------------------------------------------
    def reconcile(self, confirm: bool = False, timeout_s: float = 1.0) -> bool:
        """Ask the world to hand over the robots this relay should serve and does not, and to
        take back those it serves and should not (all those it serves again, if `confirm`).
        False if the world did not answer (asked again on the next call)."""
        if not self._check_start():
            return False
        with self._lock:
            if self.scenario is None or self.world_refuses:
                return True
            count = self.scenario.count
            want = {i for i in self.here if i < count} if self.in_sync else set()
            sure = self._open() - self.pending  # served, and no reason to doubt it
            take = sorted(want - sure) + (sorted(want & sure) if confirm else [])
            give = sorted(self.maybe_held - want)
            if not take and not give:
                return True
            self.pending |= (want - sure) | set(give)  # held until the world answers (not for a confirmation)
            self.maybe_held |= want
        answer = self._ask(take, give, timeout_s)
        if answer is None:
            return False
        with self._lock:
            if isinstance(answer, Refusal):
                self.world_refuses = answer.reason[:200]
                self.pending.clear()
                self.maybe_held.clear()
                return True
            self._settle(answer)
        return True

    def _check_start(self) -> bool:
        """With seeded sensing, before the first robot is taken and before any state came: the
        world's tick. Past 0, the run began without this relay: it can serve no robot in this run
        (its seeded streams would not be the world's). False if the world did not answer."""
        with self._lock:
            if self.scenario is None:
                return True
            if self._start_checked or not self.stateful or self.states:
                self._start_checked = True
                return True
        answer = self._ask([], [], 1.0)
        if answer is None:
            return False
        tick = answer.tick if isinstance(answer, SensingAnswer) else None
        with self._lock:
            self._start_checked = True
            if isinstance(tick, int) and tick > 0 and not self.states and self.in_sync:
                self.in_sync = False
                self.events.emit(EventKind.RELAY_MISSED_TICKS, None,
                                 f"relay {self.name} came at tick {tick}, after the run began: its seeded sensing "
                                 "would not be the world's, so it serves no robot until the next run", tick=tick)
        return True

    def _ask(self, take: list[int], give: list[int], timeout_s: float) -> SensingAnswer | Refusal | None:
        """One question to the world's ledger (a SensingRequest): its answer, or the Refusal of its
        reply error (None if none came; a reply that does not decode is counted as rejected)."""
        request = SensingRequest(self.name, self.nonce, tuple(take), tuple(give)).encode()
        for got in ask(self.bus, self.keys.world_sensing, timeout_s, SensingAnswer.decode, Refusal.decode,
                       payload=request, on_reject=self.events.reject):
            return got.ok if got.ok is not None else got.err
        return None

    def _settle(self, answer: SensingAnswer) -> None:
        """Apply the world's answer: what is this relay's from which tick; send what was held for it."""
        settled: set[int] = set()
        for i, start in answer.take.items():
            spans = self.owned.setdefault(i, [])
            if spans and spans[-1][1] is None and spans[-1][0] == start:
                pass  # served since then, as it thought
            else:
                if spans and spans[-1][1] is None:  # the world took it back meanwhile: it sent what it owed
                    spans[-1][1] = max(self.sent_through.get(i, -1) + 1, spans[-1][0] or 0)
                spans.append([start, None])
                del spans[:-4]
            if i not in self._pubs:  # declared here, on the relay's own thread, not in a Zenoh callback
                self._pubs[i] = self.bus.publisher(self.keys.sense(i))
            if i not in self.robots:
                self.robots = sorted({*self.robots, i})
            self.refused.pop(i, None)
            settled.add(i)
        for i, until in answer.give.items():
            spans = self.owned.get(i, [])
            if spans and spans[-1][1] is None:
                end = until if until is not None else self.sent_through.get(i, -1) + 1
                spans[-1][1] = max(end, spans[-1][0] or 0)
            self.maybe_held.discard(i)
            settled.add(i)
        for i, why in answer.refused.items():
            self.refused[i] = why[:100]
            self.maybe_held.discard(i)
            spans = self.owned.get(i, [])
            if spans and spans[-1][1] is None:  # another relay's now: this one sent what it owed
                spans[-1][1] = max(self.sent_through.get(i, -1) + 1, spans[-1][0] or 0)
            settled.add(i)
        for i in settled & self.pending:
            self.pending.discard(i)
            for tick, payloads in self.held:
                if i in payloads:
                    self._publish(i, tick, payloads[i])

    def describe(self) -> str:
        """One line on what this relay did: states in, sensing messages out, ticks missed."""
        whom = f"robots {self.robots}" if self.fixed else f"host {self.host} (robots served: {self.robots})"
        return (f"relay {self.name} for {whom}: {self.states} states in, "
                f"{self.published} sensing messages out, {self.missed_ticks} ticks missed")


def run_relay(bus: Bus, keys: Keys, robots: list[int] | None, name: str, stop: threading.Event,
              host: str | None = None, say: Callable[[str], None] | None = None) -> str:
    """Serve until stopped: learn the scenario from the world, then relay every tick.

    `robots`: fixed ids; None: the robots whose token names `host`. `say` gets the lines a
    waiting relay says once (no world yet, no robots on its host yet, a world that takes no relays)."""
    relay = Relay(bus, keys, robots, name, host)
    t0 = time.monotonic()
    told: set[str] = set()

    def once(what: str, line: str) -> None:
        if say is not None and what not in told:
            told.add(what)
            say(line)

    while not stop.is_set() and not relay.fetch_scenario():
        if time.monotonic() - t0 > 2.0:
            once("world", f"no world answers on {keys.world_scenario} yet; waiting")
        stop.wait(0.5)
    if stop.is_set():
        return relay.describe()
    relay.start()
    if not relay.fixed:
        stop.wait(0.2)  # this host's robots already up, from the liveliness history
    relay.reconcile()  # before the token: a world that waits for relays starts with these robots relayed
    relay.announce()
    whom = f"serves robots {robots}" if robots is not None else f"serves the robots of host {host}"
    relay.events.emit(EventKind.RELAY_READY, None, f"relay {name} {whom}", robots=relay.robots,
                      host=host or "")
    ready_at = last_confirm = time.monotonic()
    retry_refused_at = 0.0
    while not stop.is_set():
        relay.changed.wait(0.5)
        relay.changed.clear()
        now = time.monotonic()
        if relay.world_refuses:
            once("refused", f"the world takes no relays ({relay.world_refuses}); waiting")
            if now >= retry_refused_at:  # a later world may take them
                retry_refused_at = now + REFUSED_RETRY_S
                relay.world_refuses = ""
        confirm = now - last_confirm >= CONFIRM_S
        if relay.reconcile(confirm=confirm) and confirm:
            last_confirm = now
        if not relay.fixed and not relay.here and now - ready_at > 2.0:
            once("empty", f"no robots on host {host} yet (a robot declares {keys.alive_host_robot(host or '', 0)[:-1]}"
                          f"<id> when started with --host {host}); waiting")
        relay.events.flush_rejections()
    relay.events.emit(EventKind.RELAY_EXIT, None, relay.describe(), published={"sense": relay.published},
                      robots=relay.robots, missed_ticks=relay.missed_ticks, host=host or "")
    return relay.describe()
