"""What a run counts as it goes, and the summary it ends with.

`RunCounters` is the world's bookkeeping (misses, late answers, losses, what it published,
command ages and tick jitter); `run_summary` turns it and the metrics into the summary
every run writes (docs/running.md lists the keys); `run_timing` gives the wall-clock
figures of `--timing-json` (for `zenform bench`: not reproducible, so not in the summary).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from world.model.metrics import Metrics
from world.model.monitors import Monitors

SAMPLES = 100_000  # the newest command ages and tick jitters kept for the p99s


class Samples:
    """A float series of which the first value and the newest `capacity` are kept, in an array
    allocated (and touched) at once: a long run holds the same memory for its percentiles at the
    end as at the start. A deque of floats costs 32 bytes a value and grows to its cap over the
    first minutes; a list of every tick's start grew without end.

    It reads as the sequence of every value appended: `len` counts them all, `[0]` is the
    first, `[-k]` the k-th newest while kept; iterating gives the kept ones, oldest first."""

    __slots__ = ("_a", "_first", "count")

    def __init__(self, capacity: int = SAMPLES) -> None:
        self._a = np.full(max(1, capacity), np.nan)  # full, not empty: its pages count from the start
        self._first = math.nan
        self.count = 0

    def append(self, value: float) -> None:
        """Add one value (the oldest kept one goes once `capacity` are)."""
        if self.count == 0:
            self._first = value
        self._a[self.count % self._a.size] = value
        self.count += 1

    def values(self) -> np.ndarray:
        """The kept values, oldest first (a copy)."""
        size = self._a.size
        if self.count <= size:
            return self._a[:self.count].copy()
        cut = self.count % size
        return np.concatenate((self._a[cut:], self._a[:cut]))

    def __len__(self) -> int:
        return self.count

    def __iter__(self) -> Iterator[float]:
        return iter(self.values().tolist())

    def __getitem__(self, index: int) -> float:
        i = index + self.count if index < 0 else index
        if i == 0 and self.count:
            return self._first
        if not self.count - self._a.size <= i < self.count or i < 0:
            raise IndexError(f"sample {index} of {self.count} is not kept")
        return float(self._a[i % self._a.size])

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        return self.values() if dtype is None else self.values().astype(dtype)


def _p99(values: Iterable[float]) -> float | None:
    a = values.values() if isinstance(values, Samples) else np.asarray(list(values), dtype=float)
    return None if a.size == 0 else float(np.percentile(a, 99))


def _pct(a: np.ndarray, q: float) -> float | None:
    return None if a.size == 0 else float(np.percentile(a, q))


@dataclass
class RunCounters:
    """The world's counts over one run (each updated where it happens, under the world's lock
    where a bus callback does it)."""

    deadline_misses: int = 0
    late_commands: int = 0
    robot_rejections: int = 0  # announced by robots in their rejected_message events
    robots_lost: int = 0
    published: dict[str, int] = field(default_factory=lambda: {"sense": 0, "goal": 0, "world_state": 0,
                                                              "event": 0})
    command_ages_ms: Samples = field(default_factory=Samples)
    tick_jitter_ms: Samples = field(default_factory=Samples)
    tick_started: Samples = field(default_factory=Samples)  # monotonic time each tick began
    ready_unix: float = 0.0
    loop_s: float = 0.0
    loop_cpu_s: float = 0.0  # this process's CPU time (all threads) over the tick loop


def run_summary(name: str, robots: int, ticks: int, tick_hz: float, wall_s: float, metrics: Metrics,
                monitors: Monitors, counters: RunCounters, rejected_here: int, faults: int) -> dict:
    """The run summary (the keys of docs/running.md, then the fault and timing extras)."""
    m = metrics.summary()
    c = counters
    return {
        "scenario": name, "robots": robots, "ticks": ticks,
        "sim_time_s": ticks / tick_hz,
        "radial_error_max_m": m["radial_error_max_m"], "spacing_error_max_rad": m["spacing_error_max_rad"],
        "min_pair_distance_m": m["min_pair_distance_m"],
        "initial_min_pair_distance_m": m["initial_min_pair_distance_m"],
        "order_violations": m["order_violations"], "convergence_time_s": m["convergence_time_s"],
        "deadline_misses": c.deadline_misses,
        "rejected_messages": rejected_here + c.robot_rejections,
        "wall_time_s": round(wall_s, 3), "log_path": None,
        "late_commands": c.late_commands,
        "command_age_p99_ms": _p99(c.command_ages_ms),
        "tick_jitter_p99_ms": _p99(c.tick_jitter_ms),
        "safety_violations": monitors.safety_violations,
        "divergence_events": monitors.divergence_events,
        "robots_lost": c.robots_lost,
        "faults": faults,
    }


def run_timing(mode: str, robots: int, tick_hz: float, counters: RunCounters, latency_ms: Iterable[float]) -> dict:
    """Wall-clock figures of the run for `zenform bench` (not reproducible: not in the summary)."""
    c = counters
    starts = c.tick_started.values()
    # The first five rounds are left out of the percentiles (start-up), while they are kept.
    skip = 5 if c.tick_started.count == starts.size and starts.size > 6 else 0
    rounds_ms = np.diff(starts)[skip:] * 1e3
    lat = latency_ms.values() if isinstance(latency_ms, Samples) else np.asarray(list(latency_ms), dtype=float)
    ticks = max(0, len(c.tick_started) - 1)  # the last one only observes
    return {"mode": mode, "robots": robots, "tick_hz": tick_hz, "ticks": ticks,
            "ready_unix": c.ready_unix, "loop_s": c.loop_s, "loop_cpu_s": c.loop_cpu_s,
            "rounds_per_s": ticks / c.loop_s if c.loop_s > 0 else None,
            "round_p50_ms": _pct(rounds_ms, 50), "round_p99_ms": _pct(rounds_ms, 99),
            "cmd_latency_p50_ms": _pct(lat, 50), "cmd_latency_p99_ms": _pct(lat, 99),
            "commands": int(lat.size), "late_commands": c.late_commands,
            "deadline_misses": c.deadline_misses,
            "tick_jitter_p99_ms": _p99(c.tick_jitter_ms)}
