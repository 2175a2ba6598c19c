"""The world as an explicit state transition, in the shape of Gymnasium's `FuncEnv`.

`State` is frozen: the tick, where the bodies are, the commands they hold, which robots
command their bodies (`alive`) and which bodies are on the plane (`present`), and the
goals. `Model` holds what the scenario fixes (target motion, the disturbance field, the
tick) and gives the pure functions of a state:

    state = model.initial()
    tick = model.observe(state)                   # target, velocities, the CCW ring at state.k
    state = model.transition(state, tick, u)      # one tick later, with the commands u held
    state, changed = model.with_alive(state, a)   # lost robots: held in place, or off the plane

The world's emulated hardware carries seeded random streams, so it is explicit and apart:
`Sensors` (what each robot measures, sensor faults, the sensing link) and `CommandLink`
(the command link's faults). Metrics and monitors observe ticks (`world.model.metrics`,
`world.model.monitors`). `world.model.sim.WorldSim.step` is the one tick order every driver uses.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np

from protocol import Goal, Sense
from protocol.messages import encode_senses
from world.scenario.faultplan import LINK_KINDS, SENSOR_KINDS, Fault
from world.scenario.placement import initial_positions
from world.scenario.specs import DoubleIntegratorModel, PointModel, Scenario, UnicycleModel
from world.scenario.target import target_state

from . import dynamics, sensing
from .commands import CommandBuffer
from .links import LinkEmulator, apply_sensor_faults

Commands = dict[int, tuple[float, float]]  # robot -> the command that reached the world


@dataclass(frozen=True)
class State:
    """The world at the start of tick `k`, before that tick's commands."""

    k: int
    pos: np.ndarray  # (N, 2) bodies, m
    u: np.ndarray  # (N, 2) the command each body holds, m/s
    alive: np.ndarray  # (N,) robots whose commands move their bodies
    present: np.ndarray  # (N,) bodies on the plane (a removed lost robot is not)
    goals: tuple[Goal, ...]
    goal_seq: int = 0
    # The robot model's own state, None for points: a unicycle's heading (N,) rad, a double
    # integrator's velocity (N, 2) m/s. `pos` is always the reference point, `u` the model's input.
    heading: np.ndarray | None = None
    body_vel: np.ndarray | None = None
    # A resumed unicycle's first tick: the logged velocities, observed as they are (M(θ) of
    # M(θ)⁻¹ v is v only up to rounding); None once a tick has been integrated.
    resumed_vel: np.ndarray | None = None

    @property
    def n(self) -> int:
        """How many bodies (slots) the state holds."""
        return self.pos.shape[0]


@dataclass(frozen=True)
class Tick:
    """What the world observes at tick k: time, target, the bodies' velocities, the CCW ring.

    `geometry` (angles about the target, the CCW ring of the bodies present, each one's
    neighbours) is computed once and shared by the metrics and the sensing. `order_broken_now`
    and `monitor_events` are what the metrics and monitors saw at this tick (set by the driver)."""

    k: int
    t_s: float
    t_ns: int
    target_pos: np.ndarray
    target_vel: np.ndarray
    vel: np.ndarray
    order_broken_now: bool = False  # an order violation starts at this tick
    monitor_events: tuple[tuple[str, str, dict], ...] = ()
    geometry: sensing.Geometry | None = None


def ring_goals(base: list[Goal] | tuple[Goal, ...], present: np.ndarray, seq: int) -> list[Goal]:
    """Goals for the robots on the plane: a missing robot's arc goes to its predecessor, so the
    formation keeps its shape with a gap (the predecessor's gap becomes the sum of the two)."""
    n = len(base)
    ids = [i for i in range(n) if present[i]]
    out = list(base)
    if len(ids) == n or not ids:
        return [dataclasses.replace(g, seq=seq) for g in base]
    for pos, i in enumerate(ids):
        j = ids[(pos + 1) % len(ids)]
        span = (j - i) % n or n
        gap = math.fsum(base[(i + s) % n].gap_next_rad for s in range(span))
        out[i] = dataclasses.replace(out[i], gap_next_rad=gap, seq=seq)
        out[j] = dataclasses.replace(out[j], gap_prev_rad=gap, seq=seq)
    return [dataclasses.replace(g, seq=seq) for g in out]


