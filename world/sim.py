"""The world's state transition, free of any bus: observe a tick, then advance it.

`WorldSim` is what the world process runs; `reference_run` drives the same code
with the same control law in one process, so a distributed lockstep run can be
checked against it bit for bit (and a benchmark can time the world alone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol import Goal, Sense

from . import dynamics, sensing
from .metrics import Metrics
from .scenario import Scenario, initial_positions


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


class WorldSim:
    """Positions, held commands and metrics of one scenario; `present` marks bodies on the plane,
    `alive` the robots whose commands move them (a lost robot's body is held where it is)."""

    def __init__(self, scenario: Scenario) -> None:
        self.sc = scenario
        n = self.n = scenario.count
        self.goals: list[Goal] = scenario.goals()
        self.pos = initial_positions(scenario, scenario.rng("initial"))
        _, tvel = dynamics.target_state(scenario.target, 0.0)
        self.u = np.tile(np.asarray(tvel, dtype=float), (n, 1))  # v_i(0) = v_c(0)
        self.disturbance = dynamics.build_disturbance(scenario.disturbances, n, scenario.rng("disturbance"))
        self.noise_rng = scenario.rng("sensing")
        self.alive = np.ones(n, dtype=bool)
        self.present = np.ones(n, dtype=bool)
        self.metrics = Metrics(scenario.radii_m, scenario.gaps_rad)

    def observe(self, k: int) -> Tick:
        """The world at tick k (before its commands): records the metrics of that instant."""
        t_s = k / self.sc.tick_hz
        tpos, tvel = dynamics.target_state(self.sc.target, t_s)
        tpos, tvel = np.asarray(tpos, dtype=float), np.asarray(tvel, dtype=float)
        vel = dynamics.velocity(self.pos, self.u, t_s, self.disturbance)
        vel[~self.alive] = 0.0
        broken = self.metrics.record(t_s, self.pos, tpos, self.present)
        return Tick(k, t_s, round(k * 1e9 / self.sc.tick_hz), tpos, tvel, vel, broken)

    def senses(self, tick: Tick) -> list[Sense | None]:
        """Each robot's perception at this tick (None for robots not alive)."""
        nxt, prv = sensing.neighbours(self.pos, tick.target_pos, self.present)
        noise = self.sc.sensing
        rel_t, rel_n, rel_p = sensing.relative_measurements(
            self.pos, tick.vel, tick.target_pos, tick.target_vel, nxt, prv, noise_rng=self.noise_rng,
            noise_std_m=noise.noise_std_m, noise_std_mps=noise.noise_std_mps)
        rel_t, rel_n, rel_p = rel_t.tolist(), rel_n.tolist(), rel_p.tolist()
        tv = (float(tick.target_vel[0]), float(tick.target_vel[1]))
        out: list[Sense | None] = []
        for i in range(self.n):
            if not self.alive[i]:
                out.append(None)
                continue
            rn, rp = rel_n[i], rel_p[i]
            out.append(Sense(tick.k, tick.t_ns, tuple(rel_t[i]), None if math.isnan(rn[0]) else tuple(rn),
                             None if math.isnan(rp[0]) else tuple(rp), tv))
        return out

    def advance(self, tick: Tick) -> None:
        """Integrate r' = u + g(r, t) over the tick with the commands held; lost bodies stay put."""
        held = ~self.alive & self.present
        before = self.pos[held]
        self.pos = dynamics.step(self.pos, self.u, tick.t_s, self.sc.dt_s, self.disturbance)
        self.pos[held] = before


def reference_run(scenario: Scenario) -> tuple[dict, WorldSim]:
    """The whole scenario in one process: the world of `WorldSim`, each robot's `agents.law.step`.

    Same arithmetic as a distributed lockstep run with no missed deadline, so the two
    agree bit for bit.
    """
    from agents.law import initial_state, step

    sim = WorldSim(scenario)
    states = [initial_state() for _ in range(sim.n)]
    for k in range(scenario.ticks + 1):
        tick = sim.observe(k)
        if k == scenario.ticks:
            break
        for i, sense in enumerate(sim.senses(tick)):
            if sense is not None:
                u, states[i] = step(sense, sim.goals[i], states[i])
                sim.u[i] = u
        sim.advance(tick)
    return sim.metrics.summary(), sim
