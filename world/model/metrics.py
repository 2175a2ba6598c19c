"""Run metrics from the world's truth: formation errors, separation, order, convergence.

The per-tick helpers are plain functions of a state so that `zenform info` and the
plots recompute exactly the same numbers from a log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from .sensing import Geometry, angles_about, ring_from_angles, ring_is_ordered

TWO_PI = 2.0 * math.pi
CONVERGED_RADIAL_REL = 1e-3  # radial error <= this × R_i
CONVERGED_SPACING_RAD = 1e-3
_PAIRWISE_MAX_N = 256  # above this, a grid search beats an N² distance matrix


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


# --- the closest pair -----------------------------------------------------------------------------
#
# Exact means: the smallest of fl(sqrt(dx*dx + dy*dy)) over all pairs, dx and dy the rounded
# coordinate differences -- the number an N² matrix of those gives, bit for bit.

_PAIRWISE_MAX_N = 256  # up to this, an N² matrix beats any search
_CELLS_MAX = 1 << 20  # cells per axis at most: cell indices stay small and exact
_INFLATE = 1.0 + 2.0**-20  # cells a hair wider than asked: rounding never splits a closer pair
_TRIAL = 0.25  # a trial cell, in typical spacings, when no pair at hand bounds the minimum well
_INT64_MAX = np.iinfo(np.int64).max
_PACK_LIMIT = 1 << 62  # (strip, row, index) packed in one int64 below this, else an argsort


def _consecutive_d2(x: np.ndarray, y: np.ndarray) -> float:
    dx, dy = x[1:] - x[:-1], y[1:] - y[:-1]
    return float((dx * dx + dy * dy).min())


def _pairwise_min_d2(x: np.ndarray, y: np.ndarray) -> float:
    dx = x[:, None] - x[None, :]
    dy = y[:, None] - y[None, :]
    d2 = dx * dx + dy * dy
    d2[np.diag_indices(x.shape[0])] = np.inf
    return float(d2.min())


@dataclass
class _Box:
    """The points' bounding box, and their typical spacing (the side of a cell holding one
    point on average)."""

    x0: float
    y0: float
    w: float
    h: float
    typical: float

    @classmethod
    def of(cls, x: np.ndarray, y: np.ndarray) -> _Box | None:
        """None when a coordinate is not finite."""
        x0, x1, y0, y1 = float(x.min()), float(x.max()), float(y.min()), float(y.max())
        w, h = x1 - x0, y1 - y0
        if not (math.isfinite(w) and math.isfinite(h)):
            return None
        area = w * h
        typical = math.sqrt(area / x.shape[0]) if area > 0.0 else max(w, h) / x.shape[0]
        return cls(x0, y0, w, h, typical)


class _Scan:
    """What a grid scan found: the smallest d2 among its candidates and that pair, and the
    candidate pairs (i, j) it was asked to keep."""

    def __init__(self) -> None:
        self.d2 = math.inf
        self.best = (0, 1)
        self.i: list[np.ndarray] = []
        self.j: list[np.ndarray] = []

    def consider(self, d2: np.ndarray, order: np.ndarray, a: np.ndarray | int, k: int) -> None:
        """d2 of the pairs (order[a], order[a + k]); a an array, or 0 for all successive pairs."""
        m = int(d2.argmin())
        if d2[m] < self.d2:
            self.d2 = float(d2[m])
            first = m if isinstance(a, int) else int(a[m])
            self.best = (int(order[first]), int(order[first + k]))

    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """The kept pairs, (i, j) arrays."""
        return np.concatenate(self.i), np.concatenate(self.j)


def _grid_scan(x: np.ndarray, y: np.ndarray, box: _Box, side: float, keep_d2: float | None = None) -> _Scan:
    """A scan whose smallest d2 is over candidate pairs that include every pair with
    d2 <= side²; with `keep_d2`, it keeps candidates (i, j) that include every pair with
    d2 <= min(keep_d2, side²) (and only pairs with d2 <= keep_d2).

    The plane is cut into vertical strips two cells wide (cell side >= `side`), twice:
    the second cut shifted by one cell. Two points closer than a cell side share a strip
    in one of the cuts and lie at most one cell row apart in it, so once each cut is
    sorted by (strip, row), such a pair is within a run of successive points that stay
    within the first point's row and the next: for each point, compare it with its
    successors while they do. Pass k compares every point still in a run with its k-th
    successor, all at once. Pass 1 takes every successive pair, in a run or not: any
    pair's distance is a fair candidate for the minimum.
    """
    n = x.shape[0]
    cell = max(side * _INFLATE, max(box.w, box.h) / _CELLS_MAX)
    inv = 1.0 / cell
    cx = ((x - box.x0) * inv).astype(np.int64)  # >= 0: truncation is floor
    cy = ((y - box.y0) * inv).astype(np.int64)
    rows = int(cy.max()) + 2  # a row above the top one, so that row + 1 never reaches the next strip
    bits = n.bit_length()
    packable = ((int(cx.max()) // 2 + 2) * rows) << bits < _PACK_LIMIT
    if packable:  # (strip, row, index) in one int64: a plain sort, much cheaper than an argsort
        low = (cy << bits) | np.arange(n, dtype=np.int64)
        mask, stride = (1 << bits) - 1, rows << bits
    scan = _Scan()
    buf = np.empty(n + 1, dtype=np.int64)
    keys = buf[:n]
    for cut in (0, 1):
        strip = (cx + 1) >> 1 if cut else cx >> 1
        if packable:
            np.multiply(strip, stride, out=keys)
            keys += low
            keys.sort()
            order = keys & mask
            keys >>= bits
        else:
            key = strip * rows + cy
            order = np.argsort(key, kind="stable")
            np.take(key, order, out=keys)
        buf[n] = _INT64_MAX  # a sentinel: the run of the last point ends there
        xs, ys = x[order], y[order]
        # Only for the kept pairs: a pair within one column is in a run of the first cut too.
        col = cx[order] if cut and keep_d2 is not None else None
        dx, dy = xs[1:] - xs[:-1], ys[1:] - ys[:-1]
        d2 = dx * dx + dy * dy
        scan.consider(d2, order, 0, 1)
        if keep_d2 is not None:
            sel = d2 <= keep_d2
            if col is not None:
                sel &= col[1:] != col[:-1]
            a = np.flatnonzero(sel)
            scan.i.append(order[a])
            scan.j.append(order[a + 1])
        a = np.flatnonzero(buf[2:n] <= keys[:n - 2] + 1)  # still in its run at pass 2
        lim = keys[a] + 1
        k = 2
        while a.size:
            b = a + k
            dx, dy = xs[b] - xs[a], ys[b] - ys[a]
            d2 = dx * dx + dy * dy
            scan.consider(d2, order, a, k)
            if keep_d2 is not None:
                sel = d2 <= keep_d2
                if col is not None:
                    sel &= col[b] != col[a]
                scan.i.append(order[a[sel]])
                scan.j.append(order[b[sel]])
            k += 1
            more = buf[a + k] <= lim
            a, lim = a[more], lim[more]
    return scan


def _search_d2(x: np.ndarray, y: np.ndarray, box: _Box, bound_d2: float,
               keep_ratio: float | None = None) -> tuple[_Scan, float]:
    """(scan, keep_d2): a scan whose d2 is the exact smallest squared pair distance, given
    an upper bound on it (> 0); with `keep_ratio` (>= 1), that kept every pair with
    d2 <= keep_d2, where keep_d2 >= the minimum is about keep_ratio² × the bound.

    A bound above a fraction of the typical spacing would make the cells crowded: then
    first try cells of that fraction, which is enough whenever they catch a pair closer
    than their side (random layouts always have some); if not, the closest pair they
    met is the bound of a second scan.
    """
    typ = box.typical
    if 0.0 < typ and (_TRIAL * typ) ** 2 < bound_d2:
        side = _TRIAL * typ
        scan = _grid_scan(x, y, box, side, None if keep_ratio is None else side * side)
        if scan.d2 <= side * side:
            return scan, side * side
        bound_d2 = min(bound_d2, scan.d2)
    side = math.sqrt(bound_d2)
    if keep_ratio is not None:
        side *= keep_ratio
    return _grid_scan(x, y, box, side, None if keep_ratio is None else side * side), side * side


def _columns(pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.ascontiguousarray(pos[:, 0], dtype=float), np.ascontiguousarray(pos[:, 1], dtype=float)


def min_pair_distance(pos: np.ndarray, order: np.ndarray | None = None) -> float:
    """The smallest distance between any two of the given points (inf for fewer than two,
    NaN when a coordinate is not finite).

    Exact at any N: the minimum an N² matrix of the distances would give, bit for bit.
    Up to a few hundred points, that matrix. Beyond, a grid search whose cells come from
    a bound on the minimum: the closest pair among consecutive rows, or among
    consecutive entries of `order` (pass the CCW ring of a formation: its neighbours are
    the close pairs), or else a fraction of the typical spacing. O(N log N) (two sorts)
    on spread-out points; see `PairDistanceTracker` for a run's tick after tick.
    """
    n = pos.shape[0]
    if n < 2:
        return math.inf
    x, y = _columns(pos)
    box = _Box.of(x, y)
    if box is None:
        return math.nan
    if n <= _PAIRWISE_MAX_N:
        return math.sqrt(_pairwise_min_d2(x, y))
    bound = _consecutive_d2(x, y)
    if order is not None and order.size >= 2:
        bound = min(bound, _consecutive_d2(x[order], y[order]))
    if bound == 0.0:
        return 0.0
    return math.sqrt(_search_d2(x, y, box, bound)[0].d2)


class PairDistanceTracker:
    """`min_pair_distance` of a point set called again and again as its points move a little
    (a run, tick after tick): the same exact value, most calls at a fraction of the cost.

    A rebuild runs the grid search and lists every pair closer than R = (1 + skin) × the
    minimum, keeping the positions as a reference. Later calls certify instead of
    searching: moving every point by at most δ from its place in a rigid motion of the
    reference (a common translation, or a translation and a rotation: neither changes a
    distance) brings an unlisted pair no closer than R - 2δ, so when the closest listed
    pair is closer than that (with a margin for rounding), it is the closest pair. If
    not, rebuild. The points must stay the same points in the same rows between calls;
    call `reset()` when the set changes (a robot leaves or returns).
    """

    def __init__(self, skin: float = 0.5) -> None:
        if not skin > 0.0:
            raise ValueError("skin must be > 0")
        self.skin = skin
        self.rebuilds = 0  # how many calls had to search (for tests and benchmarks)
        self.reset()

    def reset(self) -> None:
        """Forget the reference: the next call searches from scratch."""
        self._n = -1
        self._rx = self._ry = np.empty(0)
        self._i = self._j = np.empty(0, dtype=np.int64)
        self._radius = 0.0  # every pair closer than this at the reference is listed
        self._scale = 0.0  # the reference's largest |coordinate|
        self._best = (0, 1)  # the closest pair of the last call
        self._u: tuple[np.ndarray, np.ndarray] | None = None  # the reference about its centroid
        self._rigid_misses = 0  # calls in a row where the rotation did not save a rebuild
        self._calls = 0

    def min_distance(self, pos: np.ndarray) -> float:
        """`min_pair_distance(pos)`, exactly."""
        n = pos.shape[0]
        if n <= _PAIRWISE_MAX_N:
            self._n = -1
            return min_pair_distance(pos)
        pos = np.ascontiguousarray(pos, dtype=float)
        if n == self._n:
            d = self._certified(pos)
            if d is not None:
                return d
        return self._rebuild(*_columns(pos))

    def _certified(self, pos: np.ndarray) -> float | None:
        x, y = pos[:, 0], pos[:, 1]
        dx, dy = x - self._rx, y - self._ry
        hi_x, lo_x, hi_y, lo_y = float(dx.max()), float(dx.min()), float(dy.max()), float(dy.min())
        if not math.isfinite((hi_x - lo_x) + (hi_y - lo_y)):  # a NaN or infinite coordinate
            return None
        scale = self._scale + max(abs(hi_x), abs(lo_x), abs(hi_y), abs(lo_y))
        # The translation to the middle of the displacements' range leaves each point within
        # half the range, per axis, of where it would be.
        margin = self._margin(math.hypot(0.5 * (hi_x - lo_x), 0.5 * (hi_y - lo_y)), scale)
        d = None
        if margin > 0.0:
            d = self._listed(pos)
            if d < margin:
                return d
        self._calls += 1
        if self._rigid_misses >= 2 and self._calls % 16:
            return None  # a rotation that did not help twice running is tried again every 16th call
        margin = self._margin(self._rotated_delta(x, y), scale)
        if margin > 0.0:
            if d is None:
                d = self._listed(pos)
            if d < margin:
                self._rigid_misses = 0
                return d
        self._rigid_misses += 1
        return None

    def _margin(self, delta: float, scale: float) -> float:
        """How close the closest listed pair must be to be the closest pair, δ the largest
        displacement from a rigid motion of the reference. Rounding (of coordinates,
        differences and δ) is far below 2^-44 of the lengths involved."""
        return self._radius - 2.0 * delta - 2.0**-44 * (self._radius + scale + delta)

    def _rotated_delta(self, x: np.ndarray, y: np.ndarray) -> float:
        """δ for the rotation that best maps the reference onto the points (any rotation
        would be sound: δ is measured for the one used, the translation is the midrange)."""
        if self._u is None:
            self._u = (self._rx - self._rx.mean(), self._ry - self._ry.mean())
        ux, uy = self._u
        # Σu = 0: no need to centre x, y. Products summed by numpy (one pairwise order on every
        # CPU), not as BLAS dot products (whose rounding depends on the kernel OpenBLAS picks).
        theta = math.atan2(float(np.sum(ux * y) - np.sum(uy * x)), float(np.sum(ux * x) + np.sum(uy * y)))
        c, s = math.cos(theta), math.sin(theta)
        ex = x - c * ux
        ex += s * uy
        ey = y - s * ux
        ey -= c * uy
        delta = math.hypot(0.5 * (float(ex.max()) - float(ex.min())), 0.5 * (float(ey.max()) - float(ey.min())))
        return delta if math.isfinite(delta) else math.inf

    def _listed(self, pos: np.ndarray) -> float:
        """The closest listed pair's distance now (and it becomes `_best`)."""
        z = pos.view(np.complex128).ravel()  # a row as one item: one gather per end of a pair
        dz = np.take(z, self._j)
        dz -= np.take(z, self._i)  # dx, dy: the real and imaginary parts, rounded as floats would be
        f = dz.view(np.float64)
        f *= f
        d2 = f[0::2] + f[1::2]
        k = int(d2.argmin())
        self._best = (int(self._i[k]), int(self._j[k]))
        return math.sqrt(float(d2[k]))

    def _rebuild(self, x: np.ndarray, y: np.ndarray) -> float:
        self.rebuilds += 1
        self._n = -1
        n = x.shape[0]
        box = _Box.of(x, y)
        if box is None:
            return math.nan
        bound = _consecutive_d2(x, y)
        i, j = self._best
        if i < n and j < n:  # the last closest pair, usually still about as close
            dx, dy = x[j] - x[i], y[j] - y[i]
            bound = min(bound, float(dx * dx + dy * dy))
        if bound == 0.0:
            return 0.0
        scan, keep_d2 = _search_d2(x, y, box, bound, 1.0 + self.skin)
        self._i, self._j = scan.pairs()
        self._best = scan.best
        self._rx, self._ry = x.copy(), y.copy()
        self._u = None
        self._radius = math.sqrt(keep_d2)
        self._scale = max(abs(box.x0), abs(box.x0 + box.w), abs(box.y0), abs(box.y0 + box.h))
        self._n = n
        return math.sqrt(scan.d2)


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
        self._pairs = PairDistanceTracker()
        self._pairs_live: np.ndarray | None = None  # the live mask the tracker's rows come from; None: all

    def set_goals(self, radii_m: np.ndarray, gaps_rad: np.ndarray) -> None:
        """Change the goals being measured against (a re-formed swarm)."""
        self.radii_m = np.asarray(radii_m, dtype=float)
        self.gaps_rad = np.asarray(gaps_rad, dtype=float)
        if self.radii_m.shape != self.gaps_rad.shape or self.radii_m.ndim != 1:
            raise ValueError("radii_m and gaps_rad must both be of shape (N,)")
        self._desired_all = _desired_all(self.gaps_rad)
        self._radial_tol = CONVERGED_RADIAL_REL * self.radii_m

    def record(self, t_s: float, pos: np.ndarray, target_pos: npt.ArrayLike,
               alive: np.ndarray | None = None, geometry: Geometry | None = None) -> bool:
        """Take one tick's truth into account; True when the ring order breaks at this tick.

        `geometry`, when given, must be `sensing.geometry(pos, target_pos, alive)` of this
        very tick (the sensing shares it): its angles and ring are used instead of being
        computed again. Either way the numbers are the same.
        """
        live = None if alive is None else np.asarray(alive, dtype=bool)
        everyone = live is None or bool(live.all())
        target_pos = np.asarray(target_pos, dtype=float)
        # The angles are shared by the spacing and the order checks.
        phi = angles_about(pos, target_pos) if geometry is None else geometry.phi
        radial = np.abs(radial_errors(pos, target_pos, self.radii_m))
        spacing = np.abs(_spacing_from_angles(phi, self.gaps_rad, None if everyone else live, self._desired_all))
        tol = self._radial_tol
        if not everyone:
            radial, spacing, tol = radial[live], spacing[live], tol[live]
        self.radial_error_max_m = float(radial.max()) if radial.size else None
        self.spacing_error_max_rad = float(spacing.max()) if spacing.size else None

        d_min = self._min_pair_distance(pos, live, everyone)
        self.last_min_pair_distance_m = d_min
        if self.ticks == 0:
            self.initial_min_pair_distance_m = d_min
        self.min_pair_distance_m = min(self.min_pair_distance_m, d_min)

        ok = ring_is_ordered(ring_from_angles(phi, live) if geometry is None else geometry.ring)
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

    def _min_pair_distance(self, pos: np.ndarray, live: np.ndarray | None, everyone: bool) -> float:
        """`min_pair_distance` of the live robots, through the tracker (rows: the live ones)."""
        if everyone:
            if self._pairs_live is not None:
                self._pairs.reset()
                self._pairs_live = None
            return self._pairs.min_distance(pos)
        assert live is not None
        if self._pairs_live is None or not np.array_equal(self._pairs_live, live):
            self._pairs.reset()
            self._pairs_live = live.copy()
        return self._pairs.min_distance(pos[live])

    def summary(self) -> dict[str, Any]:
        """The metric fields of the run summary (docs/running.md, "The run summary"), JSON-ready: None where undefined."""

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
