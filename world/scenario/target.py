"""The target's motion: where the scenario's target is, and how fast it moves, at any time.

Analytic, from the scenario's `TargetSpec` alone (static, constant velocity, circle,
waypoints), so checking a scenario (`world.scenario.placement`, `world.scenario.file`) and
the world's model (`world.model.transition`) read the same motion.
"""

from __future__ import annotations

import math

import numpy as np

from .specs import CircleTarget, ConstantVelocityTarget, StaticTarget, TargetSpec, WaypointsTarget

__all__ = ["target_state"]


def _waypoints_state(spec: WaypointsTarget, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    pts = np.array(spec.xy, dtype=float)
    if spec.loop:
        pts = np.vstack([pts, pts[:1]])  # close the path: last point back to the first
    seg = np.diff(pts, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    ends = np.concatenate([[0.0], np.cumsum(seg_len)])
    total = ends[-1]
    if total == 0.0:
        return pts[0].copy(), np.zeros(2)
    s = spec.speed_mps * max(t_s, 0.0)
    if spec.loop:
        s = math.fmod(s, total)
    elif s >= total:
        return pts[-1].copy(), np.zeros(2)
    # The last segment starting at or before s; zero-length segments are skipped over.
    k = min(int(np.searchsorted(ends, s, side="right")) - 1, len(seg) - 1)
    direction = seg[k] / seg_len[k]
    return pts[k] + (s - ends[k]) * direction, spec.speed_mps * direction


def target_state(spec: TargetSpec, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The target's position (2,) m and velocity (2,) m/s at time t_s, analytically."""
    if isinstance(spec, StaticTarget):
        return np.array(spec.position_m, dtype=float), np.zeros(2)
    if isinstance(spec, ConstantVelocityTarget):
        v = np.array(spec.velocity_mps, dtype=float)
        return np.array(spec.position_m, dtype=float) + v * t_s, v
    if isinstance(spec, CircleTarget):
        r, w = spec.radius_m, spec.rate_rad_s
        c, s = math.cos(w * t_s), math.sin(w * t_s)
        centre = np.array(spec.position_m, dtype=float)
        return centre + r * np.array([c, s]), r * w * np.array([-s, c])
    if isinstance(spec, WaypointsTarget):
        return _waypoints_state(spec, t_s)
    raise TypeError(f"not a target spec: {spec!r}")
