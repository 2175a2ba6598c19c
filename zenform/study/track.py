"""The study's metrics, tick by tick, for P points at once: one implementation for every executor.

Each tick a driver hands in, per point, what the world's `Metrics` computes for that tick
(the largest radial and spacing errors, the closest pair, whether the ring is in order,
whether the formation is within the convergence tolerance). `Tracker` keeps the run
summary's time-aggregated fields exactly as `world.model.metrics.Metrics` does (order
violations and their onsets, the smallest pair distance, the converged-since time) plus
the study's own (tail windows, divergence), and applies the stopping rule.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .spec import StopRule

__all__ = ["DIVERGED_FLOOR", "Tracker"]

# A formation error above the convergence tolerance that grows from one tail window to the
# next counts as diverging; below it, a ratio of round-off is meaningless.
DIVERGED_FLOOR = 1e-3


class Tracker:
    """The metrics and stopping rule of P points advancing tick by tick (see the module docstring).

    `scale_m` (P,) divides the radial error in the formation error max(radial/scale, spacing)
    that `diverged` and the tail ratio use (the mean goal radius).
    """

    def __init__(self, stop: StopRule, tick_hz: float, max_ticks: np.ndarray, scale_m: np.ndarray) -> None:
        p = len(max_ticks)
        self.stop, self.tick_hz = stop, tick_hz
        self.max_ticks = np.asarray(max_ticks, dtype=np.int64)
        self.scale = np.asarray(scale_m, dtype=float)
        self.tail = max(1, round(stop.tail_s * tick_hz))
        self.hold = round(stop.hold_s * tick_hz)
        self.buf = np.full((p, 2 * self.tail), np.nan)  # formation error, ring buffer by tick
        self.rad_buf = np.full((p, self.tail), np.nan)
        self.sp_buf = np.full((p, self.tail), np.nan)
        self.ticks = np.zeros(p, dtype=np.int64)
        self.order_ok = np.ones(p, dtype=bool)
        self.violations = np.zeros(p, dtype=np.int64)
        self.first_onset = np.full(p, np.nan)
        self.min_pair = np.full(p, np.inf)
        self.initial_min_pair = np.full(p, np.nan)
        self.converged_since = np.full(p, np.nan)
        self.converged_ticks = np.zeros(p, dtype=np.int64)
        self.radial = np.full(p, np.nan)
        self.spacing = np.full(p, np.nan)
        self.done = np.zeros(p, dtype=bool)
        self.results: list[dict[str, Any] | None] = [None] * p

    def update(self, idx: np.ndarray, k: int, radial: np.ndarray, spacing: np.ndarray, min_pair: np.ndarray,
               ordered: np.ndarray, converged: np.ndarray) -> np.ndarray:
        """Take tick k of the points `idx` in; returns the mask (over idx) of those that stop at k."""
        t_s = k / self.tick_hz
        self.radial[idx], self.spacing[idx] = radial, spacing
        first = self.ticks[idx] == 0
        if first.any():
            self.initial_min_pair[idx[first]] = min_pair[first]
        self.min_pair[idx] = np.fmin(self.min_pair[idx], min_pair)
        onset = self.order_ok[idx] & ~ordered
        if onset.any():
            hit = idx[onset]
            self.violations[hit] += 1
            self.first_onset[hit] = np.where(np.isnan(self.first_onset[hit]), t_s, self.first_onset[hit])
        self.order_ok[idx] = ordered
        since = self.converged_since[idx]
        since = np.where(converged, np.where(np.isnan(since), t_s, since), np.nan)
        self.converged_since[idx] = since
        self.converged_ticks[idx] = np.where(converged, self.converged_ticks[idx] + 1, 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            err = np.fmax(radial / self.scale[idx], spacing)
        err = np.where(np.isfinite(radial) & np.isfinite(spacing), err, np.inf)
        self.buf[idx, k % self.buf.shape[1]] = err
        self.rad_buf[idx, k % self.tail] = radial
        self.sp_buf[idx, k % self.tail] = spacing
        self.ticks[idx] += 1

        stop = self.stop
        reason = np.full(idx.shape, "", dtype=object)
        if stop.diverged is not None:
            reason[~(err <= stop.diverged)] = "diverged"
        if stop.until == "converged":
            conv = (self.converged_ticks[idx] > self.hold) & (reason == "")
            reason[conv] = "converged"
        end = (k >= self.max_ticks[idx]) & (reason == "")
        reason[end] = "end"
        ending = reason != ""
        for j in np.flatnonzero(ending):
            self._finish(int(idx[j]), k, str(reason[j]))
        return ending

    def _finish(self, p: int, k: int, reason: str) -> None:
        n = self.buf.shape[1]
        order = [(k - j) % n for j in range(min(int(self.ticks[p]), n))]  # newest first
        recent = self.buf[p, order[:self.tail]]
        before = self.buf[p, order[self.tail:]]
        tail_max = float(np.max(recent)) if recent.size else math.nan
        ratio = None
        if before.size == self.tail and np.isfinite(before).all() and np.isfinite(recent).all():
            top = float(np.max(before))
            ratio = tail_max / top if top > 0.0 else None
        m = min(int(self.ticks[p]), self.tail)
        rad = self.rad_buf[p, [(k - j) % self.tail for j in range(m)]]
        sp = self.sp_buf[p, [(k - j) % self.tail for j in range(m)]]
        diverged = reason == "diverged" or (ratio is not None and ratio > 1.0 and tail_max > DIVERGED_FLOOR)
        self.done[p] = True
        self.results[p] = {
            "radial_error_max_m": _num(self.radial[p]),
            "spacing_error_max_rad": _num(self.spacing[p]),
            "min_pair_distance_m": _num(self.min_pair[p]),
            "initial_min_pair_distance_m": _num(self.initial_min_pair[p]),
            "order_violations": int(self.violations[p]),
            "convergence_time_s": _num(self.converged_since[p]),
            "sim_time_s": k / self.tick_hz,
            "stopped": reason,
            "first_order_violation_s": _num(self.first_onset[p]),
            "radial_error_tail_max_m": _num(np.max(rad)) if rad.size and not np.isnan(rad).all() else None,
            "spacing_error_tail_max_rad": _num(np.max(sp)) if sp.size and not np.isnan(sp).all() else None,
            "tail_ratio": ratio,
            "diverged": int(diverged),
        }


def _num(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None
