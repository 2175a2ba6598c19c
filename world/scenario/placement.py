"""Initial placement: where the robots start, relative to the target's start.

Owns `initial_positions` (given points, or seeded rejection sampling in a square,
labelled in CCW order) and `target_start_m`.
"""

from __future__ import annotations

import math

import numpy as np

from world import libm

from .specs import PointsInitial, RandomInitial, Scenario, TargetSpec
from .target import target_state
from .toml_reader import ScenarioError

__all__ = ["MAX_PLACEMENT_ATTEMPTS", "initial_positions", "target_start_m"]

# Rejection sampling gives up after this many consecutive misses for one robot.
MAX_PLACEMENT_ATTEMPTS = 20_000


def target_start_m(spec: TargetSpec) -> np.ndarray:
    """The target's position at t = 0 (what initial positions are relative to)."""
    return target_state(spec, 0.0)[0]


def _label_ccw(pos: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Reorder rows so ids 0..N-1 increase in angle about `centre` (the paper's labelling)."""
    rel = pos - centre
    order = np.argsort(libm.atan2(rel[:, 1], rel[:, 0]), kind="stable")
    return pos[order]


def _sample_random(spec: RandomInitial, count: int, centre: np.ndarray, rng: np.random.Generator,
                   source: str) -> np.ndarray:
    """Sequential rejection sampling; a grid of cells of side (at least) min_separation keeps it O(N)."""
    hw, d_min, s = spec.half_width_m, spec.min_target_distance_m, spec.min_separation_m
    # The grid's cell side: s, or for an s so small that a coordinate over it would not be a finite
    # float (5e-324), the smallest side whose cell indexes stay exact. Any side of at least s finds
    # every robot nearer than s in the 3 x 3 cells around, so the robots placed are the same.
    cell = max(s, hw / 2.0**52)
    cells: dict[tuple[int, int], list[int]] = {}
    out = np.empty((count, 2))
    placed = 0
    misses = 0
    batch = np.empty((0, 2))
    j = 0
    while placed < count:
        if j == len(batch):
            batch = rng.uniform(-hw, hw, size=(max(256, count - placed), 2))
            j = 0
        x, y = batch[j]
        j += 1
        ok = x * x + y * y >= d_min * d_min
        if ok and s > 0.0:
            cx, cy = int(math.floor(x / cell)), int(math.floor(y / cell))
            for gx in (cx - 1, cx, cx + 1):
                for gy in (cy - 1, cy, cy + 1):
                    for k in cells.get((gx, gy), ()):
                        if (out[k, 0] - x) ** 2 + (out[k, 1] - y) ** 2 < s * s:
                            ok = False
                            break
                    if not ok:
                        break
                if not ok:
                    break
        if not ok:
            misses += 1
            if misses >= MAX_PLACEMENT_ATTEMPTS:
                raise ScenarioError(source, "robots.initial",
                                    f"placed only {placed} of {count} robots: {MAX_PLACEMENT_ATTEMPTS} random "
                                    f"tries in a row failed (square too small for min_separation_m = {s:g} "
                                    f"and min_target_distance_m = {d_min:g})")
            continue
        misses = 0
        out[placed] = (x, y)
        if s > 0.0:
            cells.setdefault((int(math.floor(x / cell)), int(math.floor(y / cell))), []).append(placed)
        placed += 1
    return out + centre


def initial_positions(scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
    """Absolute start positions (N, 2), ids in increasing CCW angle about the target's start.

    Pass `scenario.rng("initial")` for the reproducible draw. Raises ScenarioError when
    random placement is impossible.
    """
    centre = target_start_m(scenario.target)
    spec = scenario.robots.initial
    if isinstance(spec, PointsInitial):
        return np.array(spec.xy, dtype=float)  # validated CCW at load
    pos = _sample_random(spec, scenario.count, centre, rng, scenario.source)
    return _label_ccw(pos, centre)