class Model:
    """What a scenario fixes, and the pure functions of a `State` (see the module docstring)."""

    def __init__(self, scenario: Scenario) -> None:
        self.sc = scenario
        self.n = scenario.count
        self.base_goals: tuple[Goal, ...] = tuple(scenario.goals())
        # The disturbance's per-robot phases are drawn once, from the scenario seed: parameters.
        self.disturbance = dynamics.build_disturbance(scenario.disturbances, self.n, scenario.rng("disturbance"))
        self.robot_model = scenario.robots.model
        self.point = isinstance(self.robot_model, PointModel)

    def initial(self) -> State:
        """Tick 0: the scenario's start, every robot moving with the target (v_i(0) = v_c(0)).

        A unicycle starts with a seeded random heading (its own stream, "initial.heading") and the
        inputs that move its reference point with the target, within its limits; a double
        integrator with the target's velocity and no acceleration."""
        n = self.n
        pos = initial_positions(self.sc, self.sc.rng("initial"))
        _, tvel = target_state(self.sc.target, 0.0)
        u = np.tile(np.asarray(tvel, dtype=float), (n, 1))
        ones = np.ones(n, dtype=bool)
        model = self.robot_model
        if isinstance(model, UnicycleModel):
            heading = self.sc.rng("initial.heading").uniform(-math.pi, math.pi, size=n)
            u = dynamics.saturate(model, dynamics.unicycle_inputs(heading, u, model.offset_m))
            return State(0, pos, u, ones, ones.copy(), self.base_goals, 0, heading=heading)
        if isinstance(model, DoubleIntegratorModel):
            return State(0, pos, np.zeros((n, 2)), ones, ones.copy(), self.base_goals, 0, body_vel=u)
        return State(0, pos, u, ones, ones.copy(), self.base_goals, 0)

    def with_alive(self, state: State, alive: np.ndarray) -> tuple[State, list[int]]:
        """Which robots command their bodies now. Under lost_policy "remove" a lost robot's body
        leaves the plane and its neighbours' goals close the gap; also returns the robots whose
        goal changed (to be re-sent)."""
        alive = np.asarray(alive, dtype=bool).copy()
        if self.sc.robots.lost_policy != "remove" or (alive == state.present).all():
            return dataclasses.replace(state, alive=alive), []
        seq = state.goal_seq + 1
        new = ring_goals(self.base_goals, alive, seq)
        old = state.goals
        changed = [i for i in range(self.n) if (new[i].gap_next_rad, new[i].gap_prev_rad)
                   != (old[i].gap_next_rad, old[i].gap_prev_rad)]
        return dataclasses.replace(state, alive=alive, present=alive.copy(), goals=tuple(new), goal_seq=seq), changed

    def observe(self, state: State) -> Tick:
        """The world at the state's tick: target, each body's velocity (a lost one's is 0), and
        the CCW ring of the bodies present."""
        k = state.k
        t_s = k / self.sc.tick_hz
        tpos, tvel = target_state(self.sc.target, t_s)
        tpos, tvel = np.asarray(tpos, dtype=float), np.asarray(tvel, dtype=float)
        if self.point:
            vel = dynamics.velocity(state.pos, state.u, t_s, self.disturbance)
        else:
            vel = self._model_velocity(state, t_s)
        vel[~state.alive] = 0.0
        return Tick(k, t_s, round(k * 1e9 / self.sc.tick_hz), tpos, tvel, vel,
                    geometry=sensing.geometry(state.pos, tpos, state.present))

    def transition(self, state: State, tick: Tick, u: np.ndarray) -> State:
        """One tick later: r' = u + g(r, t) integrated over the tick with the commands `u` held;
        lost bodies stay put (held in place, or off the plane until their robot returns)."""
        held = ~state.alive
        if not self.point:
            return self._model_transition(state, tick, u, held)
        pos = dynamics.step(state.pos, u, tick.t_s, self.sc.dt_s, self.disturbance)
        if held.any():
            pos[held] = state.pos[held]
        return dataclasses.replace(state, k=state.k + 1, pos=pos, u=u)

    def _model_velocity(self, state: State, t_s: float) -> np.ndarray:
        """The reference points' velocities (a new array) for a model other than a point."""
        model = self.robot_model
        if isinstance(model, UnicycleModel):
            assert state.heading is not None
            if state.resumed_vel is not None:
                return np.array(state.resumed_vel, dtype=float)
            ref = dynamics.unicycle_reference_velocity(state.heading, state.u, model.offset_m)
            return dynamics.velocity(state.pos, ref, t_s, self.disturbance)
        assert state.body_vel is not None
        return np.array(state.body_vel, dtype=float)

    def _model_transition(self, state: State, tick: Tick, u: np.ndarray, held: np.ndarray) -> State:
        """`transition` for a unicycle or a double integrator: the inputs saturated at the model's
        limits (whatever a robot or a babbler sent), then integrated; a held body stays put (a
        double integrator's also stops)."""
        model, dt = self.robot_model, self.sc.dt_s
        u = dynamics.saturate(model, u)
        if isinstance(model, UnicycleModel):
            assert state.heading is not None
            pos, heading = dynamics.unicycle_step(state.pos, state.heading, u, model.offset_m, tick.t_s, dt,
                                                  self.disturbance)
            if held.any():
                pos[held], heading[held] = state.pos[held], state.heading[held]
            return dataclasses.replace(state, k=state.k + 1, pos=pos, u=u, heading=heading, resumed_vel=None)
        assert state.body_vel is not None
        pos, vel = dynamics.double_integrator_step(state.pos, state.body_vel, u, tick.t_s, dt, self.disturbance)
        if held.any():
            pos[held], vel[held] = state.pos[held], 0.0
        return dataclasses.replace(state, k=state.k + 1, pos=pos, u=u, body_vel=vel)


