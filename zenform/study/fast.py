"""The `fast` executor: the world and the law of `exact`, vectorised over robots and points.

`run_fast` runs P points of one robot count and tick rate at once, every quantity an array
of shape (P, N): the law itself (`agents.law.step_xp` over numpy: the one definition of
which the robot's `agents.law.step` is the scalar form, so forward-Euler v*, the three
feed-forward modes, saturation with anti-windup, the restart after a long silence and the
hold of a command that is not finite are the robot's), the world's sensing (the CCW ring,
seeded noise, a sensing link's constant delay and seeded drops drawn from the world's own
stream in its order), its integration (RK4 under a disturbance) and the metrics of
`world.model.metrics`. Points leave the arrays as they stop.

It is tested against `exact` on every shipped scenario (docs/studies.md gives the
tolerance). What it does not emulate it refuses before anything runs (`limits.fast_unsupported`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from agents.law import step_xp
from world.model import dynamics
from world.model.metrics import (
    CONVERGED_RADIAL_REL,
    CONVERGED_SPACING_RAD,
    min_pair_distance,
    radial_errors,
    spacing_errors,
)
from world.model.sensing import geometry, ring_is_ordered
from world.model.transition import ring_goals
from world.scenario.placement import initial_positions
from world.scenario.specs import ConstantVelocityTarget, Scenario, StaticTarget
from world.scenario.target import target_state

from .exact import SUMMARY_KEYS, process_events
from .limits import fast_unsupported
from .spec import StopRule
from .track import Tracker

__all__ = ["run_fast", "summary_of"]

TWO_PI = 2.0 * math.pi
_MODES = {"known": 0, "dob": 1, "none": 2}
_PAIRWISE_MAX_N = 256  # above this, the world's grid search per point


class _Group:
    """The state of P points of one robot count, as arrays (see the module docstring)."""

    # Per-point arrays, first axis P: kept or dropped together when points stop.
    _ARRAYS = ("pos", "wu", "alive", "present", "radius", "gap_next", "gap_prev", "k_r", "k_th", "k_w", "om0", "tau",
               "vmax", "eps", "mode", "desired", "vstar", "d", "w", "lu", "t_ns", "has_t", "delay", "ids",
               "hist_t", "hist_n", "hist_p", "hist_tv", "hist_sent", "static_tp", "cv_p0", "cv_v")
    _LISTS = ("scen", "dist", "link_rng", "link_mask", "link_drop", "noise_rng", "events", "base_goals", "goal_seq")

    def __init__(self, scenarios: list[Scenario]) -> None:
        sc0 = scenarios[0]
        self.n, self.hz = sc0.count, sc0.tick_hz
        n = self.n
        self.scen = list(scenarios)
        self.ids = np.arange(len(scenarios))
        self.pos = np.stack([initial_positions(s, s.rng("initial")) for s in scenarios])
        self.wu = np.stack([np.tile(target_state(s.target, 0.0)[1], (n, 1)) for s in scenarios])
        p = len(scenarios)
        self.alive = np.ones((p, n), dtype=bool)
        self.present = np.ones((p, n), dtype=bool)
        self.base_goals = [tuple(s.goals()) for s in scenarios]
        self.goal_seq = [0] * p
        self.radius = np.stack([s.radii_m for s in scenarios]).astype(float)
        self.gap_next = np.array([[g.gap_next_rad for g in gs] for gs in self.base_goals])
        self.gap_prev = np.array([[g.gap_prev_rad for g in gs] for gs in self.base_goals])
        c = [s.control for s in scenarios]
        col = lambda xs: np.array(xs, dtype=float)[:, None]  # noqa: E731
        self.k_r, self.k_th, self.k_w = col([x.k_r for x in c]), col([x.k_theta for x in c]), col([x.k_w for x in c])
        self.om0, self.tau = col([x.omega0 for x in c]), col([x.dob_tau_s for x in c])
        self.vmax = col([x.max_speed_mps for x in c])
        self.eps = col([gs[0].eps_rho_m for gs in self.base_goals])
        self.mode = np.array([_MODES[x.feedforward] for x in c])[:, None]
        gaps = np.stack([s.gaps_rad for s in scenarios]).astype(float)
        cum = np.concatenate([np.zeros((p, 1)), np.cumsum(gaps, axis=1)], axis=1)
        self.desired = np.empty((p, n))
        self.desired[:, :n - 1] = cum[:, 1:n] - cum[:, :n - 1]
        self.desired[:, n - 1] = (cum[:, 0] - cum[:, n - 1]) + cum[:, n]
        z = np.zeros((p, n, 2))
        self.vstar, self.d, self.w, self.lu = z.copy(), z.copy(), z.copy(), z.copy()
        self.t_ns = np.zeros((p, n), dtype=np.int64)
        self.has_t = np.zeros((p, n), dtype=bool)
        self.dist = [dynamics.build_disturbance(s.disturbances, n, s.rng("disturbance")) for s in scenarios]
        self.any_dist = any(not d.empty for d in self.dist)
        self.noise_rng = [s.rng("sensing") if (s.sensing.noise_std_m or s.sensing.noise_std_mps) else None
                          for s in scenarios]
        self.events = [process_events(s) for s in scenarios]
        self.any_events = any(self.events)
        # Targets: static and constant-velocity ones as arrays, others per point.
        self.static_tp = np.array([s.target.position_m if isinstance(s.target, (StaticTarget,
                                   ConstantVelocityTarget)) else (0.0, 0.0) for s in scenarios], dtype=float)
        self.cv_p0 = self.static_tp.copy()
        self.cv_v = np.array([s.target.velocity_mps if isinstance(s.target, ConstantVelocityTarget) else (0.0, 0.0)
                              for s in scenarios], dtype=float)
        kinds = {type(s.target) for s in scenarios}
        self.target_kind = ("static" if kinds == {StaticTarget} else
                            "cv" if kinds <= {StaticTarget, ConstantVelocityTarget} else "general")
        # The sensing link: per point, its faults' columns, the robots each applies to, the drops.
        self.link_rng, self.link_mask, self.link_drop = [], [], []
        delay = np.zeros((p, n), dtype=np.int64)
        for j, s in enumerate(scenarios):
            faults = [f for f in s.faults if f.kind in ("delay", "drop")]
            self.link_rng.append(s.rng("faults.sense") if faults else None)
            mask = np.zeros((n, len(faults)), dtype=bool)
            drop = np.full(len(faults), -1.0)  # probability, or -1 for a delay column
            for col_i, f in enumerate(faults):
                mask[list(f.robots) if f.robots else slice(None), col_i] = True
                if f.kind == "delay":
                    ticks = max(0, round(f.delay_ms * 1e-3 * s.tick_hz))
                    delay[j, mask[:, col_i]] += ticks
                else:
                    drop[col_i] = f.probability
            self.link_mask.append(mask)
            self.link_drop.append(drop)
        self.delay = delay
        self.any_link = any(r is not None for r in self.link_rng)
        depth = int(delay.max()) + 1 if self.any_link else 1
        self.depth = depth
        self.hist_t = np.zeros((p, depth, n, 4))
        self.hist_n = np.zeros((p, depth, n, 4))
        self.hist_p = np.zeros((p, depth, n, 4))
        self.hist_tv = np.zeros((p, depth, 2))
        self.hist_sent = np.zeros((p, depth, n), dtype=bool)
        self.hist_tns = np.zeros(depth, dtype=np.int64)

    @property
    def count(self) -> int:
        """How many points are still running."""
        return int(self.ids.shape[0])

    def keep(self, sel: np.ndarray) -> None:
        """Keep only the points `sel` (a boolean mask over the running ones)."""
        for name in self._ARRAYS:
            setattr(self, name, getattr(self, name)[sel])
        where = np.flatnonzero(sel).tolist()
        for name in self._LISTS:
            values = getattr(self, name)
            setattr(self, name, [values[j] for j in where])

    # --- the world ---------------------------------------------------------------------------

    def target(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(P, 2) target positions and velocities at t_s."""
        if self.target_kind == "static":
            return self.static_tp, np.zeros_like(self.static_tp)
        if self.target_kind == "cv":
            return self.cv_p0 + self.cv_v * t_s, self.cv_v
        states = [target_state(s.target, t_s) for s in self.scen]
        return np.stack([a for a, _ in states]), np.stack([b for _, b in states])

    def process_faults(self, k: int) -> None:
        """Kill and restart faults landing at tick k; under "remove", goals close the gaps."""
        for j, ev in enumerate(self.events):
            for kind, robots in ev.get(k, ()):
                for r in robots:
                    self.alive[j, r] = kind == "restart"
                    self.has_t[j, r] = False
                    for arr in (self.vstar, self.d, self.w, self.lu):
                        arr[j, r] = 0.0
            if k in ev and self.scen[j].robots.lost_policy == "remove" and \
                    not np.array_equal(self.alive[j], self.present[j]):
                self.goal_seq[j] += 1
                goals = ring_goals(self.base_goals[j], self.alive[j], self.goal_seq[j])
                self.present[j] = self.alive[j]
                self.gap_next[j] = [g.gap_next_rad for g in goals]
                self.gap_prev[j] = [g.gap_prev_rad for g in goals]

    def velocities(self, t_s: float) -> np.ndarray:
        """The bodies' velocities u + g(r, t) (a lost robot's is 0)."""
        if self.any_dist:
            vel = np.stack([dynamics.velocity(self.pos[j], self.wu[j], t_s, g) for j, g in enumerate(self.dist)])
        else:
            vel = self.wu.copy()
        if self.any_events:
            vel[~self.alive] = 0.0
        return vel

    def advance(self, t_s: float) -> None:
        """One tick of r' = u + g(r, t) with the commands held; lost bodies stay put."""
        dt = 1.0 / self.hz
        if self.any_dist:
            new = np.stack([dynamics.step(self.pos[j], self.wu[j], t_s, dt, g) for j, g in enumerate(self.dist)])
        else:
            new = self.pos + self.wu * dt
        if self.any_events:
            held = ~self.alive
            new[held] = self.pos[held]
        self.pos = new

    def ring(self, tp: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """(phi, ring, next_idx, prev_idx), each (P, N); points with absent bodies per point."""
        phi = np.arctan2(self.pos[:, :, 1] - tp[:, 1:2], self.pos[:, :, 0] - tp[:, 0:1])
        p, n = phi.shape
        ring = np.argsort(phi, axis=1, kind="stable")
        nxt = np.empty((p, n), dtype=np.int64)
        prv = np.empty((p, n), dtype=np.int64)
        rows = np.arange(p)[:, None]
        nxt[rows, ring] = np.roll(ring, -1, axis=1)
        prv[rows, ring] = np.roll(ring, 1, axis=1)
        if n == 1:
            nxt[:] = -1
            prv[:] = -1
        partial: np.ndarray | None = None
        if self.any_events and not self.present.all():
            partial = np.asarray(~self.present.all(axis=1))
            for j in np.flatnonzero(partial):
                g = geometry(self.pos[j], tp[j], self.present[j])
                nxt[j], prv[j] = g.next_idx, g.prev_idx
        return phi, ring, nxt, prv, partial

    def metrics(self, tp: np.ndarray, phi: np.ndarray, ring: np.ndarray,
                partial: np.ndarray | None) -> tuple[np.ndarray, ...]:
        """Per point, as world.model.metrics.Metrics.record: (radial max, spacing max, min pair, ordered, converged)."""
        pos = self.pos
        p, n = phi.shape
        radial = np.abs(np.hypot(pos[:, :, 0] - tp[:, 0:1], pos[:, :, 1] - tp[:, 1:2]) - self.radius)
        alpha = np.empty((p, n))
        alpha[:, :-1] = phi[:, 1:] - phi[:, :-1]
        alpha[:, -1] = phi[:, 0] - phi[:, -1]
        spacing = np.abs(math.pi - np.mod(math.pi - (np.mod(alpha, TWO_PI) - self.desired), TWO_PI))
        rmax, smax = radial.max(axis=1), spacing.max(axis=1)
        if n < 2:
            pair = np.full(p, np.inf)
        elif n <= _PAIRWISE_MAX_N:
            x, y = pos[:, :, 0], pos[:, :, 1]
            dx = x[:, :, None] - x[:, None, :]
            dy = y[:, :, None] - y[:, None, :]
            d2 = dx * dx + dy * dy
            d2[:, np.arange(n), np.arange(n)] = np.inf
            pair = np.sqrt(d2.reshape(p, -1).min(axis=1))
        else:
            pair = np.array([min_pair_distance(pos[j], ring[j]) for j in range(p)])
        if n <= 2:
            ordered = np.ones(p, dtype=bool)
        else:
            descents = np.count_nonzero(ring[:, 1:] < ring[:, :-1], axis=1) + (ring[:, 0] < ring[:, -1])
            ordered = descents == 1
        converged = (radial <= CONVERGED_RADIAL_REL * self.radius).all(axis=1) & (spacing <= CONVERGED_SPACING_RAD).all(
            axis=1)
        if partial is not None:
            for j in np.flatnonzero(partial):
                live = self.present[j]
                r = np.abs(radial_errors(pos[j], tp[j], self.radius[j]))[live]
                s = np.abs(spacing_errors(pos[j], tp[j], self.scen[j].gaps_rad, live))[live]
                rmax[j] = r.max() if r.size else np.nan
                smax[j] = s.max() if s.size else np.nan
                pair[j] = min_pair_distance(pos[j][live])
                g = geometry(pos[j], tp[j], live)
                ordered[j] = ring_is_ordered(g.ring)
                converged[j] = bool(np.all(r <= CONVERGED_RADIAL_REL * self.radius[j][live])
                                    and np.all(s <= CONVERGED_SPACING_RAD))
        return rmax, smax, pair, ordered, converged

    def sensing(self, vel: np.ndarray, tp: np.ndarray, tv: np.ndarray, nxt: np.ndarray,
                prv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every robot's relative measurements (P, N, 4) x 3, as world.model.sensing.relative_measurements."""
        pos = self.pos
        p, n, _ = pos.shape
        me = np.concatenate([pos, vel], axis=2)  # (P, N, 4)
        rel_t = np.concatenate([tp, tv], axis=1)[:, None, :] - me
        rows = np.arange(p)[:, None]
        out = []
        for idx in (nxt, prv):
            missing = idx < 0
            rel = me[rows, np.where(missing, 0, idx)] - me
            if missing.any():
                rel[missing] = math.nan
            out.append(rel)
        rel_n, rel_p = out
        for j, rng in enumerate(self.noise_rng):
            if rng is None:
                continue
            noise = self.scen[j].sensing
            stack = np.stack([rel_t[j], rel_n[j], rel_p[j]])
            if noise.noise_std_m > 0.0:
                stack[:, :, :2] += rng.normal(0.0, noise.noise_std_m, size=(3, n, 2))
            if noise.noise_std_mps > 0.0:
                stack[:, :, 2:] += rng.normal(0.0, noise.noise_std_mps, size=(3, n, 2))
            rel_t[j], rel_n[j], rel_p[j] = stack
        return rel_t, rel_n, rel_p

    # --- the law -----------------------------------------------------------------------------

    def law(self, get: np.ndarray, rel_t: np.ndarray, rel_n: np.ndarray, rel_p: np.ndarray, s_tns: np.ndarray,
            s_tv: np.ndarray) -> np.ndarray:
        """agents.law.step for every robot that has a sense (`get`), in place; returns their commands u (P, N, 2).

        The law itself: `agents.law.step_xp` over numpy, of which the robot's step is the scalar form.
        """
        has_n = ~np.isnan(rel_n[..., 0])
        has_p = ~np.isnan(rel_p[..., 0])
        nb_n = rel_n if has_n.all() else np.where(has_n[..., None], rel_n, 0.0)
        nb_p = rel_p if has_p.all() else np.where(has_p[..., None], rel_p, 0.0)
        with np.errstate(all="ignore"):  # a robot whose figures are not finite holds its command (`ok`)
            ux, uy, vsx, vsy, dx, dy, wx, wy, _, _, ok, first, advance = step_xp(
                np, s_tns, rel_t[..., 0], rel_t[..., 1], rel_t[..., 2], rel_t[..., 3],
                has_n, nb_n[..., 0], nb_n[..., 1], nb_n[..., 2], nb_n[..., 3],
                has_p, nb_p[..., 0], nb_p[..., 1], nb_p[..., 2], nb_p[..., 3],
                self.mode == 0, s_tv[..., 0], s_tv[..., 1], self.mode == 1,
                self.radius, self.gap_next, self.gap_prev, self.k_r, self.k_th, self.k_w, self.om0, self.eps,
                self.tau, self.vmax, self.has_t, self.t_ns, self.vstar[..., 0], self.vstar[..., 1],
                self.d[..., 0], self.d[..., 1], self.w[..., 0], self.w[..., 1])

        # Not finite: the previous command and state (after a first step's reset, the fresh one).
        upd = get & ok
        reset = get & ~ok & first
        u_old = np.where(first[..., None], 0.0, self.lu)
        u_out = np.stack([np.where(upd, ux, u_old[..., 0]), np.where(upd, uy, u_old[..., 1])], axis=-1)
        for arr, new in ((self.vstar, (vsx, vsy)), (self.d, (dx, dy)), (self.w, (wx, wy)), (self.lu, (ux, uy))):
            arr[..., 0] = np.where(upd, new[0], np.where(reset, 0.0, arr[..., 0]))
            arr[..., 1] = np.where(upd, new[1], np.where(reset, 0.0, arr[..., 1]))
        self.t_ns = np.where(upd & (first | advance), s_tns, self.t_ns)
        self.has_t = np.where(upd, True, np.where(reset, False, self.has_t))
        return u_out

    # --- the link ----------------------------------------------------------------------------

    def link(self, k: int, t_ns: int, rel_t: np.ndarray, rel_n: np.ndarray, rel_p: np.ndarray,
             tv: np.ndarray) -> tuple[np.ndarray, ...]:
        """What reaches each robot at tick k: (get, rel_t, rel_n, rel_p, t_ns, tv) of the sense delivered."""
        p, n = self.alive.shape
        if not self.any_link:
            return self.alive, rel_t, rel_n, rel_p, np.full((p, n), t_ns, dtype=np.int64), \
                np.broadcast_to(tv[:, None, :], (p, n, 2))
        sent = self.alive.copy()
        for j, rng in enumerate(self.link_rng):
            if rng is None:
                continue
            mask = self.link_mask[j][self.alive[j]]
            r = np.zeros(mask.shape)
            r[mask] = rng.random(int(mask.sum()))
            drop = self.link_drop[j]
            is_drop = drop >= 0.0
            lost = ((r[:, is_drop] < drop[is_drop]) & mask[:, is_drop]).any(axis=1)
            sent[j, np.flatnonzero(self.alive[j])[lost]] = False
        slot = k % self.depth
        self.hist_t[:, slot], self.hist_n[:, slot], self.hist_p[:, slot] = rel_t, rel_n, rel_p
        self.hist_tv[:, slot] = tv
        self.hist_sent[:, slot] = sent
        self.hist_tns[slot] = t_ns
        src = k - self.delay  # (P, N): the tick each robot's arriving sense was measured at
        valid = src >= 0
        slots = np.where(valid, src, 0) % self.depth
        rows, cols = np.arange(p)[:, None], np.arange(n)[None, :]
        get = valid & self.hist_sent[rows, slots, cols] & self.alive
        return (get, self.hist_t[rows, slots, cols], self.hist_n[rows, slots, cols], self.hist_p[rows, slots, cols],
                self.hist_tns[slots], self.hist_tv[rows, slots])


def run_fast(points: list[tuple[Scenario, StopRule]]) -> list[dict[str, Any]]:
    """Run points of one robot count and tick rate together; their metrics, in order."""
    if not points:
        return []
    scen = [s for s, _ in points]
    n, hz = scen[0].count, scen[0].tick_hz
    if any(s.count != n or s.tick_hz != hz for s in scen):
        raise ValueError("run_fast: every point of a group must have the same robot count and tick rate")
    for s in scen:  # the runner refuses these before any point runs; never run the wrong law silently
        why = fast_unsupported(s)
        if why is not None:
            raise ValueError(f"run_fast: {s.name}: fast {why}")
    stop = points[0][1]
    g = _Group(scen)
    tracker = Tracker(stop, hz, np.array([s.ticks for s in scen]),
                      np.array([float(np.mean(s.radii_m)) for s in scen]))
    max_ticks = max(s.ticks for s in scen)
    for k in range(max_ticks + 1):
        t_s = k / hz
        if g.any_events:
            g.process_faults(k)
        tp, tv = g.target(t_s)
        vel = g.velocities(t_s)
        phi, ring, nxt, prv, partial = g.ring(tp)
        rmax, smax, pair, ordered, converged = g.metrics(tp, phi, ring, partial)
        ending = tracker.update(g.ids, k, rmax, smax, pair, ordered, converged)
        if ending.any():
            g.keep(~ending)
            if g.count == 0:
                break
            vel, tp, tv, nxt, prv = vel[~ending], tp[~ending], tv[~ending], nxt[~ending], prv[~ending]
        rel_t, rel_n, rel_p = g.sensing(vel, tp, tv, nxt, prv)
        get, s_t, s_n, s_p, s_tns, s_tv = g.link(k, round(k * 1e9 / hz), rel_t, rel_n, rel_p, tv)
        if get.any():
            u = g.law(get, s_t, s_n, s_p, s_tns, s_tv)
            g.wu = np.where(get[..., None], u, g.wu)
        g.advance(t_s)
    out = []
    for r in tracker.results:
        assert r is not None
        out.append(r)
    return out


def summary_of(result: dict[str, Any]) -> dict[str, Any]:
    """The run-summary keys of a point's result."""
    return {k: result[k] for k in SUMMARY_KEYS}

