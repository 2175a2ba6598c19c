"""The sensing relay: a robot host's sensors, computed next to its robots (system.md,
"Beyond one machine").

The world publishes `world/state` once a tick; every relay turns it into the sensing
of the robots on its host, with the world's own code (`transition.Sensors`) and the
scenario's seeded noise and faults, so what each robot receives is byte for byte
what the world would have sent. Cross-host traffic becomes one state a host a tick
instead of one sensing message a robot. The world, started with `--relays N`, waits
for N relays and then sends no sensing itself.

Seeded noise, sensor faults and sense-link faults carry state from tick to tick: a
relay reproduces them only if it sees every tick from 0, so it announces itself
(its liveliness token, which the world waits for) only once it is ready for tick 0,
and logs an event if it ever misses one.
"""

from __future__ import annotations

import json
import re
import threading

import numpy as np

from protocol import Keys, WorldState
from protocol.bus import Bus, EventLog
from protocol.errors import BadInput

from .scenario_file import ScenarioError, parse_scenario
from .sensing import geometry
from .specs import Scenario
from .transition import Sensors, State, Tick

_NAME_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


class Relay:
    """Computes and publishes the sensing of `robots` from each world state."""

    def __init__(self, bus: Bus, keys: Keys, robots: list[int], name: str) -> None:
        if not _NAME_RE.match(name):
            raise BadInput(f"relay name {name!r}: expected 1-64 letters, digits, '_' or '-'")
        self.bus, self.keys, self.robots, self.name = bus, keys, list(robots), name
        self.events = EventLog(bus, keys, f"relay-{name}")
        self._pubs = {i: bus.publisher(keys.sense(i)) for i in self.robots}
        self._lock = threading.Lock()
        self.scenario: Scenario | None = None
        self.sensors: Sensors | None = None
        self.next_tick = 0
        self.published = 0
        self.states = 0
        self.missed_ticks = 0
        self.finished_runs = 0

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
            bad = [i for i in self.robots if i >= scenario.count]
            if bad:
                raise BadInput(f"--robots: robots {bad} do not exist (the scenario has {scenario.count})")
            with self._lock:
                self.scenario = scenario
                self.sensors = Sensors(scenario)
                self.next_tick = 0
            return True
        return False

    def start(self) -> None:
        """Subscribe to the state, then announce the relay: the world starts once it sees it."""
        self.bus.subscribe_typed(self.keys.world_state, WorldState.decode, self._on_state, self.events.reject)
        self.bus.declare_token(self.keys.alive_relay(self.name))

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
            if st.tick != self.next_tick:
                self.missed_ticks += 1
                if self.stateful:
                    self.events.emit("relay_missed_ticks", None,
                                     f"relay {self.name} got tick {st.tick}, expected {self.next_tick}: seeded "
                                     "sensing noise and faults are no longer the world's", tick=st.tick)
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
            deliveries = sensors.payloads(state, tick)  # the bytes the world would have sent
            for i in self.robots:
                for payload in deliveries[i]:
                    self._pubs[i].put(payload)
                    self.published += 1

    def describe(self) -> str:
        """One line on what this relay did: states in, sensing messages out, ticks missed."""
        return (f"relay {self.name} for robots {self.robots}: {self.states} states in, "
                f"{self.published} sensing messages out, {self.missed_ticks} ticks missed")


def run_relay(bus: Bus, keys: Keys, robots: list[int], name: str, stop: threading.Event) -> str:
    """Serve until stopped: learn the scenario from the world, then relay every tick."""
    relay = Relay(bus, keys, robots, name)
    while not stop.is_set() and not relay.fetch_scenario():
        stop.wait(0.5)
    if stop.is_set():
        return relay.describe()
    relay.start()
    relay.events.emit("relay_ready", None, f"relay {name} serves robots {robots}", robots=robots)
    while not stop.is_set():
        relay.events.flush_rejections()
        stop.wait(0.5)
    relay.events.emit("relay_exit", None, relay.describe(), published={"sense": relay.published},
                      robots=robots, missed_ticks=relay.missed_ticks)
    return relay.describe()