class Sensors:
    """Each robot's sensors and sensing link: relative measurements, seeded noise, sensor faults,
    and the link's delays, drops and duplicates. Its random streams advance with every tick it
    senses, so the world and a relay that sense the same ticks send the same bytes."""

    def __init__(self, scenario: Scenario, faults: list[Fault] | None = None, segment: int | None = None) -> None:
        self.sc = scenario
        self.n = scenario.count
        faults = list(scenario.faults if faults is None else faults)
        self.noise_rng = scenario.rng("sensing", segment)
        self.fault_rng = scenario.rng("faults.sensor", segment)
        self.sensor_faults = [f for f in faults if f.kind in SENSOR_KINDS]
        self.link = LinkEmulator([f for f in faults if f.kind in LINK_KINDS and f.link == "sense"], self.n,
                                 scenario.tick_hz, scenario.rng("faults.sense", segment))

    @property
    def own_state(self) -> bool:
        """Whether each sense carries the robot's own state too (a unicycle's heading, a double
        integrator's velocity): every model but the point."""
        return not isinstance(self.sc.robots.model, PointModel)

    def _own_state(self, state: State, tick: Tick) -> list[dict] | None:
        """Each robot's own-state fields of its Sense (exact: no noise, no sensor fault), or None
        for points. The heading comes from the state, the velocity from the tick (what
        `world/state` carries, so a relay computes the same)."""
        model = self.sc.robots.model
        if isinstance(model, UnicycleModel) and state.heading is not None:
            return [{"heading": h} for h in state.heading.tolist()]
        if isinstance(model, DoubleIntegratorModel):
            return [{"vel": (vx, vy)} for vx, vy in tick.vel.tolist()]
        return None

    def add_fault(self, fault: Fault) -> None:
        """A fault added while running (`zenform chaos`)."""
        if fault.kind in SENSOR_KINDS:
            self.sensor_faults.append(fault)
        elif fault.kind in LINK_KINDS and fault.link == "sense":
            self.link.faults.append(fault)

    @property
    def stateful(self) -> bool:
        """Whether what is sensed depends on earlier ticks (seeded noise, sensor or link faults)."""
        s = self.sc.sensing
        return bool(s.noise_std_m or s.noise_std_mps or self.sensor_faults or self.link.faults)

    def measure(self, state: State, tick: Tick) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every robot's view at this tick, vectorised: (target_rel, next_rel, prev_rel), each (N, 4),
        NaN rows for a neighbour not sensed; sensor faults applied."""
        g = tick.geometry or sensing.geometry(state.pos, tick.target_pos, state.present)
        nxt, prv = g.next_idx, g.prev_idx
        noise = self.sc.sensing
        rel_t, rel_n, rel_p = sensing.relative_measurements(
            state.pos, tick.vel, tick.target_pos, tick.target_vel, nxt, prv, noise_rng=self.noise_rng,
            noise_std_m=noise.noise_std_m, noise_std_mps=noise.noise_std_mps)
        if self.sensor_faults:
            apply_sensor_faults(self.sensor_faults, tick.t_s, rel_t, rel_n, rel_p, self.fault_rng)
        return rel_t, rel_n, rel_p

    def senses(self, state: State, tick: Tick) -> list[list[Sense]]:
        """What reaches each robot at this tick: usually one Sense; none when lost, partitioned or
        dropped; an older one when delayed; two when duplicated. Each is labelled with this tick,
        which the robot's command answers, and keeps the time it was measured at."""
        rel_t, rel_n, rel_p = (a.tolist() for a in self.measure(state, tick))
        tv = (float(tick.target_vel[0]), float(tick.target_vel[1]))
        out: list[list[Sense]] = []
        emulate = bool(self.link.faults)
        alive = state.alive
        own = self._own_state(state, tick)
        for i in range(self.n):
            if not alive[i]:
                out.append([])
                continue
            rn, rp = rel_n[i], rel_p[i]
            sense = Sense(tick.k, tick.t_ns, tuple(rel_t[i]), None if math.isnan(rn[0]) else tuple(rn),
                          None if math.isnan(rp[0]) else tuple(rp), tv)
            if own is not None:
                sense = dataclasses.replace(sense, **own[i])
            if not emulate:
                out.append([sense])
                continue
            self.link.send(tick.k, tick.t_s, i, sense)
            out.append([s if s.tick == tick.k else dataclasses.replace(s, tick=tick.k)
                        for s in self.link.due(tick.k, i)])
        return out

    def payloads(self, state: State, tick: Tick) -> list[tuple[bytes, ...]]:
        """`senses(state, tick)`, encoded, a tuple a robot: the same bytes, built for all robots at
        once when no sensing-link fault has to hold, drop or duplicate individual messages."""
        if self.link.faults or self.own_state:
            return [tuple(s.encode() for s in delivered) for delivered in self.senses(state, tick)]
        rel_t, rel_n, rel_p = self.measure(state, tick)
        tv = (float(tick.target_vel[0]), float(tick.target_vel[1]))
        # One 1-tuple a robot, made by zip in C (a list a robot cost 1.3 ms more at 10,000 robots).
        deliveries: list[tuple[bytes, ...]] = list(zip(encode_senses(tick.k, tick.t_ns, rel_t, rel_n, rel_p, tv)))
        for i in np.flatnonzero(~state.alive).tolist():  # a dead robot is sent nothing
            deliveries[i] = ()
        return deliveries


