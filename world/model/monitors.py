"""Watching a run as it happens: safety distance and divergence, as events and counts."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

# Divergence is only called above these floors: a converged formation's tiny
# oscillations may grow relative to each other without meaning anything.
RADIAL_FLOOR_M = 0.5
SPACING_FLOOR_RAD = 0.05
GROWTH = 1.25  # each window's peak at least this much above the previous one's


@dataclass
class Monitors:
    """The run's live watchers: count safety violations and divergence, and say when each starts."""
    safety_distance_m: float
    window_s: float
    safety_violations: int = 0
    divergence_events: int = 0
    _unsafe: bool = False
    _diverging: bool = False
    _window_start_s: float = 0.0
    _peak: list[float] = field(default_factory=lambda: [0.0, 0.0])
    _history: list[tuple[float, float]] = field(default_factory=list)

    def update(self, t_s: float, radial_m: float | None, spacing_rad: float | None,
               min_distance_m: float | None) -> list[tuple[str, str, dict]]:
        """One tick's errors in; the events that start at this tick out."""
        out: list[tuple[str, str, dict]] = []
        if min_distance_m is not None and math.isfinite(min_distance_m):
            unsafe = min_distance_m < self.safety_distance_m
            if unsafe and not self._unsafe:
                self.safety_violations += 1
                out.append(("safety_violation", f"two robots {min_distance_m:.3f} m apart, under the safety "
                            f"distance {self.safety_distance_m:g} m", {"distance_m": min_distance_m}))
            self._unsafe = unsafe
        r = radial_m if radial_m is not None and math.isfinite(radial_m) else 0.0
        s = spacing_rad if spacing_rad is not None and math.isfinite(spacing_rad) else 0.0
        self._peak = [max(self._peak[0], r), max(self._peak[1], s)]
        if t_s - self._window_start_s >= self.window_s:
            self._history.append((self._peak[0], self._peak[1]))
            self._peak = [0.0, 0.0]
            self._window_start_s = t_s
            growing = len(self._history) >= 3 and any(
                h[-1] > GROWTH * h[-2] > GROWTH * GROWTH * h[-3] and h[-1] > floor
                for h, floor in ((tuple(x[0] for x in self._history[-3:]), RADIAL_FLOOR_M),
                                 (tuple(x[1] for x in self._history[-3:]), SPACING_FLOOR_RAD)))
            if growing and not self._diverging:
                self.divergence_events += 1
                peak_r, peak_s = self._history[-1]
                out.append(("divergence", f"errors growing for {2 * self.window_s:g} s: peak radial "
                            f"{peak_r:.3f} m, spacing {peak_s:.3f} rad", {"radial_m": peak_r, "spacing_rad": peak_s}))
            self._diverging = growing
        return out
