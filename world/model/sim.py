"""The world's tick order, in one place: `WorldSim` drives the pure transition of
`world.model.transition` with the scenario's emulated hardware, metrics and monitors.

One tick, for every driver (the world process, `reference_run`, the relay's sensing and
`zenform resim`): `set_alive` (who commands a body; lost robots held or removed),
`observe` (the tick's truth; the metrics and monitors take it in), then the driver's
exchange (sensing out, commands back), then `apply_commands` (through the command link)
and `advance` (integrate). `step` runs exactly that order. `reference_run` drives it with
the control law in one process, so a distributed lockstep run can be checked against it
bit for bit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from protocol import Goal, Sense
from world.scenario.faultplan import PROCESS_KINDS, Fault
from world.scenario.specs import Scenario

from .commands import CommandBuffer
from .metrics import Metrics
from .monitors import Monitors
from .resume_point import ResumePoint
from .transition import CommandLink, Commands, Model, Sensors, State, Tick, ring_goals

__all__ = ["Commands", "Exchange", "State", "Tick", "WorldSim", "reference_run", "ring_goals"]

# The driver's part of a tick: given the tick observed and the robots whose goal changed, send
# the sensing and return the commands that came back (None: the last tick, nothing to integrate).
Exchange = Callable[[Tick, list[int]], "Commands | CommandBuffer | None"]


class WorldSim:
    """One scenario's world: its state, sensors, command link, partitions, metrics and monitors.
    `present` marks bodies on the plane, `alive` the robots whose commands move them (a lost
    robot's body is held where it is)."""

    def __init__(self, scenario: Scenario, resume: ResumePoint | None = None) -> None:
        self.sc = scenario
        self.n = scenario.count
        self.model = Model(scenario)
        # A resumed world starts at the last state of a crashed one's log, with new seeded
        # segments of the random streams (see `world.model.resume_point`).
        self.resumed_from = resume
        self.first_tick = 0 if resume is None else resume.tick
        self.state: State = self.model.initial() if resume is None else resume.state(self.model)
        segment = None if resume is None else resume.tick
        self.sensors = Sensors(scenario, segment=segment)
        self.cmd_link = CommandLink(scenario, segment=segment)
        self.partitions: list[Fault] = [f for f in scenario.faults if f.kind == "partition"]
        self.metrics = Metrics(scenario.radii_m, scenario.gaps_rad)
        m = scenario.monitors
        self.monitors = Monitors(m.safety_distance_m, m.divergence_window_s)

    # The state, read-only: drivers change it only through the methods below.
    @property
    def pos(self) -> np.ndarray:
        """(N, 2) body positions at the current tick, m."""
        return self.state.pos

    @property
    def u(self) -> np.ndarray:
        """(N, 2) the command each body holds: the model's input (m/s; unicycle (v, ω); double integrator m/s²)."""
        return self.state.u

    @property
    def heading(self) -> np.ndarray | None:
        """(N,) each body's heading, rad, for a model with one (a unicycle); None for the others."""
        return self.state.heading

    @property
    def alive(self) -> np.ndarray:
        """(N,) robots whose commands move their bodies."""
        return self.state.alive

    @property
    def present(self) -> np.ndarray:
        """(N,) bodies on the plane (a lost robot under "remove" is not)."""
        return self.state.present

    @property
    def goals(self) -> list[Goal]:
        """Every robot's current goal, as re-sent after the formation last changed."""
        return list(self.state.goals)

    @property
    def base_goals(self) -> list[Goal]:
        """The scenario's goals for the full formation, before any robot was lost."""
        return list(self.model.base_goals)

    @property
    def disturbance(self):
        """The scenario's disturbance field (see `world.model.dynamics.Disturbance`)."""
        return self.model.disturbance

    def anchor(self, pos: np.ndarray, vel: np.ndarray, heading: np.ndarray | None) -> None:
        """Put the bodies where a log has them (`zenform resim`'s per-tick check): positions,
        a unicycle's headings, a double integrator's velocities; the commands held stay."""
        st = self.state
        self.state = dataclasses.replace(
            st, pos=np.array(pos, dtype=float),
            heading=st.heading if st.heading is None or heading is None else np.array(heading, dtype=float),
            body_vel=None if st.body_vel is None else np.array(vel, dtype=float), resumed_vel=None)

    def add_fault(self, fault: Fault) -> None:
        """A fault `zenform chaos` added while running: sensing, command link or partition."""
        if fault.kind == "partition":
            self.partitions.append(fault)
        elif fault.kind not in PROCESS_KINDS:
            self.sensors.add_fault(fault)
            self.cmd_link.add_fault(fault)

    def set_alive(self, alive: np.ndarray, present: np.ndarray | None = None) -> list[int]:
        """Which robots command their bodies now; returns the robots whose goal changed (to be
        re-sent). `present` given (resim, from a log) sets the bodies on the plane as logged."""
        if present is not None:
            self.state = dataclasses.replace(self.state, alive=np.asarray(alive, dtype=bool).copy(),
                                             present=np.asarray(present, dtype=bool).copy())
            return []
        self.state, changed = self.model.with_alive(self.state, alive)
        return changed

    def partitioned(self, t_s: float) -> np.ndarray:
        """Robots cut off from the world at this time."""
        cut = np.zeros(self.n, dtype=bool)
        for f in self.partitions:
            if f.active(t_s):
                cut[list(f.robots)] = True
        return cut

    def observe(self, k: int) -> Tick:
        """The world at tick k (before its commands); the metrics and monitors take it in."""
        if self.state.k != k:
            self.state = dataclasses.replace(self.state, k=k)
        tick = self.model.observe(self.state)
        m = self.metrics
        broken = m.record(tick.t_s, self.state.pos, tick.target_pos, self.state.present, geometry=tick.geometry)
        events = self.monitors.update(tick.t_s, m.radial_error_max_m, m.spacing_error_max_rad,
                                      m.last_min_pair_distance_m)
        return dataclasses.replace(tick, order_broken_now=broken, monitor_events=tuple(events))

    def sensing(self, tick: Tick) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every robot's relative measurements at this tick (see `Sensors.measure`)."""
        return self.sensors.measure(self.state, tick)

    def senses(self, tick: Tick) -> list[list[Sense]]:
        """What reaches each robot at this tick (see `Sensors.senses`)."""
        return self.sensors.senses(self.state, tick)

    def sense_payloads(self, tick: Tick) -> list[tuple[bytes, ...]]:
        """`senses(tick)`, encoded (see `Sensors.payloads`)."""
        return self.sensors.payloads(self.state, tick)

    def apply_commands(self, tick: Tick, received: Commands | CommandBuffer) -> None:
        """The commands that reached the world for this tick, through the command link's faults;
        a robot whose command does not arrive keeps its last one (zero-order hold)."""
        self.state = dataclasses.replace(self.state, u=self.cmd_link.deliver(tick, received, self.state.u))

    def advance(self, tick: Tick) -> None:
        """Integrate over the tick with the commands held (`Model.transition`)."""
        self.state = self.model.transition(self.state, tick, self.state.u)

    def step(self, k: int, alive: np.ndarray, exchange: Exchange, present: np.ndarray | None = None) -> Tick:
        """One whole tick in the one order every driver uses (see the module docstring)."""
        changed = self.set_alive(alive, present)
        tick = self.observe(k)
        received = exchange(tick, changed)
        if received is not None:
            self.apply_commands(tick, received)
            self.advance(tick)
        return tick


def reference_run(scenario: Scenario) -> tuple[dict, WorldSim]:
    """The whole scenario in one process: the world of `WorldSim`, each robot's `agents.law.step`
    (through its model's `agents.models.controller`).

    Same arithmetic as a distributed lockstep run with no missed deadline and no
    process fault, so the two agree bit for bit.
    """
    from agents.in_process import InProcessRobots

    sim = WorldSim(scenario)
    robots = InProcessRobots(sim.model.base_goals[0], sim.n)  # every robot's law and model are the scenario's

    def robots_answer(tick: Tick, _changed: list[int]) -> Commands | None:
        if tick.k == scenario.ticks:
            return None
        received: Commands = {}
        for i, delivered in enumerate(sim.senses(tick)):
            for sense in delivered:
                received.setdefault(i, robots.answer(i, sense, sim.goals[i]))
        return received

    for k in range(scenario.ticks + 1):
        sim.step(k, ~sim.partitioned(k / scenario.tick_hz), robots_answer)
    return sim.metrics.summary(), sim