class CommandLink:
    """The command link (robot -> world) with its faults: which commands reach the bodies."""

    def __init__(self, scenario: Scenario, faults: list[Fault] | None = None, segment: int | None = None) -> None:
        faults = list(scenario.faults if faults is None else faults)
        self.n = scenario.count
        self.emulator = LinkEmulator([f for f in faults if f.kind in LINK_KINDS and f.link == "cmd"], self.n,
                                     scenario.tick_hz, scenario.rng("faults.cmd", segment))

    @property
    def faults(self) -> list[Fault]:
        """The command link's faults, those added while running included."""
        return self.emulator.faults

    def add_fault(self, fault: Fault) -> None:
        """A fault added while running (`zenform chaos`)."""
        if fault.kind in LINK_KINDS and fault.link == "cmd":
            self.emulator.faults.append(fault)

    def deliver(self, tick: Tick, received: Commands | CommandBuffer, u: np.ndarray) -> np.ndarray:
        """The commands each body holds after this tick's answers (`received`) went through the
        link; a robot whose command does not arrive keeps its last one (zero-order hold)."""
        u = u.copy()
        if isinstance(received, CommandBuffer):
            if not self.emulator.faults:
                received.take_into(u)  # one gather and one scatter
                return u
            received = received.to_dict()
        if not self.emulator.faults:
            if received:  # one scatter, not a numpy item assignment per robot
                m = len(received)
                ids = np.fromiter(received, dtype=np.int64, count=m)
                u[ids] = np.fromiter(itertools.chain.from_iterable(received.values()), dtype=float,
                                     count=2 * m).reshape(m, 2)
            return u
        for rid in sorted(received):
            self.emulator.send(tick.k, tick.t_s, rid, received[rid])
        for rid in range(self.n):
            arrived = self.emulator.due(tick.k, rid)
            if arrived:
                u[rid] = arrived[-1]
        return u
