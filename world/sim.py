"""The world's state transition, free of any bus: observe a tick, then advance it.

`WorldSim` is what the world process runs, faults included (the link, sensor and
partition faults of the scenario are emulated here, deterministically from its
seed); `reference_run` drives the same code with the same control law in one
process, so a distributed lockstep run can be checked against it bit for bit.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np

from protocol import Goal, Sense
from protocol.messages import encode_senses

from . import dynamics, sensing
from .faultplan import LINK_KINDS, SENSOR_KINDS
from .links import LinkEmulator, apply_sensor_faults
from .metrics import Metrics
from .monitors import Monitors
from .placement import initial_positions
from .specs import Scenario


@dataclass(frozen=True)
class Tick:
    """What the world observes at tick k: time, target, the bodies' velocities."""

    k: int
    t_s: float
    t_ns: int
    target_pos: np.ndarray
    target_vel: np.ndarray
    vel: np.ndarray
    order_broken_now: bool  # an order violation starts at this tick
    monitor_events: tuple[tuple[str, str, dict], ...] = ()


def ring_goals(base: list[Goal], present: np.ndarray, seq: int) -> list[Goal]:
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


class WorldSim:
    """Positions, held commands, faults and metrics of one scenario. `present` marks bodies on the
    plane, `alive` the robots whose commands move them (a lost robot's body is held where it is)."""

    def __init__(self, scenario: Scenario) -> None:
        self.sc = scenario
        n = self.n = scenario.count
        self.base_goals: list[Goal] = scenario.goals()
        self.goals: list[Goal] = list(self.base_goals)
        self.goal_seq = 0
        self.pos = initial_positions(scenario, scenario.rng("initial"))
        _, tvel = dynamics.target_state(scenario.target, 0.0)
        self.u = np.tile(np.asarray(tvel, dtype=float), (n, 1))  # v_i(0) = v_c(0)
        self.disturbance = dynamics.build_disturbance(scenario.disturbances, n, scenario.rng("disturbance"))
        self.noise_rng = scenario.rng("sensing")
        self.alive = np.ones(n, dtype=bool)
        self.present = np.ones(n, dtype=bool)
        self.metrics = Metrics(scenario.radii_m, scenario.gaps_rad)
        m = scenario.monitors
        self.monitors = Monitors(m.safety_distance_m, m.divergence_window_s)
        faults = scenario.faults
        self.sensor_faults = [f for f in faults if f.kind in SENSOR_KINDS]
        self.partitions = [f for f in faults if f.kind == "partition"]
        link = [f for f in faults if f.kind in LINK_KINDS]
        self.sense_link = LinkEmulator([f for f in link if f.link == "sense"], n, scenario.tick_hz,
                                       scenario.rng("faults.sense"))
        self.cmd_link = LinkEmulator([f for f in link if f.link == "cmd"], n, scenario.tick_hz,
                                     scenario.rng("faults.cmd"))
        self.fault_rng = scenario.rng("faults.sensor")

    def set_alive(self, alive: np.ndarray) -> list[int]:
        """Which robots command their bodies now. Under lost_policy "remove" a lost robot's body
        leaves the plane and its neighbours' goals close the gap; returns the robots whose goal
        changed (to be re-sent)."""
        self.alive = np.asarray(alive, dtype=bool).copy()
        if self.sc.robots.lost_policy != "remove" or (self.alive == self.present).all():
            return []
        self.present = self.alive.copy()
        self.goal_seq += 1
        new = ring_goals(self.base_goals, self.present, self.goal_seq)
        changed = [i for i in range(self.n) if (new[i].gap_next_rad, new[i].gap_prev_rad)
                   != (self.goals[i].gap_next_rad, self.goals[i].gap_prev_rad)]
        self.goals = new
        return changed

    def partitioned(self, t_s: float) -> np.ndarray:
        """Robots cut off from the world at this time."""
        cut = np.zeros(self.n, dtype=bool)
        for f in self.partitions:
            if f.active(t_s):
                cut[list(f.robots)] = True
        return cut

    def observe(self, k: int) -> Tick:
        """The world at tick k (before its commands): records the metrics of that instant."""
        t_s = k / self.sc.tick_hz
        tpos, tvel = dynamics.target_state(self.sc.target, t_s)
        tpos, tvel = np.asarray(tpos, dtype=float), np.asarray(tvel, dtype=float)
        vel = dynamics.velocity(self.pos, self.u, t_s, self.disturbance)
        vel[~self.alive] = 0.0
        m = self.metrics
        broken = m.record(t_s, self.pos, tpos, self.present)
        events = self.monitors.update(t_s, m.radial_error_max_m, m.spacing_error_max_rad,
                                      m.last_min_pair_distance_m)
        return Tick(k, t_s, round(k * 1e9 / self.sc.tick_hz), tpos, tvel, vel, broken, tuple(events))

    def sensing(self, tick: Tick) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every robot's view at this tick, vectorised: (target_rel, next_rel, prev_rel), each (N, 4),
        NaN rows for a neighbour not sensed; sensor faults applied."""
        nxt, prv = sensing.neighbours(self.pos, tick.target_pos, self.present)
        noise = self.sc.sensing
        rel_t, rel_n, rel_p = sensing.relative_measurements(
            self.pos, tick.vel, tick.target_pos, tick.target_vel, nxt, prv, noise_rng=self.noise_rng,
            noise_std_m=noise.noise_std_m, noise_std_mps=noise.noise_std_mps)
        if self.sensor_faults:
            apply_sensor_faults(self.sensor_faults, tick.t_s, rel_t, rel_n, rel_p, self.fault_rng)
        return rel_t, rel_n, rel_p

    def senses(self, tick: Tick) -> list[list[Sense]]:
        """What reaches each robot at this tick: usually one Sense; none when lost, partitioned or
        dropped; an older one when delayed; two when duplicated. Each is labelled with this tick,
        which the robot's command answers, and keeps the time it was measured at."""
        rel_t, rel_n, rel_p = (a.tolist() for a in self.sensing(tick))
        tv = (float(tick.target_vel[0]), float(tick.target_vel[1]))
        out: list[list[Sense]] = []
        emulate = bool(self.sense_link.faults)
        for i in range(self.n):
            if not self.alive[i]:
                out.append([])
                continue
            rn, rp = rel_n[i], rel_p[i]
            sense = Sense(tick.k, tick.t_ns, tuple(rel_t[i]), None if math.isnan(rn[0]) else tuple(rn),
                          None if math.isnan(rp[0]) else tuple(rp), tv)
            if not emulate:
                out.append([sense])
                continue
            self.sense_link.send(tick.k, tick.t_s, i, sense)
            out.append([s if s.tick == tick.k else dataclasses.replace(s, tick=tick.k)
                        for s in self.sense_link.due(tick.k, i)])
        return out

    def sense_payloads(self, tick: Tick) -> list[list[bytes]]:
        """`senses(tick)`, encoded: the same bytes, built for all robots at once when no sensing-link
        fault has to hold, drop or duplicate individual messages."""
        if self.sense_link.faults:
            return [[s.encode() for s in delivered] for delivered in self.senses(tick)]
        rel_t, rel_n, rel_p = self.sensing(tick)
        tv = (float(tick.target_vel[0]), float(tick.target_vel[1]))
        payloads = encode_senses(tick.k, tick.t_ns, rel_t, rel_n, rel_p, tv)
        return [[p] if alive else [] for p, alive in zip(payloads, self.alive.tolist(), strict=True)]

    def apply_commands(self, tick: Tick, received: dict[int, tuple[float, float]]) -> None:
        """The commands that reached the world for this tick, through the command link's faults;
        a robot whose command does not arrive keeps its last one (zero-order hold)."""
        if not self.cmd_link.faults:
            if received:  # one scatter, not a numpy item assignment per robot
                m = len(received)
                ids = np.fromiter(received, dtype=np.int64, count=m)
                self.u[ids] = np.fromiter(itertools.chain.from_iterable(received.values()), dtype=float,
                                          count=2 * m).reshape(m, 2)
            return
        for rid in sorted(received):
            self.cmd_link.send(tick.k, tick.t_s, rid, received[rid])
        for rid in range(self.n):
            arrived = self.cmd_link.due(tick.k, rid)
            if arrived:
                self.u[rid] = arrived[-1]

    def advance(self, tick: Tick) -> None:
        """Integrate r' = u + g(r, t) over the tick with the commands held; lost bodies stay put
        (held in place, or off the plane until their robot returns)."""
        held = ~self.alive
        before = self.pos[held]
        self.pos = dynamics.step(self.pos, self.u, tick.t_s, self.sc.dt_s, self.disturbance)
        self.pos[held] = before


def reference_run(scenario: Scenario) -> tuple[dict, WorldSim]:
    """The whole scenario in one process: the world of `WorldSim`, each robot's `agents.law.step`.

    Same arithmetic as a distributed lockstep run with no missed deadline and no
    process fault, so the two agree bit for bit.
    """
    from agents.law import initial_state, step

    sim = WorldSim(scenario)
    states = [initial_state() for _ in range(sim.n)]
    for k in range(scenario.ticks + 1):
        sim.set_alive(~sim.partitioned(k / scenario.tick_hz))
        tick = sim.observe(k)
        if k == scenario.ticks:
            break
        received = {}
        for i, delivered in enumerate(sim.senses(tick)):
            for sense in delivered:
                u, states[i] = step(sense, sim.goals[i], states[i])
                received.setdefault(i, u)
        sim.apply_commands(tick, received)
        sim.advance(tick)
    return sim.metrics.summary(), sim
