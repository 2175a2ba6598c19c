"""Run metrics from the world's truth: formation errors, separation, order, convergence.

The per-tick helpers are plain functions of a state so that `zenform info` and the
plots recompute exactly the same numbers from a log.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .sensing import angles_about, ring_from_angles, ring_is_ordered

TWO_PI = 2.0 * math.pi
CONVERGED_RADIAL_REL = 1e-3  # radial error <= this × R_i
CONVERGED_SPACING_RAD = 1e-3


def _mod_two_pi(x: np.ndarray) -> np.ndarray:
    """np.mod(x, 2π), bit for bit, at a fraction of its cost for x in [-2π, 4π).

    There np.mod's fmod is exact (x, x - 2π by Sterbenz's lemma) and the only rounding
    left is its "+ 2π" for a negative x, which this repeats; "+ 0.0" turns -0.0 into
    np.mod's +0.0. Anything else (out of range, NaN, a result that rounds to 2π) goes
    through np.mod itself.
    """
    r = x - TWO_PI * (x >= TWO_PI)
    r += TWO_PI * (x < 0.0)
    if r.size and not (r.min() >= 0.0 and r.max() < TWO_PI):
        return np.mod(x, TWO_PI)
    return r


def wrap_pi(x: np.ndarray) -> np.ndarray:
    """Angles wrapped into (-π, π]."""
    return math.pi - _mod_two_pi(math.pi - x)


def radial_errors(pos: np.ndarray, target_pos: np.ndarray, radii_m: np.ndarray,
                  alive: np.ndarray | None = None) -> np.ndarray:
    """|r_i - r_c| - R_i, signed, (N,) m; NaN for robots not alive."""
    err = np.hypot(pos[:, 0] - target_pos[0], pos[:, 1] - target_pos[1]) - radii_m
    if alive is not None:
        err[~np.asarray(alive, dtype=bool)] = np.nan
    return err


def _desired_all(gaps_rad: np.ndarray) -> np.ndarray:
    """The desired CCW angle from each slot to the next when every robot is live, as
    `_spacing_from_angles` computes it (differences of the cumulative sum)."""
    n = gaps_rad.shape[0]
    cum = np.concatenate([[0.0], np.cumsum(gaps_rad)])
    desired = np.empty(n)
    np.subtract(cum[1:n], cum[:n - 1], out=desired[:n - 1])
    if n:
        desired[n - 1] = (cum[0] - cum[n - 1]) + cum[n]  # wraps past slot N-1
    return desired


def _spacing_from_angles(phi: np.ndarray, gaps_rad: np.ndarray, live: np.ndarray | None,
                         desired_all: np.ndarray | None = None) -> np.ndarray:
    """Spacing errors from the angles about the target; `live` None means every robot.

    With every robot live, each one's next is the next id and the desired gaps are
    fixed (`desired_all`, computed from the gaps when not given): same floats, without
    the index arithmetic.
    """
    n = phi.shape[0]
    if live is None or (n and live.all()):
        if n == 0:
            return np.empty(0)
        alpha = np.empty(n)
        np.subtract(phi[1:], phi[:-1], out=alpha[:-1])
        alpha[-1] = phi[0] - phi[-1]
        desired = _desired_all(gaps_rad) if desired_all is None else desired_all
        return wrap_pi(_mod_two_pi(alpha) - desired)
    err = np.full(n, np.nan)
    ids = np.flatnonzero(live)
    if ids.size == 0:
        return err
    nxt = np.roll(ids, -1)
    alpha = _mod_two_pi(phi[nxt] - phi[ids])
    cum = np.concatenate([[0.0], np.cumsum(gaps_rad)])
    desired = cum[nxt] - cum[ids]
    desired[nxt <= ids] += cum[-1]  # wraps past slot N-1 (or a lone robot: a full turn)
    err[ids] = wrap_pi(alpha - desired)
    return err


def spacing_errors(pos: np.ndarray, target_pos: np.ndarray, gaps_rad: np.ndarray,
                   alive: np.ndarray | None = None) -> np.ndarray:
    """alpha_i+ - a*_i wrapped into (-π, π], (N,) rad; NaN for robots not alive.

    alpha_i+ is the CCW angle about the target from robot i to the next live robot
    by id (cyclic). When robots in between are gone, the desired gap is the sum of
    their slots' a*, so a ring that merely lost members is not counted as wrong.
    """
    phi = angles_about(pos, np.asarray(target_pos, dtype=float))
    return _spacing_from_angles(phi, np.asarray(gaps_rad, dtype=float),
                                None if alive is None else np.asarray(alive, dtype=bool))


_PAIRWISE_MAX_N = 256  # above this, a grid search beats an N² distance matrix


def _grid_min_d2(pos: np.ndarray, bound_d2: float) -> float:
    """Smallest squared pair distance, given an upper bound on it (> 0).

    Any closer pair lies in the same or in adjacent cells of a grid of side
    sqrt(bound), so each point is compared only with the points of its own cell and of
    four "forward" cells; with a tight bound a cell holds a handful of points.
    """
    n = pos.shape[0]
    h = math.sqrt(bound_d2)
    x, y = pos[:, 0], pos[:, 1]  # 1-D columns: fancy indexing them is much cheaper than rows
    cx = np.floor((x - x.min()) / h).astype(np.int64)
    cy = np.floor((y - y.min()) / h).astype(np.int64)
    rows = int(cy.max()) + 3  # a margin so that cy ± 1 never aliases another column
    key = cx * rows + cy
    order = np.argsort(key)
    key, x, y = key[order], x[order], y[order]
    new_cell = np.concatenate([[True], key[1:] != key[:-1]])
    first = np.flatnonzero(new_cell)  # each occupied cell's first point
    cells, ends = key[first], np.append(first[1:], n)
    cell_of = np.cumsum(new_cell) - 1
    me = np.arange(n)
    best2 = bound_d2
    for offset in (0, 1, rows - 1, rows, rows + 1):  # same cell, then (0,1), (1,-1), (1,0), (1,1)
        if offset == 0:
            lo, hi = me + 1, ends[cell_of]
        else:
            j = np.minimum(np.searchsorted(cells, cells + offset), cells.size - 1)
            found = cells[j] == cells + offset
            lo = np.where(found, first[j], 0)[cell_of]
            hi = np.where(found, ends[j], 0)[cell_of]
        a = me[hi > lo]
        b, end = lo[a], hi[a]
        while a.size:  # the k-th point of the other cell, for every point at once
            dx, dy = x[b] - x[a], y[b] - y[a]
            best2 = min(best2, float((dx * dx + dy * dy).min()))
            b = b + 1
            keep = b < end
            a, b, end = a[keep], b[keep], end[keep]
    return best2


def min_pair_distance(pos: np.ndarray) -> float:
    """The smallest distance between any two of the given points (inf for fewer than two).

    Exact at any N. Up to a few hundred points, an N² matrix. Beyond, a grid search
    (O(N log N) for spread-out points) bounded by the closest pair among consecutive
    rows (ring neighbours, in a formation labelled CCW) and among x-sorted neighbours.
    """
    n = pos.shape[0]
    if n < 2:
        return math.inf
    if n <= _PAIRWISE_MAX_N:
        diff = pos[:, None, :] - pos[None, :, :]
        d2 = np.einsum("ijk,ijk->ij", diff, diff)
        d2[np.diag_indices(n)] = np.inf
        return float(math.sqrt(d2.min()))
    x, y = pos[:, 0], pos[:, 1]
    by_x = np.argsort(x)
    bound = math.inf
    for xs, ys in ((x, y), (x[by_x], y[by_x])):
        dx, dy = xs[1:] - xs[:-1], ys[1:] - ys[:-1]
        bound = min(bound, float((dx * dx + dy * dy).min()))
    if bound == 0.0:
        return 0.0
    return math.sqrt(_grid_min_d2(pos, bound))


class Metrics:
    """Accumulates a run's metrics tick by tick; `summary()` gives the run-summary fields."""

    def __init__(self, radii_m: np.ndarray, gaps_rad: np.ndarray) -> None:
        self.set_goals(radii_m, gaps_rad)
        self.ticks = 0
        self.last_t_s: float | None = None
        self.radial_error_max_m: float | None = None
        self.spacing_error_max_rad: float | None = None
        self.min_pair_distance_m = math.inf
        self.last_min_pair_distance_m: float | None = None
        self.initial_min_pair_distance_m: float | None = None
        self.order_violations = 0  # onsets: ok -> broken
        self.order_violation_ticks = 0  # ticks spent with the order broken
        self.order_violation_onsets_s: list[float] = []
        self.order_ok = True
        self.violation_started = False  # set by the last `record`
        self.converged_since_s: float | None = None

    def set_goals(self, radii_m: np.ndarray, gaps_rad: np.ndarray) -> None:
        """Change the goals being measured against (a re-formed swarm)."""
        self.radii_m = np.asarray(radii_m, dtype=float)
        self.gaps_rad = np.asarray(gaps_rad, dtype=float)
        if self.radii_m.shape != self.gaps_rad.shape or self.radii_m.ndim != 1:
            raise ValueError("radii_m and gaps_rad must both be of shape (N,)")
        self._desired_all = _desired_all(self.gaps_rad)
        self._radial_tol = CONVERGED_RADIAL_REL * self.radii_m

    def record(self, t_s: float, pos: np.ndarray, target_pos: np.ndarray,
               alive: np.ndarray | None = None) -> bool:
        """Take one tick's truth into account; True when the ring order breaks at this tick."""
        live = None if alive is None else np.asarray(alive, dtype=bool)
        everyone = live is None or bool(live.all())
        target_pos = np.asarray(target_pos, dtype=float)
        # The angles are shared by the spacing and the order checks.
        phi = angles_about(pos, target_pos)
        radial = np.abs(radial_errors(pos, target_pos, self.radii_m))
        spacing = np.abs(_spacing_from_angles(phi, self.gaps_rad, None if everyone else live, self._desired_all))
        tol = self._radial_tol
        if not everyone:
            radial, spacing, tol = radial[live], spacing[live], tol[live]
        self.radial_error_max_m = float(radial.max()) if radial.size else None
        self.spacing_error_max_rad = float(spacing.max()) if spacing.size else None

        d_min = min_pair_distance(pos if everyone else pos[live])
        self.last_min_pair_distance_m = d_min
        if self.ticks == 0:
            self.initial_min_pair_distance_m = d_min
        self.min_pair_distance_m = min(self.min_pair_distance_m, d_min)

        ok = ring_is_ordered(ring_from_angles(phi, live))
        self.violation_started = self.order_ok and not ok
        if self.violation_started:
            self.order_violations += 1
            self.order_violation_onsets_s.append(float(t_s))
        self.order_violation_ticks += not ok
        self.order_ok = ok

        converged = bool(np.all(radial <= tol) and np.all(spacing <= CONVERGED_SPACING_RAD))
        if not converged:
            self.converged_since_s = None
        elif self.converged_since_s is None:
            self.converged_since_s = float(t_s)

        self.ticks += 1
        self.last_t_s = float(t_s)
        return self.violation_started

    def summary(self) -> dict[str, Any]:
        """The metric fields of the run summary (system.md), JSON-ready: None where undefined."""

        def finite(x: float | None) -> float | None:
            return x if x is not None and math.isfinite(x) else None

        return {
            "radial_error_max_m": self.radial_error_max_m,
            "spacing_error_max_rad": self.spacing_error_max_rad,
            "min_pair_distance_m": finite(self.min_pair_distance_m),
            "initial_min_pair_distance_m": finite(self.initial_min_pair_distance_m),
            "order_violations": self.order_violations,
            "convergence_time_s": self.converged_since_s,
        }
