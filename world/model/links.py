"""The world's emulation of link and sensor faults, deterministic from a seeded generator.

Owns `LinkEmulator` (delay in whole ticks, drop, burst loss, duplicate, reorder on one
path) and `apply_sensor_faults` (noise, bias, occlusion on the measurements). Which
faults exist and when they are active is `world.scenario.faultplan`.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from world.scenario.faultplan import Fault

__all__ = ["LinkEmulator", "apply_sensor_faults"]


class LinkEmulator:
    """Per-robot link faults on one path, in whole ticks: each message gets a delivery tick
    (or is lost, or doubled); `due(k)` hands out what arrives at tick k, in arrival order."""

    def __init__(self, faults: list[Fault], n: int, tick_hz: float, rng: np.random.Generator) -> None:
        self.faults, self.n, self.tick_hz, self.rng = faults, n, tick_hz, rng
        self.queues: list[deque[tuple[int, int, Any]]] = [deque() for _ in range(n)]
        self.in_burst = np.zeros(n, dtype=bool)
        self.seq = 0
        self.dropped = 0
        self.duplicated = 0

    def send(self, k: int, t_s: float, robot: int, item: Any) -> None:
        """Queue `item`, sent at tick k (time t_s) to or from `robot`, through the active faults."""
        arrive = [k]
        for f in self.faults:
            if not f.active(t_s) or (f.robots and robot not in f.robots):
                continue
            r = self.rng.random()  # one draw per active fault and message: deterministic
            if f.kind == "delay":
                extra = self.rng.normal(0.0, f.jitter_ms) if f.jitter_ms > 0 else 0.0
                arrive = [a + max(0, round((f.delay_ms + extra) * 1e-3 * self.tick_hz)) for a in arrive]
            elif f.kind == "drop" and r < f.probability:
                arrive = []
            elif f.kind == "burst":
                if self.in_burst[robot]:
                    self.in_burst[robot] = r >= 1.0 / f.burst_ticks
                else:
                    self.in_burst[robot] = r < f.probability
                if self.in_burst[robot]:
                    arrive = []
            elif f.kind == "duplicate" and r < f.probability and arrive:
                arrive = arrive + [arrive[-1]]
                self.duplicated += 1
            elif f.kind == "reorder" and r < f.probability and arrive:
                arrive = [a + 1 for a in arrive]  # overtaken by the next message
        if not arrive:
            self.dropped += 1
        for a in arrive:
            self.seq += 1
            self.queues[robot].append((a, self.seq, item))

    def due(self, k: int, robot: int) -> list[Any]:
        """Take out what reaches `robot`'s end by tick k, in order of arrival tick, then sending."""
        q = self.queues[robot]
        if not q:
            return []
        ready = sorted(x for x in q if x[0] <= k)
        if ready:
            keep = [x for x in q if x[0] > k]
            q.clear()
            q.extend(keep)
        return [item for _, _, item in ready]

    def clear(self, robot: int) -> None:
        """Forget everything in flight on `robot`'s link."""
        self.queues[robot].clear()


def apply_sensor_faults(faults: list[Fault], t_s: float, rel_t: np.ndarray, rel_n: np.ndarray,
                        rel_p: np.ndarray, rng: np.random.Generator) -> None:
    """Noise, bias and occlusion, in place on the (N, 4) relative measurements."""
    n = rel_t.shape[0]
    for f in faults:
        if not f.active(t_s):
            continue
        rows = np.array(f.robots, dtype=int) if f.robots else np.arange(n)
        if f.kind == "noise":
            for arr in (rel_t, rel_n, rel_p):
                arr[rows, :2] += rng.normal(0.0, f.std_m, (len(rows), 2)) if f.std_m else 0.0
                arr[rows, 2:] += rng.normal(0.0, f.std_mps, (len(rows), 2)) if f.std_mps else 0.0
        elif f.kind == "bias":
            for arr in (rel_t, rel_n, rel_p):
                arr[rows, :2] += np.asarray(f.bias_m)
                arr[rows, 2:] += np.asarray(f.bias_mps)
        elif f.kind == "occlude":
            if f.side in ("next", "both"):
                rel_n[rows] = math.nan
            if f.side in ("prev", "both"):
                rel_p[rows] = math.nan
